"""CARMEN localization on real odometry (issue 12), with the issue-6 simulation kept behind ``--odometry simulated``.

Protocol (every log in ../shared/data/carmen; :func:`floorjax.localize.carmen.prepare`):

* **odometry** ``log`` (default): the robot's wheel odometry read from the re-anchored ``ODOM`` lines
  (:func:`floorjax.localize.carmen.log_odometry`); orebro has none and is reported as refused. ``simulated``: the
  issue-6 simulation (true motion + the filter's own motion-model noise).
* **split** ``even-odd`` (default): map at 0.05 m from the even scans at their corrected poses, localization on the
  odd scans with the odometry composed between consecutive odd scans (``none``: all scans for both).
* **motion model**: alphas fitted by maximum likelihood (:func:`floorjax.localize.carmen.fit_odometry_alphas`) on
  (odometry, true) increment pairs of the *other* logs (leave-one-log-out, 200 evenly spaced pairs per log so each
  log weighs the same), then scaled by ``carmen.LOG_ODOM_ALPHA_SCALE`` (``carmen.filter_alphas``): the held-out
  figures. The library default ``LOG_ODOM_ALPHAS`` is the pooled fit of all six. ``--motion-model`` picks the model
  (default ``carmen.LOG_MOTION_MODEL``): ``thrun`` (rot1, trans, rot2 perturbed; AMCL's noise angles) or ``frame``
  (issue 12: ``(dx, dy, dtheta)`` perturbed, heading noise decoupled from the direction of travel,
  :mod:`floorjax.core.odometry`), each fitted by :func:`floorjax.localize.carmen.fit_odometry_alphas` with its
  ``model`` and scaled by its own multipliers (``carmen.filter_alphas``); ``--alpha-scale`` / ``--gain`` override
  the multipliers and the gain (dev-seed selection runs, under another ``--name``). ``frame`` with its library
  multipliers (1, 1, 1, 1; chosen leave-one-log-out on dev seed 3 among five settings) is the ablation
  ``results/localize_carmen_frame.json`` (``--motion-model frame --name localize_carmen_frame``): box init corridor
  7/8 and aces 8/8, but tracking worse on csail and infinite-corridor; not the default (``carmen.LOG_MOTION_MODEL``).
* **filter**: ``carmen.filter_config`` (robust weights, gain ``carmen.LOG_FILTER_GAIN``), augmented-MCL injection,
  the reversal hypothesis (``reverse_frac`` 5 % of the particles moved by the reversed translation on slow, seen
  steps, kept on a Bayes factor >= 10: priors fixed before measuring, not tuned on any log; ``--reverse-frac 0`` for
  the ablation), the dead-reckoning anchor (recovery item 7: half the injected particles around the last confirmed
  pose composed with the odometry since; ``--anchor-frac 0`` for the ablation, the previous default; 0.5 chosen
  leave-one-log-out on dev seeds 3-9, never on the headline seeds: issue 12's report), the odometry-noise
  adaptation (recovery item 8: the motion model's alphas scaled by the filter's own residuals on confirmed steps;
  on by default, chosen leave-one-log-out against off on dev seeds 3-5 by the anchor's rule, every held-out log
  chose on; ``--adapt-noise off`` for the ablation, the previous default; each tracking run reports
  ``noise_factor_final`` / ``noise_factor_median``, the (rotation, translation) multipliers) and self-assessment
  (:class:`floorjax.localize.recovery.RecoveryConfig()`; ``--no-recovery`` for the plain filter). Two options of
  the recovery module, off by default, for ablations under another ``--name``
  (issue 12's diagnosis of csail: along-track lags where the camera window cannot constrain the position):
  ``--wide-frac F`` (a share F of the particles predicted with 3x the alphas, recovery item 6;
  ``results/localize_carmen_wide.json`` with F = 0.1, tracking only: rejected by the leave-one-log-out rule below
  on five of six logs) and ``--scale-std S --scale-walk W`` (a per-particle odometry scale, item 5;
  ``results/localize_carmen_scale.json``).
  The alpha scale (0.5 on the rotation terms) and the gain (12) were chosen leave-one-log-out on tracking ATE (the
  geometric mean over the other five logs, fhw excluded: lost everywhere) among 12 settings (alpha scale 1 / 0.7 /
  0.5 overall or on the rotation terms, gain 8 / 12 / 24, predict noise default / halved); every held-out log chose
  the same setting (issue 12's report).
* **seeds**: every run is repeated with ``--seeds`` (0 1 2); the headline ``track`` / ``box`` figures are the median
  over the seeds (``lost``: the majority) with ``<key>_seed_range`` ``[min, max]``; per-seed figures under
  ``by_seed``.
* **self-assessment** (``recovery.assess``: spread, ESS fraction, recent fit, recent geometric constraint
  ``recovery.constraint_at``): its thresholds feed back into the filter only through the dead-reckoning anchor
  (which confirms poses with the library thresholds, ``RecoveryConfig()``: chosen in an earlier session on all six
  logs with the anchor off), so for each log the reported verdict's thresholds are chosen on the *other* logs' runs
  (:func:`choose_thresholds`: the largest mean
  declared-localized fraction with false confidence <= ``ASSESS_MAX_FALSE`` on every other log's tracking run and <=
  ``ASSESS_MAX_FALSE_KIDNAPPED`` on their kidnapped runs, ``KIDNAP_OFFSETS``) and the held-out log's verdict is
  recomputed with them (every seed's run of the other logs is a training run): ``localized_fraction`` /
  ``false_confidence`` are held out; ``self_assessment.held_out.<log>.without_constraint`` is the same rule without
  the constraint cue (ablation); the library defaults' figures
  (chosen on all six, in-sample) are kept as ``*_library_thresholds``; ``self_assessment`` records the choices.
* **tracking**: ``--track-particles`` (3000) Gaussian around the true pose of the first odd scan, to the end: ATE
  RMSE, ``within_0_5m``, ``lost`` (final error > 1 m), first step with error > 1 m, ``localized_fraction`` and
  ``false_confidence`` (declared localized while error > 1 m); ``by_seed.<seed>.track.error_m_series`` is the
  per-step position error (m, 3 decimals; not in the headline).
* **box init**: ``--box-particles`` (10000) uniform in 4 x 4 m / +-10 degrees around the truth at ``--starts`` (8)
  starts spread evenly over the sequence, ``--updates`` (30) updates; converged = issue-6 criterion.

Writes ``results/localize_carmen.json`` (``experiments/_results.py``), a figure per log under
``results/<name>/`` (map, truth, dead reckoning, estimate, steps declared not localized) and TUM
trajectories under ``--out``. Run: ``.venv/bin/python experiments/localize_carmen.py [--logs intel csail]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _results import RESULTS, RESULTS_ENV, write

from floorjax.core import odometry
from floorjax.core.pose import Pose2
from floorjax.io import read_carmen, write_tum_trajectory
from floorjax.localize import carmen
from floorjax.localize import recovery as rec

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "carmen"
LOGS = ("intel", "csail", "aces", "fhw", "freiburg-079", "infinite-corridor", "orebro")
FIT_PAIRS_PER_LOG = 200
#: ``--smoke``: one log, a few steps, few particles (same code path; the pooled library alphas, in-sample)
SMOKE = {"logs": ["aces"], "max_steps": 12, "track_particles": 300, "box_particles": 500, "starts": 2, "updates": 4,
         "seeds": [0]}


def results_dir() -> Path:
    """``results/`` or ``$FLOORJAX_RESULTS_DIR`` (the smoke test's temporary folder)."""
    return Path(os.environ.get(RESULTS_ENV) or RESULTS)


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
        out["mean_anchor_injected_fraction"] = float(np.mean(info.anchor_injected))
        out["anchor_steps"] = int(np.sum(np.asarray(info.anchor_injected) > 0))
        f = np.asarray(info.noise_factor)  # item 8: the alphas' multipliers (rotation, translation); ones when off
        out["noise_factor_final"] = f[-1].round(3).tolist()
        out["noise_factor_median"] = np.median(f, 0).round(3).tolist()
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
    ap.add_argument("--motion-model", choices=carmen.MOTION_MODELS, default=carmen.LOG_MOTION_MODEL,
                    help="motion model on real odometry (default: carmen.LOG_MOTION_MODEL); 'frame': the robot-frame "
                         "model, heading noise decoupled from the direction of travel (issue 12)")
    ap.add_argument("--alpha-scale", type=float, nargs=4, default=None,
                    help="filter multipliers of the fitted alphas (default: the library's for the motion model)")
    ap.add_argument("--gain", type=float, default=None, help="robust gain (default: the library's for the model)")
    ap.add_argument("--track-particles", type=int, default=3000)
    ap.add_argument("--box-particles", type=int, default=10000)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                    help="the headline is the median over these seeds (per-seed figures under by_seed)")
    ap.add_argument("--no-recovery", action="store_true")
    ap.add_argument("--reverse-frac", type=float, default=None,
                    help="RecoveryConfig.reverse_frac (default: the library's; 0: no reversal hypothesis)")
    ap.add_argument("--wide-frac", type=float, default=None,
                    help="switch on RecoveryConfig.wide_motion with this wide_frac (share of the particles predicted "
                         "with wide_mult x the alphas; default: off)")
    ap.add_argument("--scale-std", type=float, default=None,
                    help="switch on RecoveryConfig.odom_scale with this scale_std (per-particle odometry scale, "
                         "initial spread; default: off)")
    ap.add_argument("--scale-walk", type=float, default=None,
                    help="switch on RecoveryConfig.odom_scale with this scale_walk (per step; default: off)")
    ap.add_argument("--anchor-frac", type=float, default=None,
                    help="RecoveryConfig.anchor_frac (share of the injected particles drawn around the dead-reckoning "
                         "anchor; default: the library's; 0: off)")
    ap.add_argument("--adapt-noise", choices=["on", "off"], default=None,
                    help="RecoveryConfig.adapt_noise (the odometry-noise adaptation, recovery item 8; default: the "
                         "library's)")
    ap.add_argument("--no-box", action="store_true")
    ap.add_argument("--max-steps", type=int, default=None, help="cap the tracking length (a documented subset)")
    ap.add_argument("--out", default="/tmp/floorjax_localize", help="folder for TUM trajectories")
    ap.add_argument("--name", default="localize_carmen", help="results/<name>.json")
    ap.add_argument("--smoke", action="store_true",
                    help=f"smallest setting ({SMOKE}; library alphas instead of leave-one-log-out); exits 1 when its "
                         "checks fail")
    args = ap.parse_args(argv)
    if args.smoke:
        for k, v in SMOKE.items():
            setattr(args, k, v)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    over = {k: v for k, v in (("reverse_frac", args.reverse_frac), ("wide_frac", args.wide_frac),
                              ("scale_std", args.scale_std), ("scale_walk", args.scale_walk),
                              ("anchor_frac", args.anchor_frac)) if v is not None}
    if args.wide_frac is not None:  # the options of recovery's module docstring, items 5 and 6 (off by default)
        over["wide_motion"] = True
    if args.scale_std is not None or args.scale_walk is not None:
        over["odom_scale"] = True
    if args.adapt_noise is not None:
        over["adapt_noise"] = args.adapt_noise == "on"
    rc = None if args.no_recovery else rec.validate(rec.RecoveryConfig(**over))

    # sequences of every usable log first (the leave-one-log-out alphas need the others' pairs)
    seqs, results = {}, {}
    for name in LOGS if args.odometry == "log" and not args.smoke else args.logs:
        log = read_carmen(DATA / f"{name}-corrected.log.gz")
        try:
            seqs[name] = carmen.prepare(log, odometry=args.odometry, split=args.split,
                                        odom_key=jax.random.key(args.seeds[0] + 1) if args.odometry == "simulated"
                                        else None)
        except ValueError as e:
            if name in args.logs:
                results[name] = {"refused": str(e)}
    pairs = {n: fit_pairs(s) for n, s in seqs.items()} if args.odometry == "log" and not args.smoke else {}
    failures, traces, per_seed, cache, runs = [], {}, {}, {}, {}

    for name in args.logs:
        if name not in seqs:
            continue
        seq = seqs[name]
        mm = args.motion_model
        if args.odometry == "log" and args.smoke:
            alphas, kept = np.asarray(carmen.LOG_ODOM_ALPHAS if mm == "thrun" else carmen.LOG_FRAME_ALPHAS), 1.0
        elif args.odometry == "log":
            others = [n for n in pairs if n != name]
            alphas, kept = carmen.fit_odometry_alphas(np.concatenate([pairs[n][0] for n in others]),
                                                      np.concatenate([pairs[n][1] for n in others]), model=mm)
        else:
            alphas, kept = np.asarray(carmen.ODOM_ALPHAS), 1.0
        cfg = carmen.filter_config(args.weight, args.odometry, mm)
        if args.odometry == "log":
            scaled = carmen.filter_alphas(alphas, mm) if args.alpha_scale is None else \
                np.asarray(alphas) * np.asarray(args.alpha_scale)
            cfg = dataclasses.replace(cfg, alphas=jnp.asarray(scaled, jnp.float32))
        else:
            cfg = dataclasses.replace(cfg, alphas=jnp.asarray(alphas, jnp.float32))
        if args.gain is not None:
            cfg = dataclasses.replace(cfg, gain=jnp.asarray(args.gain, jnp.float32))
        T = int(seq.truth.shape[0]) if args.max_steps is None else min(args.max_steps, int(seq.truth.shape[0]))
        r = {"odometry": args.odometry, "split": args.split, "steps": int(seq.truth.shape[0]),
             "motion_model": mm if args.odometry == "log" else "simulation", "motion_noise": cfg.motion_noise,
             "gain": float(cfg.gain),
             "alphas_fitted": [float(a) for a in alphas], "alphas": [float(a) for a in np.asarray(cfg.alphas)],
             "alphas_fit": "leave-one-log-out" if pairs else ("library (smoke)" if args.smoke else "simulation"),
             "alphas_fit_kept_fraction": kept, "few_edges_fraction": float(np.mean(np.asarray(seq.edges.num_valid) < 8)),
             "seeds": list(args.seeds),
             "reverse_frac": None if rc is None else float(rc.reverse_frac),
             "anchor_frac": None if rc is None else float(rc.anchor_frac),
             "wide_frac": None if rc is None or not rc.wide_motion else float(rc.wide_frac),
             "adapt_noise": None if rc is None else bool(rc.adapt_noise),
             "odom_scale": None if rc is None or not rc.odom_scale else [float(rc.scale_std), float(rc.scale_walk)]}
        per_seed[name], traces[name] = {}, []
        runs[name] = (seq, cfg, T)
        results[name] = r
    for seed in args.seeds:  # seeds outermost: a cut-short run has every log's first seed
        for name, (seq, cfg, T) in runs.items():
            rs, tr_s = _run_seed(name, seq, cfg, rc, args, T, seed, out_dir, cache)
            per_seed[name][seed] = rs
            if tr_s is not None:
                traces[name].append(tr_s)
    if not any(traces.values()):
        traces = {}

    # the self-assessment's thresholds, chosen for each log on the other logs' tracking runs (held out)
    assessment = _assess_held_out(per_seed, traces) if traces else None
    for name, by_seed in per_seed.items():
        r = results[name]
        r["by_seed"] = {str(k): v for k, v in by_seed.items()}
        for part in ("track", "box"):
            if all(part in v for v in by_seed.values()):
                r[part] = _median_over_seeds([v[part] for v in by_seed.values()])
        failures += _check(name, r)
        print(name, json.dumps({k: v for k, v in r.items() if k in ("track", "box")}, default=float), flush=True)
    for name, ts in traces.items():
        seq, tr, t = seqs[name], results[name]["track"], ts[0]
        fig = results_dir() / args.name / f"{name}.png"
        T = t["T"]
        figure(fig, seq._replace(truth=seq.truth[:T], odom=seq.odom[:T], odom_known=seq.odom_known[:T]), t["est"],
               t["track"]["localized"],
               f"{name}: {args.odometry} odometry, split {args.split}, {args.track_particles} particles, seed "
               f"{args.seeds[0]}; ATE {per_seed[name][args.seeds[0]]['track']['ate_rmse_m']:.2f} m, lost "
               f"{per_seed[name][args.seeds[0]]['track']['lost']}, false conf. "
               f"{per_seed[name][args.seeds[0]]['track']['false_confidence']:.3f}\n(median of {len(ts)} seeds: "
               f"ATE {tr['ate_rmse_m']:.2f} m)")
        results[name]["figure"] = str(fig)
    figs = {"logs": {**_old_logs(args.name), **results}, "device": str(jax.devices()[0]), "seeds": list(args.seeds)}
    if assessment is not None:
        figs["self_assessment"] = assessment
    write(args.name, figs)
    if failures:
        print("checks failed:", *failures, sep="\n  ", file=sys.stderr)
        return 1
    return 0


