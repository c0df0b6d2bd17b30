"""Writing and reading synthetic sequences as a folder (host side, numpy + OpenCV; never traced).

Layout written by :func:`write_sequence` (every file is written atomically: temporary file + rename; ``meta.json``
is written last, so a folder without it is incomplete):

* ``meta.json``: ``"kind": "floorjax-synth"``, ``version``, scene kind and seed, intrinsics, nominal camera
  extrinsics (``height_m pitch_deg roll_deg yaw_deg x_m y_m``), the depth encoding (``depth_scale`` metres per
  png unit = 0.001, i.e. millimetres), the sensor model, the conventions, and per frame: file names, timestamp,
  robot pose, odometry pose, extrinsics, floor plane coefficients ``a b c d`` (camera frame) and the 4x4
  camera-to-world transform.
* ``rgb/000000.png`` 8-bit colour (stored BGR, as OpenCV writes it); ``depth/000000.png`` uint16 millimetres,
  0 = no reading; ``floor/000000.png`` uint8 255 = floor, 0 = not; ``labels/000000.png`` uint8 labels
  (0 none, 1 floor, 2 wall, 3 ceiling, 4 obstacle).
* ``poses.txt`` (robot poses) and ``odometry.txt`` (dead-reckoned noisy odometry), TUM format with z = 0.
* TUM RGB-D index files ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` (the 6-DoF camera pose in the world) and
  ``intrinsics.json`` (with ``depth_scale`` 0.001: **not** TUM's 1/5000), so ``floorjax.io.load_tum_sequence``
  opens the folder too.
* ``map.yaml`` + ``map.pgm`` (ROS map_server) of the exact occupancy map; ``chessboard.json`` when the scene has
  a chessboard (squares, square size, pose, world corners, and per frame camera-frame corners, pixels, visibility).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Intrinsics, RGBDFrame, frame_from_numpy
from ..io import read_map, write_map, write_tum_trajectory
from ..io._files import atomic_write_bytes, atomic_write_text, bad_file, read_text
from ..io._images import raw_depth_to_metres, read_depth16, read_image_unchanged, read_rgb8
from ..occupancy import OccupancyMap
from .rig import CameraExtrinsics
from .render import LABEL_NAMES
from .scene import occupancy_map
from .sequence import SynthSequence

FORMAT_KIND = "floorjax-synth"
FORMAT_VERSION = 1
DEPTH_SCALE = 0.001  # metres per depth png unit (millimetres)

CONVENTIONS = {
    "world": "x, y on the floor, z up, metres; floor z = 0",
    "robot": "pose (x, y, theta) in the world; robot frame x forward, y left, z up",
    "camera": "x right, y down, z forward, metres; depth = z",
    "camera_mount": "R_robot_cam = Rz(yaw) Ry(pitch) R_base Rz(roll); centre (x_m, y_m, height_m) in the robot frame; "
    "pitch > 0 looks down, yaw > 0 turns left, roll > 0 dips the image-right side",
    "floor_plane": "a x + b y + c z + d = 0 in the camera frame, unit normal pointing up, d = camera height",
    "camera_to_world": "4x4 T_world_cam: p_world = R p_cam + t",
    "labels": {str(k): v for k, v in LABEL_NAMES.items()},
}


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"OpenCV could not encode an image of shape {img.shape} and dtype {img.dtype}")
    return buf.tobytes()


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """``(4,)`` unit quaternion ``qx qy qz qw`` (qw >= 0) of a 3x3 rotation matrix (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
        q[3] = (r[k, j] - r[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def _depth_png(depth_m: np.ndarray) -> np.ndarray:
    d = np.asarray(depth_m, np.float64)
    ok = np.isfinite(d) & (d > 0)
    mm = np.where(ok, np.round(d / DEPTH_SCALE), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def write_sequence(out_dir, seq: SynthSequence, *, map_resolution: float = 0.05, labels: bool = True) -> dict:
    """Write a :class:`SynthSequence` to ``out_dir`` (created if needed; existing files of the layout are replaced).

    Returns a summary dict: ``out_dir``, ``num_frames``, ``width``, ``height``, ``files`` (relative names of the
    top-level files), ``map`` (shape, resolution, occupied cells), ``chessboard`` (bool).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    f = seq.frames
    rgb = np.asarray(f.rgb)
    depth = np.asarray(f.depth)
    floor = np.asarray(f.floor_mask)
    lab = np.asarray(f.labels)
    t = rgb.shape[0]
    ts = np.round(np.asarray(seq.timestamps, np.float64), 6)
    poses = np.asarray(seq.poses.xyt, np.float64)
    odom = np.asarray(seq.odometry.poses.xyt, np.float64)
    planes = np.asarray(f.floor_plane.coefficients(), np.float64)
    t_wc = np.asarray(f.camera_to_world, np.float64)
    ex = {k: np.asarray(getattr(seq.extrinsics, k), np.float64).reshape(-1) for k in ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m")}
    intr = seq.intrinsics

    frames_meta = []
    for k in range(t):
        name = f"{k:06d}.png"
        atomic_write_bytes(out / "rgb" / name, _png(np.ascontiguousarray(rgb[k][..., ::-1])))
        atomic_write_bytes(out / "depth" / name, _png(_depth_png(depth[k])))
        atomic_write_bytes(out / "floor" / name, _png(np.where(floor[k], 255, 0).astype(np.uint8)))
        if labels:
            atomic_write_bytes(out / "labels" / name, _png(lab[k].astype(np.uint8)))
        frames_meta.append({
            "index": k, "timestamp": float(ts[k]),
            "rgb": f"rgb/{name}", "depth": f"depth/{name}", "floor": f"floor/{name}",
            **({"labels": f"labels/{name}"} if labels else {}),
            "pose_xyt": poses[k].tolist(), "odometry_xyt": odom[k].tolist(),
            "extrinsics": {n: float(v[k]) for n, v in ex.items()},
            "floor_plane": planes[k].tolist(), "camera_to_world": t_wc[k].tolist(),
        })

    write_tum_trajectory(out / "poses.txt", ts, poses)
    write_tum_trajectory(out / "odometry.txt", ts, odom)
    gt = ["# timestamp tx ty tz qx qy qz qw (camera pose in the world)"]
    for k in range(t):
        q = rotation_to_quaternion(t_wc[k, :3, :3])
        gt.append(f"{ts[k]:.6f} " + " ".join(f"{v:.9g}" for v in (*t_wc[k, :3, 3], *q)))
    atomic_write_text(out / "groundtruth.txt", "\n".join(gt) + "\n")
    atomic_write_text(out / "rgb.txt", "# timestamp filename\n" + "".join(f"{ts[k]:.6f} rgb/{k:06d}.png\n" for k in range(t)))
    atomic_write_text(out / "depth.txt", "# timestamp filename\n" + "".join(f"{ts[k]:.6f} depth/{k:06d}.png\n" for k in range(t)))
    atomic_write_text(out / "intrinsics.json", json.dumps({**intr.to_dict(), "depth_scale": DEPTH_SCALE}, indent=1) + "\n")

    occ = occupancy_map(seq.scene, map_resolution)
    write_map(out / "map.yaml", occ)
    files = ["meta.json", "poses.txt", "odometry.txt", "groundtruth.txt", "rgb.txt", "depth.txt", "intrinsics.json", "map.yaml", "map.pgm"]

    board = seq.scene.chessboard
    if board is not None and not bool(board.valid):
        board = None
    if board is not None:
        bt = f.board
        cj = {
            "squares": [board.cols, board.rows], "pattern_size": list(board.pattern_size),
            "square_m": float(board.square_m), "margin_m": float(board.margin_m),
            "origin_xy": np.asarray(board.origin, np.float64).tolist(), "yaw_rad": float(board.yaw),
            "corner_order": "index j * (cols - 1) + i for inner corner (i, j) at board ((i + 1) s, (j + 1) s)",
            "corners_world": np.asarray(bt.corners_world[0], np.float64).tolist(),
            "frames": [
                {"index": k, "corners_cam": np.asarray(bt.corners_cam[k], np.float64).tolist(),
                 "corners_uv": np.asarray(bt.corners_uv[k], np.float64).tolist(),
                 "visible": np.asarray(bt.visible[k]).tolist()}
                for k in range(t)
            ],
        }
        atomic_write_text(out / "chessboard.json", json.dumps(cj) + "\n")
        files.append("chessboard.json")

    cfg = seq.render_config
    sensor = {n: float(getattr(cfg, n)) for n in ("depth_sigma_a", "depth_sigma_b", "depth_z0", "min_range_m", "max_range_m", "grazing_deg", "dropout", "rgb_noise")}
    scene = seq.scene
    meta = {
        "kind": FORMAT_KIND, "version": FORMAT_VERSION,
        "scene_kind": seq.scene_kind, "seed": int(seq.seed), "num_frames": t,
        "scene": {"room_min": np.asarray(scene.room_min, np.float64).tolist(), "room_max": np.asarray(scene.room_max, np.float64).tolist(),
                  "height_m": float(scene.height)},
        "intrinsics": intr.to_dict(),
        "camera_extrinsics": seq.nominal_extrinsics.to_dict(),
        "depth_scale": DEPTH_SCALE, "depth_unit": "mm",
        "depth_encoding": "uint16 png; depth_m = value * depth_scale; 0 = no reading (TUM would be 1/5000: not here)",
        "rgb_encoding": "8-bit png stored BGR (OpenCV order)",
        "sensor": {**sensor, "depth_noise_model": "sigma(z) = depth_sigma_a + depth_sigma_b * (z - depth_z0)^2"},
        "map": {"yaml": "map.yaml", "resolution_m": round(float(occ.resolution), 9), "shape": list(occ.shape),
                "origin": np.asarray(occ.origin, np.float64).tolist(), "occupied_cells": int(np.asarray(occ.occupied_mask()).sum())},
        "files": {"poses": "poses.txt", "odometry": "odometry.txt", "groundtruth": "groundtruth.txt", "rgb_list": "rgb.txt",
                  "depth_list": "depth.txt", "intrinsics": "intrinsics.json", "map": "map.yaml",
                  **({"chessboard": "chessboard.json"} if board is not None else {})},
        "conventions": CONVENTIONS,
        "frames": frames_meta,
    }
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=1) + "\n")
    return {
        "out_dir": str(out), "num_frames": t, "width": intr.width, "height": intr.height, "files": files,
        "map": {"shape": list(occ.shape), "resolution_m": round(float(occ.resolution), 9), "occupied_cells": meta["map"]["occupied_cells"]},
        "chessboard": board is not None, "labels": bool(labels),
    }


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
