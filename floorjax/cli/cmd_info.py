"""``floorjax info PATH [--json]``: what a data file or folder holds.

Recognised: PCD clouds (organized or not), PCL tiff pairs and folders of them, single tiff/png/jpg images,
CARMEN logs (plain or gzip), ROS map_server maps (the YAML), TUM trajectories and TUM RGB-D sequence folders,
floorjax synthetic folders (``meta.json`` with ``"kind": "floorjax-synth"``), and ROS 1 / ROS 2 bags (``.bag``,
``.db3``, ``.mcap``, a folder with ``metadata.yaml``: every topic with its type, message count and rate, the
default topics the commands would use, and the number of associated RGB-D frames and of laser scans). A file that is unreadable or
malformed exits nonzero with a message naming the file and the problem.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NAME = "info"
HELP = "Describe a data file or folder: kind, size, valid depth readings / points, scans, map size."

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".tif", ".tiff"}


def add_arguments(parser) -> None:
    parser.add_argument("path", help="a file (.pcd, .tiff, .png, .log[.gz], map .yaml, trajectory .txt, .bag/.db3/.mcap) or a folder")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _round(x, nd=6):
    return float(round(float(x), nd))


def _intr(intr) -> dict:
    return {k: (_round(v, 4) if isinstance(v, float) else v) for k, v in intr.to_dict().items()}


def _depth_stats(depth_m: np.ndarray) -> dict:
    ok = np.isfinite(depth_m) & (depth_m > 0)
    out = {"num_valid": int(ok.sum()), "valid_fraction": _round(ok.mean(), 4)}
    if ok.any():
        out["depth_min_m"] = _round(depth_m[ok].min(), 4)
        out["depth_max_m"] = _round(depth_m[ok].max(), 4)
    return out


def describe_pcd(path: Path) -> dict:
    from floorjax.io import estimate_intrinsics, load_pcd

    d = load_pcd(path)
    h, w = d.xyz.shape[:2]
    valid = d.valid
    info = {
        "kind": "pcd-organized" if d.organized else "pcd",
        "width": w, "height": h, "num_points": int(h * w), "num_valid": int(valid.sum()),
        "has_colour": d.rgb is not None,
    }
    if valid.any():
        pts = d.xyz[valid]
        info["bbox_min"] = [_round(v, 4) for v in pts.min(axis=0)]
        info["bbox_max"] = [_round(v, 4) for v in pts.max(axis=0)]
    if d.organized:
        z = d.xyz[..., 2]
        info.update({k: v for k, v in _depth_stats(np.where(valid, z, np.nan)).items() if k != "num_valid"})
        try:
            intr, rms = estimate_intrinsics(d.xyz)
            info["intrinsics_estimate"] = _intr(intr) | {"rms_px": _round(rms, 6)}
        except ValueError:
            info["intrinsics_estimate"] = None
    return info


def _tiff_partner(path: Path):
    for mine, other in (("_rgb", "_depth"), ("_depth", "_rgb")):
        stem = path.stem
        if stem.endswith(mine):
            partner = path.with_name(stem[: -len(mine)] + other + path.suffix)
            if partner.is_file():
                return (path, partner) if mine == "_rgb" else (partner, path)
    return None


def describe_pcl_pair(rgb: Path, depth: Path) -> dict:
    from floorjax.io import load_pcl_frame

    frame = load_pcl_frame(rgb, depth)
    h, w = frame.shape
    return {
        "kind": "pcl-tiff-pair", "rgb": str(rgb), "depth": str(depth), "width": w, "height": h,
        **_depth_stats(np.asarray(frame.depth)), "intrinsics": _intr(frame.intrinsics),
    }


def describe_image(path: Path) -> dict:
    from floorjax.io._images import read_image_unchanged

    img = read_image_unchanged(path)
    info = {
        "kind": "tiff" if path.suffix.lower() in (".tif", ".tiff") else "image",
        "width": int(img.shape[1]), "height": int(img.shape[0]),
        "channels": 1 if img.ndim == 2 else int(img.shape[2]), "dtype": str(img.dtype),
    }
    if img.ndim == 2 and img.dtype == np.uint16:  # a raw depth image: 0 = no reading
        info["num_valid"] = int(np.count_nonzero(img))
        info["raw_min_nonzero"] = int(img[img > 0].min()) if info["num_valid"] else None
        info["raw_max"] = int(img.max())
    return info


def describe_carmen(path: Path) -> dict:
    from floorjax.io import read_carmen

    log = read_carmen(path)
    xy = log.poses[:, :2]
    return {
        "kind": "carmen-log", "num_scans": log.num_scans, "num_beams": log.num_beams,
        "angle_step_deg": _round(np.degrees(log.angles[1] - log.angles[0]), 4),
        "max_range_m": _round(log.max_range, 4), "hit_fraction": _round(log.hits.mean(), 4),
        "path_length_m": _round(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum(), 3),
        "pose_bbox_min": [_round(v, 3) for v in xy.min(axis=0)], "pose_bbox_max": [_round(v, 3) for v in xy.max(axis=0)],
        "duration_s": _round(log.timestamps[-1] - log.timestamps[0], 3),
        "odom_lines_skipped": log.odom_skipped,  # malformed ODOM lines the reader skipped
    }


def describe_map(path: Path) -> dict:
    from floorjax.io import read_map

    m = read_map(path)
    g = np.asarray(m.grid)
    h, w = g.shape
    res = float(m.resolution)
    return {
        "kind": "ros-map", "width": w, "height": h, "resolution_m": _round(res, 6),
        "origin": [_round(v, 4) for v in np.asarray(m.origin)], "size_m": [_round(w * res, 3), _round(h * res, 3)],
        "num_occupied": int((g == 1).sum()), "num_free": int((g == 0).sum()), "num_unknown": int((g == -1).sum()),
    }


def describe_trajectory(path: Path) -> dict:
    from floorjax.io import read_tum_trajectory

    t = read_tum_trajectory(path)
    return {
        "kind": "tum-trajectory", "num_poses": len(t),
        "duration_s": _round(t.timestamps.max() - t.timestamps.min(), 4),
        "path_length_m": _round(np.linalg.norm(np.diff(t.positions, axis=0), axis=1).sum(), 4),
        "planar": bool(np.allclose(t.positions[:, 2], t.positions[0, 2]) and np.allclose(t.quaternions[:, :2], 0)),
    }


def describe_tum_sequence(folder: Path) -> dict:
    from floorjax.io import load_tum_sequence

    seq = load_tum_sequence(folder)
    info = {
        "kind": "tum-sequence", "num_frames": len(seq), "num_with_pose": int(seq.has_pose.sum()),
        "duration_s": _round(seq.timestamps[-1] - seq.timestamps[0], 4),
        "width": seq.intrinsics.width, "height": seq.intrinsics.height, "intrinsics": _intr(seq.intrinsics),
        "depth_scale": seq.depth_scale, "intrinsics_source": seq.intrinsics_source,
    }
    frame = seq.frame(0)
    info["first_frame"] = _depth_stats(np.asarray(frame.depth))
    return info


def describe_synth(folder: Path, meta: dict) -> dict:
    from floorjax.io.synth_folder import read_sequence

    seq = read_sequence(folder)
    return {"kind": "floorjax-synth", "meta": meta, "num_frames": len(seq), "width": seq.intrinsics.width,
            "height": seq.intrinsics.height, "intrinsics": _intr(seq.intrinsics),
            "first_frame": _depth_stats(seq.depth[0]) if len(seq) else None}


def describe_bag(path: Path) -> dict:
    """Topics (type, count, rate from the bag's receive times), default topics, associated RGB-D frames, scans."""
    from floorjax.io import bag_topics, default_topics, load_bag_rgbd

    topics = bag_topics(path)
    if path.suffix.lower() == ".bag":
        kind, storage = "ros1-bag", "rosbag1"
    else:
        files = [path] if path.is_file() else sorted(path.iterdir())
        storage = "mcap" if any(f.suffix == ".mcap" for f in files) else "sqlite3"
        kind = "ros2-bag"
    firsts = [t.first_s for t in topics if t.first_s is not None]
    lasts = [t.last_s for t in topics if t.last_s is not None]
    info = {
        "kind": kind, "storage": storage, "num_messages": int(sum(t.count for t in topics)),
        "duration_s": _round(max(lasts) - min(firsts), 4) if firsts else 0.0,
        "topics": [{"topic": t.topic, "type": t.msgtype, "count": t.count,
                    "rate_hz": None if t.rate_hz is None else _round(t.rate_hz, 4)} for t in topics],
        "defaults": default_topics(path),
    }
    d = info["defaults"]
    if d["rgb_topic"] and d["depth_topic"]:
        try:
            seq = load_bag_rgbd(path)
            info["num_frames"] = len(seq)
            info["intrinsics"] = _intr(seq.intrinsics)
        except ValueError as e:  # the bag is still described; the RGB-D stream's problem is reported
            info["rgbd_problem"] = str(e)
    if d["scan_topic"]:
        info["num_scans"] = next(t.count for t in topics if t.topic == d["scan_topic"])
    return info


def describe_folder(folder: Path) -> dict:
    meta_path = folder / "meta.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{meta_path}: malformed JSON ({e})") from None
        if isinstance(meta, dict) and meta.get("kind") == "floorjax-synth":
            return describe_synth(folder, meta)
    if (folder / "rgb.txt").is_file() or (folder / "depth.txt").is_file():
        return describe_tum_sequence(folder)
    from floorjax.io import list_pcl_frames

    pairs = list_pcl_frames(folder)
    if pairs:
        frames = [{"stem": p.stem, **describe_pcl_pair(p.rgb, p.depth)} for p in pairs]
        for f in frames:
            f.pop("kind")
        return {"kind": "pcl-tiff-folder", "num_frames": len(frames), "frames": frames}
    raise ValueError(
        f"{folder}: not a recognised data folder (no meta.json of a floorjax-synth folder, no rgb.txt/depth.txt, "
        "no *_rgb.tiff/*_depth.tiff pairs)"
    )