def _jitted(kind, args, n=None):
    """The jitted runs (one compilation per kind and shape; the sequence and configs are arguments)."""
    if kind == "track":
        return jax.jit(lambda k, st, s, c, q: carmen.localize_window(
            k, st, s, c, num_particles=args.track_particles, num_updates=n, init="track", recovery=q)[1])
    return jax.jit(jax.vmap(lambda k, st, s, c, q: jax.tree.map(lambda x: x[-1], carmen.localize_window(
        k, st, s, c, num_particles=args.box_particles, num_updates=args.updates, init="box", recovery=q)[1]),
        in_axes=(0, 0, None, None, None)))


def _run_seed(name, seq, cfg, rc, args, T, seed, out_dir, cache):
    """Tracking, kidnapped and box-init runs of one log with one seed: ``(figures, traces or None)``."""
    r = {}
    t0, c0 = time.time(), time.process_time()
    fn = cache.setdefault(("track", T), _jitted("track", args, T))
    info = jax.tree.map(np.asarray, fn(jax.random.key(seed), jnp.asarray(0), seq.device(), cfg, rc))
    est, err, _, tr = summarize(info, np.asarray(seq.truth[:T], np.float64), args.track_particles)
    tr.update(steps=T, seconds=time.time() - t0, cpu_seconds=time.process_time() - c0)
    tr["error_m_series"] = np.round(err.position, 3).tolist()  # per-step position error (m): by_seed only
    traj = out_dir / f"{name}_track_seed{seed}.txt"
    write_tum_trajectory(traj, seq.timestamps[:T], est)
    tr["trajectory"] = str(traj)
    r["track"] = tr
    trace = None
    if rc is not None:
        trace = {"track": _trace(info, err.position, args.track_particles), "est": est, "T": T,
                 "kidnapped": _kidnapped(seq, cfg, rc, args, seed, cache)}
    if not args.no_box:
        t0, c0 = time.time(), time.process_time()
        n_seq = int(seq.truth.shape[0])
        starts = np.round(np.linspace(0, n_seq - args.updates, args.starts)).astype(int)
        bfn = cache.setdefault(("box",), _jitted("box", args))
        keys = jax.random.split(jax.random.key(seed + 7), len(starts))
        outs = [jax.tree.map(np.asarray, bfn(keys[i:i + 4], jnp.asarray(starts[i:i + 4]), seq.device(), cfg, rc))
                for i in range(0, len(starts), 4)]
        binfo = jax.tree.map(lambda *x: np.concatenate(x), *outs)
        pfi = binfo.pf if rc is not None else binfo
        truth = np.asarray(seq.truth)[starts + args.updates - 1]
        e = carmen.trajectory_errors(pfi.estimate, truth)
        conv = carmen.converged(e.position, e.heading, pfi.spread)
        locb = np.asarray(binfo.localized) if rc is not None else pfi.spread < 0.3
        r["box"] = {"converged": int(conv.sum()), "starts": len(starts), "start_steps": starts.tolist(),
                    "final_error_m": e.position.round(3).tolist(),
                    "final_heading_error_deg": np.rad2deg(e.heading).round(2).tolist(),
                    "final_spread_m": np.asarray(pfi.spread).round(3).tolist(), "declared_localized": locb.tolist(),
                    "false_confidence": float(np.mean(locb & (e.position > 1.0))),
                    "particles": args.box_particles, "updates": args.updates, "seconds": time.time() - t0,
                    "cpu_seconds": time.process_time() - c0}
        if trace is not None:
            trace["box"] = _trace(binfo, e.position, args.box_particles)
    print(name, "seed", seed, json.dumps({k: {q: v[q] for q in ("ate_rmse_m", "within_0_5m", "lost",
                                                                   "localized_fraction", "false_confidence",
                                                                   "first_error_over_1m_step", "converged", "seconds")
                                              if q in v} for k, v in r.items()}), flush=True)
    return r, trace


