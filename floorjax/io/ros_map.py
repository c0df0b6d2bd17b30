"""ROS ``map_server`` maps: a YAML file naming an image (pgm/png) plus resolution, origin and thresholds.

Reading follows ``map_server``'s ``image_loader.cpp`` (mode ``trinary``, the default, and ``scale``): the pixel
value is the mean of the channels (``trinary`` averages every channel, ``scale`` leaves alpha out),
``p = (255 - mean) / 255`` (``p = mean / 255`` when ``negate`` is 1); ``p > occupied_thresh`` is occupied,
``p < free_thresh`` free, anything else unknown (``scale``'s intermediate probabilities are unknown here, since
:class:`~floorjax.core.occupancy.OccupancyMap` is ternary). Image row 0 is the top of the map (largest y), so rows are
flipped: the grid's row 0 is the origin row. Writing follows ``map_saver``: occupied 0 (black), free 254, unknown
205, ``negate 0``, ``occupied_thresh 0.65``, ``free_thresh 0.196``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from floorjax.core.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from floorjax.io._files import (
    atomic_write_bytes,
    atomic_write_text,
    bad_file,
    read_text,
    require_file,
)

REQUIRED_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_SAVER_OCCUPIED, _SAVER_FREE, _SAVER_UNKNOWN = 0, 254, 205
_SAVER_OCC_THRESH, _SAVER_FREE_THRESH = 0.65, 0.196


def _parse_scalar(text: str):
    t = text.strip()
    if len(t) >= 2 and t[0] == t[-1] and t[0] in "'\"":
        return t[1:-1]
    if t.startswith("[") and t.endswith("]"):
        inner = t[1:-1].strip()
        return [] if not inner else [_parse_scalar(v) for v in inner.split(",")]
    for conv in (int, float):
        try:
            return conv(t)
        except ValueError:
            pass
    return t


def _strip_comment(line: str) -> str:
    out, quote = [], None
    for ch in line:
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out)


def parse_map_yaml(path) -> dict:
    """The flat ``key: value`` mapping of a map_server YAML file (lists in ``[a, b, c]`` flow style).

    Raises ``ValueError`` naming the file and line for a line that is not ``key: value``.
    """
    text = read_text(path)
    out: dict = {}
    for i, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw).rstrip()
        if not line.strip() or line.strip() in ("---", "..."):
            continue
        m = re.match(r"^\s*([A-Za-z_][\w\-]*)\s*:\s*(.*)$", line)
        if not m:
            raise bad_file(path, f"expected 'key: value', got {raw.strip()!r}", line=i)
        key, value = m.group(1), m.group(2)
        if not value.strip():
            raise bad_file(path, f"key {key!r} has no value (block-style YAML is not supported)", line=i)
        out[key] = _parse_scalar(value)
    return out


def _number(path, meta: dict, key: str) -> float:
    v = meta[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise bad_file(path, f"{key}: expected a finite number, got {v!r}")
    return float(v)


def _read_image(path) -> np.ndarray:
    import cv2

    p = require_file(path)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise bad_file(p, "not an image OpenCV can read (missing, truncated or unknown format)")
    return img


def read_map(yaml_path) -> OccupancyMap:
    """Read a ROS map_server map (YAML + image) into an :class:`OccupancyMap`.

    Args:
      yaml_path: the map's YAML file; its ``image`` is relative to the YAML's folder unless absolute.

    Returns:
      ``OccupancyMap`` with ``grid (h, w)`` int8 (1 occupied, 0 free, -1 unknown; row 0 = the origin row, i.e.
      the image's bottom row), ``resolution`` (metres/cell) and ``origin (x, y, 0)`` (metres).

    Raises:
      ValueError naming the file: a missing key, a non-numeric value, an origin yaw other than 0, thresholds out
      of order, an unsupported ``mode``, or an image that cannot be read.
    """
    yaml_path = require_file(yaml_path)
    meta = parse_map_yaml(yaml_path)
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise bad_file(yaml_path, f"missing key(s) {', '.join(missing)} (a map_server map needs {', '.join(REQUIRED_KEYS)})")
    resolution = _number(yaml_path, meta, "resolution")
    if resolution <= 0:
        raise bad_file(yaml_path, f"resolution: expected > 0, got {resolution}")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) != 3 or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin
    ):
        raise bad_file(yaml_path, f"origin: expected [x, y, yaw] numbers, got {origin!r}")
    if abs(float(origin[2])) > 1e-9:
        raise bad_file(yaml_path, f"origin: yaw must be 0 (rotated maps are not supported), got {origin[2]}")
    negate = int(_number(yaml_path, meta, "negate"))
    if negate not in (0, 1):
        raise bad_file(yaml_path, f"negate: expected 0 or 1, got {meta['negate']!r}")
    occ_th = _number(yaml_path, meta, "occupied_thresh")
    free_th = _number(yaml_path, meta, "free_thresh")
    if not (0.0 <= free_th <= occ_th <= 1.0):
        raise bad_file(yaml_path, f"thresholds: expected 0 <= free_thresh <= occupied_thresh <= 1, got {free_th}, {occ_th}")
    mode = str(meta.get("mode", "trinary"))
    if mode not in ("trinary", "scale"):
        raise bad_file(yaml_path, f"mode: expected trinary or scale, got {mode!r}")
    image_path = Path(str(meta["image"]))
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    if not image_path.is_file():
        raise bad_file(yaml_path, f"image {image_path} does not exist")
    img = _read_image(image_path)
    if img.ndim == 3 and img.shape[2] in (2, 4) and mode == "scale":
        img = img[..., :-1]  # scale mode leaves the alpha channel out of the average
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img // 257).astype(np.uint8)
        else:
            raise bad_file(image_path, f"expected an 8- or 16-bit image, got dtype {img.dtype}")
    value = img.astype(np.float64) if img.ndim == 2 else img.astype(np.float64).mean(axis=2)
    if negate:
        value = 255.0 - value
    p = (255.0 - value) / 255.0
    grid = np.full(p.shape, UNKNOWN, np.int8)
    grid[p > occ_th] = OCCUPIED
    grid[p < free_th] = FREE
    grid = np.ascontiguousarray(grid[::-1])  # image row 0 is the top; grid row 0 is the origin row
    return OccupancyMap(grid, resolution, np.array([float(origin[0]), float(origin[1]), 0.0]))


def _fmt(x) -> str:
    return np.format_float_positional(np.float32(x), trim="-")


def write_map(yaml_path, occ_map: OccupancyMap, *, image_name: str | None = None) -> Path:
    """Write ``occ_map`` as a map_server map: a binary PGM (P5) plus its YAML, each written atomically.

    Args:
      yaml_path: the YAML file to write.
      occ_map: the map; its origin yaw must be 0.
      image_name: the image's file name, beside the YAML (default: the YAML's stem + ``.pgm``).

    Returns:
      The image's path. ``read_map(yaml_path)`` gives back the same grid, resolution and origin.
    """
    yaml_path = Path(yaml_path)
    grid = np.asarray(occ_map.grid)
    origin = np.asarray(occ_map.origin, np.float64)
    if grid.ndim != 2 or min(grid.shape) == 0:
        raise ValueError(f"occ_map.grid: expected a non-empty (h, w) array, got shape {grid.shape}")
    if abs(origin[2]) > 1e-9:
        raise ValueError(f"occ_map.origin: yaw must be 0 for a map_server map, got {origin[2]}")
    name = image_name or (yaml_path.stem + ".pgm")
    if Path(name).name != name:
        raise ValueError(f"image_name: expected a bare file name, got {name!r}")
    if not name.lower().endswith(".pgm"):
        raise ValueError(f"image_name: expected a .pgm name, got {name!r}")
    pix = np.full(grid.shape, _SAVER_UNKNOWN, np.uint8)
    pix[grid == OCCUPIED] = _SAVER_OCCUPIED
    pix[grid == FREE] = _SAVER_FREE
    pix = np.ascontiguousarray(pix[::-1])  # grid row 0 (origin) is the image's bottom row
    h, w = pix.shape
    image_path = yaml_path.parent / name
    atomic_write_bytes(image_path, f"P5\n# floorjax occupancy map\n{w} {h}\n255\n".encode("ascii") + pix.tobytes())
    yaml_text = (
        f"image: {name}\n"
        f"resolution: {_fmt(occ_map.resolution)}\n"
        f"origin: [{_fmt(origin[0])}, {_fmt(origin[1])}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {_SAVER_OCC_THRESH}\n"
        f"free_thresh: {_SAVER_FREE_THRESH}\n"
    )
    atomic_write_text(yaml_path, yaml_text)
    return image_path
