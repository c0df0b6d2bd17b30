"""PCAM throughput: 256 real 640x480 BGR frames through the whole pipeline (grey, INTER_AREA resize, grid means,
PCAM, FM, threshold update), floorjax against an OpenCV per-frame loop doing the same work.

Frames: the five real colour images of ``../shared/data/pcl`` (three tiffs, five_people, office1), tiled to 256 and
jittered (a random shift of up to 8 pixels and a brightness offset of up to +-10 grey levels per frame).

* peer (``opencv_loop``): per frame ``cv2.cvtColor(BGR2GRAY)`` + ``cv2.resize(INTER_AREA)`` to 535x300 + numpy
  cell means over the bottom half (``np.add.reduceat``) + PCAM + FM + Algorithm 1's update, in Python.
* floorjax, the same method (``PcamConfig.paper()``): the stack in chunks of ``--chunk`` frames (bounded memory),
  one jitted call (``pcam.run_chunked``: an outer scan over chunks computes each chunk's fused resize + cell means,
  an inner ``lax.scan`` carries the threshold); frames are passed as BGR (``order="bgr"``, no copy). The stack is
  a jax array made once (``floorjax_s``); ``floorjax_s_from_numpy`` includes the numpy -> jax copy of the stack,
  ``floorjax_s_from_numpy_dlpack`` hands the numpy memory over without a copy (``jnp.from_dlpack``).
* floorjax, the default (improved) configuration, same chunks (chroma + region growing): reported as a second row.

    .venv/bin/python experiments/bench_pcam.py [--json] [--chunk 64]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cv2  # noqa: E402
import jax  # noqa: E402
from _bench import Row, block, parser, peak_rss_mb, report, timeit  # noqa: E402

from floorjax.pcam import detector as pcam  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "pcl"


def real_bgr_images():
    from _floor_truth import real_frames

    return [np.ascontiguousarray(rgb[..., ::-1]) for _, rgb, _, _ in real_frames(DATA.parent)]


def make_stack(n=256, seed=0):
    base = real_bgr_images()
    rng = np.random.default_rng(seed)
    out = np.empty((n, 480, 640, 3), np.uint8)
    for k in range(n):
        img = base[k % len(base)]
        dy, dx = rng.integers(-8, 9, 2)
        shifted = np.roll(img, (int(dy), int(dx)), axis=(0, 1)).astype(np.int16) + int(rng.integers(-10, 11))
        out[k] = np.clip(shifted, 0, 255).astype(np.uint8)
    return out


def opencv_loop(frames_bgr, cfg: pcam.PcamConfig):
    size, grid = cfg.size, cfg.grid
    t, v = float(cfg.threshold), float(cfg.ref_variance)
    top = size[0] // 2
    e0 = pcam.cell_edges(size[0] - top, grid[0])
    e1 = pcam.cell_edges(size[1], grid[1])
    n0, n1 = np.diff(e0).astype(np.float64), np.diff(e1).astype(np.float64)
    sr, sc = grid[0] - 1, grid[1] // 2
    out = np.empty((len(frames_bgr),) + tuple(grid), np.int8)
    ts = np.empty(len(frames_bgr))
    for k, f in enumerate(frames_bgr):
        g = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
        r = cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_AREA)[top:].astype(np.float64)
        sums = np.add.reduceat(np.add.reduceat(r, e0[:-1], axis=0), e1[:-1], axis=1)
        a = sums / n0[:, None] / n1[None, :]
        s = max(a[sr, sc], 1.0)
        p = np.abs(a - a[sr, sc]) / s * 100.0
        fm = (~(t > p)).astype(np.int8)
        out[k] = fm
        ts[k] = t
        if fm.var() <= v:
            t = min(max(t * 1.1, float(cfg.t_min)), float(cfg.t_max))
    return out, ts


def make_floorjax(cfg, chunk):
    """The whole stack in one jitted call: an outer scan over chunks (bounded intermediates), inner threshold scan."""
    fn = jax.jit(lambda s, f: pcam.run_chunked(s, f, cfg, chunk=chunk, order="bgr"))

    def run_all(frames_bgr):
        _, info = fn(pcam.init(cfg), frames_bgr)
        return block((info.filtered, info.threshold))

    return run_all


def main(argv=None):
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--chunk", type=int, default=64)
    args = ap.parse_args(argv)
    frames = make_stack(args.frames)
    rss_input = peak_rss_mb()

    paper = pcam.PcamConfig.paper()
    fj = make_floorjax(paper, args.chunk)
    # same output first (the transcriptions must agree before their times mean anything)
    frames_dev = jax.device_put(frames)  # the stack as a jax array (host memory on CPU), made once
    ref_fm, ref_t = opencv_loop(frames, paper)
    fms, ts = fj(frames_dev)
    agree = float(np.mean(np.asarray(fms) == ref_fm))
    t_max_diff = float(np.max(np.abs(np.asarray(ts) - ref_t)))

    t_peer = timeit(opencv_loop, frames, paper, repeat=3)
    t_fj = timeit(fj, frames_dev, repeat=5)
    t_fj_numpy = timeit(fj, frames, repeat=3)  # including the numpy -> jax copy of the stack
    t_fj_dlpack = timeit(lambda f: fj(jax.numpy.from_dlpack(f)), frames, repeat=3)  # numpy memory, no copy
    t_def = timeit(make_floorjax(pcam.PcamConfig(), args.chunk), frames_dev, repeat=5)
    n = len(frames)
    rows = [
        Row(f"pcam paper pipeline {n} frames 640x480", t_fj, "opencv_loop", t_peer,
            {"frames_per_s": n / t_fj, "peer_frames_per_s": n / t_peer, "fm_cell_agreement": agree,
             "threshold_max_diff": t_max_diff, "chunk": args.chunk,
             "floorjax_s_from_numpy": t_fj_numpy, "ratio_from_numpy": t_peer / t_fj_numpy,
             "floorjax_s_from_numpy_dlpack": t_fj_dlpack, "ratio_from_numpy_dlpack": t_peer / t_fj_dlpack}),
        Row(f"pcam default (chroma+growing) {n} frames", t_def, "opencv_loop (paper method)", t_peer,
            {"frames_per_s": n / t_def}),
    ]
    report(rows, as_json=args.json, extra={"input_stack_mb": frames.nbytes / 2**20, "rss_after_input_mb": rss_input})
    return 0


if __name__ == "__main__":
    sys.exit(main())
