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


def load_rgbd_args(input_path, args, *, allow_unorganized: bool = False):
    """:func:`floorjax.io.load_rgbd` from the shared input options (``--rgb --depth --intrinsics --depth-scale
    --frame``); the flag names appear in the errors."""
    from floorjax.io import load_rgbd

    intr = parse_floats(args.intrinsics, 4, "--intrinsics") if args.intrinsics else None
    if input_path is None and not (args.rgb and args.depth and args.intrinsics):
        raise ValueError("input: give INPUT, or all of --rgb FILE --depth FILE --intrinsics fx,fy,cx,cy")
    try:
        return load_rgbd(input_path, frame=args.frame, rgb=args.rgb, depth=args.depth, intrinsics=intr,
                         depth_scale=args.depth_scale, allow_unorganized=allow_unorganized)
    except ValueError as e:  # name the flag, as the other CLI errors do
        msg = str(e)
        for key, flag in (("frame:", "--frame:"), ("intrinsics:", "--intrinsics:"), ("depth_scale:", "--depth-scale:")):
            if msg.startswith(key):
                msg = flag + msg[len(key):]
        raise ValueError(msg) from None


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
