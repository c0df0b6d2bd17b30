"""``floorjax planes INPUT ...``: voxel grid, RANSAC multi-plane segmentation, floor / ceiling / wall labels.

INPUT is a ``.pcd`` file (organized or not), a PCL tiff pair (either ``*_rgb.tiff`` or ``*_depth.tiff``), a
floorjax synthetic sequence folder (``meta.json``), a TUM RGB-D folder (``rgb.txt``) or a ROS 1 / ROS 2 bag
(``--rgb-topic --depth-topic --info-topic``, default the bag's topics of those types) -- frame ``--frame`` of a
folder or bag -- or none with ``--rgb FILE --depth FILE --intrinsics fx,fy,cx,cy [--depth-scale 0.001]``.

Pipeline (seed 001 sections 2.1-2.2): voxel grid (``--voxel`` metres, 0 = off, Open3D's grid), up to
``--max-planes`` planes by RANSAC with ``--hypotheses`` samples and threshold ``--distance`` (range-aware for
depth-sensor noise unless ``--fixed-threshold``), classification relative to ``--gravity``/``--pitch`` or to the
gravity estimated from the planes; with a voxel grid each plane is then refined by least squares on its
full-resolution points: :func:`floorjax.depth.planes.detect_cloud_planes`. ``--json`` prints ``{"points":
n_valid, "voxels": n, "planes": [{"label", "coefficients": [a, b, c, d], "inliers"}]}``, unit normals towards the
camera (d >= 0), largest first.
"""

from __future__ import annotations

import numpy as np

from floorjax.cli._common import add_bag_arguments

NAME = "planes"
HELP = "Segment the planes of a depth frame / cloud and label floor, ceiling and walls (JSON with --json)."


def add_arguments(p) -> None:
    p.add_argument("input", nargs="?", default=None,
                   help=".pcd file, PCL *_rgb.tiff / *_depth.tiff, synthetic (meta.json) or TUM folder, ROS bag")
    p.add_argument("--rgb", default=None, help="colour image (with --depth and --intrinsics)")
    p.add_argument("--depth", default=None, help="16-bit depth image (with --rgb and --intrinsics)")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels")
    p.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001)")
    p.add_argument("--frame", type=int, default=0, help="frame index in a synthetic / TUM folder or a bag (default 0)")
    add_bag_arguments(p)
    p.add_argument("--voxel", type=float, default=0.03, help="voxel leaf in metres, 0 = off (default 0.03)")
    p.add_argument("--distance", type=float, default=0.02, help="RANSAC inlier threshold in metres (default 0.02)")
    p.add_argument("--hypotheses", type=int, default=1000, help="RANSAC minimal samples per plane (default 1000)")
    p.add_argument("--max-planes", type=int, default=6, help="planes extracted at most (default 6)")
    p.add_argument("--min-inliers", type=int, default=100, help="smallest plane, in points (default 100)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--gravity", default=None, help="gravity direction gx,gy,gz in the camera frame (a prior)")
    g.add_argument("--pitch", type=float, default=None, help="camera pitch in degrees, > 0 looks down (a prior)")
    p.add_argument("--fixed-threshold", action="store_true",
                   help="plain |d| <= distance inliers (PCL/Open3D) instead of the range-aware Kinect threshold")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def load_input(args):
    """``(PointCloud, source description)`` from the CLI arguments (host side; ValueError on bad input)."""
    from floorjax.cli._common import load_rgbd_args
    from floorjax.core.geometry import PointCloud

    data, source = load_rgbd_args(args.input, args, allow_unorganized=True)
    return (data if isinstance(data, PointCloud) else data.to_cloud()), source


def _prior(args):
    from floorjax.cli._common import parse_floats
    from floorjax.depth.planes import up_from_gravity, up_from_pitch

    if args.gravity is not None:
        g = np.asarray(parse_floats(args.gravity, 3, "--gravity"), np.float32)
        if not np.all(np.isfinite(g)) or np.linalg.norm(g) == 0:
            raise ValueError(f"--gravity: expected 3 finite numbers gx,gy,gz not all zero, got {args.gravity!r}")
        return up_from_gravity(g)
    if args.pitch is not None:
        if not np.isfinite(args.pitch) or abs(args.pitch) > 90:
            raise ValueError(f"--pitch: expected degrees in [-90, 90], got {args.pitch}")
        return up_from_pitch(args.pitch)
    return None


def _check_args(args) -> None:
    for name, v, lo in (("--voxel", args.voxel, 0.0), ("--distance", args.distance, 1e-9)):
        if not (np.isfinite(v) and v >= lo):
            raise ValueError(f"{name}: expected a finite number >= {lo}, got {v}")
    for name, v in (("--hypotheses", args.hypotheses), ("--max-planes", args.max_planes)):
        if v < 1:
            raise ValueError(f"{name}: expected a positive integer, got {v}")
    if args.min_inliers < 3:
        raise ValueError(f"--min-inliers: expected an integer >= 3, got {args.min_inliers}")


def run(args) -> int:
    import jax

    from floorjax.cli._common import emit_json
    from floorjax.depth import planes as P
    from floorjax.depth import voxel as V

    cloud, source = load_input(args)
    up = _prior(args)
    _check_args(args)
    seg = P.cloud_segment_config(distance=args.distance, num_hypotheses=args.hypotheses, max_planes=args.max_planes,
                                 min_inliers=args.min_inliers, range_aware=not args.fixed_threshold)
    res = P.detect_cloud_planes(jax.random.key(args.seed), cloud, seg, voxel=args.voxel, up=up)
    out = {"points": res.num_points, "voxels": res.num_voxels, "planes": P.describe(*res.result),
           # what the classification fell back on: no floor (NO_FLOOR), up assumed to be the image's (UP_ASSUMED)
           "floor_found": int(res.result.classes.floor_index) >= 0, "status": P.STATUS.to_json(res.status),
           "up": [float(v) for v in res.up], "up_source": P.UP_SOURCE_KEYS[res.up_source]}
    if args.voxel > 0:  # the voxel grid's implementation: "native" (C++ kernel) or "xla" (its fallback, and why)
        backend, why = V.backend()
        out.update(voxel_backend=backend, voxel_backend_reason=None if backend == "native" else why)
    if args.json:
        emit_json(out)
        return 0
    print(f"{source}: {out['points']} valid points, {out['voxels']} voxels; up = "
          f"({', '.join(f'{v:+.3f}' for v in res.up)}) {P.UP_SOURCE_NAMES[res.up_source]}")
    print(f"{'label':8s} {'a':>8s} {'b':>8s} {'c':>8s} {'d':>8s} {'inliers':>8s}")
    for pl in out["planes"]:
        a, b, c, d = pl["coefficients"]
        print(f"{pl['label']:8s} {a:8.4f} {b:8.4f} {c:8.4f} {d:8.4f} {pl['inliers']:8d}")
    if int(res.result.classes.floor_index) < 0:
        print("no floor found")
    if res.status:
        print(P.STATUS.describe(res.status))
    return 0
