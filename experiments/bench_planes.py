"""floorjax voxel grid and RANSAC against Open3D on the real Kinect clouds (five_people, office1).

Same input, same process, both sides timed alike (``_bench.timeit``: one warm-up call, then the median of
``--repeat`` calls, wall and CPU time; the voxel rows use ``_bench.timeit_pair``: ``--repeat-voxel`` rounds of one
floorjax call then one Open3D call, interleaved, so a drift of the machine or of the peer's state moves both
medians, not their ratio; the target is the CPU-time ratio):

* voxel grid, 3 cm: Open3D's ``voxel_down_sample`` on the valid points *with their colours* (floorjax averages
  colours too) vs ``floorjax.depth.voxel.voxel_down_sample`` (Open3D's grid) on (a) the organized cloud as loaded
  (640x480 rows, invalid rows masked: what a user passes), (b) the valid points only (the same rows Open3D
  gets) and (c) the organized cloud with the output capacity bounded by ``n / 4`` rows rounded up to 4096
  (``VoxelConfig(capacity=...)``: what a user who knows the clouds have >= 4 points per voxel on average can set;
  the output then has that many rows instead of ``n``; an overflow fails the run; not in ``--smoke``). Outputs
  compared on every row (that row's own floorjax output): the voxel sets (``voxels_one_side_only``:
  voxels present on one side only, must be 0), per-voxel point counts where Open3D gives them
  (``voxel_down_sample_and_trace``, not timed) and, matched voxel by voxel, the largest centroid and colour
  differences (must be below 1e-5: float32 tolerance); a mismatch fails the run. ``packed`` says floorjax took its
  fast path (packed int32 voxel keys). ``backend`` says which implementation ran (``floorjax.depth.voxel.backend``:
  ``"native"``, the C++ XLA FFI kernel, or ``"xla"``, the pure-XLA path; the reason is in ``voxel_backend_reason``);
  where the default is native, each voxel row is repeated for the pure-XLA path (``VoxelConfig(backend="xla")``,
  row name ending ``, xla path)``), timed against its own interleaved Open3D calls.
* RANSAC: Open3D's ``segment_plane(distance, 3, iterations, probability=1.0)`` (probability 1 disables its early
  exit, so both run exactly ``iterations`` hypotheses) vs ``floorjax.depth.ransac.fit_plane`` with the same
  threshold and number of hypotheses (fixed threshold, MSAC selection), on the voxelized clouds (floorjax's voxel
  cloud cut to ``num_voxels`` rounded up to 4096 rows; Open3D's own voxel cloud) and on the full clouds.

Ratios: peer / floorjax (> 1: floorjax faster). Without Open3D (``pip install open3d``, the ``bench`` extra; it needs
the system library libusb-1.0) the peer rows say so and are skipped: there is no substitute peer.

    .venv/bin/python experiments/bench_planes.py [--json] [--iterations 1000] [--distance 0.02] [--repeat 5]
        [--repeat-voxel 25]
    .venv/bin/python experiments/bench_planes.py --smoke   # five_people only, 100 hypotheses, one timed call

``--smoke`` writes ``results/bench_planes_smoke.json`` (never the real figure) and fails when floorjax's RANSAC
finds no inliers, its voxel grid no voxels, or (with Open3D) the voxel outputs disagree.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import Row, parser, report, start_row, timeit, timeit_pair

from floorjax.depth import ransac as R
from floorjax.depth import voxel as V
from floorjax.io import load_pcd_cloud

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "pcl"


def import_open3d():
    """``(open3d module, peer name)`` or ``(None, why)``."""
    try:
        import open3d as o3d

        return o3d, f"open3d {o3d.__version__}"
    except Exception as e:  # noqa: BLE001 - missing package or missing libusb
        return None, f"open3d unavailable ({type(e).__name__}: {e}); peer skipped"


def compare_voxels(grid, down, counts_peer, pts, leaf):
    """floorjax's voxel output against Open3D's, matched by grid index (a centroid lies in its voxel): voxels on one
    side only, voxels whose point counts differ (None without Open3D's counts), the largest centroid and colour
    differences (m, colour units)."""
    vmin = pts.min(0) - leaf * 0.5
    nv = int(grid.num_voxels)

    def keyed(c):
        return [tuple(r) for r in np.floor((np.asarray(c, np.float64) - vmin) / leaf).astype(np.int64)]

    a = {k: i for i, k in enumerate(keyed(np.asarray(grid.cloud.xyz)[:nv]))}
    b = {k: i for i, k in enumerate(keyed(down.points))}
    common = sorted(a.keys() & b.keys())
    ia = np.array([a[k] for k in common], int)
    ib = np.array([b[k] for k in common], int)
    fj_xyz, fj_rgb, fj_cnt = (np.asarray(x)[:nv] for x in (grid.cloud.xyz, grid.cloud.rgb, grid.counts))
    xyz_d = np.abs(fj_xyz[ia].astype(np.float64) - np.asarray(down.points)[ib]).max(initial=0.0)
    rgb_d = np.abs(fj_rgb[ia].astype(np.float64) - np.asarray(down.colors)[ib]).max(initial=0.0)
    count_mismatch = None if counts_peer is None else int((fj_cnt[ia] != counts_peer[ib]).sum())
    return {"voxels_one_side_only": len(a.keys() ^ b.keys()), "voxel_count_mismatches": count_mismatch,
            "max_centroid_diff_m": float(xyz_d), "max_colour_diff": float(rgb_d)}


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--distance", type=float, default=0.02)
    ap.add_argument("--leaf", type=float, default=0.03)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--repeat-full", type=int, default=3, help="timed calls of the full-cloud RANSAC (both sides)")
    ap.add_argument("--repeat-voxel", type=int, default=25,
                    help="timed calls of each voxel-grid row (both sides; ~20 ms each: more calls steady the median "
                         "on this shared machine)")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--smoke", action="store_true",
                    help="smallest setting: five_people only, 100 hypotheses, one timed call per row "
                         "(writes results/bench_planes_smoke.json)")
    args = ap.parse_args(argv)
    names = ("five_people", "office1")
    if args.smoke:
        names, args.iterations, args.repeat, args.repeat_full, args.repeat_voxel = ("five_people",), 100, 1, 1, 1
    o3d, peer = import_open3d()
    if o3d is None:
        print(peer, file=sys.stderr)
    vox = jax.jit(V.voxel_down_sample)
    backend, backend_reason = V.backend()
    fit = jax.jit(R.fit_plane)
    vcfg = V.VoxelConfig(args.leaf)
    rcfg = R.RansacConfig(distance=args.distance, num_hypotheses=args.iterations)
    rows, failed = [], []
    for name in names:
        path = Path(args.data) / f"{name}.pcd"
        cloud = load_pcd_cloud(path)
        pts = cloud.to_numpy().astype(np.float64)
        cols = np.asarray(cloud.rgb)[np.asarray(cloud.valid)].astype(np.float64)
        compact = load_pcd_cloud(path, capacity=len(pts))  # the valid points only, the rows Open3D gets
        grid = vox(cloud, vcfg)
        nv = int(grid.num_voxels)
        small = V.shrink(grid.cloud, V.round_capacity(nv))
        pc = down = counts_peer = None
        if o3d is not None:
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            pc.colors = o3d.utility.Vector3dVector(cols)
            down = pc.voxel_down_sample(args.leaf)
            # per-voxel point counts (not timed): the traced variant, given voxel_down_sample's grid corner
            half = args.leaf * 0.5
            traced, _, members = pc.voxel_down_sample_and_trace(args.leaf, pc.get_min_bound() - half,
                                                                pc.get_max_bound() + half)
            if len(traced.points) == len(down.points) and np.allclose(traced.points, down.points):
                counts_peer = np.array([len(m) for m in members])
        variants = [("organized", cloud, vcfg), ("valid points", compact, vcfg)]
        if not args.smoke:  # the output capacity bounded by n / 4 rows (an overflow fails the run)
            bound = V.round_capacity(cloud.capacity // 4)
            variants.append((f"organized, capacity {bound}", cloud, V.VoxelConfig(args.leaf, capacity=bound)))
        if backend == "native":  # each row again on the pure-XLA path (--smoke: the organized cloud only)
            variants += [(f"{label}, xla path", c_in, V.VoxelConfig(args.leaf, capacity=cfg_in.capacity, backend="xla"))
                         for label, c_in, cfg_in in variants[: 1 if args.smoke else None]]
        for label, c_in, cfg_in in variants:
            start_row()
            if o3d is not None:
                t_fj, t_peer = timeit_pair(vox, lambda pc=pc: pc.voxel_down_sample(args.leaf), args_a=(c_in, cfg_in),
                                           repeat=args.repeat_voxel)
            else:
                t_fj, t_peer = timeit(vox, c_in, cfg_in, repeat=args.repeat_voxel), None
            g = vox(c_in, cfg_in)
            extra = {"points": len(pts), "rows_floorjax": c_in.capacity, "voxels_floorjax": int(g.num_voxels),
                     "capacity_floorjax": g.cloud.capacity, "packed": bool(g.packed),
                     "backend": "xla" if cfg_in.backend == "xla" else backend}
            if int(g.num_voxels) <= 0:
                failed.append(f"voxel {name} ({label}): no voxels")
            if bool(g.overflow):
                failed.append(f"voxel {name} ({label}): more voxels than the capacity {g.cloud.capacity}")
            if o3d is not None:
                agree = compare_voxels(g, down, counts_peer, pts, args.leaf)
                extra.update(voxels_peer=len(down.points), **agree)
                if (agree["voxels_one_side_only"] or agree["voxel_count_mismatches"]
                        or max(agree["max_centroid_diff_m"], agree["max_colour_diff"]) > 1e-5):
                    failed.append(f"voxel {name} ({label}): outputs differ from Open3D's ({agree})")
            rows.append(Row(f"voxel {name} {args.leaf * 100:g} cm ({label})", t_fj, peer, t_peer, extra))
        key = jax.random.key(0)
        for label, c_fj, o3d_cloud, n_pts, rep in (
            ("voxelized", small, down, nv, args.repeat),
            ("full", cloud, pc, len(pts), args.repeat_full),
        ):
            start_row()
            t_fj = timeit(fit, key, c_fj, rcfg, repeat=rep)
            res = fit(key, c_fj, rcfg)
            extra = {"inliers_floorjax": int(res.num_inliers), "capacity_floorjax": c_fj.capacity}
            if int(res.num_inliers) <= 0:
                failed.append(f"ransac {name} {label}: no inliers")
            t_peer = None
            if o3d is not None:
                t_peer = timeit(lambda c=o3d_cloud: c.segment_plane(args.distance, 3, args.iterations,
                                                                    probability=1.0), repeat=rep)
                _, inl = o3d_cloud.segment_plane(args.distance, 3, args.iterations, probability=1.0)
                extra.update(inliers_peer=len(inl), points_peer=len(o3d_cloud.points))
            rows.append(Row(f"ransac {name} {label} ({n_pts} pts, {args.iterations} hyp)", t_fj, peer, t_peer,
                            extra))
    report(rows, as_json=args.json, extra={"distance_m": args.distance, "iterations": args.iterations,
                                           "leaf_m": args.leaf, "peer": peer, "smoke": args.smoke,
                                           "voxel_backend": backend, "voxel_backend_reason": backend_reason},
           name="bench_planes_smoke" if args.smoke else None)
    for f in failed:
        print("FAILED:", f, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
