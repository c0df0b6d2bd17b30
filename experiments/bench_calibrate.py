"""Benchmark: calibration solves (floorjax.calibrate), one solve and 64 solves vmapped from different starts.

Rows (same process, same inputs):
  * plane LM, one solve (20k floor points)    vs scipy.optimize.least_squares (method="lm", numpy residual)
  * plane LM, 64 starts vmapped               vs 64 sequential single (jitted) solves
  * the same with 48 points (a chessboard's corners), where per-solve overhead dominates
  * map (plane + map alignment, 6 params)     one solve, and 64 vmapped vs 64 sequential
ratio = peer_s / floorjax_s (> 1: the floorjax row is faster).

    .venv/bin/python experiments/bench_calibrate.py [--json] [--points N] [--starts K]
    .venv/bin/python experiments/bench_calibrate.py --smoke   # 2000 points, 4 starts, one call per row, no 48-pt row

``--smoke`` writes ``results/bench_calibrate_smoke.json`` (never the real figure). Every run fails (exit 1) when a
single solve does not converge or lands more than 1 cm from the true height.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
from _bench import Row, parser, report, timeit

from floorjax import calibrate as C
from floorjax.core.occupancy import OccupancyMap

DEG = np.pi / 180


def floor_points(rng, h, p_deg, r_deg, n, noise=0.003):
    p, r = p_deg * DEG, r_deg * DEG
    nrm = np.array([-np.sin(r) * np.cos(p), -np.cos(r) * np.cos(p), -np.sin(p)])
    fwd = np.array([0.0, 0.0, 1.0]) - nrm[2] * nrm
    fwd /= np.linalg.norm(fwd)
    side = np.cross(nrm, fwd)
    pts = -h * nrm + rng.uniform(0.6, 3.5, n)[:, None] * fwd + rng.uniform(-1.2, 1.2, n)[:, None] * side
    return pts + rng.normal(0, noise, pts.shape)


def room_problem(rng, truth: C.CalibParams, n_frames=8, n=256):
    g = np.zeros((80, 100), np.int8)
    g[:, :2] = g[:, -2:] = 1
    g[:2, :] = g[-2:, :] = 1
    g[30:40, 50:60] = 1
    omap = OccupancyMap(g, 0.05, np.array([-1.0, -1.0, 0.0]))
    field = C.signed_distance_field(omap)
    # structure points: samples on the inner faces x = -0.9, 3.9, y = -0.9, 2.9 and the box, seen from n_frames poses
    faces = [((-0.9, -0.9), (-0.9, 2.9)), ((3.9, -0.9), (3.9, 2.9)), ((-0.9, -0.9), (3.9, -0.9)), ((-0.9, 2.9), (3.9, 2.9)),
             ((1.5, 0.5), (1.5, 1.0)), ((2.0, 0.5), (2.0, 1.0)), ((1.5, 0.5), (2.0, 0.5)), ((1.5, 1.0), (2.0, 1.0))]
    t_rc = np.asarray(C.camera_to_robot(truth), np.float64)
    poses = np.c_[rng.uniform(0.0, 3.0, n_frames), rng.uniform(0.0, 2.0, n_frames), rng.uniform(-np.pi, np.pi, n_frames)]
    pts = np.zeros((n_frames, n, 3))
    valid = np.zeros((n_frames, n), bool)
    for k, (x, y, th) in enumerate(poses):
        f = rng.integers(0, len(faces), 8 * n)
        u = rng.random(8 * n)
        a = np.array([faces[i][0] for i in f])
        b = np.array([faces[i][1] for i in f])
        w = a + u[:, None] * (b - a)
        pw = np.c_[w, rng.uniform(0.05, 1.0, 8 * n)]
        c, s = np.cos(th), np.sin(th)
        pr = np.c_[c * (pw[:, 0] - x) + s * (pw[:, 1] - y), -s * (pw[:, 0] - x) + c * (pw[:, 1] - y), pw[:, 2]]
        pc = (pr - t_rc[:3, 3]) @ t_rc[:3, :3]
        keep = np.flatnonzero(pc[:, 2] > 0.3)[:n]
        pts[k, : len(keep)] = pc[keep] + rng.normal(0, 0.005, (len(keep), 3))
        valid[k, : len(keep)] = True
    obs = C.MapObservations(jnp.asarray(pts, jnp.float32), jnp.asarray(valid), jnp.asarray(poses, jnp.float32))
    return obs, field


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--smoke", action="store_true",
                    help="smallest setting: 2000 points, 4 starts, one timed call per row, no 48-point row "
                         "(writes results/bench_calibrate_smoke.json)")
    args = ap.parse_args(argv)
    rep = 5
    if args.smoke:
        args.points, args.starts, rep = 2000, 4, 1
    rng = np.random.default_rng(0)
    truth = C.CalibParams.from_degrees(0.8, 30.0, 2.0, 3.0, 0.1, -0.05)
    pts_np = floor_points(rng, 0.8, 30.0, 2.0, args.points)
    pts = jnp.asarray(pts_np, jnp.float32)
    valid = jnp.ones(args.points, bool)
    k = args.starts
    starts = C.CalibParams.from_degrees(0.8 + rng.uniform(-0.05, 0.05, k), 30 + rng.uniform(-5, 5, k),
                                        2 + rng.uniform(-5, 5, k), 3 + rng.uniform(-3, 3, k),
                                        0.1 + rng.uniform(-0.05, 0.05, k), -0.05 + rng.uniform(-0.05, 0.05, k))
    starts = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32), starts)
    one = jax.tree_util.tree_map(lambda a: a[0], starts)
    singles = [jax.tree_util.tree_map(lambda a, i=i: a[i], starts) for i in range(k)]

    plane1 = jax.jit(lambda q: C.calibrate_plane(q, pts, valid))
    planek = jax.jit(jax.vmap(lambda q: C.calibrate_plane(q, pts, valid)))

    def plane_residual(v, xp=np):
        """Signed distances (m) of the floor points to the plane of ``v = (height m, pitch deg, roll deg)``."""
        p, r = v[1] * DEG, v[2] * DEG
        n = xp.stack([-xp.sin(r) * xp.cos(p), -xp.cos(r) * xp.cos(p), -xp.sin(p)])
        return (pts_np if xp is np else pts) @ n + v[0]

    # the analytic Jacobian scipy can be given: jax's forward-mode derivative of the same residual, jitted
    # (float32, converted to float64 for scipy; (points, 3))
    plane_jac = jax.jit(jax.jacfwd(lambda v: plane_residual(v, jnp)))
    x0 = np.asarray(jnp.stack(one.degrees()[:3]), np.float64)

    def scipy_plane(jac="2-point"):
        return scipy.optimize.least_squares(plane_residual, x0, jac=jac, method="lm")

    def jax_jac(v):
        return np.asarray(plane_jac(jnp.asarray(v, jnp.float32)), np.float64)

    rows = []
    t1 = timeit(plane1, one, repeat=rep)
    r1 = plane1(one)
    got = np.array([float(r1.params.height), *(float(a) for a in r1.params.degrees()[1:3])])
    # scipy twice: with its default finite differences, and with the jax Jacobian; each row compares the solutions
    for label, jac in (("finite differences", "2-point"), ("jax Jacobian", jax_jac)):
        ts = timeit(scipy_plane, jac, repeat=rep)
        sol = scipy_plane(jac)
        name = f"plane LM, 1 solve ({args.points} pts)" + ("" if jac == "2-point" else f", scipy with the {label}")
        rows.append(Row(name, t1,
                        f"scipy least_squares lm ({label})", ts,
                        {"iterations": int(r1.iterations), "converged": bool(r1.converged),
                         "scipy_nfev": int(sol.nfev), "scipy_njev": int(sol.njev or 0),
                         "height_diff_m": float(abs(sol.x[0] - got[0])),
                         "angle_diff_deg": float(np.max(np.abs(sol.x[1:] - got[1:])))}))
    tk = timeit(planek, starts, repeat=rep)
    tseq = timeit(lambda: [plane1(s) for s in singles], repeat=min(rep, 3))
    rk = planek(starts)
    rows.append(Row(f"plane LM, {k} starts vmapped", tk, f"{k} sequential solves", tseq,
                    {"per_solve_ms": 1e3 * tk / k, "all_converged": bool(jnp.all(rk.converged)),
                     "max_height_err_m": float(jnp.max(jnp.abs(rk.params.height - 0.8)))}))

    if not args.smoke:  # the smoke run skips this row: the same solvers at another shape, two more compilations
        small = pts[:48]
        small1 = jax.jit(lambda q: C.calibrate_plane(q, small, valid[:48]))
        smallk = jax.jit(jax.vmap(lambda q: C.calibrate_plane(q, small, valid[:48])))
        tk = timeit(smallk, starts, repeat=rep)
        small1(one)
        tseq = timeit(lambda: [small1(s) for s in singles], repeat=min(rep, 3))
        rows.append(Row(f"plane LM, 48 pts, {k} starts vmapped", tk, f"{k} sequential solves", tseq,
                        {"per_solve_ms": 1e3 * tk / k, "all_converged": bool(jnp.all(smallk(starts).converged))}))

    obs, field = room_problem(rng, truth)
    fp, fv = pts[:4096], valid[:4096]
    map1 = jax.jit(lambda q: C.calibrate_map(q, fp, fv, obs, field))
    mapk = jax.jit(jax.vmap(lambda q: C.calibrate_map(q, fp, fv, obs, field)))
    t1 = timeit(map1, one, repeat=rep)
    m1 = map1(one)
    rows.append(Row(f"map LM (6 params, {int(obs.valid.sum())} structure pts), 1 solve", t1, "-", None,
                    {"iterations": int(m1.iterations), "converged": bool(m1.converged),
                     "yaw_err_deg": float(abs(m1.params.yaw - truth.yaw) / DEG)}))
    tk = timeit(mapk, starts, repeat=1)
    tseq = timeit(lambda: [map1(s) for s in singles], repeat=1, warmup=0)
    mk = mapk(starts)
    rows.append(Row(f"map LM, {k} starts vmapped", tk, f"{k} sequential solves", tseq,
                    {"per_solve_ms": 1e3 * tk / k, "converged": int(jnp.sum(mk.converged)),
                     "max_yaw_err_deg": float(jnp.max(jnp.abs(mk.params.yaw - truth.yaw)) / DEG),
                     "max_xy_err_m": float(jnp.max(jnp.abs(jnp.stack([mk.params.x - truth.x, mk.params.y - truth.y]))))}))
    report(rows, as_json=args.json, extra={"smoke": args.smoke}, name="bench_calibrate_smoke" if args.smoke else None)
    failed = [what for what, bad in (
        ("plane LM, 1 solve: not converged", not bool(r1.converged)),
        ("plane LM, 1 solve: height off by > 1 cm", abs(float(r1.params.height) - 0.8) > 0.01),
        ("map LM, 1 solve: not converged", not bool(m1.converged)),
        ("map LM, 1 solve: height off by > 1 cm", abs(float(m1.params.height) - 0.8) > 0.01),
    ) if bad]
    for f in failed:
        print("FAILED:", f, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
