"""``floorjax planes INPUT ...``: voxel grid, RANSAC multi-plane segmentation, floor / ceiling / wall labels.

INPUT is a ``.pcd`` file (organized or not), a PCL tiff pair (either ``*_rgb.tiff`` or ``*_depth.tiff``), a
floorjax synthetic sequence folder (``meta.json``) or a TUM RGB-D folder (``rgb.txt``; frame ``--frame``), or
none with ``--rgb FILE --depth FILE --intrinsics fx,fy,cx,cy [--depth-scale 0.001]``.

Pipeline (seed 001 sections 2.1-2.2): voxel grid (``--voxel`` metres, 0 = off, Open3D's grid), up to
``--max-planes`` planes by RANSAC with ``--hypotheses`` samples and threshold ``--distance`` (range-aware for
depth-sensor noise unless ``--fixed-threshold``), classification relative to ``--gravity``/``--pitch`` or to the
gravity estimated from the planes; with a voxel grid each plane is then refined by least squares on its
full-resolution points. ``--json`` prints ``{"points": n_valid, "voxels": n, "planes": [{"label",
"coefficients": [a, b, c, d], "inliers"}]}``, unit normals towards the camera (d >= 0), largest first.
"""

from __future__ import annotations

import functools

import numpy as np

NAME = "planes"
HELP = "Segment the planes of a depth frame / cloud and label floor, ceiling and walls (JSON with --json)."


def add_arguments(p) -> None:
    p.add_argument("input", nargs="?", default=None,
                   help=".pcd file, PCL *_rgb.tiff / *_depth.tiff, synthetic (meta.json) or TUM folder")
    p.add_argument("--rgb", default=None, help="colour image (with --depth and --intrinsics)")
    p.add_argument("--depth", default=None, help="16-bit depth image (with --rgb and --intrinsics)")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels")
    p.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001)")
    p.add_argument("--frame", type=int, default=0, help="frame index in a synthetic / TUM folder (default 0)")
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


@functools.lru_cache(maxsize=None)
def _jitted():
    """Module-level jitted stages, so repeated calls (tests, several inputs) reuse compilations."""
    import jax

    from floorjax.depth import planes as P
    from floorjax.depth import ransac as R
    from floorjax.depth import voxel as V

    def refine_all(planes, cloud, rcfg):
        # each plane: 10 rounds of TLS on the full-resolution points within its threshold (a fixed point; the
        # voxel centroids weight the far, noisy floor more than the pixels do)
        def one(n, d):
            out = R.refine_plane(P.Plane(n, d), cloud, rcfg, iterations=10)
            return out.normal, out.offset

        return jax.vmap(one)(planes.normal, planes.offset)

    return jax.jit(V.voxel_down_sample), jax.jit(P.find_floor), jax.jit(refine_all)


def run_planes(cloud, *, voxel=0.03, distance=0.02, hypotheses=1000, max_planes=6, min_inliers=100, up=None,
               range_aware=True, seed=0, capacity=None):
    """The whole command as a function: returns ``(JSON-ready dict, extra)`` with extra ``floor_index``, ``up``,
    ``up_source`` and the classified :class:`~floorjax.depth.planes.FloorResult` as ``result``.

    ``capacity`` (static): the voxel cloud is cut to this many rows (default ``num_voxels`` rounded up to a
    multiple of 4096); a fixed value lets several inputs share one compilation.
    """
    import jax
    import jax.numpy as jnp

    from floorjax.depth import planes as P
    from floorjax.depth import ransac as R
    from floorjax.depth import voxel as V

    for name, v, lo in (("--voxel", voxel, 0.0), ("--distance", distance, 1e-9)):
        if not (np.isfinite(v) and v >= lo):
            raise ValueError(f"{name}: expected a finite number >= {lo}, got {v}")
    for name, v in (("--hypotheses", hypotheses), ("--max-planes", max_planes)):
        if v < 1:
            raise ValueError(f"{name}: expected a positive integer, got {v}")
    if min_inliers < 3:
        raise ValueError(f"--min-inliers: expected an integer >= 3, got {min_inliers}")
    rcfg = R.RansacConfig(distance=distance, num_hypotheses=hypotheses, range_aware=range_aware)
    seg = P.SegmentConfig(rcfg, max_planes=max_planes, min_inliers=min_inliers)
    cls = P.ClassifyConfig()
    n_valid = int(np.asarray(R.usable_points(cloud)).sum())
    work = cloud
    grid = None
    vox_fn, floor_fn, refine_fn = _jitted()
    if voxel > 0:
        grid = vox_fn(cloud, V.VoxelConfig(voxel))
        n_vox = int(grid.num_voxels)
        cap = capacity if capacity is not None else V.round_capacity(n_vox)
        if n_vox > cap:
            raise ValueError(f"capacity: {n_vox} voxels do not fit in {cap}")
        work = V.shrink(grid.cloud, min(cap, grid.cloud.capacity))
    else:
        n_vox = n_valid
    res = floor_fn(jax.random.key(seed), work, seg, cls, up=up)
    ps, cl = res
    planes = ps.planes
    if grid is not None:  # refine each plane on its full-resolution points
        nn, dd = refine_fn(planes, cloud, rcfg)
        valid = ps.valid
        planes = P.Plane(jnp.where(valid[:, None], nn, planes.normal), jnp.where(valid, dd, planes.offset))
        ps = ps._replace(planes=planes)
        fi = jnp.maximum(cl.floor_index, 0)
        has = cl.floor_index >= 0
        cl = cl._replace(floor=P.Plane(jnp.where(has, planes.normal[fi], 0.0), jnp.where(has, planes.offset[fi], 0.0)))
    out = {"points": n_valid, "voxels": n_vox, "planes": P.describe(ps, cl)}
    return out, {"floor_index": int(cl.floor_index), "up": [float(v) for v in np.asarray(cl.up)],
                 "up_source": int(cl.up_source), "result": P.FloorResult(ps, cl)}


def run(args) -> int:
    from floorjax.cli._common import emit_json

    cloud, source = load_input(args)
    up = _prior(args)
    out, extra = run_planes(cloud, voxel=args.voxel, distance=args.distance, hypotheses=args.hypotheses,
                            max_planes=args.max_planes, min_inliers=args.min_inliers, up=up,
                            range_aware=not args.fixed_threshold, seed=args.seed)
    if args.json:
        emit_json(out)
        return 0
    src = {0: "estimated from the floor", 1: "given", 2: "image up (no floor found)"}[extra["up_source"]]
    print(f"{source}: {out['points']} valid points, {out['voxels']} voxels; up = "
          f"({', '.join(f'{v:+.3f}' for v in extra['up'])}) {src}")
    print(f"{'label':8s} {'a':>8s} {'b':>8s} {'c':>8s} {'d':>8s} {'inliers':>8s}")
    for pl in out["planes"]:
        a, b, c, d = pl["coefficients"]
        print(f"{pl['label']:8s} {a:8.4f} {b:8.4f} {c:8.4f} {d:8.4f} {pl['inliers']:8d}")
    if extra["floor_index"] < 0:
        print("no floor found")
    return 0
