"""floorjax.io.image_stream: threaded decoding in order with bounded prefetch, errors naming the file, chunks through
reusable aligned buffers equal to the plain stacked computation (exactly), and the ``floorjax pcam`` wiring."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest

from floorjax.io import image_stream as st
from floorjax.pcam import detector as pcam

CFG = pcam.PcamConfig(size=(24, 30), grid=(4, 5))
MEANS = jax.jit(lambda x: pcam.cell_inputs(x, CFG))
RUN = jax.jit(lambda s, x: pcam.run_means(s, pcam.cell_inputs(x, CFG), CFG))


def _images(rng, n, shape=(32, 40, 3)):
    return [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]


# ------------------------------------------------------------------------------------------------- decoding
def test_decode_keeps_order_and_bounds_prefetch():
    lock, state = threading.Lock(), {"started": 0, "consumed": 0, "ahead": 0}
    delays = [0.02, 0.0, 0.015, 0.0, 0.01, 0.0, 0.005, 0.0]  # later files finish first

    def read(p):
        with lock:
            state["started"] += 1
            state["ahead"] = max(state["ahead"], state["started"] - state["consumed"])
        time.sleep(delays[int(p.stem)])
        return int(p.stem) * 10

    got = []
    for i, p, r in st.decode_images([f"{k}.png" for k in range(8)], read, workers=3, prefetch=3):
        got.append((i, p.name, r))
        with lock:
            state["consumed"] += 1
    assert got == [(k, f"{k}.png", k * 10) for k in range(8)]
    assert state["ahead"] <= 3  # never more than `prefetch` files in flight or waiting


def test_decode_bad_file_names_it(tmp_path, rng):
    img = _images(rng, 1)[0]
    cv2.imwrite(str(tmp_path / "a.png"), img)
    (tmp_path / "broken.png").write_bytes(b"not an image")
    paths = [tmp_path / "a.png", tmp_path / "broken.png", tmp_path / "a.png"]
    seen = []
    with pytest.raises(ValueError, match="broken.png"):
        for i, _, rgb in st.decode_images(paths, workers=2):
            seen.append(i)
    assert seen == [0]  # the files before the bad one were yielded
    out = list(st.decode_images(paths, workers=2, errors="return"))
    assert isinstance(out[1][2], ValueError) and "broken.png" in str(out[1][2])
    np.testing.assert_array_equal(out[2][2], img[..., ::-1])  # default reader: RGB
    with pytest.raises(FileNotFoundError, match="missing.png"):
        list(st.decode_images([tmp_path / "missing.png"], workers=1))
    with pytest.raises(ValueError, match="workers"):
        list(st.decode_images(paths, workers=0))


# ------------------------------------------------------------------------------------- chunks and buffers
def test_aligned_helpers():
    a = st.aligned_empty((3, 5, 7), np.uint8)
    assert st.is_aligned(a) and a.shape == (3, 5, 7)
    base = np.zeros(3 * 5 * 7 + 1, np.uint8)
    mis = base[1:].reshape(3, 5, 7)  # misaligned view
    mis[:] = np.arange(mis.size, dtype=np.uint8).reshape(mis.shape)
    assert not st.is_aligned(mis)
    h = st.host_aligned(mis)
    assert st.is_aligned(h) and h is not mis
    np.testing.assert_array_equal(h, mis)
    assert st.host_aligned(h) is h  # already aligned: no copy
    d = st.device_frames(mis)
    np.testing.assert_array_equal(np.asarray(d), mis)
    if jax.default_backend() == "cpu":  # an aligned stack is aliased, not copied
        assert st.device_frames(h).unsafe_buffer_pointer() == h.ctypes.data


def test_map_chunks_equals_plain_stack_exactly(rng):
    # 3 + 4 + 2 images of two shapes, chunk 2, depth 2: chunks split on shape change and buffers are reused
    imgs = _images(rng, 3) + _images(rng, 4, (36, 44, 3)) + _images(rng, 2)
    stats = st.StreamStats()
    got = list(st.map_chunks(MEANS, enumerate(imgs), chunk=2, stats=stats))
    assert [k for k, _ in got] == [[0, 1], [2], [3, 4], [5, 6], [7, 8]]
    for keys, out in got:
        want = MEANS(np.stack([imgs[k] for k in keys]))  # the plain path: np.stack of the same frames
        np.testing.assert_array_equal(np.asarray(out), np.asarray(want))
    assert stats.chunks == 5 and stats.frames == 9


def test_map_stack_carries_state_like_plain_run(rng):
    frames = np.stack(_images(rng, 9))
    mis = np.zeros(frames.nbytes + 1, np.uint8)[1:].reshape(frames.shape)  # misaligned: copied into the ring
    mis[:] = frames
    state0 = pcam.init(CFG)
    want = []
    s = state0
    for i in range(0, 9, 3):  # the plain path: the same chunks one after another
        s, info = RUN(s, frames[i : i + 3])
        want.append(info)
    for src in (frames, mis, st.host_aligned(frames)):
        final, outs = st.run_chunks(st.map_stack(RUN, src, chunk=3, state=state0))
        assert [list(k) for k, _ in outs] == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
        for (_, got), w in zip(outs, want):
            np.testing.assert_array_equal(np.asarray(got.filtered), np.asarray(w.filtered))
            np.testing.assert_array_equal(np.asarray(got.threshold), np.asarray(w.threshold))
        assert float(final.threshold) == float(s.threshold)
    # the misaligned stacks went through pooled buffers, given back after the run (and reused by the next run)
    assert st._POOL.get(((3, *frames.shape[1:]), frames.dtype.str))


def test_uint8_frames_equal_float_frames(rng):
    frames = np.stack(_images(rng, 3))
    a = MEANS(st.device_frames(frames))
    b = MEANS(frames.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# ---------------------------------------------------------------------------------------------- the CLI
def test_cli_streamed_equals_plain(tmp_path, rng, capsys):
    from floorjax.cli import main

    imgs = _images(rng, 4, (48, 64, 3))
    for k, im in enumerate(imgs):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), im)  # BGR on disk
    argv = ["pcam", str(tmp_path), "--size", "24x30", "--grid", "4x5", "--chunk", "2", "--json"]
    runs = []
    for workers in ("1", "3"):
        assert main([*argv, "--workers", workers]) == 0
        runs.append(json.loads(capsys.readouterr().out))
    assert runs[0]["frames"] == runs[1]["frames"]
    assert runs[1]["stream"]["workers"] == 3 and runs[1]["stream"]["frames"] == 4
    assert {"decode_s", "device_wait_s", "dispatch_s", "wall_s"} <= set(runs[1]["stream"])
    frames = runs[1]["frames"]
    assert [Path(f["path"]).name for f in frames] == [f"f{k}.png" for k in range(4)]
    rgb = np.stack([im[..., ::-1] for im in imgs])  # plain path: all frames in one stack, one scan
    _, info = pcam.run(pcam.init(CFG), rgb, CFG)
    np.testing.assert_array_equal(np.array([f["filtered"] for f in frames]), np.asarray(info.filtered))
    np.testing.assert_allclose([f["threshold"] for f in frames], np.asarray(info.threshold), rtol=1e-6)
    assert main([*argv, "--workers", "0"]) != 0
    assert "--workers" in capsys.readouterr().err