#: per-seed figures whose median over the seeds is the headline (``track`` / ``box``); the rest come from the
#: first seed; ``<key>_seed_range`` is ``[min, max]`` over the seeds
MEDIAN_KEYS = ("ate_rmse_m", "max_error_m", "within_0_5m", "lost", "localized_fraction", "false_confidence",
               "localized_fraction_library_thresholds", "false_confidence_library_thresholds",
               "mean_injected_fraction", "mean_anchor_injected_fraction", "converged")


#: per-seed series kept under ``by_seed`` only (not copied into the headline)
PER_SEED_ONLY = ("error_m_series",)


def _median_over_seeds(runs):
    """Headline of a run part over seeds: :data:`MEDIAN_KEYS` as the median (``lost``: the majority, a bool), with
    ``<key>_seed_range``; other keys from the first seed; ``first_error_over_1m_step`` as a list per seed."""
    out = {k: v for k, v in runs[0].items() if k not in PER_SEED_ONLY}
    for k in MEDIAN_KEYS:
        if not all(k in r for r in runs):
            continue
        v = np.asarray([float(r[k]) for r in runs])
        med = float(np.median(v))
        out[k] = bool(med > 0.5) if isinstance(runs[0][k], bool) else (round(med) if k == "converged" else med)
        out[f"{k}_seed_range"] = [float(v.min()), float(v.max())]
    if "first_error_over_1m_step" in runs[0]:
        out["first_error_over_1m_step"] = [r["first_error_over_1m_step"] for r in runs]
    out["seeds"] = len(runs)
    return out


