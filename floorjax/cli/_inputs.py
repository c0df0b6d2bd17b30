"""RGB-D inputs shared by the commands that take one frame (``planes``, ``segment``, ``sweep``): INPUT is a .pcd
file, a PCL ``*_rgb.tiff`` / ``*_depth.tiff`` pair, a synthetic (``meta.json``) or TUM (``rgb.txt``) folder, or
``--rgb FILE --depth FILE --intrinsics fx,fy,cx,cy [--depth-scale]``. Host side; ValueError on bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _check_frame(i, n, path):
    if not 0 <= i < n:
        raise ValueError(f"--frame: expected 0 <= frame < {n} for {path}, got {i}")


def load_input(input_path, args, *, allow_unorganized: bool = False):
    """``(RGBDFrame, source)``, or ``(PointCloud, "pcd")`` for an unorganized .pcd when ``allow_unorganized``."""
    from floorjax.camera import Intrinsics, frame_from_numpy
    from floorjax.cli._common import parse_floats
    from floorjax.io import load_pcd, load_pcd_cloud, load_pcd_frame, load_pcl_frame, load_tum_sequence
    from floorjax.io._images import raw_depth_to_metres, read_depth16, read_rgb8

    if input_path is None:
        if not (args.rgb and args.depth and args.intrinsics):
            raise ValueError("input: give INPUT, or all of --rgb FILE --depth FILE --intrinsics fx,fy,cx,cy")
        vals = parse_floats(args.intrinsics, 4, "--intrinsics")
        if not all(np.isfinite(v) for v in vals) or vals[0] <= 0 or vals[1] <= 0:
            raise ValueError(f"--intrinsics: expected finite fx,fy > 0 and cx,cy, got {args.intrinsics!r}")
        if not args.depth_scale > 0:
            raise ValueError(f"--depth-scale: expected a positive number, got {args.depth_scale}")
        rgb = read_rgb8(args.rgb)
        raw = read_depth16(args.depth)
        if rgb.shape[:2] != raw.shape:
            raise ValueError(f"{args.depth}: depth size {raw.shape[::-1]} differs from colour {rgb.shape[1::-1]}")
        h, w = raw.shape
        return frame_from_numpy(rgb, raw_depth_to_metres(raw, args.depth_scale), Intrinsics(*vals, w, h)), "rgbd"
    path = Path(input_path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "meta.json").is_file():
            from floorjax.synth.folder import read_sequence

            seq = read_sequence(path)
            _check_frame(args.frame, len(seq), path)
            return seq.frame(args.frame), "synthetic"
        if (path / "rgb.txt").is_file():
            seq = load_tum_sequence(path)
            _check_frame(args.frame, len(seq), path)
            return seq.frame(args.frame), "tum"
        raise ValueError(f"{path}: a folder must hold meta.json (synthetic) or rgb.txt (TUM RGB-D)")
    if path.name.lower().endswith(".pcd"):
        if load_pcd(path).organized:
            return load_pcd_frame(path), "pcd-organized"
        if allow_unorganized:
            return load_pcd_cloud(path), "pcd"
        raise ValueError(f"{path}: this command needs an organized (image-shaped) cloud")
    for tag in ("_rgb.", "_depth."):
        if tag in path.name and path.suffix.lower() in (".tif", ".tiff"):
            stem, ext = path.name.split(tag, 1)
            return load_pcl_frame(path.with_name(f"{stem}_rgb.{ext}"), path.with_name(f"{stem}_depth.{ext}")), "pcl-tiff"
    raise ValueError(f"{path}: expected a .pcd file, a PCL *_rgb.tiff / *_depth.tiff, or a folder")
