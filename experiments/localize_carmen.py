"""CARMEN localization on real odometry (issue 12), with the issue-6 simulation kept behind ``--odometry simulated``.

Protocol (every log in ../shared/data/carmen; :func:`floorjax.localize.carmen.prepare`):

* **odometry** ``log`` (default): the robot's wheel odometry read from the re-anchored ``ODOM`` lines
  (:func:`floorjax.localize.carmen.log_odometry`); orebro has none and is reported as refused. ``simulated``: the
  issue-6 simulation (true motion + the filter's own motion-model noise).
* **split** ``even-odd`` (default): map at 0.05 m from the even scans at their corrected poses, localization on the
  odd scans with the odometry composed between consecutive odd scans (``none``: all scans for both).
* **motion model**: alphas fitted by maximum likelihood (:func:`floorjax.localize.carmen.fit_odometry_alphas`) on
  (odometry, true) increment pairs of the *other* logs (leave-one-log-out, 200 evenly spaced pairs per log so each
  log weighs the same): the held-out figures. The library default ``LOG_ODOM_ALPHAS`` is the pooled fit of all six.
* **filter**: robust weights (``PFConfig()``), augmented-MCL injection and self-assessment
  (:class:`floorjax.localize.recovery.RecoveryConfig()`; ``--no-recovery`` for the plain filter). Recovery and
  self-assessment thresholds were set by hand looking at intel and fhw tracking runs (so those two logs are
  in-sample for them); the other logs were not looked at before these settings were frozen.
* **tracking**: ``--track-particles`` (3000) Gaussian around the true pose of the first odd scan, to the end: ATE
  RMSE, ``within_0_5m``, ``lost`` (final error > 1 m), first step with error > 1 m, ``localized_fraction`` and
  ``false_confidence`` (declared localized while error > 1 m).
* **box init**: ``--box-particles`` (10000) uniform in 4 x 4 m / +-10 degrees around the truth at ``--starts`` (8)
  starts spread evenly over the sequence, ``--updates`` (30) updates; converged = issue-6 criterion.

Writes ``results/localize_carmen.json`` (``experiments/_results.py``), a figure per log under
``results/localize_carmen/`` (map, truth, dead reckoning, estimate, steps declared not localized) and TUM
trajectories under ``--out``. Run: ``.venv/bin/python experiments/localize_carmen.py [--logs intel csail]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _results import RESULTS, write

from floorjax.core import odometry
from floorjax.core.pose import Pose2
from floorjax.io import read_carmen, write_tum_trajectory
from floorjax.localize import carmen
from floorjax.localize import recovery as rec
from floorjax.localize.particle_filter import PFConfig

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "carmen"
LOGS = ("intel", "csail", "aces", "fhw", "freiburg-079", "infinite-corridor", "orebro")
FIT_PAIRS_PER_LOG = 200


def fit_pairs(seq):
    """(measured, true) increment pairs of a sequence (rows 1..T-1)."""
    true = np.asarray(odometry.increments(Pose2(seq.truth)).xyt)
    m, t = np.asarray(seq.odom)[1:], true[1:]
    i = np.round(np.linspace(0, len(m) - 1, FIT_PAIRS_PER_LOG)).astype(int)
    return m[i], t[i]


def summarize(info, truth, p):
    """Per-run figures from stacked MCLInfo (or PFInfo) and the truth (n, 3)."""
    pfi = info.pf if hasattr(info, "pf") else info
    est = np.asarray(pfi.estimate, np.float64)
    err = carmen.trajectory_errors(est, truth)
    loc = np.asarray(info.localized) if hasattr(info, "localized") else np.asarray(pfi.spread) < 0.3
    bad = err.position > 1.0
    out = dict(ate_rmse_m=err.ate_rmse, max_error_m=float(err.position.max()),
               within_0_5m=float(np.mean(err.position < 0.5)), lost=bool(err.position[-1] > 1.0),
               first_error_over_1m_step=int(np.argmax(bad)) if bad.any() else None,
               localized_fraction=float(loc.mean()), false_confidence=float(np.mean(loc & bad)), particles=p)
    if hasattr(info, "injected"):
        out["mean_injected_fraction"] = float(np.mean(info.injected))
    return est, err, loc, out


def figure(path, seq, est, loc, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = np.asarray(seq.omap.grid)
    res, org = float(seq.omap.resolution), np.asarray(seq.omap.origin)
    h, w = g.shape
    img = np.where(g == 1, 0.0, np.where(g == 0, 1.0, 0.75))
    truth = np.asarray(seq.truth, np.float64)
    incs = np.where(np.asarray(seq.odom_known)[:, None], np.asarray(seq.odom),
                    np.asarray(odometry.increments(Pose2(seq.truth)).xyt))
    dr = np.asarray(odometry.dead_reckon(Pose2(seq.truth[0]), Pose2(jnp.asarray(incs))).xyt)
    fig, ax = plt.subplots(figsize=(8, 8 * h / max(w, 1) + 0.5))
    ax.imshow(img, cmap="gray", origin="lower", extent=(org[0], org[0] + w * res, org[1], org[1] + h * res), vmin=0, vmax=1)
    ax.plot(truth[:, 0], truth[:, 1], "g-", lw=1.2, label="truth (corrected)")
    ax.plot(dr[:, 0], dr[:, 1], color="orange", lw=0.8, label="dead reckoning (log odometry)")
    ax.plot(est[:, 0], est[:, 1], "b-", lw=0.8, label="estimate")
    ax.plot(est[~loc, 0], est[~loc, 1], "r.", ms=3, label="declared not localized")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="best")
    ax.set_aspect("equal")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", nargs="+", default=list(LOGS), choices=LOGS)
    ap.add_argument("--odometry", choices=carmen.ODOMETRY_MODES, default="log")
    ap.add_argument("--split", choices=carmen.SPLITS, default="even-odd")
    ap.add_argument("--weight", choices=["robust", "likelihood", "inverse"], default="robust")
    ap.add_argument("--track-particles", type=int, default=3000)
    ap.add_argument("--box-particles", type=int, default=10000)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-recovery", action="store_true")
    ap.add_argument("--no-box", action="store_true")
    ap.add_argument("--max-steps", type=int, default=None, help="cap the tracking length (a documented subset)")
    ap.add_argument("--out", default="/tmp/floorjax_localize", help="folder for TUM trajectories")
    ap.add_argument("--name", default="localize_carmen", help="results/<name>.json")
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rc = None if args.no_recovery else rec.validate(rec.RecoveryConfig())

    # sequences of every usable log first (the leave-one-log-out alphas need the others' pairs)
    seqs, results = {}, {}
    for name in LOGS if args.odometry == "log" else args.logs:
        log = read_carmen(DATA / f"{name}-corrected.log.gz")
        try:
            seqs[name] = carmen.prepare(log, odometry=args.odometry, split=args.split,
                                        odom_key=jax.random.key(args.seed + 1) if args.odometry == "simulated" else None)
        except ValueError as e:
            if name in args.logs:
                results[name] = {"refused": str(e)}
    pairs = {n: fit_pairs(s) for n, s in seqs.items()} if args.odometry == "log" else {}

    for name in args.logs:
        if name not in seqs:
            continue
        seq = seqs[name]
        if args.odometry == "log":
            others = [n for n in pairs if n != name]
            alphas, kept = carmen.fit_odometry_alphas(np.concatenate([pairs[n][0] for n in others]),
                                                      np.concatenate([pairs[n][1] for n in others]))
        else:
            alphas, kept = np.asarray(carmen.ODOM_ALPHAS), 1.0
        cfg = PFConfig.for_weight(args.weight)
        cfg = type(cfg)(**{**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__}, "alphas": alphas,
                             "motion_noise": "amcl" if args.odometry == "log" else "book"})
        T = int(seq.truth.shape[0]) if args.max_steps is None else min(args.max_steps, int(seq.truth.shape[0]))
        r = {"odometry": args.odometry, "split": args.split, "steps": int(seq.truth.shape[0]),
             "alphas": [float(a) for a in alphas], "alphas_fit": "leave-one-log-out" if pairs else "simulation",
             "alphas_fit_kept_fraction": kept, "few_edges_fraction": float(np.mean(np.asarray(seq.edges.num_valid) < 8))}
        t0, c0 = time.time(), time.process_time()
        fn = jax.jit(lambda k, s, c, q: carmen.localize_window(k, 0, s, c, num_particles=args.track_particles,
                                                               num_updates=T, init="track", recovery=q)[1])
        info = jax.tree.map(np.asarray, fn(jax.random.key(args.seed), seq.device(), cfg, rc))
        est, err, loc, tr = summarize(info, np.asarray(seq.truth[:T], np.float64), args.track_particles)
        tr.update(steps=T, seconds=time.time() - t0, cpu_seconds=time.process_time() - c0)
        traj = out_dir / f"{name}_track.txt"
        write_tum_trajectory(traj, seq.timestamps[:T], est)
        tr["trajectory"] = str(traj)
        r["track"] = tr
        fig = RESULTS / "localize_carmen" / f"{name}.png"
        figure(fig, seq._replace(truth=seq.truth[:T], odom=seq.odom[:T], odom_known=seq.odom_known[:T]), est, loc,
               f"{name}: {args.odometry} odometry, split {args.split}, {args.track_particles} particles; "
               f"ATE {tr['ate_rmse_m']:.2f} m, lost {tr['lost']}, false conf. {tr['false_confidence']:.3f}")
        r["figure"] = str(fig)
        if not args.no_box:
            t0, c0 = time.time(), time.process_time()
            n_seq = int(seq.truth.shape[0])
            starts = np.round(np.linspace(0, n_seq - args.updates, args.starts)).astype(int)
            bfn = jax.jit(jax.vmap(lambda k, st, s, c, q: jax.tree.map(lambda x: x[-1], carmen.localize_window(
                k, st, s, c, num_particles=args.box_particles, num_updates=args.updates, init="box", recovery=q)[1]),
                in_axes=(0, 0, None, None, None)))
            keys = jax.random.split(jax.random.key(args.seed + 7), len(starts))
            outs = [jax.tree.map(np.asarray, bfn(keys[i:i + 4], jnp.asarray(starts[i:i + 4]), seq.device(), cfg, rc))
                    for i in range(0, len(starts), 4)]
            binfo = jax.tree.map(lambda *x: np.concatenate(x), *outs)
            pfi = binfo.pf if rc is not None else binfo
            truth = np.asarray(seq.truth)[starts + args.updates - 1]
            e = carmen.trajectory_errors(pfi.estimate, truth)
            conv = carmen.converged(e.position, e.heading, pfi.spread)
            locb = np.asarray(binfo.localized) if rc is not None else pfi.spread < 0.3
            r["box"] = dict(converged=int(conv.sum()), starts=len(starts), start_steps=starts.tolist(),
                            final_error_m=e.position.round(3).tolist(), declared_localized=locb.tolist(),
                            particles=args.box_particles, updates=args.updates, seconds=time.time() - t0,
                            cpu_seconds=time.process_time() - c0)
        results[name] = r
        print(name, json.dumps({k: v for k, v in r.items() if k in ("track", "box")}, default=float), flush=True)
        write(args.name, {"logs": {**_old_logs(args.name), **results}, "device": str(jax.devices()[0])})


def _old_logs(name):
    p = RESULTS / f"{name}.json"
    return json.loads(p.read_text()).get("logs", {}) if p.is_file() else {}


if __name__ == "__main__":
    main()
