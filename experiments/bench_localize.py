"""Benchmark of one particle-filter update (predict + eq.-2 cost + resample) with 64 edge points.

floorjax's jitted ``particle_filter.step`` against a numpy reference of the same maths written the fast way
(float32, particles in chunks of 1024, flat-index bilinear lookups, ``numpy.random.default_rng`` normals,
systematic resampling with ``searchsorted``), for 1k, 10k and 100k particles, on the csail map (built from its
scans at 0.05 m) with a scan that has 64 valid edge points, particles uniform in 4 x 4 m and +-10 degrees.
Both always resample (``ess_frac = 1``). Reports updates/s, bilinear lookups/s and peak RSS; the ratio is
numpy time / floorjax time (> 1: floorjax faster). Timings are medians after a warm-up (compile).

Run: ``.venv/bin/python experiments/bench_localize.py [--json] [--sizes 1000 10000 100000]``.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _bench import Row, parser, report, timeit

from floorjax.io import read_carmen
from floorjax.localize import carmen
from floorjax.localize import particle_filter as pf
from floorjax.localize.edges import EdgePoints

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "carmen"


class NumpyFilter:
    """The same update in numpy: odometry model + fixed noise, robust (max-mixture) cost, systematic resampling."""

    def __init__(self, field, cfg: pf.PFConfig, chunk: int = 1024):
        self.d = np.asarray(field.distance, np.float32)
        self.flat = self.d.reshape(-1)
        self.h, self.w = self.d.shape
        self.res = np.float32(field.resolution)
        self.ox, self.oy = (np.float32(v) for v in np.asarray(field.origin))
        self.dmax = np.float32(field.max_distance)
        self.alphas = np.asarray(cfg.alphas, np.float32)
        self.noise = np.asarray(cfg.predict_noise, np.float32)
        self.sigma = np.float32(cfg.sigma)
        self.gain = np.float32(cfg.gain)
        eps = float(cfg.outlier_prob)
        self.clip = np.float32(float(cfg.sigma) * (np.log1p(-eps) - np.log(eps)))
        self.chunk = chunk

    def predict(self, rng, poses, odom):
        dx, dy, dth = (float(v) for v in odom)
        trans = np.hypot(dx, dy)
        rot1 = np.arctan2(dy, dx) if trans > 1e-4 else 0.0
        rot2 = (dth - rot1 + np.pi) % (2 * np.pi) - np.pi
        a1, a2, a3, a4 = self.alphas
        std = np.array([a1 * abs(rot1) + a2 * trans, a3 * trans + a4 * (abs(rot1) + abs(rot2)), a1 * abs(rot2) + a2 * trans],
                       np.float32)
        n = rng.standard_normal((len(poses), 6), dtype=np.float32)
        r1 = rot1 + std[0] * n[:, 0]
        t = trans + std[1] * n[:, 1]
        r2 = rot2 + std[2] * n[:, 2]
        lx = t * np.cos(r1) + self.noise[0] * n[:, 3]
        ly = t * np.sin(r1) + self.noise[1] * n[:, 4]
        lth = r1 + r2 + self.noise[2] * n[:, 5]
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        return np.stack([poses[:, 0] + c * lx - s * ly, poses[:, 1] + s * lx + c * ly,
                         (poses[:, 2] + lth + np.pi) % (2 * np.pi) - np.pi], -1).astype(np.float32)

    def loglik(self, poses, xy, valid):
        px, py = xy[valid, 0], xy[valid, 1]
        n = max(len(px), 1)
        out = np.empty(len(poses), np.float32)
        w, h = self.w, self.h
        for s0 in range(0, len(poses), self.chunk):
            p = poses[s0:s0 + self.chunk]
            c, s = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
            u = (c * px - s * py + p[:, 0:1] - self.ox) / self.res - np.float32(0.5)
            v = (s * px + c * py + p[:, 1:2] - self.oy) / self.res - np.float32(0.5)
            inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
            iu = np.clip(np.floor(u), 0, w - 2)
            iv = np.clip(np.floor(v), 0, h - 2)
            fu = np.clip(u - iu, 0, 1)
            fv = np.clip(v - iv, 0, 1)
            i = iv.astype(np.int32) * w + iu.astype(np.int32)
            f = self.flat
            top = f[i] * (1 - fu) + f[i + 1] * fu
            bot = f[i + w] * (1 - fu) + f[i + w + 1] * fu
            d = np.where(inside, top * (1 - fv) + bot * fv, self.dmax)
            out[s0:s0 + self.chunk] = -self.gain / (n * self.sigma) * np.minimum(d, self.clip).sum(1)
        return out

    def step(self, rng, poses, log_w, odom, xy, valid):
        poses = self.predict(rng, poses, odom)
        lw = log_w + self.loglik(poses, xy, valid)
        m = lw.max()
        lw = lw - (m + np.log(np.sum(np.exp(lw - m))))
        w = np.exp(lw)
        cdf = np.cumsum(w)
        cdf /= cdf[-1]
        num = len(poses)
        idx = np.minimum(np.searchsorted(cdf, (rng.random() + np.arange(num)) / num, side="right"), num - 1)
        return poses[idx], np.full(num, -np.log(num), np.float32)


def cpu_seconds(fn, repeat: int = 7) -> float:
    """Median process CPU time (s) of ``fn()`` after a warm-up: less sensitive than wall time to other jobs
    sharing the cores (both implementations run single-threaded here)."""
    import time

    jax.block_until_ready(fn())
    ts = []
    for _ in range(repeat):
        t0 = time.process_time()
        jax.block_until_ready(fn())
        ts.append(time.process_time() - t0)
    return float(np.median(ts))


def main():
    ap = parser(__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    args = ap.parse_args()
    log = read_carmen(DATA / "csail-corrected.log.gz")
    seq = carmen.prepare(log)
    nv = np.asarray(seq.edges.num_valid)
    t = int(np.nonzero(nv == 64)[0][0])
    edges = EdgePoints(seq.edges.xy[t], seq.edges.valid[t])
    odom = seq.odom[t]
    cfg = pf.PFConfig(ess_frac=1.0)
    ref = NumpyFilter(seq.field, cfg)
    step = jax.jit(pf.step)
    rows = []
    for p in args.sizes:
        state = pf.init_uniform(jax.random.key(0), p, seq.truth[t], 2.0, np.deg2rad(10.0))
        key = jax.random.key(1)
        fj = timeit(lambda: step(key, state, odom, edges, seq.field, cfg)[0], repeat=7)
        rng = np.random.default_rng(0)
        poses_np, lw_np = np.asarray(state.poses), np.asarray(state.log_w)
        xy_np, valid_np, odom_np = np.asarray(edges.xy), np.asarray(edges.valid), np.asarray(odom)
        fn = timeit(lambda: ref.step(rng, poses_np, lw_np, odom_np, xy_np, valid_np), repeat=7)
        cj = cpu_seconds(lambda: step(key, state, odom, edges, seq.field, cfg)[0])
        cn = cpu_seconds(lambda: ref.step(rng, poses_np, lw_np, odom_np, xy_np, valid_np))
        # the two compute the same likelihoods (same poses in, float32 both)
        ll_j = np.asarray(jax.jit(pf.log_likelihood)(seq.field, state.poses, edges, cfg)[0])
        ll_n = ref.loglik(poses_np, xy_np, valid_np)
        lookups = p * 64
        rows.append(Row(f"pf step {p} particles, 64 edges", fj, "numpy chunked float32", fn, extra={
            "floorjax_updates_per_s": round(1 / fj, 2), "numpy_updates_per_s": round(1 / fn, 2),
            "floorjax_lookups_per_s": round(lookups / fj), "numpy_lookups_per_s": round(lookups / fn),
            "floorjax_cpu_s": round(cj, 5), "numpy_cpu_s": round(cn, 5), "cpu_time_ratio": round(cn / cj, 2),
            "max_abs_loglik_diff": float(np.max(np.abs(ll_j - ll_n)))}))
    report(rows, as_json=args.json, extra={"map_cells": int(np.prod(seq.field.shape)), "note": "2-core CPU shared with other jobs"})


if __name__ == "__main__":
    main()
