"""``floorjax calibrate SEQUENCE_DIR``: the camera's mount (height, pitch, roll, yaw, x/y offset) from a recorded
sequence, by differentiable least squares (:mod:`floorjax.calibrate`).

``--cost plane`` fits the floor seen in the depth frames (robust, annealed Cauchy: no floor labels used) and
reports height, pitch and roll; yaw and x/y are not observable from a plane and are reported as the initial
guess's. ``--cost map`` adds the map-alignment stage: structure points (walls, obstacle faces) of every frame,
mapped through the extrinsics and the recorded robot poses, are pulled onto the map's obstacle surfaces (signed
distance field), which estimates all six — given enough structure in view and varied viewpoints (a straight
corridor leaves the forward offset undetermined; a camera looking steeply down at a low height sees almost no
walls: a warning names the number of structure points). Only depth, intrinsics, robot poses and the map are read — never the
folder's recorded extrinsics or floor planes.

Folders: written by ``floorjax synth`` (``meta.json`` with ``"kind": "floorjax-synth"``). Exit status 0 when the
solve converged, 1 when it did not (the JSON still says so), 2 on bad input.
"""

from __future__ import annotations

NAME = "calibrate"
HELP = "Calibrate the camera mount (height, pitch, roll; with --cost map also yaw, x, y) from a sequence folder."

JSON_KEYS = ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m", "cost", "iterations", "converged")


def add_arguments(parser) -> None:
    parser.add_argument("sequence_dir", metavar="SEQUENCE_DIR", help="folder written by `floorjax synth`")
    parser.add_argument("--init", default=None, metavar="H,PITCH_DEG,ROLL_DEG",
                        help="initial guess (m, degrees); default: the best of a coarse height x pitch grid")
    parser.add_argument("--cost", choices=("plane", "map"), default="plane",
                        help="plane: floor fit (height, pitch, roll); map: plus map alignment (all six)")
    parser.add_argument("--stride", type=int, default=2, help="use every STRIDE-th pixel per axis (default 2)")
    parser.add_argument("--max-frames", type=int, default=64, help="use at most this many frames, evenly spaced")
    parser.add_argument("--seed", type=int, default=0, help="seed of the map stage's random point subsets")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args) -> int:
    import sys

    import jax
    import jax.numpy as jnp
    import numpy as np

    from floorjax.calibrate import CalibParams, result_message, signed_distance_field
    from floorjax.calibrate.sequence import (
        calibrate_depth_sequence,
        depth_points,
        grid_initial_guess,
    )
    from floorjax.cli._common import emit_json, parse_floats
    from floorjax.io.synth_folder import read_sequence

    if args.stride < 1:
        raise ValueError(f"--stride: expected >= 1, got {args.stride}")
    if args.max_frames < 1:
        raise ValueError(f"--max-frames: expected >= 1, got {args.max_frames}")
    seq = read_sequence(args.sequence_dir)
    t = len(seq)
    if t < 1:
        raise ValueError(f"{args.sequence_dir}: the sequence has no frames")
    idx = np.unique(np.round(np.linspace(0, t - 1, min(t, args.max_frames))).astype(int))
    depth = jnp.asarray(seq.depth[idx])
    poses = jnp.asarray(seq.poses[idx], jnp.float32)
    intr = seq.intrinsics
    if not np.isfinite(seq.depth[idx]).any():
        raise ValueError(f"{args.sequence_dir}: no depth readings in the frames")

    if args.init is not None:
        h, p, r = parse_floats(args.init, 3, "--init")
        if not h > 0:
            raise ValueError(f"--init: expected a positive height, got {h}")
        init = CalibParams.from_degrees(h, p, r)
    else:
        pts, val = depth_points(depth, intr, stride=max(args.stride, 4))
        init = jax.jit(grid_initial_guess)(pts.reshape(-1, 3), val.reshape(-1))

    field = signed_distance_field(seq.occupancy) if args.cost == "map" else None
    solve = jax.jit(calibrate_depth_sequence, static_argnames=("cost", "stride"))
    out = solve(jax.random.key(args.seed), depth, intr, init, poses if field is not None else None, field,
                cost=args.cost, stride=args.stride)
    res = out.result
    d = res.params.to_dict()
    report = {**{k: round(v, 6) for k, v in d.items()}, "cost": float(res.cost), "iterations": int(res.iterations),
              "converged": bool(res.converged)}
    if args.json:
        emit_json({k: report[k] for k in JSON_KEYS})
    else:
        print(f"{args.sequence_dir}: {len(idx)} frames, cost {args.cost}")
        print(f"  height {d['height_m']:.4f} m  pitch {d['pitch_deg']:.3f} deg  roll {d['roll_deg']:.3f} deg")
        print(f"  yaw {d['yaw_deg']:.3f} deg  x {d['x_m']:.4f} m  y {d['y_m']:.4f} m"
              + ("  (not observed by the plane cost)" if args.cost == "plane" else ""))
        print(f"  cost {report['cost']:.3e}  iterations {report['iterations']}  converged {report['converged']}")
        if args.cost == "map":
            print(f"  map stage: {int(out.num_floor)} floor points, {int(out.num_structure)} structure points")
    if args.cost == "map" and int(out.num_structure) < 200:
        print(f"floorjax calibrate: warning: only {int(out.num_structure)} structure points (walls, obstacles) in view; "
              "yaw and x/y are poorly determined", file=sys.stderr)
    if not report["converged"]:
        print(f"floorjax calibrate: the solve did not converge ({result_message(res.result)})", file=sys.stderr)
        return 1
    return 0
