"""PCAM (paper 000): grid means vs OpenCV, the adaptive rules vs a plain Python transcription, jit/vmap, edges."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close, np_block_means

from floorjax.pcam import detector as pcam

SMALL = {"size": (40, 60), "grid": (6, 4)}  # small shapes: fast compiles


def _cv_grid_means(bgr, size, grid, *, float_path=False):
    """OpenCV reference: cvtColor BGR2GRAY + resize INTER_AREA + numpy cell means over the bottom half."""
    img = bgr.astype(np.float32) if float_path else bgr
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    r = cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_AREA).astype(np.float64)
    r = r[size[0] // 2 :]
    e0 = (np.arange(grid[0] + 1) * r.shape[0]) // grid[0]
    e1 = (np.arange(grid[1] + 1) * r.shape[1]) // grid[1]
    return np.array([[r[e0[i] : e0[i + 1], e1[j] : e1[j + 1]].mean() for j in range(grid[1])] for i in range(grid[0])])


# ------------------------------------------------------------------------------------------ resize weights
@pytest.mark.parametrize("in_hw,out_hw", [((480, 640), (300, 535)), ((17, 23), (5, 7)), ((12, 10), (6, 5)),
                                          ((9, 11), (14, 20)), ((10, 30), (15, 20))])
def test_resize_weights_match_cv2_inter_area(rng, in_hw, out_hw):
    # float32 input: OpenCV's INTER_AREA does no rounding, so the weights must agree to float precision,
    # including fractional scales (480 -> 300, 640 -> 535), upscaling and mixed up/down scaling
    img = rng.uniform(0, 255, in_hw).astype(np.float32)
    ref = cv2.resize(img, (out_hw[1], out_hw[0]), interpolation=cv2.INTER_AREA)
    wy, wx = pcam.resize_weights(in_hw, out_hw)
    assert_close(wy @ img.astype(np.float64) @ wx.T, ref, atol=2e-3, rtol=1e-5)


def test_cell_edges_cover_every_pixel_once():
    for n, k in [(150, 37), (535, 5), (7, 7), (10, 3)]:
        e = pcam.cell_edges(n, k)
        assert e[0] == 0 and e[-1] == n and np.all(np.diff(e) >= n // k) and np.all(np.diff(e) <= n // k + 1)
        m = pcam.cell_average_matrix(n, k)
        assert_close(m.sum(1), np.ones(k))
        assert np.all((m > 0).sum(0) == 1)


@pytest.fixture(scope="module")
def real_bgr(shared_data):
    path = shared_data / "pcl" / "frame_20121214T142255.814212_rgb.tiff"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"OpenCV cannot read {path}: the shared data is there but unreadable"
    return img


def test_grid_means_match_opencv_on_real_frame(real_bgr):
    cfg = pcam.PcamConfig()  # 480x640 -> 300x535 (fractional scales), 150 rows into 37 cells (uneven)
    rgb = real_bgr[..., ::-1]
    for c in (cfg, pcam.PcamConfig.subcolumns()):  # the paper's 37 x 5 cells and 37 x 25 sub-column cells
        ours = np.asarray(pcam.grid_means(rgb, c))
        assert ours.shape == c.cell_grid()
        # exact pipeline (no uint8 rounding): float path of OpenCV
        assert_close(ours, _cv_grid_means(real_bgr, c.size, c.cell_grid(), float_path=True), atol=1e-2)
        # OpenCV's uint8 pipeline rounds after cvtColor and after resize: means agree within half a grey level
        assert np.max(np.abs(ours - _cv_grid_means(real_bgr, c.size, c.cell_grid()))) < 0.5


def test_grid_means_small_random_and_rgb_order(rng):
    cfg = pcam.PcamConfig.subcolumns(**SMALL)
    bgr = rng.integers(0, 256, (53, 71, 3), dtype=np.uint8)
    ours = np.asarray(pcam.grid_means(bgr[..., ::-1], cfg))
    assert ours.shape == cfg.cell_grid() == (6, 20)  # sub-column cells
    assert np.max(np.abs(ours - _cv_grid_means(bgr, cfg.size, cfg.cell_grid()))) < 0.5
    assert_close(ours, _cv_grid_means(bgr, cfg.size, cfg.cell_grid(), float_path=True), atol=1e-3)
    # passing BGR where RGB is expected gives different means (the API is RGB)
    assert np.max(np.abs(np.asarray(pcam.grid_means(bgr, cfg)) - ours)) > 1.0
    # colour means: gray of colour means == grid means (linearity)
    cm = np.asarray(pcam.colour_grid_means(bgr[..., ::-1], cfg))
    assert_close(cm @ np.array(pcam.GRAY_WEIGHTS), ours, atol=1e-3)



def _fused_means_f64(rgb, size, grid):
    """float64 reference of the fused map: ``My @ x[h0:h1] @ Mx.T`` per channel."""
    my, mx, h0, h1 = pcam.fused_weights(rgb.shape[:2], size, grid)
    return np.einsum("rh,hwk,cw->rck", my, rgb[h0:h1].astype(np.float64), mx)


@pytest.mark.parametrize("in_hw,size,grid,dtype", [
    ((48, 64), (30, 50), (6, 4), "uint16"),  # rows 8/5: weights k / 40 with k in 1..5, sums fit uint16
    ((97, 64), (30, 40), (2, 4), None),      # 97/30: k in 1..30, 255 * sum(k) > 2**16: the float rows
    ((20, 64), (30, 40), (6, 4), None),      # rows upscaled: the 2-tap weights, the float rows
])
def test_integer_row_sums_equal_the_fused_map(rng, in_hw, size, grid, dtype):
    ib = pcam._int_row_bands(in_hw, size, grid)
    assert (ib is None) if dtype is None else (np.dtype(ib[2]) == np.dtype(dtype))
    img = rng.integers(0, 256, in_hw + (3,), dtype=np.uint8)
    img[-3:] = 255  # saturated rows: the largest integer sums
    cfg = pcam.PcamConfig.paper(size=size, grid=grid)
    ref = _fused_means_f64(img, size, grid)
    ours = np.asarray(pcam.colour_grid_means(img, cfg))
    assert np.max(np.abs(ours - ref)) <= 1e-4  # float rounding of a 0..255 mean
    # float frames of the same values take the float rows: the same means to float rounding
    assert np.max(np.abs(np.asarray(pcam.colour_grid_means(img.astype(np.float32), cfg)) - ours)) <= 1e-4


def test_integer_row_sums_on_real_frame(real_bgr):
    rgb = np.ascontiguousarray(real_bgr[..., ::-1])
    for cfg in (pcam.PcamConfig.paper(), pcam.PcamConfig()):  # 37 x 5 and 37 x 25 cells of 480 x 640 -> 300 x 535
        assert pcam._int_row_bands(rgb.shape[:2], cfg.size, cfg.cell_grid()) is not None  # the integer rows
        ref = _fused_means_f64(rgb, cfg.size, cfg.cell_grid())
        assert np.max(np.abs(np.asarray(pcam.colour_grid_means(rgb, cfg)) - ref)) <= 1e-4
        feats = np.asarray(pcam.cell_features(rgb, dataclasses.replace(cfg, texture=True)))
        assert np.max(np.abs(feats[..., :3] - ref)) <= 1e-4


# ------------------------------------------------------------------------------------- plain transcription
def _transcription(frames_rgb, cfg_kw, rule, t0, v, n_steps=None):
    """Plain Python transcription of the paper (Algorithm 1 and the text rule), loops over cells and frames."""
    size, grid = cfg_kw["size"], cfg_kw["grid"]
    t = float(t0)
    ts, fms = [], []
    for rgb in frames_rgb:
        A = _cv_grid_means(np.ascontiguousarray(rgb[..., ::-1]), size, grid, float_path=True)
        s = A[grid[0] - 1, grid[1] // 2]
        FM = np.zeros(grid, int)
        for i in range(grid[0]):
            for j in range(grid[1]):
                p = abs(A[i, j] - s) / max(s, 1.0) * 100
                FM[i][j] = 0 if t > p else 1
        ts.append(t)
        fms.append(FM)
        if rule == "algorithm":
            if FM.var() <= v:
                t = t + t * 0.1
        elif rule == "text":
            t = t + 1 if FM.std() <= np.sqrt(v) else t - 1
        t = min(max(t, 5.0), 150.0)
    return np.array(ts), np.array(fms)


def _sequence(rng, n=6, hw=(48, 64)):
    """A floor (grey 120 with noise) with a dark obstacle whose size changes frame to frame."""
    frames = []
    for k in range(n):
        img = np.clip(rng.normal(120, 6, hw + (3,)), 0, 255)
        w = [0, 10, 25, 40, 5, 60][k % 6]
        img[hw[0] // 2 : hw[0] // 2 + 12, :w] = rng.normal(40, 5, (12, w, 3)) if w else 0
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return np.stack(frames)


@pytest.mark.parametrize("rule", ["algorithm", "text"])
def test_adaptive_rules_match_transcription(rng, rule):
    frames = _sequence(rng)
    v = 0.12
    cfg = pcam.PcamConfig.paper(rule=rule, ref_variance=v, threshold=30.0, **SMALL)
    state, info = jax.jit(pcam.run)(pcam.init(cfg), jnp.asarray(frames), cfg)
    ts, fms = _transcription(frames, SMALL, rule, 30.0, v)
    assert_close(info.threshold, ts, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(info.filtered), fms)
    assert len(set(np.round(ts, 3))) > 1, "the sequence must exercise the update"
    # chunked run (carry the state) == one run
    run = jax.jit(pcam.run)  # same chunk length: one compile
    s1, i1 = run(pcam.init(cfg), frames[:3], cfg)
    s2, i2 = run(s1, frames[3:], cfg)
    assert_close(jnp.concatenate([i1.threshold, i2.threshold]), info.threshold)
    assert_close(s2.threshold, state.threshold)
    # run_chunked (outer scan over chunks of 4 plus a remainder of 2, BGR input) == run
    bgr = np.ascontiguousarray(frames[..., ::-1])
    s3, i3 = jax.jit(lambda s, f: pcam.run_chunked(s, f, cfg, chunk=4, order="bgr"))(pcam.init(cfg), bgr)
    np.testing.assert_array_equal(np.asarray(i3.filtered), fms)
    assert_close(i3.threshold, ts, atol=1e-3)
    assert_close(s3.threshold, state.threshold)


def test_jit_equals_eager_and_vmap_equals_loop(rng):
    frames = _sequence(rng, 4)
    cfg = pcam.PcamConfig(**SMALL)
    detect = jax.jit(pcam.detect)
    # eager vs jit: the PCAM/FM/region-growing stage on cell means (eager dispatch compiles every op: keep it small)
    cm = jax.jit(pcam.cell_inputs)(frames[1], cfg)
    eager = pcam.detect_means(cm, 45.0, cfg)
    for a, b in zip(eager, detect(frames[1], 45.0, cfg)):
        assert_close(a, b)
    tiny = pcam.PcamConfig(size=(8, 10), grid=(2, 2))
    assert_close(pcam.colour_grid_means(frames[1], tiny), jax.jit(pcam.colour_grid_means)(frames[1], tiny))
    stack = jax.jit(pcam.detect_stack)(frames, 45.0, cfg)
    for k in range(len(frames)):
        one = detect(frames[k], 45.0, cfg)
        np.testing.assert_array_equal(np.asarray(stack.filtered[k]), np.asarray(one.filtered))
        assert_close(stack.pcam[k], one.pcam, atol=1e-3)
    # independent sequences batch with vmap (2 sequences of 2 frames)
    seqs = frames.reshape(2, 2, *frames.shape[1:])
    states = pcam.ThresholdState(jnp.array([30.0, 60.0]))
    _, binfo = jax.jit(jax.vmap(pcam.run, in_axes=(0, 0, None)))(states, seqs, cfg)
    run = jax.jit(pcam.run)
    for b in range(2):
        _, linfo = run(pcam.ThresholdState(states.threshold[b]), seqs[b], cfg)
        np.testing.assert_array_equal(np.asarray(binfo.filtered[b]), np.asarray(linfo.filtered))
        assert_close(binfo.threshold[b], linfo.threshold)


def test_sweep_is_one_call_equal_to_runs(rng):
    frames = _sequence(rng, 3)
    cfg = pcam.PcamConfig.paper(rule="text", **SMALL)
    ts = jnp.array([20.0, 30.0, 40.0, 50.0])
    sw = jax.jit(pcam.sweep_thresholds)(frames, ts, cfg)
    assert sw.filtered.shape == (4, 3) + cfg.grid
    run = jax.jit(pcam.run)
    for k, t in enumerate(ts):
        _, info = run(pcam.init(cfg, t), frames, cfg)
        np.testing.assert_array_equal(np.asarray(sw.filtered[k]), np.asarray(info.filtered))
    # higher thresholds never mark fewer cells as floor on the first frame
    floor = np.asarray((sw.filtered[:, 0] == 0).sum((1, 2)))
    assert np.all(np.diff(floor) >= 0)


# ------------------------------------------------------------------------------------------- vague cases
def test_black_sample_cell_is_defined():
    cfg = pcam.PcamConfig.paper(**SMALL)
    img = np.zeros((48, 64, 3), np.uint8)
    det = pcam.detect(img, 40.0, cfg)
    assert np.all(np.isfinite(np.asarray(det.pcam)))
    assert int(det.status) & pcam.DARK_SAMPLE and int(det.status) & pcam.ALL_FLOOR
    assert np.all(np.asarray(det.filtered) == 0)
    img[24:34] = 200  # bright cells (bottom half) on a black floor: p = 200 / 1 * 100 -> not floor
    det = pcam.detect(img, 40.0, cfg)
    assert np.all(np.isfinite(np.asarray(det.pcam))) and np.asarray(det.filtered).max() == 1


def test_all_floor_raises_threshold_and_clips():
    cfg = pcam.PcamConfig.paper(rule="algorithm", t_max=50.0, **SMALL)
    frames = np.full((8, 48, 64, 3), 100, np.uint8)
    _, info = jax.jit(pcam.run)(pcam.init(cfg), frames, cfg)
    t = np.asarray(info.threshold)
    assert t[0] == 40.0 and abs(t[1] - 44.0) < 1e-4 and t[-1] == 50.0
    assert np.all(np.asarray(info.fm_variance) == 0)
    assert int(info.status[-1]) & pcam.CLIPPED and int(info.status[0]) & pcam.ALL_FLOOR


def test_obstacle_everywhere_but_sample():
    cfg = pcam.PcamConfig.paper(**SMALL)
    img = np.full((48, 64, 3), 250, np.uint8)
    img[43:, 32:48] = 50  # exactly the bottom-middle cell (resized rows 36-40, cols 30-45) is dark floor
    det = pcam.detect(img, 40.0, cfg)
    assert int(det.status) & pcam.NO_FLOOR_BUT_SAMPLE
    fm = np.asarray(det.filtered)
    assert fm[-1, 2] == 0 and fm.sum() == fm.size - 1


def test_connectivity_removes_wall_above_obstacle_and_follows_gradient():
    cfg = pcam.PcamConfig(grid=(6, 3), size=(24, 12), connect=True, chroma_weight=0.0, local_threshold=1e9,
                          subcols=1)
    floor = np.ones((6, 3), bool)
    floor[2, :] = False  # an obstacle row cuts the wall (rows 0-1) off
    got = np.asarray(pcam.connect_to_sample(jnp.asarray(floor), cfg))
    want = floor.copy()
    want[:2] = False
    np.testing.assert_array_equal(got, want)
    # region growing: a smooth gradient is followed, a jump stops the growth
    gray = jnp.asarray(np.array([[60, 60, 60], [200, 200, 200], [100, 100, 100], [95, 95, 95],
                                 [90, 90, 90], [85, 85, 85]], np.float32))
    chroma = jnp.full((6, 3, 2), 1 / 3, jnp.float32)
    cfg_l = dataclasses.replace(cfg, local_threshold=10.0)
    got = np.asarray(pcam.connect_to_sample(jnp.ones((6, 3), bool), cfg_l, gray, chroma))
    np.testing.assert_array_equal(got, np.array([[0] * 3, [0] * 3] + [[1] * 3] * 4, bool))
    # core cells (close to the sample) pass a large local jump: a textured floor row does not cut the growth
    gray2 = gray.at[3].set(120.0)  # 120 vs 90 below: a 33 % local jump, but only 41 % from the sample (85)
    cut = np.asarray(pcam.connect_to_sample(jnp.ones((6, 3), bool), cfg_l, gray2, chroma))
    assert not cut[2].any() and cut[4:].all()
    core = jnp.asarray(np.abs(np.asarray(gray2) - 85.0) / 85.0 * 100 < 50.0)
    kept = np.asarray(pcam.connect_to_sample(jnp.ones((6, 3), bool), cfg_l, gray2, chroma, core))
    assert kept[3].all() and not kept[:2].any()


def test_baseline_variance_filter_matches_numpy(rng):
    cfg = pcam.PcamConfig.paper(**SMALL)
    img = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    img[20:] = np.clip(img[20:] // 8 + 100, 0, 255)  # a smooth floor
    _, var = pcam.cell_moments(img, cfg)
    g = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_RGB2GRAY).astype(np.float64)[20:]  # size == input: no resize
    e0, e1 = pcam.cell_edges(20, 6), pcam.cell_edges(60, 4)
    rv = np.array([[g[e0[i] : e0[i + 1], e1[j] : e1[j + 1]].var() for j in range(4)] for i in range(6)])
    assert_close(var, rv, atol=1e-2, rtol=1e-3)
    fm = np.asarray(pcam.baseline_filter(img, 40.0, cfg, statistic="std"))
    s = np.sqrt(rv[-1, 2])
    np.testing.assert_array_equal(fm, (~(40.0 > np.abs(np.sqrt(rv) - s) / s * 100)).astype(np.int8))


# ------------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("bad,msg", [
    (np.zeros((48, 64), np.uint8), "rank"),
    (np.zeros((48, 64, 4), np.uint8), "3 colour channels"),
    (np.zeros((48, 64, 3), np.int32), "dtype"),
    (np.zeros((0, 48, 64, 3), np.uint8), "non-empty"),
    (np.full((48, 64, 3), np.nan, np.float32), "finite"),
])
def test_bad_frames_raise(bad, msg):
    with pytest.raises(ValueError, match=msg):
        pcam.grid_means(bad, pcam.PcamConfig(**SMALL))


def test_bad_config_raises():
    img = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="cfg.grid"):
        pcam.grid_means(img, pcam.PcamConfig(size=(20, 10), grid=(37, 5)))
    with pytest.raises(ValueError, match="cfg.rule"):
        pcam.validate(pcam.PcamConfig(rule="sometimes"))
    with pytest.raises(ValueError, match="cfg.sample"):
        pcam.validate(pcam.PcamConfig(sample=(0, 1, 4, 9)))
    with pytest.raises(ValueError, match="cfg.threshold"):
        pcam.validate(pcam.PcamConfig(threshold=-1.0))
    with pytest.raises(ValueError, match="rank"):
        pcam.detect(np.zeros((2, 48, 64, 3), np.uint8), 40.0, pcam.PcamConfig(**SMALL))
    with pytest.raises(ValueError, match="bottom half"):  # grid larger than the image itself
        pcam.grid_means(np.zeros((10, 64, 3), np.uint8), pcam.PcamConfig(**SMALL))


# ------------------------------------------------------------------------------------------------------ CLI
def test_cli_json_overlay_and_bad_file(tmp_path, rng, capsys):
    import json

    from floorjax.cli import main

    good = rng.integers(90, 110, (48, 64, 3), dtype=np.uint8)
    right = good.copy()
    good[40:, :32] = 10  # obstacle near the robot on the left half
    right[40:, 48:] = 10  # ... on the right quarter (the sample cell is column 2 of 4)
    cv2.imwrite(str(tmp_path / "a.png"), good)  # BGR file
    cv2.imwrite(str(tmp_path / "b.png"), right)
    (tmp_path / "broken.png").write_bytes(b"not an image")
    rc = main(["pcam", str(tmp_path / "a.png"), str(tmp_path / "broken.png"), str(tmp_path / "b.png"),
               "--size", "40x60", "--grid", "6x4", "--method", "paper", "--threshold", "40",
               "--overlay", str(tmp_path / "ov"), "--json"])
    out = capsys.readouterr()
    assert rc != 0 and "broken.png" in out.err
    frames = json.loads(out.out)["frames"]
    assert [Path(f["path"]).name for f in frames] == ["a.png", "b.png"]
    want = np.asarray(pcam.detect(good[..., ::-1], 40.0, pcam.PcamConfig.paper(size=(40, 60), grid=(6, 4))).filtered)
    np.testing.assert_array_equal(np.array(frames[0]["filtered"]), want)
    assert frames[0]["threshold"] == 40.0 and set(frames[0]) == {"path", "threshold", "filtered", "sample_mean",
                                                                  "steer_rad", "speed_mps"}
    assert frames[0]["steer_rad"] < 0 < frames[1]["steer_rad"]  # obstacle left -> turn right, and vice versa
    assert (tmp_path / "ov" / "a_pcam.png").is_file()


# ------------------------------------------------------------------------------------------ default method
def _np_default_method(cm, t, cfg):
    """Plain-numpy transcription of the default method from the colour cell means ``(R, C, 3)`` (issue 16):
    consensus sample over the bottom ``sample_rows`` rows (or the fixed bottom-middle cell), grey PCAM combined with
    the chroma PCAM faded linearly under ``chroma_dark`` grey levels, region growing with core cells (with
    ``core_chroma``: grey within ``core_fraction * t`` of the sample and the chroma term under ``local_threshold``).
    Loops and Python sets on purpose: an independent reading of the docstrings, not of the JAX code."""
    f32 = np.float32
    cm = np.asarray(cm, f32)
    # the link guard (``texture_link``): channel 4 of cell_features is the cell's mean grey gradient energy
    tl = float(cfg.texture_link) if cfg.texture else 0.0
    grad = cm[..., 4] if cfg.texture else None
    cm = cm[..., :3]
    g = (cm * np.asarray(pcam.GRAY_WEIGHTS, f32)).sum(-1)
    tot = cm.sum(-1)
    ch = np.where(tot[..., None] > 1e-3, cm[..., :2] / np.maximum(tot, 1e-3)[..., None], f32(1 / 3))
    w, ms, dark = float(cfg.chroma_weight), float(cfg.min_sample), float(cfg.chroma_dark)

    def parts(ga, gr, ca, cr):  # (grey PCAM, chroma PCAM weighted and faded under chroma_dark), percent
        p = abs(ga - gr) / max(gr, ms) * 100
        q = max(abs(ca[k] - cr[k]) / max(cr[k], 1e-3) * 100 for k in range(2))
        trust = 1.0 if dark <= 0 else min(max(min(ga, gr) / dark, 0.0), 1.0)
        return p, w * trust * q

    def combine(ga, gr, ca, cr):
        p, q = parts(ga, gr, ca, cr)
        return max(p, q) if w > 0 else p

    def change(a, ref):  # PCAM of cell a against reference cell ref (percent)
        return combine(g[a], g[ref], ch[a], ch[ref])

    R, C = g.shape
    lm, sm = max(ms, float(cfg.link_min)), float(cfg.link_smooth)

    def across(x, a, vertical):  # a link's value of cell a: blended with its 3-cell segment across the move
        if sm <= 0:
            return x[a]
        r, c = a
        seg = ([x[r, min(max(c + d, 0), C - 1)] for d in (-1, 0, 1)] if vertical
               else [x[min(max(r + d, 0), R - 1), c] for d in (-1, 0, 1)])
        return (1 - sm) * x[a] + sm * (seg[0] + seg[1] + seg[2]) / 3

    def link_change(a, ref):  # a link's PCAM: grey denominator floored at max(min_sample, link_min)
        v = a[0] != ref[0]
        ga, gr = across(g, a, v), across(g, ref, v)
        ca, cr = across(ch, a, v), across(ch, ref, v)
        p = abs(ga - gr) / max(gr, lm) * 100
        _, q = parts(ga, gr, ca, cr)
        return max(p, q) if w > 0 else p

    R, C = g.shape  # C = output columns x subcols: the detector compares sub-column cells
    k = cfg.subcols
    mid = (C - 1) / 2
    if cfg.sample_mode == "fixed":  # the paper's bottom-middle cell (its k sub-columns)
        cands = [(R - 1, c) for c in range((cfg.grid[1] // 2) * k, (cfg.grid[1] // 2 + 1) * k)]
    else:
        cands = [(r, c) for r in range(R - min(cfg.sample_rows, R), R) for c in range(C)]
    agree_t = float(cfg.agree_threshold)
    best, best_score = None, -np.inf
    for i in cands:
        support = sum(change(j, i) < agree_t for j in cands)
        off = abs(i[1] - mid) / k  # columns off the middle, in output cells
        score = support - float(cfg.centre_penalty) * off - 1e-3 * (off + R - 1 - i[0])
        if score > best_score + 1e-6:
            best, best_score = i, score
    group = [j for j in cands if change(j, best) < agree_t] if cfg.sample_mode != "fixed" else cands
    s_g = np.mean([g[j] for j in group])
    s_c = np.mean([ch[j] for j in group], axis=0)
    if cfg.sample_mode != "fixed" and len(group) < float(cfg.min_support) * k:  # min_support in output cells
        return np.ones((R, C // k), np.int8)
    p_all = np.zeros((R, C))
    core = np.zeros((R, C), bool)
    linked = np.zeros((R, C), bool)  # what a link may enter: t > p, or grey within link_gate * t and chroma within t
    for r in range(R):
        for c in range(C):
            p_all[r, c] = combine(g[r, c], s_g, ch[r, c], s_c)
            pg, pq = parts(g[r, c], s_g, ch[r, c], s_c)
            linked[r, c] = t > p_all[r, c] or (t * float(cfg.link_gate) > pg and t > (pq if w > 0 else 0.0))
            if cfg.core_chroma:  # grey close to the sample and the chroma term under the neighbour threshold
                core[r, c] = t * float(cfg.core_fraction) > pg and (w <= 0 or pq < float(cfg.local_threshold))
            else:
                core[r, c] = t * float(cfg.core_fraction) > p_all[r, c]
    floor = t > p_all
    grown = {j for j in group if floor[j]}
    frontier = list(grown)
    while frontier:
        m = frontier.pop()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (m[0] + dr, m[1] + dc)
            inside = 0 <= n[0] < R and 0 <= n[1] < C
            lt = float(cfg.local_threshold)
            if inside and tl > 0:  # the gradient energy may not jump (percent of the larger, floored)
                jump = abs(grad[n] - grad[m]) / max(grad[n], grad[m], float(cfg.texture_min)) * 100
                link = link_change(n, m) < lt and tl * jump < lt
            else:
                link = inside and link_change(n, m) < lt
            if inside and n not in grown and ((floor[n] and core[n]) or (linked[n] and link)):
                grown.add(n)
                frontier.append(n)
    fm = np.ones((R, C // k), np.int8)
    for r in range(R):  # an output cell is floor when at least `vote` of its k sub-columns are
        for c in range(C // k):
            if sum((r, c * k + q) in grown for q in range(k)) >= float(cfg.vote) * k:
                fm[r, c] = 0
    return fm


_DETECT_MEANS = jax.jit(jax.vmap(pcam.detect_means, in_axes=(0, None, None)))
_DETECT = jax.jit(pcam.detect)


@pytest.mark.parametrize("which", ["default", "fixed_sample", "subcolumns", "smoothed"])
def test_default_method_matches_numpy_transcription(shared_data, rng, which):
    from floorjax.io import datasets as D

    cfg = {"default": pcam.PcamConfig, "fixed_sample": pcam.PcamConfig.fixed_sample,
           "subcolumns": pcam.PcamConfig.subcolumns,
           "smoothed": lambda: pcam.PcamConfig.subcolumns(link_smooth=0.5, link_gate=3.0, link_min=40.0)}[which]()
    assert cfg.connect and cfg.sample_mode == ("fixed" if which == "fixed_sample" else "consensus")
    assert (cfg.subcols > 1) == (which != "fixed_sample")
    assert (cfg.texture and float(cfg.texture_link) > 0) == (which == "default")  # the link guard is exercised
    assert (float(cfg.link_gate) > 1 and float(cfg.link_min) > float(cfg.min_sample)) == (which in ("default", "smoothed"))
    if which != "fixed_sample":  # the transcription must exercise every term of the default
        assert float(cfg.chroma_weight) > 0 and float(cfg.chroma_dark) > 0 and float(cfg.core_fraction) > 0
        assert cfg.core_chroma
    pcl = shared_data / "pcl"
    frames = [D.load_pcl_frame(pcl / "frame_20121214T142255.814212_rgb.tiff", pcl / "frame_20121214T142255.814212_depth.tiff"),
              D.load_pcd_frame(pcl / "office1.pcd"), D.load_home_frame(shared_data / "rgbd" / "home", 4),
              D.load_home_frame(shared_data / "rgbd" / "home", 1),
              D.load_tum_pair(shared_data / "rgbd" / "tum_fr2_desk" / "1.png", shared_data / "rgbd" / "tum_fr2_desk" / "1_depth.png")]
    frames = [np.asarray(f.rgb) for f in frames]
    # a synthetic corridor: a floor brightening towards the camera, walls, a dark box, a white bottom border
    syn = np.full((480, 640, 3), 170, np.uint8)
    syn[240:] = np.linspace(80, 130, 240).astype(np.uint8)[:, None, None]
    syn[240:, :120] = syn[240:, 520:] = 175
    syn[300:380, 250:330] = (40, 30, 30)
    syn[470:] = 250
    noise = np.clip(rng.normal(110, 25, (480, 640, 3)), 0, 255).astype(np.uint8)  # a featureless frame
    stack = np.stack(frames + [syn, noise])
    cm = np.asarray(jax.jit(pcam.cell_inputs)(stack, cfg))  # on cfg.cell_grid() (+ texture channels)
    t = float(cfg.threshold)
    got = _DETECT_MEANS(jnp.asarray(cm), t, cfg)
    for i in range(len(stack)):
        np.testing.assert_array_equal(np.asarray(got.filtered[i]), _np_default_method(cm[i], t, cfg), err_msg=f"frame {i}")
    assert np.asarray(got.filtered[:-1]).min(axis=(1, 2)).max() == 0  # every real/synthetic frame finds floor


def test_consensus_sample_skips_a_border_and_refuses_without_agreement():
    cfg = pcam.PcamConfig.consensus(**SMALL)  # 6 x 4 cells
    cfg = dataclasses.replace(cfg, sample_rows=3, min_support=4.0, agree_threshold=10.0)
    img = np.full((48, 64, 3), 90, np.uint8)  # floor grey 90 ...
    img[:24] = 200  # ... a bright wall in the top half
    img[44:] = 255  # and a white border on the bottom rows (the paper's sample cell)
    det = _DETECT(img, 40.0, cfg)
    fm = np.asarray(det.filtered)
    assert not int(det.status) & pcam.NO_SAMPLE
    assert abs(float(det.sample_mean) - 90.0) < 1.0  # the sample is the floor, not the border
    assert fm[:-1].max() == 0 and fm[-1].min() == 1  # every floor row is floor, the border row is not
    paper = _DETECT(img, 40.0, pcam.PcamConfig.paper(**SMALL))  # the paper's cell is the border
    assert np.asarray(paper.filtered)[:-1].min() == 1
    # four columns of different grey: at most 3 bottom cells (one column) agree, fewer than 7: refuse, say so
    stripes = np.zeros((48, 64, 3), np.uint8)
    for j in range(4):
        stripes[:, j * 16:(j + 1) * 16] = 30 + 60 * j
    det = _DETECT(stripes, 40.0, dataclasses.replace(cfg, min_support=7.0))
    assert int(det.status) & pcam.NO_SAMPLE and np.asarray(det.filtered).min() == 1
    with pytest.raises(ValueError, match="sample_mode"):
        pcam.validate(dataclasses.replace(cfg, sample_mode="median"))
    with pytest.raises(ValueError, match="sample_rows"):
        pcam.validate(dataclasses.replace(cfg, sample_rows=0))


def test_chroma_term_fades_in_dark_cells():
    # hand-computed: grey 30 vs 60 (reference), chroma (0.5, 0.25) vs (0.4, 0.3): p_grey = 30 / max(60, 25) = 50 %,
    # p_chroma = max(0.1 / 0.4, 0.05 / 0.3) = 25 %; trust = min(30, 60) / 120 = 0.25
    cfg = pcam.PcamConfig(chroma_weight=4.0, chroma_dark=120.0, min_sample=25.0)
    g, gr = jnp.float32(30.0), jnp.float32(60.0)
    c, cr = jnp.array([0.5, 0.25], jnp.float32), jnp.array([0.4, 0.3], jnp.float32)
    assert_close(pcam.combined_change(g, c, gr, cr, cfg), max(50.0, 4.0 * 0.25 * 25.0), atol=1e-3)  # 50: grey wins
    bright = pcam.combined_change(jnp.float32(130.0), c, jnp.float32(125.0), cr, cfg)  # trust 1: 4 * 25 = 100
    assert_close(bright, 100.0, atol=1e-3)
    full = dataclasses.replace(cfg, chroma_dark=0.0)  # 0: full weight however dark
    assert_close(pcam.combined_change(g, c, gr, cr, full), 100.0, atol=1e-3)
    grey_only = dataclasses.replace(cfg, chroma_weight=0.0)
    assert_close(pcam.combined_change(g, c, gr, cr, grey_only), 50.0, atol=1e-3)
    with pytest.raises(ValueError, match="cfg.chroma_dark"):
        pcam.validate(dataclasses.replace(cfg, chroma_dark=-1.0))


def test_grey_box_on_tinted_floor_is_not_a_core_cell():
    # a pink floor and a grey box of nearly the same grey level: only the chromaticity tells them apart
    # (grey 172.0 vs 165, chroma 0.385 vs 0.333: 2 x 15.6 % = 31 % < t = 80 but > the 10 % neighbour threshold)
    cfg = pcam.PcamConfig(size=(48, 64), grid=(12, 8))
    img = np.zeros((48, 64, 3), np.uint8)
    img[:] = (200, 160, 160)
    img[24:32, 24:40] = 165  # the box: cell rows 0-3 (2 pixels each), columns 3-4 (8 pixels each)
    det = _DETECT(img, float(cfg.threshold), cfg)
    fm = np.asarray(det.filtered)
    assert not int(det.status) & pcam.NO_SAMPLE
    assert fm[:4, 3:5].min() == 1 and fm[:, [0, 1, 2, 5, 6, 7]].max() == 0 and fm[4:].max() == 0  # box / floor
    # the grey-only core test lets the box in (31 % < 0.3 t = 24 % is false, so raise core_fraction to show it)
    loose = dataclasses.replace(cfg, core_chroma=False, core_fraction=0.5)
    assert np.asarray(_DETECT(img, float(cfg.threshold), loose).filtered).max() == 0
    strict = dataclasses.replace(cfg, core_fraction=0.5)
    assert np.asarray(_DETECT(img, float(cfg.threshold), strict).filtered)[:4, 3:5].min() == 1


# ------------------------------------------------------------------------------------------ sub-columns, texture
IDENT = {"size": (48, 64), "grid": (6, 4)}  # the resize is the identity: cells are exact pixel blocks


def test_cell_features_match_numpy_blocks(rng):
    cfg = pcam.PcamConfig(**IDENT, subcols=2, texture=True)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    feats = np.asarray(jax.jit(pcam.cell_features)(img, cfg))
    assert feats.shape == (6, 8, pcam.N_FEATURES) and cfg.cell_grid() == (6, 8)
    assert_close(feats[..., :3], np.asarray(pcam.colour_grid_means(img, cfg)), atol=1e-4)
    x = img.astype(np.float64)
    y = x @ np.array(pcam.GRAY_WEIGHTS)
    grad = np.zeros_like(y)
    grad[:, :-1] += np.abs(np.diff(y, axis=1))
    grad[:-1] += np.abs(np.diff(y, axis=0))  # the last row has no forward neighbour
    assert_close(feats[..., :3], np_block_means(x, 6, 8), atol=1e-3)
    assert_close(feats[..., 4], np_block_means(grad, 6, 8), atol=1e-3)
    std = np.array([[blk.std() for blk in np.array_split(row, 8, axis=1)] for row in np.array_split(y[24:], 6)])
    tex = np.asarray(pcam.cell_texture(jnp.asarray(feats)))
    assert_close(tex[..., 0], np_block_means(grad, 6, 8), atol=1e-3)
    assert_close(tex[..., 1], std, atol=2e-2)
    # BGR order gives the same features of the same picture
    assert_close(np.asarray(pcam.cell_features(img[..., ::-1], cfg, order="bgr")), feats, atol=1e-3)


def test_subcols_vote_follows_the_majority_of_a_cell():
    # grey floor 100, a dark post (20) over the top three cell rows of output column 1 (pixels 16-31)
    def frame(width):
        img = np.full((48, 64, 3), 100, np.uint8)
        img[24:36, 16:16 + width] = 20
        return img

    plain = pcam.PcamConfig.consensus(**IDENT, sample_rows=3, min_support=2.0)
    split = dataclasses.replace(plain, subcols=4)
    for width, post_is_floor in ((6, True), (10, False)):  # 6 / 16 of the column: floor by the truth's majority
        a = np.asarray(_DETECT(frame(width), 20.0, plain).filtered)
        b = _DETECT(frame(width), 20.0, split)
        fm = np.asarray(b.filtered)
        assert fm.shape == (6, 4) and np.asarray(b.means).shape == (6, 16)
        assert a[:3, 1].min() == 1  # the paper's cells: the post's column is obstacle either way
        assert (fm[:3, 1].max() == 0) == post_is_floor and fm[3:].max() == 0 and fm[:, [0, 2, 3]].max() == 0
    strict = dataclasses.replace(split, vote=0.75)  # 2 of 4 sub-columns are floor: not enough for 3 / 4
    assert np.asarray(_DETECT(frame(6), 20.0, strict).filtered)[:3, 1].min() == 1
    with pytest.raises(ValueError, match="cfg.subcols"):
        pcam.validate(dataclasses.replace(split, subcols=0))
    with pytest.raises(ValueError, match="cell_grid"):  # means on the output grid given to a sub-column config
        pcam.detect_means(jnp.zeros((6, 4, 3)), 20.0, split)


def test_texture_terms_reject_a_striped_box_of_floor_colour():
    # the floor is smooth grey 100; a box of 60/140 stripes has the floor's mean colour, so only texture tells it
    img = np.full((48, 64, 3), 100, np.uint8)
    img[24:36, 32:48] = 60
    img[24:36, 32:48:2] = 140
    base = pcam.PcamConfig(**IDENT, subcols=1, texture=True, texture_link=0.0, core_fraction=0.0, sample_rows=2,
                           min_support=2.0)
    assert np.asarray(_DETECT(img, 40.0, base).filtered).max() == 0  # texture weights 0: the box is floor
    cell = dataclasses.replace(base, texture_weight=0.5)
    fm = np.asarray(_DETECT(img, 40.0, cell).filtered)
    assert fm[:3, 2].min() == 1 and fm[3:].max() == 0 and fm[:, [0, 1, 3]].max() == 0
    # the link test alone: the box cells pass the cell test but are not entered from the smooth floor
    link = dataclasses.replace(base, texture_link=0.2, texture_weight=0.0)  # a 100 % jump: 20 > 10 %
    fm = np.asarray(_DETECT(img, 40.0, link).filtered)
    assert fm[:3, 2].min() == 1 and fm[3:].max() == 0
    with pytest.raises(ValueError, match="cell_features"):
        pcam.detect_means(jnp.asarray(pcam.colour_grid_means(img, cell)), 40.0, cell)


def test_link_gate_follows_a_lighting_gradient_and_keeps_a_grey_wall_out():
    # a reddish floor lit from far away: grey 100 at the far rows down to 40 at the near ones (x 2.5 along the
    # floor, ~4 % per cell row), a grey wall (no chroma) of the far floor's grey level on the left
    grey = np.linspace(100, 40, 24)[:, None]
    img = np.full((48, 64, 3), 200.0, np.float32)
    img[24:, :, 0], img[24:, :, 1], img[24:, :, 2] = 1.3 * grey, 0.9 * grey, 0.7 * grey
    img[24:, :16] = 100.0
    img = img.astype(np.uint8)
    base = pcam.PcamConfig(size=(48, 64), grid=(24, 4), subcols=1, texture=False, texture_link=0.0,
                           core_fraction=0.0, sample_rows=2, min_support=2.0, agree_threshold=20.0,
                           chroma_weight=2.0, chroma_dark=0.0, min_sample=25.0, link_min=0.0, link_gate=1.0,
                           local_threshold=10.0)
    fm = np.asarray(_DETECT(img, 60.0, base).filtered)
    # without the gate the far floor, > 60 % brighter than the near sample, is cut off however smooth the way
    assert fm[:3, 1:].min() == 1 and fm[-2:, 1:].max() == 0 and fm[:, 0].min() == 1
    gated = np.asarray(_DETECT(img, 60.0, dataclasses.replace(base, link_gate=3.0)).filtered)
    assert gated[:, 1:].max() == 0  # the whole floor
    assert gated[:, 0].min() == 1  # the grey wall: within 3 t in grey, but every link into it jumps in chroma
    with pytest.raises(ValueError, match="cfg.link_gate"):
        pcam.validate(dataclasses.replace(base, link_gate=0.5))
    with pytest.raises(ValueError, match="cfg.link_smooth"):
        pcam.validate(dataclasses.replace(base, link_smooth=2.0))


def test_texture_guarded_is_the_previous_default():
    prev, now = pcam.PcamConfig.texture_guarded(), pcam.PcamConfig()
    assert float(prev.link_gate) == 1.0 and float(prev.link_min) == 0.0 and float(prev.chroma_dark) == 60.0
    assert float(prev.centre_penalty) == 1.0 and prev.subcols == now.subcols == 5 and prev.texture
    assert float(now.link_gate) == 4.0 and float(now.link_min) == 60.0 and float(now.chroma_dark) == 120.0
    gated = pcam.PcamConfig.link_gated()  # the default before link_gate 4: only the gate differs
    assert float(gated.link_gate) == 2.0
    assert all(np.array_equal(np.asarray(getattr(gated, f.name)), np.asarray(getattr(now, f.name)))
               for f in dataclasses.fields(now) if f.name != "link_gate")
