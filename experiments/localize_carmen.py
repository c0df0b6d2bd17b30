"""CARMEN localization experiments of issue 6 (paper 002's filter, scaled up).

For each log in ../shared/data/carmen: the map is built at 0.05 m from the scans at their corrected poses,
edge observations are the laser end points within +-28.5 degrees and 0.6-3.5 m (at most 64), odometry is the
corrected relative motion with odometry-model noise (alphas 0.05 as standard deviations, seed ``--odom-seed``).

* **tracking**: particles Gaussian around the true pose of scan 0 (0.1 m, 0.1 m, 3 degrees), run to the end of
  the log; ATE RMSE (no alignment: both in the map frame), max error, fraction of scans within 0.5 m.
* **box init, robot moving**: particles uniform in 4 x 4 m and +-10 degrees around the true pose of scan K, 30
  updates; converged = final position error < 0.3 m, heading error < 5 degrees, weighted RMS spread < 0.5 m.
  Starts K every ``--every`` scans (all windows that fit); the starts run vmapped.
* **static** (``--static``): the paper's own test, robot still (the observation of scan K repeated, zero
  odometry), 30 updates.

Writes TUM trajectories of the tracking runs (``--out``) and prints a table or one JSON object (``--json``).
Run as ``.venv/bin/python experiments/localize_carmen.py [--logs intel csail] [--every 10] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.io import read_carmen, write_tum_trajectory
from floorjax.localize import carmen
from floorjax.localize import particle_filter as pf
from floorjax.localize.edges import EdgePoints
from floorjax.localize.particle_filter import PFConfig

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "carmen"
LOGS = ("intel", "csail", "aces", "orebro", "fhw")


def tracking(seq, cfg, particles, seed):
    T = int(seq.truth.shape[0])
    fn = jax.jit(lambda k, s, c: carmen.localize_window(k, 0, s, c, num_particles=particles, num_updates=T, init="track")[1])
    info = fn(jax.random.key(seed), seq.device(), cfg)
    est = np.asarray(info.estimate, np.float64)
    err = carmen.trajectory_errors(est, np.asarray(seq.truth))
    return est, err, info


def windows(seq, cfg, particles, starts, seed, *, updates=30, init="box", static=False, batch=8):
    """Final errors of ``len(starts)`` windows (vmapped in batches of ``batch`` starts)."""
    def one(key, start, seq, cfg):
        if not static:
            return carmen.localize_window(key, start, seq, cfg, num_particles=particles, num_updates=updates, init=init)[1]
        k_init, k_run = jax.random.split(key)
        state = pf.init_uniform(k_init, particles, seq.truth[start], carmen.BOX_HALF_SIZE, carmen.BOX_HALF_ANGLE)
        e = EdgePoints(jnp.broadcast_to(seq.edges.xy[start], (updates, *seq.edges.xy.shape[1:])),
                       jnp.broadcast_to(seq.edges.valid[start], (updates, seq.edges.valid.shape[1])))
        return pf.run(k_run, state, jnp.zeros((updates, 3)), e, seq.field, cfg)[1]

    fn = jax.jit(jax.vmap(lambda k, s, q, c: jax.tree.map(lambda x: x[-1], one(k, s, q, c)), in_axes=(0, 0, None, None)))
    dev = seq.device()
    keys = jax.random.split(jax.random.key(seed), len(starts))
    outs = []
    starts = np.asarray(starts)
    pad = (-len(starts)) % batch
    s_all = np.concatenate([starts, np.repeat(starts[-1:], pad)])
    k_all = jnp.concatenate([keys, jnp.repeat(keys[-1:], pad, axis=0)]) if pad else keys
    for i in range(0, len(s_all), batch):
        outs.append(jax.tree.map(np.asarray, fn(k_all[i:i + batch], jnp.asarray(s_all[i:i + batch]), dev, cfg)))
    info = jax.tree.map(lambda *x: np.concatenate(x)[: len(starts)], *outs)
    truth = np.asarray(seq.truth)[starts + (0 if static else updates - 1)]
    err = carmen.trajectory_errors(info.estimate, truth)
    conv = carmen.converged(err.position, err.heading, info.spread)
    return dict(rate=float(conv.mean()), n=int(len(starts)), converged=conv, pos=err.position,
                head_deg=np.rad2deg(err.heading), spread=info.spread, starts=starts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", nargs="+", default=list(LOGS), choices=LOGS)
    ap.add_argument("--weights", nargs="+", default=["robust"], choices=["robust", "likelihood", "inverse"])
    ap.add_argument("--track-particles", type=int, default=10000)
    ap.add_argument("--box-particles", type=int, default=10000)
    ap.add_argument("--every", type=int, default=10, help="box-init start spacing in scans")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--odom-seed", type=int, default=0)
    ap.add_argument("--no-track", action="store_true")
    ap.add_argument("--no-box", action="store_true")
    ap.add_argument("--static", action="store_true", help="also run the paper's static test")
    ap.add_argument("--out", default="/tmp/floorjax_localize", help="folder for TUM trajectories")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cfg", default="", help="PFConfig overrides for tuning, e.g. 'sigma=0.04,gain=6'")
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.logs:
        log = read_carmen(DATA / f"{name}-corrected.log.gz")
        seq = carmen.prepare(log, odom_key=jax.random.key(args.odom_seed))
        T = log.num_scans
        edges_n = np.asarray(seq.edges.num_valid)
        res = {"scans": T, "few_edges_fraction": float(np.mean(edges_n < 5))}
        for weight in args.weights:
            cfg = PFConfig.for_weight(weight)
            if args.cfg:
                cfg = type(cfg)(**{**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__}, **eval(f"dict({args.cfg})")})
            r = {}
            if not args.no_track:
                t0 = time.time()
                est, err, info = tracking(seq, cfg, args.track_particles, args.seed)
                traj = out_dir / f"{name}_{weight}_track.txt"
                write_tum_trajectory(traj, seq.timestamps, est)
                write_tum_trajectory(out_dir / f"{name}_truth.txt", seq.timestamps, np.asarray(log.poses))
                r["track"] = dict(ate_rmse_m=err.ate_rmse, max_error_m=float(err.position.max()),
                                  within_0_5m=float(np.mean(err.position < 0.5)), particles=args.track_particles,
                                  seconds=time.time() - t0, trajectory=str(traj))
            if not args.no_box:
                t0 = time.time()
                starts = np.arange(0, T - 30 + 1, args.every)
                b = windows(seq, cfg, args.box_particles, starts, args.seed)
                r["box"] = dict(rate=b["rate"], starts=b["n"], particles=args.box_particles, seconds=time.time() - t0,
                                median_final_error_m=float(np.median(b["pos"])),
                                failed_starts=b["starts"][~b["converged"]].tolist())
            if args.static:
                starts = np.arange(0, T, args.every)
                s = windows(seq, cfg, args.box_particles, starts, args.seed, static=True)
                r["static"] = dict(rate=s["rate"], starts=s["n"], particles=args.box_particles)
            res[weight] = r
            if not args.json:
                print(name, weight, json.dumps(r), flush=True)
        results[name] = res
    if args.json:
        sys.stdout.write(json.dumps({"logs": results, "device": str(jax.devices()[0])}) + "\n")


if __name__ == "__main__":
    main()
