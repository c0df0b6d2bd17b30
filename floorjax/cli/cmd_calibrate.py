"""``floorjax calibrate INPUT...``: the camera's mount (height, pitch, roll; from a synthetic sequence with
``--cost map`` also yaw and the x/y offset) by differentiable least squares (:mod:`floorjax.calibrate`).

Any RGB-D input (the ``planes`` / ``segment`` conventions, :func:`floorjax.io.load_rgbd`): ``.pcd`` files, PCL
``*_rgb.tiff`` / ``*_depth.tiff`` pairs, TUM RGB-D folders (``rgb.txt``; ``--frames``), synthetic folders
(``meta.json``), or ``--rgb FILE --depth FILE --intrinsics fx,fy,cx,cy [--depth-scale S]``. Several inputs and
frames are pooled into one robust solve (:func:`floorjax.calibrate.rgbd.calibrate_frames`: floor found per frame
without labels by :func:`floorjax.depth.planes.detect_planes`, one noise-weighted Cauchy solve of the candidates
of all frames with the floor noise estimated from the residuals, tile-clustered sandwich uncertainty, per-frame
agreement check). ``--board COLSxROWS --square M`` adds the
chessboard routes of :func:`floorjax.localize.floorcal.calibrate_floor` (corner depths' plane; PnP), reported
beside the plane route.

A single synthetic folder keeps its sequence solve (``--pipeline sequence``, the default for it): ``--cost plane``
fits the floor seen in the depth frames (robust, annealed Cauchy: no floor labels used) and reports height, pitch
and roll; yaw and x/y are not observable from a plane and are reported as the initial guess's. ``--cost map`` adds
the map-alignment stage: structure points (walls, obstacle faces) of every frame, mapped through the extrinsics
and the recorded robot poses, are pulled onto the map's obstacle surfaces (signed distance field), which estimates
all six — given enough structure in view and varied viewpoints (a straight corridor leaves the forward offset
undetermined; a camera looking steeply down at a low height sees almost no walls: a warning names the number of
structure points). Only depth, intrinsics, robot poses and the map are read — never the folder's recorded
extrinsics or floor planes.

Exit status 0 when the solve converged, 1 when it did not (the JSON still says so), 2 on bad input.
"""

from __future__ import annotations

NAME = "calibrate"
HELP = ("Calibrate the camera mount (height, pitch, roll; with --cost map also yaw, x, y) from RGB-D frames, clouds "
        "or a sequence folder.")

CONVENTIONS = (
    "Conventions: height_m is the camera centre above the floor (m); pitch_deg > 0 looks down (optical axis below "
    "the horizontal); roll_deg > 0 dips the image-right side towards the floor (clockwise seen from behind the "
    "camera); camera frame x right, y down, z forward. *_std_m / *_std_deg: one-sigma uncertainty, a sandwich "
    "covariance with the residuals of each 64-pixel image tile taken as correlated (iid_std: the same if every "
    "point were independent, far too small on real depth; a depth-scale bias common to the whole image is in "
    "neither). floor_sigma_m: the floor noise beside the Kinect model, estimated from the residuals. status: flag "
    "names, [] = ok.")

FRAME_KEYS = ("height_std_m", "pitch_std_deg", "roll_std_deg", "iid_std", "floor_sigma_m", "floor_points",
              "floor_median_range_m", "floor_spread_m", "status")

JSON_KEYS = ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m", "cost", "iterations", "converged")

# the sequence solve's JSON also says what the stderr warnings say: structure_points (map stage; 0 for --cost
# plane), few_structure_points (True when --cost map saw fewer than MIN_STRUCTURE_POINTS: yaw and x/y poorly
# determined) and solver (optimistix's result name and message)
SEQUENCE_KEYS = ("structure_points", "few_structure_points", "solver")

MIN_STRUCTURE_POINTS = 200  # below this the map stage warns: yaw and x/y are poorly determined