#: the self-assessment thresholds tried (``recovery.assess``): spread (m), ESS fraction, recent fit, recent
#: geometric constraint (points, ``recovery.constraint_at``; 0: not used)
ASSESS_GRID = ((0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7), (0.0, 0.002, 0.005, 0.01, 0.03),
               (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9), (0.0, 1.0, 2.0, 4.0, 8.0))
#: the largest false confidence allowed on any training log when choosing them (the target is 0.05)
ASSESS_MAX_FALSE = 0.01


def _trace(info, position_error, particles):
    """What the self-assessment reads from a run (numpy), with the run's errors and its own verdict."""
    return {"spread": np.asarray(info.pf.spread), "ess_frac": np.asarray(info.pf.ess) / particles,
            "fit_ema": np.asarray(info.fit_ema), "constraint_ema": np.asarray(info.constraint_ema),
            "pos": np.asarray(position_error),
            "localized": np.asarray(info.localized)}


#: kidnapped starts per log (training data for the thresholds: runs that begin lost): robot-frame offsets
#: ``(m, m, rad)`` of the initial pose, each run for ``KIDNAP_STEPS`` steps from evenly spread starts
KIDNAP_OFFSETS = ((2.0, 0.0, 0.5), (-1.5, 1.5, -0.5))
KIDNAP_STEPS = 100
#: the largest false confidence allowed on the training logs' kidnapped runs (pooled)
ASSESS_MAX_FALSE_KIDNAPPED = 0.05


