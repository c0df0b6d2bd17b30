"""Benchmark of the particle filter on real odometry: one step (predict + weight + resample) and a scanned sequence.

Data: the csail CARMEN log (``../shared/data/carmen``) prepared as the localization benchmark runs it
(:func:`floorjax.localize.carmen.prepare`, even-odd split: map from the even scans at 0.05 m, the odd scans'
ground-edge proxies, the robot's **real wheel odometry** composed between odd scans). The filter is the CARMEN
configuration (:func:`floorjax.localize.carmen.filter_config` ``("robust", "log", "thrun")``: robust max-mixture weight,
Thrun motion-model alphas fitted on real odometry, AMCL noise angles; the real-odometry default is the robot-frame
model, whose predict has the same structure), except that both implementations resample at
every step (``ess_frac = 1``) so they always do the same work. Particles start uniform in 4 x 4 m and +-10 degrees
around the true pose.

Rows (``--sizes``, default 10k and 100k particles):

* ``pf step``: one :func:`floorjax.localize.particle_filter.step` at a scan with 64 valid edge points and a known
  odometry increment (:func:`pick_step`);
* ``pf run``: :func:`floorjax.localize.particle_filter.run` (``lax.scan``) over ``--steps`` consecutive scans of the
  localization sequence (their real increments, gaps included: NaN motion is zero motion for both), tracking from
  a Gaussian around the true pose (:data:`floorjax.localize.carmen.TRACK_INIT_STD`);
* ``pf step nearest`` (100k only by default): the ``interpolation="nearest"`` option against a numpy peer that
  also reads one cell per point.

Peer: :class:`NumpyFilter`, the same maths written the fast numpy way: float32, particles in chunks of 1024,
flat-index bilinear lookups from the same row-pair layout floorjax reads (``DistanceField.pairs``, two complex64
gathers per point instead of four float32 ones: about 25 % faster in numpy too, so the peer gets it as well) or
nearest-cell lookups, the same motion model with the same noise angles (its own
``numpy.random.default_rng`` normals when timed), the same robust weight and log-space normalisation, systematic
resampling with ``searchsorted``. It runs single-threaded, so the target is the **CPU-time ratio** (numpy CPU s /
floorjax CPU s; XLA may use both cores, which shows in wall time, not in CPU time); the machine is shared with
other jobs, so wall ratios are noisy and for reference only.

Output checks (exit 1 on failure): given floorjax's own random draws (``replay``), the peer's predicted poses agree
to 1e-4 m/rad, its log-likelihoods to 1e-3 of their range and its post-update estimate to 1e-4 m (nearest: fewer
than 2 % of the log-likelihoods differ, from points within float rounding of a cell boundary, and the estimate to
1 cm); over the scanned sequence, with their own draws, both trajectories' mean position errors against the truth
must be below 0.5 m and agree within 0.1 m from 10,000 particles on (a statistical check: the draws differ; with
fewer particles, as in ``--smoke``, either filter may lose csail's large odd-scan increments by chance, so there
only finiteness is checked and both errors are reported).

Run: ``.venv/bin/python experiments/bench_localize.py [--json] [--sizes 10000 100000] [--steps 20] [--smoke]``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _bench import Row, parser, report, start_row, timeit

from floorjax.core.odometry import MIN_TRANS_M, NOISE_MIN_TRANS_M
from floorjax.io import read_carmen
from floorjax.localize import carmen
from floorjax.localize import particle_filter as pf
from floorjax.localize.edges import EdgePoints

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "carmen"
LOG = "csail"


def _wrap(a):
    return (a + np.float32(np.pi)) % np.float32(2 * np.pi) - np.float32(np.pi)


class NumpyFilter:
    """The filter step in numpy: odometry motion model (+ AMCL noise angles) + fixed noise, robust max-mixture
    weight (or the likelihood weight), log-space normalisation, systematic resampling (``searchsorted``)."""

    def __init__(self, field, cfg: pf.PFConfig, chunk: int = 1024):
        if cfg.weight not in ("robust", "likelihood"):
            raise ValueError(f"cfg.weight: the numpy peer implements 'robust' and 'likelihood', got {cfg.weight!r}")
        self.d = np.asarray(field.distance, np.float32)
        self.flat = self.d.reshape(-1)
        # the row-pair layout floorjax's bilinear lookup reads (DistanceField.pairs: a cell and its right
        # neighbour in one complex64), which makes numpy's fancy indexing faster too: two gathers, not four
        self.pairs = np.asarray(field.pairs, np.complex64).reshape(-1)
        self.h, self.w = self.d.shape
        self.res = np.float32(field.resolution)
        self.ox, self.oy = (np.float32(v) for v in np.asarray(field.origin))
        self.dmax = np.float32(field.max_distance)
        self.alphas = np.asarray(cfg.alphas, np.float32)
        self.noise = np.asarray(cfg.predict_noise, np.float32)
        if cfg.motion_noise not in ("amcl", "book"):
            raise ValueError(f"cfg.motion_noise: the reference transcribes amcl / book, got {cfg.motion_noise!r}")
        self.amcl = cfg.motion_noise == "amcl"
        self.weight = cfg.weight
        self.nearest = cfg.interpolation == "nearest"
        self.sigma = np.float32(cfg.sigma)
        self.gain = np.float32(cfg.gain)
        eps = float(cfg.outlier_prob)
        self.clip = np.float32(float(cfg.sigma) * (np.log1p(-eps) - np.log(eps)))
        self.chunk = chunk

    def motion(self, odom):
        """``(rot1, trans, rot2, std (3,))`` of one increment (:mod:`floorjax.core.odometry`)."""
        dx, dy, dth = (float(v) for v in odom)
        trans = float(np.hypot(dx, dy))
        rot1 = float(np.arctan2(dy, dx)) if trans > MIN_TRANS_M else 0.0
        rot2 = float(_wrap(np.float32(dth - rot1)))
        r1, r2 = abs(rot1), abs(rot2)
        if self.amcl:
            if trans < NOISE_MIN_TRANS_M:
                r1, r2 = 0.0, abs(float(_wrap(np.float32(dth))))
            r1, r2 = min(r1, np.pi - r1), min(r2, np.pi - r2)
        a1, a2, a3, a4 = (float(a) for a in self.alphas)
        std = np.array([a1 * r1 + a2 * trans, a3 * trans + a4 * (r1 + r2), a1 * r2 + a2 * trans], np.float32)
        return rot1, trans, rot2, std

    def predict(self, poses, odom, e, n):
        """``e (p, 3)`` motion-model normals, ``n (p, 3)`` fixed-noise normals (robot frame)."""
        odom = np.where(np.all(np.isfinite(odom)), odom, 0.0)
        rot1, trans, rot2, std = self.motion(odom)
        r1 = np.float32(rot1) + std[0] * e[:, 0]
        t = np.float32(trans) + std[1] * e[:, 1]
        r2 = np.float32(rot2) + std[2] * e[:, 2]
        lx = t * np.cos(r1) + self.noise[0] * n[:, 0]
        ly = t * np.sin(r1) + self.noise[1] * n[:, 1]
        lth = _wrap(r1 + r2) + self.noise[2] * n[:, 2]
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        return np.stack([poses[:, 0] + c * lx - s * ly, poses[:, 1] + s * lx + c * ly,
                         _wrap(poses[:, 2] + lth)], -1).astype(np.float32)

    def distances(self, p, px, py):
        c, s = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
        wx = c * px - s * py + p[:, 0:1]
        wy = s * px + c * py + p[:, 1:2]
        w, h, f = self.w, self.h, self.flat
        if self.nearest:
            u = np.floor((wx - self.ox) / self.res)
            v = np.floor((wy - self.oy) / self.res)
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            i = np.where(inside, v * w + u, 0).astype(np.int32)
            return np.where(inside, f[i], self.dmax)
        u = (wx - self.ox) / self.res - np.float32(0.5)
        v = (wy - self.oy) / self.res - np.float32(0.5)
        inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
        u = np.where(inside, u, 0)
        v = np.where(inside, v, 0)
        iu = np.clip(np.floor(u), 0, w - 2)
        iv = np.clip(np.floor(v), 0, h - 2)
        fu = np.clip(u - iu, 0, 1)
        fv = np.clip(v - iv, 0, 1)
        i = iv.astype(np.int32) * w + iu.astype(np.int32)
        a, b = self.pairs[i], self.pairs[i + w]  # (d[i], d[i + 1]), (d[i + w], d[i + w + 1])
        top = a.real * (1 - fu) + a.imag * fu
        bot = b.real * (1 - fu) + b.imag * fu
        return np.where(inside, top * (1 - fv) + bot * fv, self.dmax)

    def loglik(self, poses, xy, valid):
        px, py = xy[valid, 0], xy[valid, 1]
        n = np.float32(max(len(px), 1))
        out = np.empty(len(poses), np.float32)
        for s0 in range(0, len(poses), self.chunk):
            d = self.distances(poses[s0:s0 + self.chunk], px, py)
            if self.weight == "robust":
                out[s0:s0 + self.chunk] = -self.gain / (n * self.sigma) * np.minimum(d, self.clip).sum(1)
            else:
                out[s0:s0 + self.chunk] = -d.sum(1) / (n * self.sigma)
        return out

    @staticmethod
    def estimate(poses, lw):
        w = np.exp(lw - lw.max())
        w /= w.sum()
        th = np.arctan2(np.sum(w * np.sin(poses[:, 2])), np.sum(w * np.cos(poses[:, 2])))
        return np.array([np.sum(w * poses[:, 0]), np.sum(w * poses[:, 1]), th], np.float32)

    def step(self, rng, poses, log_w, odom, xy, valid, *, draws=None):
        """One step; ``draws = (e, n, u0)`` replays given random numbers, else ``rng`` draws them.
        Returns ``(poses, log_w, estimate, updated poses, updated log_w)``."""
        num = len(poses)
        if draws is None:
            z = rng.standard_normal((num, 6), dtype=np.float32)
            draws = (z[:, :3], z[:, 3:], rng.random())
        e, n, u0 = draws
        poses = self.predict(poses, odom, e, n)
        lw = log_w
        if valid.any():
            lw = log_w + self.loglik(poses, xy, valid)
        m = lw.max()
        lw = lw - (m + np.log(np.sum(np.exp(lw - m))))
        est = self.estimate(poses, lw)
        cdf = np.cumsum(np.exp(lw))
        cdf /= cdf[-1]
        idx = np.minimum(np.searchsorted(cdf, (u0 + np.arange(num, dtype=np.float32)) / num, side="right"), num - 1)
        return poses[idx], np.full(num, -np.log(num), np.float32), est, poses, lw

    def run(self, rng, poses, log_w, odoms, xys, valids):
        ests = []
        for u, xy, valid in zip(odoms, xys, valids):
            poses, log_w, est, _, _ = self.step(rng, poses, log_w, u, xy, valid)
            ests.append(est)
        return poses, np.stack(ests)


def jax_draws(key, p):
    """The random numbers :func:`pf.step` draws from ``key`` (same splits): motion-model normals, fixed-noise
    normals, the systematic-resampling offset."""
    k_pred, k_res = jax.random.split(key)
    k_model, k_fixed = jax.random.split(k_pred)
    e = np.asarray(jax.random.normal(k_model, (p, 3), jnp.float32))
    n = np.asarray(jax.random.normal(k_fixed, (p, 3), jnp.float32))
    return e, n, float(jax.random.uniform(k_res, (), jnp.float32))


def pick_step(seq) -> int:
    """First localization step with 64 valid edge points and a known, non-zero odometry increment (csail's
    odd-scan increments are large: median 2 m and 0.55 rad, so the scanned window is a hard tracking case)."""
    nv = np.asarray(seq.edges.num_valid)
    odom = np.asarray(seq.odom)
    ok = (nv == carmen.EDGE_CAPACITY) & np.all(np.isfinite(odom), 1) & (np.hypot(odom[:, 0], odom[:, 1]) > 0.05)
    ok[0] = False
    return int(np.nonzero(ok)[0][0])


def main(argv=None) -> int:
    ap = parser(__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000, 100000])
    ap.add_argument("--steps", type=int, default=20, help="scanned-sequence length")
    ap.add_argument("--nearest-sizes", type=int, nargs="*", default=[100000])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--smoke", action="store_true", help="smallest setting: 1000 particles, 3 steps, 2 repeats")
    args = ap.parse_args(argv)
    if args.smoke:
        args.sizes, args.steps, args.nearest_sizes, args.repeat = [1000], 3, [1000], 2
    log = read_carmen(DATA / f"{LOG}-corrected.log.gz")
    seq = carmen.prepare(log, split="even-odd")
    assert seq.odometry == "log"
    t = pick_step(seq)
    edges = EdgePoints(seq.edges.xy[t], seq.edges.valid[t])
    odom = seq.odom[t]
    # the Thrun odometry model (AMCL noise angles), the one the numpy reference transcribes; the real-odometry
    # default is the robot-frame model since issue 12's noise adaptation (same predict structure: one (p, 3) draw)
    cfg = dataclasses.replace(carmen.filter_config("robust", "log", "thrun"), ess_frac=jnp.float32(1.0))
    step = jax.jit(pf.step)
    run = jax.jit(pf.run)
    sl = slice(t, t + args.steps)
    odoms = seq.odom[sl]
    seq_edges = EdgePoints(seq.edges.xy[sl], seq.edges.valid[sl])
    truth = np.asarray(seq.truth[sl])
    np_odoms, np_xys, np_valids = np.asarray(odoms), np.asarray(seq_edges.xy), np.asarray(seq_edges.valid)
    xy_np, valid_np, odom_np = np.asarray(edges.xy), np.asarray(edges.valid), np.asarray(odom)
    rows, failures = [], []

    def check(ok, what):
        if not ok:
            failures.append(what)
            print(f"CHECK FAILED: {what}", file=sys.stderr)

    def step_rows(p, c, label):
        ref = NumpyFilter(seq.field, c)
        state = pf.init_uniform(jax.random.key(0), p, seq.truth[t], 2.0, np.deg2rad(10.0))
        key = jax.random.key(1)
        poses_np, lw_np = np.asarray(state.poses), np.asarray(state.log_w)
        # outputs on the same draws (replay of floorjax's normals and resampling offset)
        draws = jax_draws(key, p)
        pred_j, _ = jax.jit(pf.predict)(jax.random.split(key)[0], state.poses, odom, c)
        ll_j = np.asarray(jax.jit(pf.log_likelihood)(seq.field, pred_j, edges, c)[0])
        _, info = step(key, state, odom, edges, seq.field, c)
        _, _, est_n, pred_n, _ = ref.step(None, poses_np, lw_np, odom_np, xy_np, valid_np, draws=draws)
        ll_n = ref.loglik(pred_n, xy_np, valid_np)
        pose_diff = float(np.max(np.abs(_wrap(np.asarray(pred_j) - pred_n))))
        ll_err = np.abs(ll_j - ll_n) / max(np.ptp(ll_n), 1e-6)
        ll_rel, ll_mismatch = float(np.max(ll_err)), float(np.mean(ll_err > 1e-3))
        est_diff = float(np.max(np.abs(np.asarray(info.estimate)[:2] - est_n[:2])))
        check(pose_diff < 1e-4, f"{label} {p}: predicted poses differ by {pose_diff}")
        if c.interpolation == "bilinear":
            check(ll_rel < 1e-3, f"{label} {p}: log-likelihoods differ by {ll_rel} of their range")
            check(est_diff < 1e-4, f"{label} {p}: estimates differ by {est_diff} m")
        else:  # a point within float rounding of a cell boundary may read the neighbouring cell
            check(ll_mismatch < 0.02, f"{label} {p}: {ll_mismatch:.1%} of the log-likelihoods differ")
            check(est_diff < 1e-2, f"{label} {p}: estimates differ by {est_diff} m")
        start_row()
        fj = timeit(lambda: step(key, state, odom, edges, seq.field, c)[0], repeat=args.repeat)
        rng = np.random.default_rng(0)
        fn = timeit(lambda: ref.step(rng, poses_np, lw_np, odom_np, xy_np, valid_np)[0], repeat=args.repeat)
        lookups = p * int(np.sum(valid_np))
        rows.append(Row(f"{label} {p} particles, 64 edges", fj, f"numpy chunked float32 ({c.interpolation})", fn, extra={
            "particles": p, "interpolation": c.interpolation,
            "floorjax_updates_per_s": round(1 / fj, 2), "numpy_updates_per_s": round(1 / fn, 2),
            "floorjax_lookups_per_cpu_s": round(lookups / fj.cpu), "numpy_lookups_per_cpu_s": round(lookups / fn.cpu),
            "same_draws_max_pose_diff": pose_diff, "same_draws_loglik_rel_diff": ll_rel,
            "same_draws_loglik_mismatch_fraction": ll_mismatch,
            "same_draws_estimate_diff_m": est_diff}))

    for p in args.sizes:
        step_rows(p, cfg, "pf step")
        # the scanned sequence: own draws each, compared statistically against the truth
        ref = NumpyFilter(seq.field, cfg)
        state = pf.init_gaussian(jax.random.key(0), p, seq.truth[t], jnp.asarray(carmen.TRACK_INIT_STD))
        key = jax.random.key(2)
        poses_np, lw_np = np.asarray(state.poses), np.asarray(state.log_w)
        err_j = np.hypot(*(np.asarray(run(key, state, odoms, seq_edges, seq.field, cfg)[1].estimate)[:, :2]
                           - truth[:, :2]).T)
        err_n = np.hypot(*(ref.run(np.random.default_rng(5), poses_np, lw_np, np_odoms, np_xys, np_valids)[1][:, :2]
                           - truth[:, :2]).T)
        check(np.all(np.isfinite(err_j)) and np.all(np.isfinite(err_n)), f"pf run {p}: non-finite estimates")
        if p >= 10000:  # fewer particles lose this hard window by chance (one run each, different draws)
            check(abs(err_j.mean() - err_n.mean()) < 0.1 and max(err_j.mean(), err_n.mean()) < 0.5,
                  f"pf run {p}: mean position errors {err_j.mean():.3f} vs {err_n.mean():.3f} m")
        start_row()
        fj = timeit(lambda k, s: run(k, s, odoms, seq_edges, seq.field, cfg)[0], key, state, repeat=args.repeat)
        fn = timeit(lambda r, f, x, w: r.run(f, x, w, np_odoms, np_xys, np_valids)[0], ref, np.random.default_rng(0),
                    poses_np, lw_np, repeat=args.repeat)
        rows.append(Row(f"pf run {args.steps} steps, {p} particles", fj, "numpy chunked float32, python loop", fn, extra={
            "particles": p, "steps": args.steps, "gaps_in_window": int(np.sum(~np.all(np.isfinite(np_odoms), 1))),
            "floorjax_mean_position_error_m": float(err_j.mean()), "numpy_mean_position_error_m": float(err_n.mean()),
            "floorjax_final_position_error_m": float(err_j[-1]), "numpy_final_position_error_m": float(err_n[-1])}))
    for p in args.nearest_sizes:
        step_rows(p, dataclasses.replace(cfg, interpolation="nearest"), "pf step nearest")
    report(rows, as_json=args.json, extra={
        "log": LOG, "odometry": seq.odometry, "split": seq.split, "step_index": t,
        "map_cells": int(np.prod(seq.field.shape)), "smoke": bool(args.smoke), "checks_failed": failures,
        "note": "2-core CPU shared with other jobs: CPU-time ratios are the headline, wall ratios for reference"})
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