def add_arguments(parser) -> None:
    parser.epilog = CONVENTIONS
    parser.add_argument("inputs", nargs="*", metavar="INPUT",
                        help=".pcd, PCL *_rgb.tiff / *_depth.tiff, TUM (rgb.txt) or synthetic (meta.json) folder")
    parser.add_argument("--rgb", default=None, help="colour image (with --depth and --intrinsics)")
    parser.add_argument("--depth", default=None, help="16-bit depth image (with --rgb and --intrinsics)")
    parser.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels")
    parser.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001)")
    from floorjax.cli._common import add_bag_arguments

    add_bag_arguments(parser)
    parser.add_argument("--frames", default=None, metavar="SPEC",
                        help="frames of each folder input: 'all', 'A:B[:STEP]' or 'i,j,k' (default: frame 0; a "
                             "synthetic folder's sequence solve: --max-frames evenly spaced)")
    parser.add_argument("--pipeline", choices=("auto", "sequence", "frames"), default="auto",
                        help="sequence: the synthetic folder solve (--cost, --init); frames: per-frame floor + pooled "
                             "solve (any input); auto: sequence for one synthetic folder, else frames")
    parser.add_argument("--board", default=None, metavar="COLSxROWS",
                        help="chessboard on the floor, in squares (inner corners COLS-1 x ROWS-1)")
    parser.add_argument("--square", type=float, default=None, metavar="M", help="chessboard square size (m), for PnP")
    parser.add_argument("--init", default=None, metavar="H,PITCH_DEG,ROLL_DEG",
                        help="initial guess (m, degrees); default: the best of a coarse height x pitch grid")
    parser.add_argument("--cost", choices=("plane", "map"), default="plane",
                        help="plane: floor fit (height, pitch, roll); map: plus map alignment (all six)")
    parser.add_argument("--stride", type=int, default=2, help="use every STRIDE-th pixel per axis (default 2)")
    parser.add_argument("--max-frames", type=int, default=64, help="use at most this many frames, evenly spaced")
    parser.add_argument("--seed", type=int, default=0, help="seed of the map stage's random point subsets")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args) -> int:
    from pathlib import Path

    inputs = list(args.inputs)
    one_synth = len(inputs) == 1 and (Path(inputs[0]) / "meta.json").is_file()
    if args.pipeline == "sequence" or (args.pipeline == "auto" and one_synth and args.board is None):
        if not one_synth or args.rgb or args.depth:
            raise ValueError("--pipeline sequence: expected exactly one synthetic folder (meta.json) as INPUT")
        args.sequence_dir = inputs[0]
        return _run_sequence(args)
    return _run_frames(args)


def _run_sequence(args) -> int:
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
    if args.frames is not None:
        idx = np.asarray(parse_frames(args.frames, t, "--frames"), int)
    else:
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
              "converged": bool(res.converged), "structure_points": int(out.num_structure),
              "few_structure_points": args.cost == "map" and int(out.num_structure) < MIN_STRUCTURE_POINTS,
              "solver": result_message(res.result)}
    if args.json:
        emit_json({k: report[k] for k in JSON_KEYS + SEQUENCE_KEYS})
    else:
        print(f"{args.sequence_dir}: {len(idx)} frames, cost {args.cost}")
        print(f"  height {d['height_m']:.4f} m  pitch {d['pitch_deg']:.3f} deg  roll {d['roll_deg']:.3f} deg")
        print(f"  yaw {d['yaw_deg']:.3f} deg  x {d['x_m']:.4f} m  y {d['y_m']:.4f} m"
              + ("  (not observed by the plane cost)" if args.cost == "plane" else ""))
        print(f"  cost {report['cost']:.3e}  iterations {report['iterations']}  converged {report['converged']}")
        if args.cost == "map":
            print(f"  map stage: {int(out.num_floor)} floor points, {int(out.num_structure)} structure points")
    if report["few_structure_points"]:
        print(f"floorjax calibrate: warning: only {int(out.num_structure)} structure points (walls, obstacles) in view; "
              "yaw and x/y are poorly determined", file=sys.stderr)
    if not report["converged"]:
        print(f"floorjax calibrate: the solve did not converge ({report['solver']})", file=sys.stderr)
        return 1
    return 0