def _kidnapped(seq, cfg, rc, args, seed, cache):
    """Tracking runs started away from the truth (:data:`KIDNAP_OFFSETS`): traces of a filter that begins lost
    (or a short run on smoke). They only train the self-assessment thresholds of the *other* logs."""
    T = int(seq.truth.shape[0])
    n = min(KIDNAP_STEPS, T, args.max_steps or T)
    starts = np.round(np.linspace(0, T - n, len(KIDNAP_OFFSETS))).astype(int)
    fn = cache.setdefault(("track", n), _jitted("track", args, n))
    out = []
    for i, (st, off) in enumerate(zip(starts, KIDNAP_OFFSETS)):
        wrong = Pose2(seq.truth[st]).compose(Pose2(jnp.asarray(off, jnp.float32))).xyt
        s = seq.device()._replace(truth=seq.truth.at[st].set(wrong))  # the initial pose only; errors use the truth
        info = jax.tree.map(np.asarray, fn(jax.random.key(seed + 100 + i), jnp.asarray(st), s, cfg, rc))
        e = carmen.trajectory_errors(info.pf.estimate, np.asarray(seq.truth[st:st + n], np.float64))
        out.append(_trace(info, e.position, args.track_particles))
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def choose_thresholds(traces, kidnapped=(), grid=None):
    """``(spread, ess_frac, fit, constraint)`` of ``grid`` (:data:`ASSESS_GRID`) that maximise the mean
    declared-localized fraction over ``traces`` (a list of :func:`_trace` dicts of tracking runs) while every
    trace's false confidence (declared localized with error > 1 m) stays <= :data:`ASSESS_MAX_FALSE` and that of
    the ``kidnapped`` runs (pooled) <= :data:`ASSESS_MAX_FALSE_KIDNAPPED`; the strictest corner when nothing
    qualifies."""
    grid = ASSESS_GRID if grid is None else grid
    best, best_f = None, -1.0
    keys = ("spread", "ess_frac", "fit_ema", "constraint_ema", "pos")
    kid = {k: np.concatenate([t[k] for t in kidnapped]) for k in keys} if kidnapped else None
    for thr in itertools.product(*grid):
        v = [_verdict(t, thr) for t in traces]
        if max(float(np.mean(x & (t["pos"] > 1.0))) for x, t in zip(v, traces)) > ASSESS_MAX_FALSE:
            continue
        if kid is not None:
            vk = _verdict(kid, thr)
            if float(np.mean(vk & (kid["pos"] > 1.0))) > ASSESS_MAX_FALSE_KIDNAPPED:
                continue
        f = float(np.mean([np.mean(x) for x in v]))
        if f > best_f:
            best, best_f = thr, f
    return best if best is not None else (grid[0][0], grid[1][-1], grid[2][-1], grid[3][-1])


