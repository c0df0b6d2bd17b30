"""TUM RGB-D benchmark sequence folders.

A folder holds ``rgb.txt`` and ``depth.txt`` (lines ``timestamp filename``, ``#`` comments; file names relative to
the folder), optionally ``groundtruth.txt`` (TUM trajectory lines ``timestamp tx ty tz qx qy qz qw``) and, as a
floorjax extension, ``intrinsics.json`` (``{"fx", "fy", "cx", "cy"}`` and optionally ``"width"``, ``"height"``,
``"depth_scale"``). Colour images are 8-bit png (converted to RGB); depth images are uint16 png with
``depth_scale`` metres per unit (TUM: 1/5000) and 0 = no reading. Without ``intrinsics.json`` the default Freiburg
intrinsics fx = fy = 525, cx = 319.5, cy = 239.5 (640x480) apply.

Colour and depth are associated like the benchmark's ``associate.py``: all pairs closer than ``max_dt``
seconds, taken greedily from the closest, each image used at most once. Each colour frame then gets the nearest
ground-truth pose within ``max_dt`` (or none).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from floorjax.core.camera import Intrinsics, RGBDFrame, frame_from_numpy
from floorjax.io._files import bad_file, read_text
from floorjax.io._images import raw_depth_to_metres, read_depth16, read_rgb8
from floorjax.io.tum_trajectory import read_tum_trajectory

TUM_DEPTH_SCALE = 1.0 / 5000.0
FREIBURG_DEFAULT = dict(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)


def read_tum_file_list(path) -> tuple[np.ndarray, list[str]]:
    """``(timestamps (N,) float64, file names)`` of a TUM ``rgb.txt``/``depth.txt``."""
    stamps, names = [], []
    for lineno, line in enumerate(read_text(path).splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) < 2:
            raise bad_file(path, f"expected 'timestamp filename', got {s!r}", line=lineno)
        try:
            t = float(tok[0])
        except ValueError:
            raise bad_file(path, f"timestamp: expected a number, got {tok[0]!r}", line=lineno) from None
        stamps.append(t)
        names.append(tok[1])
    return np.asarray(stamps, np.float64), names


def associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> np.ndarray:
    """``(M, 2)`` index pairs ``(i, j)`` with ``|t_a[i] - t_b[j]| < max_dt``, one-to-one, sorted by ``i``.

    The benchmark's ``associate.py`` rule: every pair closer than ``max_dt`` is a candidate, candidates are taken
    greedily from the closest (ties by ``i`` then ``j``), each stamp used at most once.
    """
    t_a, t_b = np.asarray(t_a, np.float64), np.asarray(t_b, np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return np.zeros((0, 2), int)
    order = np.argsort(t_b, kind="stable")
    tb = t_b[order]
    slack = 1e-9 * max(1.0, float(np.abs(tb).max()))  # widen, then filter exactly below
    lo = np.searchsorted(tb, t_a - max_dt - slack, side="left")
    hi = np.searchsorted(tb, t_a + max_dt + slack, side="right")
    counts = hi - lo
    i = np.repeat(np.arange(len(t_a)), counts)
    k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts) + np.repeat(lo, counts)
    j = order[k]
    diff = np.abs(t_a[i] - t_b[j])
    keep = diff < max_dt
    i, j, diff = i[keep], j[keep], diff[keep]
    used_a = np.zeros(len(t_a), bool)
    used_b = np.zeros(len(t_b), bool)
    out = []
    for k in np.lexsort((j, i, diff)):
        a, b = i[k], j[k]
        if not used_a[a] and not used_b[b]:
            used_a[a] = used_b[b] = True
            out.append((int(a), int(b)))
    out.sort()
    return np.asarray(out, int).reshape(-1, 2)


@dataclass(frozen=True)
class TumSequence:
    """An associated TUM RGB-D sequence; images are read lazily by :meth:`frame`.

    Fields:
      folder: the sequence folder.
      rgb_files, depth_files: ``N`` associated image paths.
      timestamps: ``(N,)`` float64 colour timestamps (seconds); ``depth_timestamps`` likewise.
      positions: ``(N, 3)`` float64 ground-truth positions (NaN where ``has_pose`` is False).
      quaternions: ``(N, 4)`` float64 ``qx qy qz qw`` (NaN where ``has_pose`` is False).
      has_pose: ``(N,)`` bool, a ground-truth pose within ``max_dt`` of the colour image.
      intrinsics: the camera; ``depth_scale``: metres per raw depth unit.
      intrinsics_source: ``"intrinsics.json"`` or ``"freiburg-default"`` (no ``intrinsics.json``: the default
        Freiburg camera and TUM depth scale were assumed).
    """

    folder: Path
    rgb_files: tuple
    depth_files: tuple
    timestamps: np.ndarray
    depth_timestamps: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    has_pose: np.ndarray
    intrinsics: Intrinsics
    depth_scale: float
    intrinsics_source: str = "intrinsics.json"

    def __len__(self) -> int:
        return len(self.rgb_files)

    def frame(self, i: int) -> RGBDFrame:
        """Frame ``i`` as an :class:`RGBDFrame` (rgb uint8 RGB, depth float32 metres, NaN = no reading)."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"i: expected an index in [0, {n}), got {i}")
        rgb = read_rgb8(self.rgb_files[i])
        raw = read_depth16(self.depth_files[i])
        intr = self.intrinsics
        for path, shape in ((self.rgb_files[i], rgb.shape[:2]), (self.depth_files[i], raw.shape)):
            if shape != (intr.height, intr.width):
                raise bad_file(path, f"image size {shape[1]}x{shape[0]} differs from the intrinsics' {intr.width}x{intr.height}")
        return frame_from_numpy(rgb, raw_depth_to_metres(raw, self.depth_scale), intr)


