"""``floorjax localize LOG_OR_FOLDER [--map MAP.yaml] [--particles N] [--init track|box|global] [--start K] [--updates N]
[--weight robust|likelihood|inverse] [--odometry log|simulated] [--motion-model thrun|frame] [--split even-odd|none]
[--no-recovery] [--adapt-noise on|off] [--seed S]
[--trajectory OUT.txt] [--json]``.

Runs the ground-edge particle filter on a CARMEN log with the protocols of :mod:`floorjax.localize.carmen`:

* ``--odometry log`` (default): the robot's wheel odometry from the log's re-anchored ODOM lines (a log without
  odometry, orebro, is refused with an error); ``--odometry simulated``: a **simulation**, the corrected relative
  motion plus seeded odometry-model noise (alphas 0.05, seed ``--seed``), issue 6's protocol.
* ``--split even-odd`` (default without ``--map``): map from the even-indexed scans at their corrected poses,
  localization on the odd-indexed scans with the odometry composed between them; ``--split none`` (default with
  ``--map``): all scans. ``--start K`` / ``--updates N`` count steps of the localization sequence.

Edge observations = laser end points within +-28.5 degrees and 0.6-3.5 m (at most 64). The filter
(:func:`floorjax.localize.carmen.filter_config`): on real odometry the motion model ``--motion-model`` (default
``carmen.LOG_MOTION_MODEL``; ``thrun``: alphas ``LOG_ODOM_ALPHAS`` scaled by ``LOG_ODOM_ALPHA_SCALE``, AMCL's noise
angles, gain ``LOG_FILTER_GAIN``; ``frame``: the robot-frame model of :mod:`floorjax.core.odometry`, heading noise
decoupled from the direction of travel, ``LOG_FRAME_ALPHAS`` scaled by ``LOG_FRAME_ALPHA_SCALE``, gain
``LOG_FRAME_FILTER_GAIN``), or the simulation's Thrun model with alphas 0.05 (simulated; ``--motion-model`` ignored),
``--weight``, and augmented-MCL recovery with self-assessment (:mod:`floorjax.localize.recovery`, its default
thresholds; ``--no-recovery`` for the plain filter, then "localized" is spread < 0.3 m). ``--start K`` begins at step K (track: Gaussian around the true pose,
box: uniform 4 x 4 m and +-10 degrees around it, global: uniform over free space); ``--updates N`` stops after N.

JSON: ``{"ate_rmse_m", "max_error_m", "final_error_m", "final_heading_error_deg", "final_spread_m", "converged",
"updates", "particles", "odometry", "split", "motion_noise", "within_0_5m", "lost", "localized_fraction", "false_confidence",
"odometry_gaps", "recovery", "reverse_frac", "reversed_steps", "anchor_frac", "anchor_steps", "adapt_noise",
"noise_factor_final"}`` (converged = final
position error < 0.3 m, heading error < 5 degrees and weighted RMS spread < 0.5 m; lost = final error > 1 m;
localized_fraction = steps the filter declares itself localized; false_confidence = steps declared localized with
error > 1 m; motion_noise = the filter's ``PFConfig.motion_noise`` (amcl / frame on real odometry, book
simulated); odometry_gaps = steps whose motion was unknown; reverse_frac = the share of particles the recovery
moves by the reversed translation each step, a robot that logs backing up as forward motion,
:mod:`floorjax.localize.recovery`; reversed_steps = steps on which that reversed branch won; anchor_frac = the share
of the injected particles the recovery draws around its dead-reckoning anchor, the last confirmed pose composed with
the odometry since; anchor_steps = steps on which it injected there; adapt_noise = whether the recovery scales the
motion model's alphas by its own residuals on confirmed steps, ``--adapt-noise`` (recovery item 8), and
noise_factor_final = the (rotation, translation) multipliers it predicted the last step with).

A folder written by ``floorjax synth`` runs the RGB-D pipeline instead (:mod:`floorjax.localize.sequence`):
floor calibration from frame 0 (its chessboard when there is one, else its recorded floor plane), ground edges
of every depth frame, the filter against the folder's map with its recorded odometry; ``--start``/``--updates``
count frames, ``--seed`` seeds the filter and the front end (the odometry noise is the folder's), ``--map`` does
not apply. Same options, same JSON keys.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

NAME = "localize"
HELP = ("Ground-edge particle-filter localization on a CARMEN log or a synthetic RGB-D sequence folder "
        "(ATE, convergence, TUM trajectory).")


def add_arguments(parser) -> None:
    from floorjax.cli._common import add_bag_arguments

    parser.add_argument("log", metavar="LOG_OR_SEQUENCE",
                        help="CARMEN log (.log or .log.gz), a ROS bag (LaserScan + odometry, with --map) or a sequence "
                             "folder written by `floorjax synth`")
    parser.add_argument("--map", help="ROS map_server YAML in the log's world frame (default: built from the log)")
    parser.add_argument("--particles", type=int, default=10000, help="number of particles (default 10000)")
    parser.add_argument("--init", choices=("track", "box", "global"), default="track")
    parser.add_argument("--start", type=int, default=0, help="first scan index K (default 0)")
    parser.add_argument("--updates", type=int, default=None, help="number of updates (default: to the end of the log)")
    parser.add_argument("--weight", choices=("robust", "likelihood", "inverse"), default="robust",
                        help="robust: outlier mixture (default); likelihood: exp(-C/(n sigma)); inverse: 1/C (paper)")
    parser.add_argument("--odometry", choices=("log", "simulated"), default="log",
                        help="log: the robot's wheel odometry (default); simulated: true motion + model noise (a simulation)")
    parser.add_argument("--motion-model", choices=("thrun", "frame"), default=None,
                        help="motion model on real odometry: thrun (rot1, trans, rot2) or frame (dx, dy, dtheta; heading "
                             "noise decoupled); default carmen.LOG_MOTION_MODEL")
    parser.add_argument("--split", choices=("even-odd", "none"), default=None,
                        help="even-odd: map from even scans, localize on odd ones (default without --map); none: all scans")
    parser.add_argument("--no-recovery", action="store_true", help="plain filter: no particle injection")
    parser.add_argument("--adapt-noise", choices=("on", "off"), default=None,
                        help="the recovery's odometry-noise adaptation (the motion model's alphas scaled by the "
                             "filter's own residuals on confirmed steps); default: the library's")
    parser.add_argument("--seed", type=int, default=0, help="seeds the filter and the simulated odometry noise")
    parser.add_argument("--trajectory", help="write the estimated trajectory here (TUM format)")
    parser.add_argument("--require-calibration", action="store_true",
                        help="sequence folder: fail when the chessboard calibration fails instead of using the recorded "
                             "floor plane (the JSON's \"calibration\" says which was used)")
    add_bag_arguments(parser, images=False, scans=True)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args) -> int:
    import jax

    from floorjax.cli._common import load_scans_args
    from floorjax.io import is_bag, read_map
    from floorjax.localize import carmen, recovery
    from floorjax.localize import particle_filter as pf

    path = Path(args.log)
    if path.is_dir() and not is_bag(path):  # a ROS 2 bag is a folder too
        return _run_folder(args, path)
    if args.particles < 1:
        raise ValueError(f"--particles: expected >= 1, got {args.particles}")
    log = load_scans_args(path, args)
    split = args.split or ("none" if args.map else "even-odd")
    omap = read_map(args.map) if args.map else None
    k_filter, k_odom = jax.random.split(jax.random.key(args.seed))
    seq = carmen.prepare(log, omap=omap, odom_key=k_odom if args.odometry == "simulated" else None,
                         odometry=args.odometry, split=split)
    T = int(seq.truth.shape[0])
    what = "step" if split != "none" else "scan"
    if not 0 <= args.start < T:
        raise ValueError(f"--start: expected a {what} index in [0, {T - 1}] (split {split}), got {args.start}")
    n = T - args.start if args.updates is None else args.updates
    if not 1 <= n <= T - args.start:
        raise ValueError(f"--updates: expected 1..{T - args.start} ({T} steps with split {split}, start {args.start}), "
                         f"got {n}")
    cfg = pf.validate(carmen.filter_config(args.weight, args.odometry, args.motion_model))
    over = {} if args.adapt_noise is None else {"adapt_noise": args.adapt_noise == "on"}
    rc = None if args.no_recovery else recovery.validate(recovery.RecoveryConfig(**over))

    fn = jax.jit(lambda key, start, s, c, q: carmen.localize_window(key, start, s, c, num_particles=args.particles,
                                                                    num_updates=n, init=args.init, recovery=q))
    _, info = fn(k_filter, args.start, seq.device(), cfg, rc)
    truth = np.asarray(seq.truth[args.start:args.start + n], np.float64)
    header = (f"{path.name}: {n} updates from {what} {args.start}, {args.particles} particles, init {args.init}, "
              f"weight {args.weight}, odometry {args.odometry}, split {split}")
    extra = {"odometry": args.odometry, "split": split, "motion_noise": cfg.motion_noise,
             "odometry_gaps": int(np.sum(~np.asarray(seq.odom_known[args.start:args.start + n])[1:])),
             "recovery": rc is not None,
             # the recovery's reversal hypothesis (share of particles moved backwards each step; None: no recovery)
             "reverse_frac": None if rc is None else round(float(rc.reverse_frac), 6),
             # steps on which the reversed branch won (the odometry's direction was overruled; 0 without recovery)
             "reversed_steps": 0 if rc is None else int(np.sum(np.asarray(info.reversed_kept))),
             # the dead-reckoning anchor (share of the injected particles drawn around the last confirmed pose,
             # dead-reckoned; None: no recovery) and the steps on which it injected (0 without recovery)
             "anchor_frac": None if rc is None else round(float(rc.anchor_frac), 6),
             "anchor_steps": 0 if rc is None else int(np.sum(np.asarray(info.anchor_injected) > 0)),
             # the odometry-noise adaptation: on/off (None: no recovery) and the (rotation, translation)
             # multipliers of the alphas at the last step (ones when off)
             "adapt_noise": None if rc is None else bool(rc.adapt_noise),
             "noise_factor_final": None if rc is None else np.asarray(info.noise_factor)[-1].round(4).tolist(),
             # what the reader left out, so a short log is visible in the JSON (floorjax.io.carmen.CarmenLog)
             "odom_skipped": int(log.odom_skipped),
             "scans_dropped": int(log.scans_dropped)}
    return _report(args, info, truth, seq.timestamps[args.start:args.start + n], n, [header], extra)


def _run_folder(args, path: Path) -> int:
    """The folder branch: the RGB-D pipeline of :mod:`floorjax.localize.sequence`, then the same report."""
    import jax

    from floorjax.localize import carmen
    from floorjax.localize import particle_filter as pf
    from floorjax.localize.sequence import localize_folder

    if args.map:
        raise ValueError(f"--map: a sequence folder brings its own map (map.yaml); got --map {args.map} with {path}")
    r = localize_folder(path, key=jax.random.key(args.seed), particles=args.particles, init=args.init,
                        start=args.start, updates=args.updates,
                        pf_cfg=pf.validate(carmen.filter_config(args.weight, "simulated")),  # the folder's own model
                        require_calibration=args.require_calibration)
    n = r.num_updates
    lines = [f"{path.name}: {n} frames from frame {args.start}, {args.particles} particles, init {args.init}, "
             f"weight {args.weight}",
             f"  floor: {r.floor_source}; edge points per frame: median {int(np.median(r.num_edges))}, "
             f"min {int(r.num_edges.min())}; band failures: {int(np.sum(r.band_status != 0))}"]
    from floorjax.core.mount import GROUND_STATUS

    return _report(args, r.info, r.truth, r.timestamps, n, lines,
                   {"odometry": "folder", "split": "none", "calibration": r.calibration,
                    "ground_frame_status": GROUND_STATUS.to_json(r.calib_status)})


def _report(args, info, truth: np.ndarray, timestamps: np.ndarray, n: int, header: list[str], extra: dict) -> int:
    """Errors against ``truth (n, 3)``, convergence, the JSON object or text lines, and ``--trajectory``.

    ``info``: stacked ``PFInfo``, or ``MCLInfo`` (recovery) whose ``localized`` is the filter's own verdict; without
    it a step counts as localized when the spread is below 0.3 m."""
    from floorjax.io import write_tum_trajectory
    from floorjax.localize import carmen
    from floorjax.localize import particle_filter as pf

    localized = np.asarray(info.localized) if hasattr(info, "localized") else None
    if hasattr(info, "pf"):
        info = info.pf
    if localized is None:
        localized = np.asarray(info.spread) < 0.3
    est = np.asarray(info.estimate, np.float64)
    err = carmen.trajectory_errors(est, truth)
    spread = float(info.spread[-1])
    out = {
        "ate_rmse_m": err.ate_rmse,
        "max_error_m": float(err.position.max()),
        "final_error_m": float(err.position[-1]),
        "final_heading_error_deg": float(np.rad2deg(err.heading[-1])),
        "final_spread_m": spread,
        "converged": bool(carmen.converged(err.position[-1], err.heading[-1], spread)),
        "updates": int(n),
        "particles": int(args.particles),
        "within_0_5m": float(np.mean(err.position < 0.5)),
        "lost": bool(err.position[-1] > 1.0),
        "localized_fraction": float(np.mean(localized)),
        "false_confidence": float(np.mean(localized & (err.position > 1.0))),
        **extra,
    }
    if args.trajectory:
        write_tum_trajectory(args.trajectory, timestamps, est)
    if args.json:
        from floorjax.cli._common import emit_json

        emit_json(out)
    else:
        status = np.asarray(info.status)
        for line in header:
            print(line)
        print(f"  ATE RMSE {out['ate_rmse_m']:.3f} m, max {out['max_error_m']:.3f} m, final {out['final_error_m']:.3f} m "
              f"/ {out['final_heading_error_deg']:.2f} deg, spread {spread:.3f} m, converged {out['converged']}")
        print(f"  updates skipped (no edge point): {int(np.sum(status & pf.STATUS_NO_EDGES > 0))}; "
              f"within 0.5 m {out['within_0_5m']:.3f}, lost {out['lost']}, declared localized "
              f"{out['localized_fraction']:.3f}, false confidence {out['false_confidence']:.3f}")
        if args.trajectory:
            print(f"  trajectory written to {args.trajectory}")
    return 0
