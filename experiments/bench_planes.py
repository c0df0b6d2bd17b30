"""floorjax voxel grid and RANSAC against Open3D on the real Kinect clouds (five_people, office1).

Same input, same process: Open3D's ``voxel_down_sample(0.03)`` vs ``floorjax.depth.voxel.voxel_down_sample`` (Open3D's
grid), and Open3D's ``segment_plane(distance, 3, iterations, probability=1.0)`` (probability 1 disables its early
exit, so both run exactly ``iterations`` hypotheses) vs ``floorjax.depth.ransac.fit_plane`` with the same threshold and
number of hypotheses (fixed threshold, MSAC selection), on the voxelized clouds (3 cm; floorjax's voxel cloud cut to
``num_voxels`` rounded up to 4096 rows) and on the full clouds. Ratios are peer_s / floorjax_s (> 1: floorjax
faster). Without Open3D (``pip install open3d``; it needs the system library libusb-1.0) the peer is a numpy
transcription of the same RANSAC (chunked distance matrix) and the voxel peer ``np.unique``.

    .venv/bin/python experiments/bench_planes.py [--json] [--iterations 1000] [--distance 0.02] [--repeat 5]
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import Row, parser, report, timeit  # noqa: E402

from floorjax.depth import ransac as R  # noqa: E402
from floorjax.depth import voxel as V  # noqa: E402
from floorjax.io import load_pcd_cloud  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "pcl"


def numpy_voxel(p, leaf):
    k = np.floor((p - (p.min(0) - leaf / 2)) / leaf).astype(np.int64)
    _, inv, cnt = np.unique(k, axis=0, return_inverse=True, return_counts=True)
    cen = np.zeros((len(cnt), 3))
    np.add.at(cen, inv.ravel(), p)
    return cen / cnt[:, None]


def numpy_ransac(p, distance, iterations, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.integers(0, len(p), size=(iterations, 3))
    a, b, c = p[s[:, 0]], p[s[:, 1]], p[s[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    d = -np.sum(n * a, 1)
    best = (-1, None)
    for i in range(0, iterations, 64):
        cnt = (np.abs(p @ n[i:i + 64].T + d[i:i + 64]) <= distance).sum(0)
        j = int(cnt.argmax())
        if cnt[j] > best[0]:
            best = (int(cnt[j]), np.r_[n[i + j], d[i + j]])
    return best


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--distance", type=float, default=0.02)
    ap.add_argument("--leaf", type=float, default=0.03)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--data", default=str(DATA))
    args = ap.parse_args(argv)
    try:
        import open3d as o3d

        peer = f"open3d {o3d.__version__}"
    except Exception:  # noqa: BLE001 - missing package or missing libusb
        o3d = None
        peer = "numpy"
    vox = jax.jit(V.voxel_down_sample)
    fit = jax.jit(R.fit_plane)
    vcfg = V.VoxelConfig(args.leaf)
    rcfg = R.RansacConfig(distance=args.distance, num_hypotheses=args.iterations)
    rows = []
    for name in ("five_people", "office1"):
        cloud = load_pcd_cloud(Path(args.data) / f"{name}.pcd")
        pts = cloud.to_numpy().astype(np.float64)
        grid = vox(cloud, vcfg)
        nv = int(grid.num_voxels)
        small = V.shrink(grid.cloud, V.round_capacity(nv))
        t_fj = timeit(vox, cloud, vcfg, repeat=args.repeat)
        if o3d is not None:
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            down = pc.voxel_down_sample(args.leaf)
            t_peer = timeit(lambda: pc.voxel_down_sample(args.leaf), repeat=args.repeat)
            n_peer = len(down.points)
        else:
            t_peer = timeit(lambda: numpy_voxel(pts, args.leaf), repeat=args.repeat)
            n_peer = len(numpy_voxel(pts, args.leaf))
            down = None
        rows.append(Row(f"voxel {name} {args.leaf * 100:g} cm", t_fj, peer, t_peer,
                        {"points": len(pts), "voxels_floorjax": nv, "voxels_peer": n_peer}))
        key = jax.random.key(0)
        for label, c_fj, p_np, o3d_cloud in (
            ("voxelized", small, np.asarray(small.xyz)[np.asarray(small.valid)].astype(np.float64), down),
            ("full", cloud, pts, None if o3d is None else pc),
        ):
            t_fj = timeit(fit, key, c_fj, rcfg, repeat=args.repeat if label == "voxelized" else 3)
            res = fit(key, c_fj, rcfg)
            if o3d is not None:
                rep = args.repeat if label == "voxelized" else 1
                t_peer = timeit(lambda: o3d_cloud.segment_plane(args.distance, 3, args.iterations, probability=1.0),
                                repeat=rep, warmup=0 if label == "full" else 1)
                model, inl = o3d_cloud.segment_plane(args.distance, 3, args.iterations, probability=1.0)
                peer_inliers = len(inl)
            else:
                t_peer = timeit(lambda: numpy_ransac(p_np, args.distance, args.iterations), repeat=1, warmup=0)
                peer_inliers = numpy_ransac(p_np, args.distance, args.iterations)[0]
            rows.append(Row(f"ransac {name} {label} ({len(p_np)} pts, {args.iterations} hyp)", t_fj, peer, t_peer,
                            {"inliers_floorjax": int(res.num_inliers), "inliers_peer": int(peer_inliers),
                             "capacity_floorjax": c_fj.capacity}))
    report(rows, as_json=args.json, extra={"distance_m": args.distance, "iterations": args.iterations})
    return 0


if __name__ == "__main__":
    sys.exit(main())