def _verdict(t, thr):
    """``recovery.assess`` of a trace under thresholds ``(spread, ess_frac, fit, constraint)``."""
    return rec.assess(t["spread"], t["ess_frac"], t["fit_ema"], *thr[:3], t["constraint_ema"], thr[3])


def _assess_held_out(per_seed, traces):
    """Replace each log's and seed's ``localized_fraction`` / ``false_confidence`` (track) and
    ``declared_localized`` (box) by the verdict under thresholds chosen on the *other* logs' runs, every seed's
    (:func:`choose_thresholds`); the library defaults' figures stay as ``*_library_thresholds`` (in-sample: chosen
    on all six logs). With a single log there is nothing to hold out: the library defaults are reported and
    labelled so. ``per_seed[log][seed]`` are the figures, ``traces[log]`` the list of per-seed traces (same order)."""
    rc0 = rec.RecoveryConfig()
    lib = (float(rc0.loc_spread_m), float(rc0.loc_ess_frac), float(rc0.loc_fit), float(rc0.loc_constraint))
    out = {"max_false_on_training_logs": ASSESS_MAX_FALSE, "max_false_on_kidnapped_runs": ASSESS_MAX_FALSE_KIDNAPPED,
           "kidnap_offsets": KIDNAP_OFFSETS, "kidnap_steps": KIDNAP_STEPS, "library_thresholds": lib,
           "rule": "choose_thresholds on every other log's tracking runs (each seed a run) and kidnapped runs",
           "held_out": {}}
    if len(traces) > 1:  # what the library default should be: the same rule on every log (in-sample for all)
        out["all_logs"] = [float(x) for x in choose_thresholds([t["track"] for ts in traces.values() for t in ts],
                                                               [t["kidnapped"] for ts in traces.values() for t in ts])]
    for name, ts in traces.items():
        for seed, t in zip(per_seed[name], ts):
            k = t["kidnapped"]
            vk = _verdict(k, lib)
            per_seed[name][seed]["kidnapped"] = {
                "steps": len(k["pos"]), "error_over_1m_fraction": float(np.mean(k["pos"] > 1.0)),
                "false_confidence_library_thresholds": float(np.mean(vk & (k["pos"] > 1.0)))}
    for name, ts in traces.items():
        others = [t["track"] for n in traces if n != name for t in traces[n]]
        thr = choose_thresholds(others, [t["kidnapped"] for n in traces if n != name for t in traces[n]]) \
            if others else lib
        out["held_out"][name] = {"thresholds": [float(x) for x in thr], "chosen_on": [n for n in traces if n != name]}
        if others:  # ablation: the same rule without the geometric-constraint cue (issue 12, item 2)
            thr0 = choose_thresholds(others, [t["kidnapped"] for n in traces if n != name for t in traces[n]],
                                     ASSESS_GRID[:3] + ((0.0,),))
            v0 = [_verdict(t["track"], thr0) for t in ts]
            out["held_out"][name]["without_constraint"] = {
                "thresholds": [float(x) for x in thr0],
                "localized_fraction": float(np.median([np.mean(v) for v in v0])),
                "false_confidence": float(np.median([np.mean(v & (t["track"]["pos"] > 1.0)) for v, t in zip(v0, ts)]))}
        for seed, t in zip(per_seed[name], ts):
            tr = per_seed[name][seed]["track"]
            tr["localized_fraction_library_thresholds"] = tr["localized_fraction"]
            tr["false_confidence_library_thresholds"] = tr["false_confidence"]
            v = _verdict(t["track"], thr)
            t["track"]["localized"] = v
            tr["localized_fraction"] = float(np.mean(v))
            tr["false_confidence"] = float(np.mean(v & (t["track"]["pos"] > 1.0)))
            tr["assessment"] = "held out (thresholds chosen on the other logs)" if others else \
                "library thresholds (in-sample)"
            if "box" in t:
                b, bx = per_seed[name][seed]["box"], t["box"]
                vb = _verdict(bx, thr)
                b["declared_localized_library_thresholds"] = b["declared_localized"]
                b["declared_localized"] = vb.tolist()
                b["false_confidence"] = float(np.mean(vb & (bx["pos"] > 1.0)))
    return out


def _check(name, r):
    """The run's own sanity checks (figures finite and in range): a list of failure lines."""
    t, bad = r["track"], []
    if not np.isfinite(t["ate_rmse_m"]) or t["ate_rmse_m"] < 0:
        bad.append(f"{name}: track ATE {t['ate_rmse_m']}")
    if not 0 <= t["false_confidence"] <= t["localized_fraction"] <= 1 or not 0 <= t["within_0_5m"] <= 1:
        bad.append(f"{name}: track fractions out of range {t}")
    if "box" in r and not 0 <= r["box"]["converged"] <= r["box"]["starts"]:
        bad.append(f"{name}: box converged {r['box']['converged']} of {r['box']['starts']}")
    return bad


def _old_logs(name):
    p = results_dir() / f"{name}.json"
    return json.loads(p.read_text()).get("logs", {}) if p.is_file() else {}


if __name__ == "__main__":
    sys.exit(main())
