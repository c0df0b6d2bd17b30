"""PCL ``.pcd`` point clouds (ascii, binary, binary_compressed) via ``pypcd4``.

Organized clouds (``HEIGHT > 1``, one point per pixel, NaN = no reading) become :class:`RGBDFrame`s with depth =
z; their pinhole intrinsics are estimated by least squares (``u = fx x/z + cx``, ``v = fy y/z + cy`` over the
valid pixels). PCL packs colour into one 32-bit field ``rgb`` (stored as a float) or ``rgba`` (uint32) as
``0xAARRGGBB``; it is unpacked from the raw bits.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from floorjax.core.camera import Intrinsics, RGBDFrame, frame_from_numpy
from floorjax.core.geometry import PointCloud
from floorjax.io._files import bad_file, require_file


class PcdData(NamedTuple):
    """A PCD file's points (host-side numpy).

    Fields:
      xyz: ``(h, w, 3)`` float32 metres, NaN kept (an unorganized cloud has ``h = 1``).
      rgb: ``(h, w, 3)`` uint8 RGB or None when the file has no ``rgb``/``rgba`` field.
      organized: True when the header's HEIGHT > 1.
    """

    xyz: np.ndarray
    rgb: np.ndarray | None
    organized: bool

    @property
    def valid(self) -> np.ndarray:
        """``(h, w)`` bool: points with three finite coordinates."""
        return np.isfinite(self.xyz).all(axis=-1)


def unpack_pcl_rgb(packed: np.ndarray) -> np.ndarray:
    """``(..., 3)`` uint8 RGB from PCL's packed colour (float32 ``rgb`` or uint32 ``rgba``, ``0xAARRGGBB`` bits)."""
    p = np.asarray(packed)
    if p.dtype == np.float32:
        bits = p.view(np.uint32)
    elif p.dtype.kind in "ui" and p.dtype.itemsize == 4:
        bits = p.view(np.uint32)
    elif p.dtype == np.float64:
        bits = p.astype(np.float32).view(np.uint32)
    else:
        raise ValueError(f"packed: expected a 4-byte float or integer colour field, got {p.dtype}")
    return np.stack([(bits >> 16) & 0xFF, (bits >> 8) & 0xFF, bits & 0xFF], axis=-1).astype(np.uint8)


def load_pcd(path) -> PcdData:
    """Read a PCD file: coordinates (NaN kept), unpacked colour if present, organized or not.

    Raises:
      ValueError naming the file: unreadable or truncated data, no x/y/z fields, WIDTH x HEIGHT != POINTS.
    """
    import pypcd4

    p = require_file(path)
    try:
        pc = pypcd4.PointCloud.from_path(p)
    except Exception as e:  # pypcd4 raises assorted types (RuntimeError, ValueError, lzf errors) on bad data
        raise bad_file(p, f"not a readable PCD file: truncated or corrupt data? ({type(e).__name__}: {e})") from None
    md = pc.metadata
    fields = tuple(md.fields)
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise bad_file(p, f"missing field(s) {', '.join(missing)} (fields are {', '.join(fields)})")
    w, h = int(md.width), int(md.height)
    data = pc.pc_data
    if w * h != data.shape[0] or int(md.points) != data.shape[0]:
        raise bad_file(p, f"WIDTH x HEIGHT = {w}x{h} and POINTS {md.points} disagree with the {data.shape[0]} points read")
    xyz = np.stack([np.asarray(data[f], np.float32) for f in ("x", "y", "z")], axis=-1).reshape(h, w, 3)
    rgb = None
    for name in ("rgb", "rgba"):
        if name in fields:
            rgb = unpack_pcl_rgb(np.ascontiguousarray(data[name])).reshape(h, w, 3)
            break
    return PcdData(xyz, rgb, h > 1)


