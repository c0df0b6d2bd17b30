"""One loader for every single-frame RGB-D input (host side; ValueError / FileNotFoundError on bad input).

``path`` is a ``.pcd`` file (organized; unorganized too with ``allow_unorganized``), a PCL ``*_rgb.tiff`` /
``*_depth.tiff`` pair (either name), a floorjax synthetic folder (``meta.json``), a TUM RGB-D folder
(``rgb.txt``) or a ROS 1 / ROS 2 bag (:mod:`floorjax.io.bags`: ``rgb_topic``, ``depth_topic``, ``info_topic``
default to the bag's topics of those types; ``intrinsics`` replaces its ``CameraInfo``), with ``frame`` indexing
a folder's or a bag's associated frames; or ``path=None`` with ``rgb``, ``depth`` (16-bit image
files), ``intrinsics`` ``(fx, fy, cx, cy)`` in pixels and ``depth_scale`` metres per depth unit.
The command line's ``planes``, ``segment``, ``sweep`` and ``calibrate`` all read their inputs through it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from floorjax.core.camera import Intrinsics, frame_from_numpy
from floorjax.io._images import raw_depth_to_metres, read_depth16, read_rgb8
from floorjax.io.bags import is_bag, load_bag_images, load_bag_rgbd
from floorjax.io.pcd import load_pcd, load_pcd_cloud, load_pcd_frame
from floorjax.io.pcl_tiff import load_pcl_frame
from floorjax.io.tum_rgbd import load_tum_sequence


def _check_frame(i, n, path):
    if not 0 <= i < n:
        raise ValueError(f"frame: expected 0 <= frame < {n} for {path}, got {i}")


def _intrinsics_tuple(intrinsics) -> tuple[float, ...]:
    vals = tuple(float(v) for v in intrinsics)
    if len(vals) != 4 or not all(np.isfinite(v) for v in vals) or vals[0] <= 0 or vals[1] <= 0:
        raise ValueError(f"intrinsics: expected finite fx,fy > 0 and cx,cy, got {intrinsics!r}")
    return vals


def load_rgbd(path=None, *, frame: int = 0, rgb=None, depth=None, intrinsics=None, depth_scale: float = 0.001,
              allow_unorganized: bool = False, rgb_topic: str | None = None, depth_topic: str | None = None,
              info_topic: str | None = None):
    """``(RGBDFrame, source)`` with source one of ``"rgbd"``, ``"synthetic"``, ``"tum"``, ``"bag"``,
    ``"pcd-organized"``, ``"pcl-tiff"``; or ``(PointCloud, "pcd")`` for an unorganized .pcd when ``allow_unorganized``.

    The frame's rgb is uint8 RGB ``(h, w, 3)``, depth float32 metres ``(h, w)`` with NaN for no reading, camera
    frame x right, y down, z forward.
    """
    if path is None:
        if rgb is None or depth is None or intrinsics is None:
            raise ValueError("input: give a path, or all of rgb, depth and intrinsics (fx, fy, cx, cy)")
        vals = _intrinsics_tuple(intrinsics)
        if not depth_scale > 0:
            raise ValueError(f"depth_scale: expected a positive number, got {depth_scale}")
        colour = read_rgb8(rgb)
        raw = read_depth16(depth)
        if colour.shape[:2] != raw.shape:
            raise ValueError(f"{depth}: depth size {raw.shape[::-1]} differs from colour {colour.shape[1::-1]}")
        h, w = raw.shape
        return frame_from_numpy(colour, raw_depth_to_metres(raw, depth_scale), Intrinsics(*vals, w, h)), "rgbd"
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if is_bag(path):
        intr = None
        if intrinsics is not None:  # the images' size is the stream's: read it from the first colour image
            vals = _intrinsics_tuple(intrinsics)
            h, w = load_bag_images(path, rgb_topic).image(0).shape[:2]
            intr = Intrinsics(*vals, w, h)
        seq = load_bag_rgbd(path, rgb_topic=rgb_topic, depth_topic=depth_topic, info_topic=info_topic, intrinsics=intr)
        _check_frame(frame, len(seq), path)
        return seq.frame(frame), "bag"
    if path.is_dir():
        if (path / "meta.json").is_file():
            from floorjax.io.synth_folder import read_sequence

            seq = read_sequence(path)
            _check_frame(frame, len(seq), path)
            return seq.frame(frame), "synthetic"
        if (path / "rgb.txt").is_file():
            seq = load_tum_sequence(path)
            _check_frame(frame, len(seq), path)
            return seq.frame(frame), "tum"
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
