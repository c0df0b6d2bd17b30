"""Helpers shared by CLI commands: JSON output, atomic writes, argument parsers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

# one definition of the atomic writers (temp file beside the target, fsync, rename): floorjax.io's
from floorjax.io import atomic_write_bytes as atomic_write_bytes
from floorjax.io import atomic_write_text as atomic_write_text


def _default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray) or hasattr(o, "__array__"):
        return np.asarray(o).tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def emit_json(obj) -> None:
    """Print exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(obj, default=_default) + "\n")
    sys.stdout.flush()


def atomic_write_image(path, image_bgr_or_gray: np.ndarray) -> None:
    """Encode with OpenCV by the file's extension and write atomically."""
    import cv2

    ext = Path(path).suffix or ".png"
    ok, buf = cv2.imencode(ext, image_bgr_or_gray)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {image_bgr_or_gray.shape}")
    atomic_write_bytes(path, buf.tobytes())


def parse_floats(text: str, n: int, name: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise ValueError(f"{name}: expected {n} comma-separated numbers, got {len(vals)} in {text!r}")
    return vals


def parse_size(text: str, name: str) -> tuple[int, int]:
    """'300x535' -> (300, 535)."""
    try:
        a, b = text.lower().split("x")
        out = int(a), int(b)
    except ValueError:
        raise ValueError(f"{name}: expected ROWSxCOLS like 300x535, got {text!r}") from None
    if min(out) <= 0:
        raise ValueError(f"{name}: expected positive sizes, got {text!r}")
    return out


#: library argument names -> the command line's flags, for error messages
FLAG_NAMES = (("frame:", "--frame:"), ("frames:", "--frames:"), ("intrinsics:", "--intrinsics:"),
              ("depth_scale:", "--depth-scale:"), ("rgb_topic:", "--rgb-topic:"), ("depth_topic:", "--depth-topic:"),
              ("info_topic:", "--info-topic:"), ("scan_topic:", "--scan-topic:"), ("odom_topic:", "--odom-topic:"))


def flag_error(e: ValueError) -> ValueError:
    """``e`` with a leading library argument name (``rgb_topic:``) replaced by its flag (``--rgb-topic:``)."""
    msg = str(e)
    for key, flag in FLAG_NAMES:
        if msg.startswith(key):
            return ValueError(flag + msg[len(key):])
    return ValueError(msg)


def add_bag_arguments(p, *, images: bool = True, depth: bool = True, scans: bool = False) -> None:
    """The topic options of a ROS bag INPUT (:mod:`floorjax.io.bags`; each defaults to the bag's one topic of its
    message type): ``--rgb-topic`` (with ``images``), ``--depth-topic --info-topic`` (with ``depth``),
    ``--scan-topic --odom-topic`` (with ``scans``)."""
    if images:
        p.add_argument("--rgb-topic", default=None, help="bag: colour Image / CompressedImage topic (default: the one)")
    if images and depth:
        p.add_argument("--depth-topic", default=None, help="bag: depth image topic, 16UC1 mm or 32FC1 m (default: the one)")
        p.add_argument("--info-topic", default=None,
                       help="bag: CameraInfo topic (default: camera_info beside --rgb-topic, else the one)")
    if scans:
        p.add_argument("--scan-topic", default=None, help="bag: LaserScan topic (default: the one)")
        p.add_argument("--odom-topic", default=None,
                       help="bag: nav_msgs/Odometry topic, or a tf topic (odom -> base_link) (default: the one, else /tf)")


def parse_range(text: str | None, name: str) -> tuple[int, int | None]:
    """'A:B' / 'A:' / ':B' / 'A' -> (start, stop or None); a lone 'A' is the one frame A."""
    if text is None:
        return 0, None
    try:
        if ":" not in text:
            a = int(text)
            return a, a + 1
        a, b = text.split(":")
        return (int(a) if a.strip() else 0), (int(b) if b.strip() else None)
    except ValueError:
        raise ValueError(f"{name}: expected START:STOP frame indices like 0:100 (either may be left out), got {text!r}") from None


def load_rgbd_args(input_path, args, *, allow_unorganized: bool = False):
    """:func:`floorjax.io.load_rgbd` from the shared input options (``--rgb --depth --intrinsics --depth-scale
    --frame``, and for a bag ``--rgb-topic --depth-topic --info-topic`` where the command has them); the flag
    names appear in the errors."""
    from floorjax.io import load_rgbd

    intr = parse_floats(args.intrinsics, 4, "--intrinsics") if args.intrinsics else None
    if input_path is None and not (args.rgb and args.depth and args.intrinsics):
        raise ValueError("input: give INPUT, or all of --rgb FILE --depth FILE --intrinsics fx,fy,cx,cy")
    topics = {k: getattr(args, k, None) for k in ("rgb_topic", "depth_topic", "info_topic")}
    try:
        return load_rgbd(input_path, frame=args.frame, rgb=args.rgb, depth=args.depth, intrinsics=intr,
                         depth_scale=args.depth_scale, allow_unorganized=allow_unorganized, **topics)
    except ValueError as e:  # name the flag, as the other CLI errors do
        raise flag_error(e) from None


def load_scans_args(path, args):
    """A :class:`floorjax.io.CarmenLog` from a CARMEN log, or from a ROS bag's LaserScan + odometry topics
    (``--scan-topic --odom-topic`` where the command has them); the flag names appear in the errors."""
    from floorjax.io import is_bag, read_bag_scans, read_carmen

    if not is_bag(path):
        return read_carmen(path)
    try:
        return read_bag_scans(path, scan_topic=getattr(args, "scan_topic", None),
                              odom_topic=getattr(args, "odom_topic", None))
    except ValueError as e:
        raise flag_error(e) from None


def parse_grid(text: str, name: str) -> tuple[float, float, int]:
    """'LO:HI:N' -> (lo, hi, n)."""
    try:
        lo, hi, n = text.split(":")
        out = float(lo), float(hi), int(n)
    except ValueError:
        raise ValueError(f"{name}: expected LO:HI:N like 2:5:10, got {text!r}") from None
    if not (np.isfinite(out[0]) and np.isfinite(out[1]) and 0 < out[0] <= out[1] and out[2] >= 1):
        raise ValueError(f"{name}: expected 0 < LO <= HI and N >= 1, got {text!r}")
    return out


def parse_spaces(text: str) -> tuple[str, ...]:
    from floorjax.colour.spaces import SPACES

    spaces = tuple(s.strip().lower() for s in text.split(",") if s.strip())
    bad = [s for s in spaces if s not in SPACES]
    if not spaces or bad or len(set(spaces)) != len(spaces):
        raise ValueError(f"--spaces: expected distinct names from {','.join(SPACES)}, got {text!r}")
    return spaces
