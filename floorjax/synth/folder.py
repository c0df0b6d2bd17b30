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
from pathlib import Path

import numpy as np

from floorjax.io import write_map, write_tum_trajectory
from floorjax.io._files import atomic_write_bytes, atomic_write_text
from floorjax.io.synth_folder import DEPTH_SCALE, FORMAT_KIND, FORMAT_VERSION
from floorjax.synth.render import LABEL_NAMES
from floorjax.synth.scene import occupancy_map
from floorjax.synth.sequence import SynthSequence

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
