"""``floorjax localize LOG_OR_FOLDER [--map MAP.yaml] [--particles N] [--init track|box|global] [--start K] [--updates N]
[--weight robust|likelihood|inverse] [--seed S] [--trajectory OUT.txt] [--json]``.

Runs the ground-edge particle filter on a CARMEN log with the protocol of :mod:`floorjax.localize.carmen`: map built from
the scans at their corrected poses (unless ``--map``), edge observations = laser end points within +-28.5 degrees
and 0.6-3.5 m (at most 64), odometry = corrected relative motion plus seeded odometry-model noise (alphas 0.05,
seed ``--seed``). ``--start K`` begins at scan K (track: Gaussian around the true pose, box: uniform 4 x 4 m and
+-10 degrees around it, global: uniform over free space); ``--updates N`` stops after N updates.

JSON: ``{"ate_rmse_m", "max_error_m", "final_error_m", "final_heading_error_deg", "final_spread_m", "converged",
"updates", "particles"}`` (converged = final position error < 0.3 m, heading error < 5 degrees and weighted RMS
spread < 0.5 m).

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
    parser.add_argument("log", metavar="LOG_OR_SEQUENCE", help="CARMEN log (.log or .log.gz) or a sequence folder written by `floorjax synth`")
    parser.add_argument("--map", help="ROS map_server YAML in the log's world frame (default: built from the log)")
    parser.add_argument("--particles", type=int, default=10000, help="number of particles (default 10000)")
    parser.add_argument("--init", choices=("track", "box", "global"), default="track")
    parser.add_argument("--start", type=int, default=0, help="first scan index K (default 0)")
    parser.add_argument("--updates", type=int, default=None, help="number of updates (default: to the end of the log)")
    parser.add_argument("--weight", choices=("robust", "likelihood", "inverse"), default="robust",
                        help="robust: outlier mixture (default); likelihood: exp(-C/(n sigma)); inverse: 1/C (paper)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the filter and the simulated odometry noise")
    parser.add_argument("--trajectory", help="write the estimated trajectory here (TUM format)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def config_for(weight: str):
    """The filter configuration for each ``--weight`` (:meth:`PFConfig.for_weight`)."""
    from floorjax.localize import particle_filter as pf

    return pf.PFConfig.for_weight(weight)


def run(args) -> int:
    import jax

    from floorjax.io import read_carmen, read_map
    from floorjax.localize import carmen
    from floorjax.localize import particle_filter as pf

    path = Path(args.log)
    if path.is_dir():
        return _run_folder(args, path)
    if args.particles < 1:
        raise ValueError(f"--particles: expected >= 1, got {args.particles}")
    log = read_carmen(path)
    T = log.num_scans
    if not 0 <= args.start < T:
        raise ValueError(f"--start: expected a scan index in [0, {T - 1}], got {args.start}")
    n = T - args.start if args.updates is None else args.updates
    if not 1 <= n <= T - args.start:
        raise ValueError(f"--updates: expected 1..{T - args.start} (log has {T} scans, start {args.start}), got {n}")
    omap = read_map(args.map) if args.map else None
    k_filter, k_odom = jax.random.split(jax.random.key(args.seed))
    seq = carmen.prepare(log, omap=omap, odom_key=k_odom)
    cfg = pf.validate(config_for(args.weight))

    fn = jax.jit(lambda key, start, s, c: carmen.localize_window(key, start, s, c, num_particles=args.particles,
                                                                 num_updates=n, init=args.init))
    _, info = fn(k_filter, args.start, seq.device(), cfg)
    truth = np.asarray(log.poses[args.start:args.start + n], np.float64)
    header = (f"{path.name}: {n} updates from scan {args.start}, {args.particles} particles, init {args.init}, "
              f"weight {args.weight}")
    return _report(args, info, truth, seq.timestamps[args.start:args.start + n], n, [header])


def _run_folder(args, path: Path) -> int:
    """The folder branch: the RGB-D pipeline of :mod:`floorjax.localize.sequence`, then the same report."""
    import jax

    from floorjax.localize import particle_filter as pf
    from floorjax.localize.sequence import localize_folder

    if args.map:
        raise ValueError(f"--map: a sequence folder brings its own map (map.yaml); got --map {args.map} with {path}")
    r = localize_folder(path, key=jax.random.key(args.seed), particles=args.particles, init=args.init,
                        start=args.start, updates=args.updates, pf_cfg=pf.validate(config_for(args.weight)))
    n = r.num_updates
    lines = [f"{path.name}: {n} frames from frame {args.start}, {args.particles} particles, init {args.init}, "
             f"weight {args.weight}",
             f"  floor: {r.floor_source}; edge points per frame: median {int(np.median(r.num_edges))}, "
             f"min {int(r.num_edges.min())}; band failures: {int(np.sum(r.band_status != 0))}"]
    return _report(args, r.info, r.truth, r.timestamps, n, lines)


def _report(args, info, truth: np.ndarray, timestamps: np.ndarray, n: int, header: list[str]) -> int:
    """Errors against ``truth (n, 3)``, convergence, the JSON object or text lines, and ``--trajectory``."""
    from floorjax.io import write_tum_trajectory
    from floorjax.localize import carmen
    from floorjax.localize import particle_filter as pf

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
        print(f"  updates skipped (no edge point): {int(np.sum(status & pf.STATUS_NO_EDGES > 0))}")
        if args.trajectory:
            print(f"  trajectory written to {args.trajectory}")
    return 0