# ------------------------------------------------------------------------------------------- any RGB-D input
def parse_frames(text: str, n: int, name: str = "--frames") -> list[int]:
    """``'all'`` | ``'A:B[:STEP]'`` (half-open, like Python) | ``'i,j,k'`` -> sorted frame indices in ``[0, n)``."""
    t = text.strip().lower()
    try:
        if t == "all":
            idx = list(range(n))
        elif ":" in t:
            parts = [int(v) if v else None for v in t.split(":")]
            if len(parts) > 3:
                raise ValueError
            idx = list(range(n))[slice(*parts)]
        else:
            idx = [int(v) for v in t.split(",")]
    except ValueError:
        raise ValueError(f"{name}: expected 'all', 'A:B[:STEP]' or 'i,j,k', got {text!r}") from None
    bad = [i for i in idx if not 0 <= i < n]
    if bad or not idx:
        raise ValueError(f"{name}: expected frame indices in [0, {n}), got {text!r}")
    return sorted(set(idx))


def _folder_length(path, args) -> int | None:
    """Frames of a multi-frame input (synthetic or TUM folder, ROS bag), None for a single frame."""
    from pathlib import Path

    from floorjax.io import is_bag

    if path is None:
        return None
    p = Path(path)
    if is_bag(p):
        from floorjax.cli._common import flag_error
        from floorjax.io import load_bag_rgbd

        try:
            return len(load_bag_rgbd(p, rgb_topic=args.rgb_topic, depth_topic=args.depth_topic,
                                     info_topic=args.info_topic))
        except ValueError as e:
            raise flag_error(e) from None
    if p.is_dir() and (p / "meta.json").is_file():
        from floorjax.io.synth_folder import read_sequence

        return len(read_sequence(p))
    if p.is_dir() and (p / "rgb.txt").is_file():
        from floorjax.io.tum_rgbd import load_tum_sequence

        return len(load_tum_sequence(p))
    return None


def _load_all(args):
    """``[(label, RGBDFrame | PointCloud, source)]`` for every input and frame."""
    import argparse

    from floorjax.cli._common import load_rgbd_args

    items = [(p, _folder_length(p, args)) for p in args.inputs] or [(None, None)]
    if args.frames is not None and all(n is None for _, n in items):
        raise ValueError("--frames: only for multi-frame inputs (TUM rgb.txt or synthetic meta.json folders, ROS bags)")
    out = []
    for path, n in items:
        frames = parse_frames(args.frames, n) if (n is not None and args.frames is not None) else [0]
        for i in frames:
            ns = argparse.Namespace(**{**vars(args), "frame": i})
            data, source = load_rgbd_args(path, ns, allow_unorganized=True)
            label = path if path is not None else args.depth
            out.append((f"{label}" + (f"#{i}" if n is not None else ""), data, source))
    return out


def _plane_dict(plane) -> dict:
    from floorjax.calibrate import from_floor_plane

    d = from_floor_plane(plane).to_dict()
    return {k: round(d[k], 6) for k in ("height_m", "pitch_deg", "roll_deg")}


def _board_routes(loaded, board: str, square):
    """Both chessboard routes on the first frame where the board is detected (host side)."""
    import numpy as np

    from floorjax.cli._common import parse_size
    from floorjax.localize import floorcal

    cols, rows = parse_size(board, "--board")
    if cols < 3 or rows < 3:
        raise ValueError(f"--board: expected at least 3x3 squares, got {board!r}")
    if square is not None and not square > 0:
        raise ValueError(f"--square: expected a positive size in metres, got {square}")
    pattern = (cols - 1, rows - 1)
    for label, fr, _ in loaded:
        if not hasattr(fr, "rgb"):
            continue
        rgb, depth = np.asarray(fr.rgb), np.asarray(fr.depth, np.float32)
        uv, found = floorcal.detect_corners(rgb, pattern)
        if not found:
            continue
        out = {"found": True, "input": label, "corners": int(uv.shape[0]), "depth": None, "pnp": None}
        cal = floorcal.calibrate_floor(rgb, depth, fr.intrinsics, pattern, method="depth")
        ok = cal.status == floorcal.STATUS_OK
        out["depth"] = {**_plane_dict(cal.frame.plane), "rms_m": float(cal.rms_m),
                        "corners_with_depth": int(np.sum(cal.corners_valid)), "ok": bool(ok),
                        "status": floorcal.STATUS.to_json(cal.status)}
        if square is not None:
            cal = floorcal.calibrate_floor(rgb, None, fr.intrinsics, pattern, square_m=square, method="pnp")
            out["pnp"] = {**_plane_dict(cal.frame.plane), "reprojection_rms_px": float(cal.reprojection_rms_px),
                          "ok": bool(cal.status == floorcal.STATUS_OK), "status": floorcal.STATUS.to_json(cal.status)}
        return out
    return {"found": False, "input": None, "corners": 0, "depth": None, "pnp": None}


