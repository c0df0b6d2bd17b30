"""PCL grabber recordings: ``*_rgb.tiff`` (8-bit BGR) + ``*_depth.tiff`` (uint16 millimetres, registered to the
colour image, 0 = no reading) pairs, and ``grabber_intrinsics.xml``.

The XML holds two top-level elements (``<rgb>`` and ``<depth>``, so it is not a single-rooted XML document), each
with ``focal_length_x/y`` and ``principal_point_x/y``; ``<depth>`` also has ``z_multiplication_factor`` (metres per
depth unit).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

from floorjax.core.camera import Intrinsics, RGBDFrame, frame_from_numpy
from floorjax.io._files import bad_file, read_text
from floorjax.io._images import raw_depth_to_metres, read_depth16, read_rgb8

GRABBER_XML = "grabber_intrinsics.xml"
DEFAULT_DEPTH_FACTOR = 0.001  # millimetres


def _grabber_sections(path) -> dict:
    text = read_text(path)
    body = re.sub(r"^\s*<\?xml[^>]*\?>", "", text)
    try:
        root = ET.fromstring(f"<root>{body}</root>")
    except ET.ParseError as e:
        raise bad_file(path, f"malformed XML ({e})") from None
    out = {}
    for sec in root:
        vals = {}
        for child in sec:
            try:
                vals[child.tag] = float((child.text or "").strip())
            except ValueError:
                raise bad_file(path, f"<{sec.tag}><{child.tag}>: expected a number, got {child.text!r}") from None
        out[sec.tag] = vals
    return out


def read_intrinsics_xml(path, *, width: int = 640, height: int = 480, sensor: str = "rgb") -> Intrinsics:
    """Intrinsics from a PCL ``grabber_intrinsics.xml``.

    Args:
      path: the XML file.
      width, height: image size in pixels (the XML does not store it).
      sensor: ``"rgb"`` (default; the depth of the tiff pairs is registered to it) or ``"depth"``.

    Raises:
      ValueError naming the file: malformed XML, a missing section or field, a non-positive focal length.
    """
    secs = _grabber_sections(path)
    if sensor not in secs:
        raise bad_file(path, f"no <{sensor}> section (found {', '.join(secs) or 'none'})")
    s = secs[sensor]
    keys = ("focal_length_x", "focal_length_y", "principal_point_x", "principal_point_y")
    missing = [k for k in keys if k not in s]
    if missing:
        raise bad_file(path, f"<{sensor}>: missing field(s) {', '.join(missing)}")
    if s["focal_length_x"] <= 0 or s["focal_length_y"] <= 0:
        raise bad_file(path, f"<{sensor}>: focal lengths must be > 0, got {s['focal_length_x']}, {s['focal_length_y']}")
    return Intrinsics(s["focal_length_x"], s["focal_length_y"], s["principal_point_x"], s["principal_point_y"], width, height)


def read_depth_factor_xml(path) -> float:
    """Metres per raw depth unit (``<depth><z_multiplication_factor>``; 0.001 when absent)."""
    secs = _grabber_sections(path)
    f = secs.get("depth", {}).get("z_multiplication_factor", DEFAULT_DEPTH_FACTOR)
    if not f > 0:
        raise bad_file(path, f"<depth><z_multiplication_factor>: expected > 0, got {f}")
    return float(f)


class PclFramePaths(NamedTuple):
    """One recorded frame: its stem (``frame_<time>``), colour and depth files."""

    stem: str
    rgb: Path
    depth: Path


def list_pcl_frames(folder) -> list[PclFramePaths]:
    """The complete ``<stem>_rgb.tiff`` / ``<stem>_depth.tiff`` pairs in ``folder``, sorted by stem (time)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    out = []
    for rgb in sorted(folder.glob("*_rgb.tif*")):
        stem = rgb.name.rsplit("_rgb.", 1)[0]
        for ext in (".tiff", ".tif"):
            depth = folder / f"{stem}_depth{ext}"
            if depth.is_file():
                out.append(PclFramePaths(stem, rgb, depth))
                break
    return out


def load_pcl_frame(rgb_tiff, depth_tiff, intrinsics=None, *, depth_factor: float | None = None) -> RGBDFrame:
    """Load one PCL tiff pair as an :class:`RGBDFrame`.

    Args:
      rgb_tiff: 8-bit BGR colour image (converted to RGB).
      depth_tiff: uint16 depth, registered to the colour image; 0 = no reading (NaN in the frame).
      intrinsics: an :class:`Intrinsics`, the path of a ``grabber_intrinsics.xml``, or None: the XML beside the
        depth file if there is one, else the Kinect defaults (fx = fy = 525, cx = 320, cy = 240).
      depth_factor: metres per depth unit; default the XML's ``z_multiplication_factor`` or 0.001.

    Raises:
      ValueError naming the file: unreadable images, wrong channels/dtypes, colour and depth of different sizes,
      or intrinsics whose width/height differ from the images.
    """
    rgb = read_rgb8(rgb_tiff)
    raw = read_depth16(depth_tiff)
    if rgb.shape[:2] != raw.shape:
        raise bad_file(depth_tiff, f"depth size {raw.shape[1]}x{raw.shape[0]} differs from colour {rgb_tiff} size {rgb.shape[1]}x{rgb.shape[0]}")
    h, w = raw.shape
    xml = None
    if intrinsics is None:
        beside = Path(depth_tiff).parent / GRABBER_XML
        xml = beside if beside.is_file() else None
        intr = read_intrinsics_xml(xml, width=w, height=h) if xml else Intrinsics(525.0, 525.0, 320.0, 240.0, w, h)
    elif isinstance(intrinsics, Intrinsics):
        intr = intrinsics
    else:
        xml = Path(intrinsics)
        intr = read_intrinsics_xml(xml, width=w, height=h)
    if (intr.width, intr.height) != (w, h):
        raise bad_file(depth_tiff, f"image size {w}x{h} differs from the intrinsics' {intr.width}x{intr.height}")
    if depth_factor is None:
        depth_factor = read_depth_factor_xml(xml) if xml else DEFAULT_DEPTH_FACTOR
    return frame_from_numpy(rgb, raw_depth_to_metres(raw, depth_factor), intr)
