"""Reading a synthetic sequence folder (``floorjax synth`` / :func:`floorjax.synth.write_sequence`), host side.

The layout is documented in :mod:`floorjax.synth.folder`, which writes it; reading it is a loader like the
others, so code that consumes such folders (localization, calibration, the CLI) does not import the generator.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from floorjax.core.camera import Intrinsics, RGBDFrame, frame_from_numpy
from floorjax.core.mount import CameraExtrinsics
from floorjax.core.occupancy import OccupancyMap
from floorjax.io._files import bad_file, read_text
from floorjax.io._images import (
    raw_depth_to_metres,
    read_depth16,
    read_image_unchanged,
    read_rgb8,
)
from floorjax.io.ros_map import read_map

FORMAT_KIND = "floorjax-synth"
FORMAT_VERSION = 1
DEPTH_SCALE = 0.001  # metres per depth png unit (millimetres)


@dataclass(frozen=True)
class SequenceFolder:
    """A synthetic sequence read back from a folder (host-side numpy).

    Fields:
      folder, meta (the parsed ``meta.json``), intrinsics, extrinsics (nominal :class:`CameraExtrinsics`),
      timestamps ``(t,)`` float64 s, poses ``(t, 3)`` and odometry ``(t, 3)`` float64 ``x y theta``,
      frame_extrinsics ``(t, 6)`` float64 (height_m, pitch_deg, roll_deg, yaw_deg, x_m, y_m),
      floor_planes ``(t, 4)`` camera-frame coefficients, camera_to_world ``(t, 4, 4)``,
      rgb ``(t, h, w, 3)`` uint8 RGB, depth ``(t, h, w)`` float32 m (NaN = no reading),
      floor_mask ``(t, h, w)`` bool, labels ``(t, h, w)`` uint8 or None, occupancy :class:`OccupancyMap`,
      chessboard (the parsed ``chessboard.json``) or None.
    """

    folder: Path
    meta: dict
    intrinsics: Intrinsics
    extrinsics: CameraExtrinsics
    timestamps: np.ndarray
    poses: np.ndarray
    odometry: np.ndarray
    frame_extrinsics: np.ndarray
    floor_planes: np.ndarray
    camera_to_world: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    floor_mask: np.ndarray
    labels: np.ndarray | None
    occupancy: OccupancyMap
    chessboard: dict | None

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def frame(self, i: int) -> RGBDFrame:
        """Frame ``i`` as an :class:`RGBDFrame`."""
        return frame_from_numpy(self.rgb[i], self.depth[i], self.intrinsics)


def _load_json(path) -> dict:
    try:
        d = json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise bad_file(path, f"malformed JSON ({e})") from None
    if not isinstance(d, dict):
        raise bad_file(path, "expected a JSON object")
    return d


def read_sequence(folder) -> SequenceFolder:
    """Read a folder written by :func:`write_sequence`.

    Raises:
      FileNotFoundError: missing folder or ``meta.json``.
      ValueError naming the file: not a floorjax-synth folder, unknown version, missing keys, a missing or
      unreadable image, or an image whose size differs from the intrinsics.
    """
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    meta_path = root / "meta.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path}: no such file (not a floorjax-synth folder, or an incomplete one)")
    meta = _load_json(meta_path)
    if meta.get("kind") != FORMAT_KIND:
        raise bad_file(meta_path, f"kind: expected {FORMAT_KIND!r}, got {meta.get('kind')!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise bad_file(meta_path, f"version: expected {FORMAT_VERSION}, got {meta.get('version')!r}")
    for key in ("intrinsics", "camera_extrinsics", "frames", "depth_scale"):
        if key not in meta:
            raise bad_file(meta_path, f"missing key {key!r}")
    try:
        intr = Intrinsics.from_dict(meta["intrinsics"])
        ext = CameraExtrinsics.from_dict(meta["camera_extrinsics"])
        frames = meta["frames"]
        scale = float(meta["depth_scale"])
        ts = np.array([fr["timestamp"] for fr in frames], np.float64)
        poses = np.array([fr["pose_xyt"] for fr in frames], np.float64).reshape(-1, 3)
        odom = np.array([fr["odometry_xyt"] for fr in frames], np.float64).reshape(-1, 3)
        names = ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m")
        fex = np.array([[fr["extrinsics"][n] for n in names] for fr in frames], np.float64).reshape(-1, 6)
        planes = np.array([fr["floor_plane"] for fr in frames], np.float64).reshape(-1, 4)
        t_wc = np.array([fr["camera_to_world"] for fr in frames], np.float64).reshape(-1, 4, 4)
    except (KeyError, TypeError, ValueError) as e:
        raise bad_file(meta_path, f"malformed frame metadata ({type(e).__name__}: {e})") from None
    h, w = intr.height, intr.width

    def check(path, img):
        if img.shape[:2] != (h, w):
            raise bad_file(path, f"image size {img.shape[1]}x{img.shape[0]} differs from the intrinsics' {w}x{h}")
        return img

    t = len(frames)
    rgb = np.zeros((t, h, w, 3), np.uint8)
    depth = np.zeros((t, h, w), np.float32)
    floor = np.zeros((t, h, w), bool)
    has_labels = t > 0 and all("labels" in fr for fr in frames)
    labels = np.zeros((t, h, w), np.uint8) if has_labels else None
    for k, fr in enumerate(frames):
        p = root / fr["rgb"]
        rgb[k] = check(p, read_rgb8(p))
        p = root / fr["depth"]
        depth[k] = raw_depth_to_metres(check(p, read_depth16(p)), scale)
        p = root / fr["floor"]
        floor[k] = check(p, read_image_unchanged(p)) > 127
        if has_labels:
            p = root / fr["labels"]
            labels[k] = check(p, read_image_unchanged(p))
    files = meta.get("files", {})
    occ = read_map(root / files.get("map", "map.yaml"))
    board = _load_json(root / files["chessboard"]) if "chessboard" in files else None
    return SequenceFolder(root, meta, intr, ext, ts, poses, odom, fex, planes, t_wc, rgb, depth, floor, labels, occ, board)