def _read_intrinsics_json(path) -> tuple[Intrinsics, float]:
    try:
        d = json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise bad_file(path, f"malformed JSON ({e})") from None
    if not isinstance(d, dict):
        raise bad_file(path, "expected a JSON object")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in d]
    if missing:
        raise bad_file(path, f"missing key(s) {', '.join(missing)}")
    try:
        vals = {k: float(d[k]) for k in ("fx", "fy", "cx", "cy")}
        w, h = int(d.get("width", 640)), int(d.get("height", 480))
        scale = float(d.get("depth_scale", TUM_DEPTH_SCALE))
    except (TypeError, ValueError) as e:
        raise bad_file(path, f"non-numeric value ({e})") from None
    if vals["fx"] <= 0 or vals["fy"] <= 0 or w <= 0 or h <= 0 or scale <= 0:
        raise bad_file(path, "fx, fy, width, height and depth_scale must be > 0")
    return Intrinsics(vals["fx"], vals["fy"], vals["cx"], vals["cy"], w, h), scale


def load_tum_sequence(folder, max_dt: float = 0.02) -> TumSequence:
    """Index a TUM RGB-D sequence folder (see the module docstring); images are not read yet.

    Raises:
      FileNotFoundError for a missing folder; ValueError naming the file for a missing/malformed ``rgb.txt`` or
      ``depth.txt``, a listed image that does not exist, a malformed ``groundtruth.txt``/``intrinsics.json``,
      or no colour/depth pair within ``max_dt``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    lists = {}
    for name in ("rgb.txt", "depth.txt"):
        p = folder / name
        if not p.is_file():
            raise bad_file(folder, f"not a TUM RGB-D sequence: {name} is missing")
        lists[name] = read_tum_file_list(p)
    (t_rgb, f_rgb), (t_dep, f_dep) = lists["rgb.txt"], lists["depth.txt"]
    pairs = associate(t_rgb, t_dep, max_dt)
    if len(pairs) == 0:
        raise bad_file(folder, f"no colour/depth pair within max_dt={max_dt} s ({len(t_rgb)} colour, {len(t_dep)} depth images)")
    rgb_files = tuple(folder / f_rgb[i] for i in pairs[:, 0])
    depth_files = tuple(folder / f_dep[j] for j in pairs[:, 1])
    for listing, files in (("rgb.txt", rgb_files), ("depth.txt", depth_files)):
        absent = [f for f in files if not f.is_file()]
        if absent:
            raise bad_file(folder / listing, f"{len(absent)} listed image(s) missing, e.g. {absent[0]}")
    ts = t_rgb[pairs[:, 0]]
    n = len(ts)
    pos = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    has = np.zeros(n, bool)
    gt_path = folder / "groundtruth.txt"
    if gt_path.is_file():
        gt = read_tum_trajectory(gt_path)
        order = np.argsort(gt.timestamps, kind="stable")
        gts = gt.timestamps[order]
        k = np.clip(np.searchsorted(gts, ts), 1, len(gts) - 1) if len(gts) > 1 else np.zeros(n, int)
        if len(gts) > 1:
            k = np.where(np.abs(gts[k - 1] - ts) <= np.abs(gts[k] - ts), k - 1, k)
        has = np.abs(gts[k] - ts) < max_dt
        pos[has] = gt.positions[order][k[has]]
        quat[has] = gt.quaternions[order][k[has]]
    intr_path = folder / "intrinsics.json"
    if intr_path.is_file():
        intr, scale = _read_intrinsics_json(intr_path)
        source = "intrinsics.json"
    else:
        intr, scale = Intrinsics(**FREIBURG_DEFAULT), TUM_DEPTH_SCALE
        source = "freiburg-default"  # an assumption, recorded in the result (floorjax info prints it)
    return TumSequence(folder, rgb_files, depth_files, ts, t_dep[pairs[:, 1]], pos, quat, has, intr, scale, source)
