"""Helpers shared by CLI commands: JSON output, atomic writes, argument parsers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

# one definition of the atomic writers (temp file beside the target, fsync, rename), shared with the loaders
from ..io._files import atomic_write_bytes as atomic_write_bytes, atomic_write_text as atomic_write_text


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