def _run_frames(args) -> int:
    import sys

    import jax

    from floorjax.calibrate import rgbd as CR
    from floorjax.cli._common import emit_json
    from floorjax.core.geometry import PointCloud

    if args.stride < 1:
        raise ValueError(f"--stride: expected >= 1, got {args.stride}")
    if args.cost != "plane" or args.init is not None:
        raise ValueError("--cost map / --init: only for a synthetic folder's sequence solve (--pipeline sequence)")
    if args.square is not None and args.board is None:
        raise ValueError("--square: give --board COLSxROWS too")
    loaded = _load_all(args)
    cfg = CR.FloorConfig(stride=args.stride)
    clouds = [x for x in loaded if isinstance(x[1], PointCloud)]
    key = jax.random.key(args.seed)
    if clouds:
        if len(loaded) != 1:
            raise ValueError("INPUT: an unorganized .pcd cloud can only be calibrated on its own")
        from floorjax.depth.planes import detect_cloud_planes

        cloud = clouds[0][1]
        det = detect_cloud_planes(key, cloud)
        ok = int(det.result.classes.floor_index) >= 0
        cal, fp = CR.calibrate_cloud(cloud.xyz, cloud.valid, det.result.classes.floor, ok, cfg)
    else:
        cal, fp = CR.calibrate_frames(key, [x[1] for x in loaded], cfg)
    report = CR.summary(cal)
    report.update({"yaw_deg": 0.0, "x_m": 0.0, "y_m": 0.0})
    per = []
    for i, (label, _, source) in enumerate(loaded):
        p = jax.tree_util.tree_map(lambda a: a[i], cal.per_frame.params).to_dict()
        per.append({"input": label, "source": source, "floor_found": bool(fp.plane_ok[i]),
                    "floor_points": int(cal.per_frame_points[i]),
                    **{k: round(p[k], 6) for k in ("height_m", "pitch_deg", "roll_deg")}})
    report["frames"] = per
    if args.board is not None:
        report["board"] = _board_routes(loaded, args.board, args.square)
    if args.json:
        emit_json({k: report[k] for k in JSON_KEYS + FRAME_KEYS + ("frames",) + (("board",) if args.board else ())})
    else:
        print(f"{len(loaded)} frame(s), {report['floor_points']} floor points, median range "
              f"{report['floor_median_range_m']:.2f} m")
        print(f"  height {report['height_m']:.4f} +- {report['height_std_m']:.4f} m  pitch {report['pitch_deg']:.3f} "
              f"+- {report['pitch_std_deg']:.3f} deg  roll {report['roll_deg']:.3f} +- {report['roll_std_deg']:.3f} deg")
        print(f"  cost {report['cost']:.3e}  iterations {report['iterations']}  converged {report['converged']}  "
              f"status {CR.STATUS.describe(cal.status)}")
        for f in per:
            print(f"  {f['input']}: floor {'found' if f['floor_found'] else 'NOT found'}, {f['floor_points']} points, "
                  f"height {f['height_m']:.4f} m pitch {f['pitch_deg']:.3f} roll {f['roll_deg']:.3f}")
        b = report.get("board")
        if b is not None:
            if not b["found"]:
                print("  board: not detected in any frame")
            for route in ("depth", "pnp"):
                r = b.get(route) if b else None
                if r:
                    print(f"  board ({route}, {b['input']}): height {r['height_m']:.4f} m pitch {r['pitch_deg']:.3f} "
                          f"roll {r['roll_deg']:.3f}  {'ok' if r['ok'] else r['status']}")
    if int(cal.status):
        print(f"floorjax calibrate: warning: {CR.STATUS.describe(cal.status)}", file=sys.stderr)
    return 0 if report["converged"] else 1