def _looks_like_carmen(path: Path) -> bool:
    from floorjax.io._files import read_bytes

    head = read_bytes(path)[:200_000]
    return b"\nFLASER " in head or head.startswith(b"FLASER ")


def describe(path) -> dict:
    """A JSON-able description of ``path`` (see the module docstring); ValueError naming the file if malformed."""
    from floorjax.io import is_bag

    path = Path(path)
    if path.exists() and is_bag(path):
        info = describe_bag(path)
    elif path.is_dir():
        info = describe_folder(path)
    elif not path.is_file():
        raise FileNotFoundError(f"{path}: no such file or folder")
    else:
        ext = path.suffix.lower()
        if ext == ".pcd":
            info = describe_pcd(path)
        elif ext in (".tif", ".tiff") and _tiff_partner(path):
            info = describe_pcl_pair(*_tiff_partner(path))
        elif ext in IMAGE_EXTS:
            info = describe_image(path)
        elif ext in (".yaml", ".yml"):
            info = describe_map(path)
        elif ext == ".json" and path.name == "meta.json":
            info = describe_folder(path.parent)
        elif _looks_like_carmen(path):
            info = describe_carmen(path)
        elif ext in (".txt", ".tum", ".csv"):
            info = describe_trajectory(path)
        else:
            raise ValueError(f"{path}: unrecognised file (not a .pcd, image, map .yaml, CARMEN log or TUM trajectory)")
    return {"path": str(path), **info}


def _print_text(info: dict, indent: str = "") -> None:
    for k, v in info.items():
        if isinstance(v, dict):
            print(f"{indent}{k}:")
            _print_text(v, indent + "  ")
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            print(f"{indent}{k}:")
            for item in v:
                print(f"{indent}  -")
                _print_text(item, indent + "    ")
        else:
            print(f"{indent}{k}: {v}")


def run(args) -> int:
    from floorjax.cli._common import emit_json

    info = describe(args.path)
    if args.json:
        emit_json(info)
    else:
        _print_text(info)
    return 0