def estimate_intrinsics(xyz: np.ndarray) -> tuple[Intrinsics, float]:
    """Pinhole intrinsics of an organized cloud by least squares of ``u`` on ``x/z`` and ``v`` on ``y/z``.

    Args:
      xyz: ``(h, w, 3)`` camera-frame points (NaN or z <= 0 = no reading).

    Returns:
      ``(intrinsics, rms)``: the fit and its RMS reprojection residual in pixels.
    """
    xyz = np.asarray(xyz, np.float64)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or xyz.shape[0] < 2:
        raise ValueError(f"xyz: expected an organized (h, w, 3) cloud with h > 1, got shape {xyz.shape}")
    h, w = xyz.shape[:2]
    ok = np.isfinite(xyz).all(axis=-1) & (xyz[..., 2] > 0)
    v, u = np.nonzero(ok)
    if u.size < 10 or np.ptp(u) < 2 or np.ptp(v) < 2:
        raise ValueError(f"xyz: need at least 10 valid points spread over rows and columns, got {u.size}")
    pts = xyz[ok]
    a = pts[:, 0] / pts[:, 2]
    b = pts[:, 1] / pts[:, 2]
    (fx, cx), *_ = np.linalg.lstsq(np.column_stack([a, np.ones_like(a)]), u, rcond=None)
    (fy, cy), *_ = np.linalg.lstsq(np.column_stack([b, np.ones_like(b)]), v, rcond=None)
    rms = float(np.sqrt(np.mean((fx * a + cx - u) ** 2 + (fy * b + cy - v) ** 2)))
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), w, h), rms


def load_pcd_frame(path, intrinsics: Intrinsics | None = None) -> RGBDFrame:
    """An organized PCD cloud as an :class:`RGBDFrame` (depth = z metres, NaN = no reading).

    Args:
      path: the PCD file (must be organized, HEIGHT > 1).
      intrinsics: camera intrinsics; default estimated from the cloud (:func:`estimate_intrinsics`).

    The colour is black where the file has no colour field.
    """
    d = load_pcd(path)
    if not d.organized:
        raise bad_file(path, f"unorganized cloud (HEIGHT 1, {d.xyz.shape[1]} points) has no image layout; use load_pcd_cloud")
    h, w = d.xyz.shape[:2]
    if intrinsics is None:
        try:
            intrinsics, _ = estimate_intrinsics(d.xyz)
        except ValueError as e:
            raise bad_file(path, f"cannot estimate intrinsics: {e}") from None
    elif (intrinsics.width, intrinsics.height) != (w, h):
        raise bad_file(path, f"cloud size {w}x{h} differs from the intrinsics' {intrinsics.width}x{intrinsics.height}")
    z = d.xyz[..., 2]
    depth = np.where(d.valid & (z > 0), z, np.nan).astype(np.float32)
    rgb = d.rgb if d.rgb is not None else np.zeros((h, w, 3), np.uint8)
    return frame_from_numpy(rgb, depth, intrinsics)


def load_pcd_cloud(path, capacity: int | None = None) -> PointCloud:
    """A PCD file as a fixed-capacity :class:`PointCloud` (colours in [0, 1] when the file has them).

    Args:
      path: the PCD file (organized or not).
      capacity: None keeps every point in file order (row-major pixels for an organized cloud; NaN points
        become invalid rows); an int keeps only the valid points, in order, padded with invalid rows up to
        ``capacity`` (ValueError if there are more valid points than that).
    """
    d = load_pcd(path)
    xyz = d.xyz.reshape(-1, 3)
    rgb = None if d.rgb is None else d.rgb.reshape(-1, 3)
    if capacity is not None:
        keep = np.isfinite(xyz).all(axis=1)
        n = int(keep.sum())
        if n > capacity:
            raise ValueError(f"capacity: {path} has {n} valid points, more than capacity {capacity}")
        xyz = xyz[keep]
        rgb = None if rgb is None else rgb[keep]
    return PointCloud.from_numpy(xyz, rgb, capacity)
