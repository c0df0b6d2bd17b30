"""Loaders for the real RGB-D datasets in ``../shared/data`` (host-side numpy; never traced).

Every loader returns an :class:`RGBDFrame` (rgb uint8 RGB ``(h, w, 3)``, depth float32 metres along the camera z
axis ``(h, w)`` with NaN = no reading, camera frame x right, y down, z forward) registered to the colour image.

Datasets (``real_rgbd_frames(data_dir)`` lists them all, in this order):

- ``pcl_seq``: the three PCL grabber tiff pairs (``pcl/frame_*_{rgb,depth}.tiff``, mm, grabber XML intrinsics);
- ``five_people``, ``office1``: organized PCL clouds (``pcl/*.pcd``; depth = z, intrinsics fitted to the cloud);
- ``home``: ``rgbd/home/{color,depth}/<i>.{png,pgm}``, 16-bit PGM depth in millimetres (0 = none), registered,
  intrinsics fx 518.0, fy 519.0, cx 325.5, cy 253.5 (:data:`HOME_INTRINSICS`); ``pose.txt`` camera-to-world;
- ``tum_fr2_desk``: ``rgbd/tum_fr2_desk/<i>.png`` + ``<i>_depth.png``, uint16 / 5000 = metres, registered,
  TUM freiburg2 intrinsics fx 520.9, fy 521.0, cx 325.1, cy 249.7 (:data:`TUM_FR2_INTRINSICS`);
- ``nyu_basement``: one raw NYU Depth v2 frame (``NYU_color.ppm``, ``NYU_depth.pgm``): raw Kinect disparity,
  little-endian despite the PGM header, 2047 = none, metres = 351.3 / (1092.5 - d); NOT registered. It is
  registered here as the NYU toolbox's ``project_depth_map.m`` does (:func:`register_nyu_depth`): undistort the
  depth pixels with the depth camera's model, back-project with the depth intrinsics, move into the colour
  camera (``p_rgb = R p_d + T``), project with the colour intrinsics into the *undistorted* colour image, keep
  the nearest point per pixel (z-buffer). The colour image is undistorted with the colour camera's model
  (bilinear), so the returned frame is an ideal pinhole with the colour intrinsics (:data:`NYU_CALIB`).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from floorjax.core.camera import Intrinsics, RGBDFrame, frame_from_numpy
from floorjax.io._files import bad_file, read_text, require_file
from floorjax.io._images import raw_depth_to_metres, read_depth16, read_rgb8
from floorjax.io.pcd import load_pcd_frame
from floorjax.io.pcl_tiff import list_pcl_frames, load_pcl_frame

DATASETS = ("pcl_seq", "five_people", "office1", "home", "tum_fr2_desk", "nyu_basement")

#: home (slambook2 ch5/rgbd; NYU-like): (fx, fy, cx, cy) pixels, 640x480; depth in millimetres
HOME_INTRINSICS = (518.0, 519.0, 325.5, 253.5)
HOME_DEPTH_SCALE = 0.001
#: TUM RGB-D freiburg2 calibration (fx, fy, cx, cy); depth uint16 / 5000 = metres
TUM_FR2_INTRINSICS = (520.9, 521.0, 325.1, 249.7)
TUM_DEPTH_SCALE = 1.0 / 5000.0

#: The NYU Depth v2 toolbox's ``camera_params.m`` (Silberman et al.), 640x480. Distortion (k1, k2, p1, p2, k3) in
#: OpenCV / Bouguet order. ``rotation_rows`` is the 9-vector the toolbox lists; MATLAB reads it column-major and
#: sets ``R = inv(R')`` (with an overall sign that cancels in the projection), i.e. ``R = inv(V)`` for ``V`` the
#: 9-vector read row-major; the toolbox adds ``T = [t_x, t_z, t_y]`` (its variable order) with the same sign, so
#: ``p_rgb = inv(V) p_depth - (t_x, t_z, t_y)``.
NYU_CALIB = {
    "rgb_intrinsics": (5.1885790117450188e02, 5.1946961112127485e02, 3.2558244941119034e02, 2.5373616633400465e02),
    "rgb_distortion": (2.0796615318809061e-01, -5.8613825163911781e-01, 7.2231363135888329e-04,
                       1.0479627195765181e-03, 4.9856986684705107e-01),
    "depth_intrinsics": (5.8262448167737955e02, 5.8269103270988637e02, 3.1304475870804731e02, 2.3844389626620386e02),
    "depth_distortion": (-9.9897236553084481e-02, 3.9065324602765344e-01, 1.9290592870229277e-03,
                         -1.9422022475975055e-03, -5.1031725053400578e-01),
    "rotation_rows": (9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03,
                      -5.0359919480810989e-03, 9.9998051861143999e-01, -3.6879781309514218e-03,
                      -4.3196624923060242e-03, 3.6662365748484798e-03, 9.9998394948385538e-01),
    "t_x": 2.5031875059141302e-02, "t_y": 6.6238747008330102e-04, "t_z": -2.9342312935846411e-04,
    "depth_param1": 351.3, "depth_param2": 1092.5, "max_depth": 10.0, "min_depth": 0.3, "no_reading": 2047,
}


class NamedFrame(NamedTuple):
    """One real frame: its dataset (one of :data:`DATASETS`), its name inside the dataset, the frame."""

    dataset: str
    name: str
    frame: RGBDFrame


def _intr(vals, w, h) -> Intrinsics:
    return Intrinsics(*(float(v) for v in vals), w, h)


def _pair(rgb_path, depth_path, intrinsics, scale) -> RGBDFrame:
    rgb = read_rgb8(rgb_path)
    raw = read_depth16(depth_path)
    if rgb.shape[:2] != raw.shape:
        raise bad_file(depth_path, f"depth size {raw.shape[1]}x{raw.shape[0]} differs from colour {rgb_path} "
                                   f"size {rgb.shape[1]}x{rgb.shape[0]}")
    h, w = raw.shape
    return frame_from_numpy(rgb, raw_depth_to_metres(raw, scale), _intr(intrinsics, w, h))


def load_home_frame(folder, index: int) -> RGBDFrame:
    """Frame ``index`` (1-based, as the files are named) of the ``home`` dataset: ``color/<i>.png`` (BGR on disk)
    and ``depth/<i>.pgm`` (16-bit PGM, millimetres, 0 = no reading), intrinsics :data:`HOME_INTRINSICS`."""
    folder = Path(folder)
    return _pair(folder / "color" / f"{index}.png", folder / "depth" / f"{index}.pgm", HOME_INTRINSICS, HOME_DEPTH_SCALE)


def read_home_poses(path) -> np.ndarray:
    """``(N, 7)`` float64 ``tx ty tz qx qy qz qw`` (camera to world) from ``home/pose.txt``, one line a frame."""
    rows = []
    for lineno, line in enumerate(read_text(path).splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) != 7:
            raise bad_file(path, f"expected 7 numbers 'tx ty tz qx qy qz qw', got {len(tok)}", line=lineno)
        try:
            rows.append([float(t) for t in tok])
        except ValueError:
            raise bad_file(path, f"expected numbers, got {s!r}", line=lineno) from None
    return np.asarray(rows, np.float64).reshape(-1, 7)


def load_tum_pair(rgb_png, depth_png, intrinsics=TUM_FR2_INTRINSICS, *, depth_scale: float = TUM_DEPTH_SCALE) -> RGBDFrame:
    """A registered TUM RGB-D colour/depth pair (depth uint16 ``* depth_scale`` metres, 0 = none); intrinsics
    ``(fx, fy, cx, cy)``, default the freiburg2 calibration."""
    return _pair(rgb_png, depth_png, intrinsics, depth_scale)


# ------------------------------------------------------------------------------------------------ NYU raw
def read_nyu_raw_depth(path) -> np.ndarray:
    """``(h, w)`` uint16 raw Kinect disparity from an NYU raw ``.pgm``: the header says P5 / maxval 65535 but the
    samples are little-endian (the PGM standard is big-endian), so the bytes are read directly."""
    p = require_file(path)
    data = p.read_bytes()
    tok, pos = [], 0
    while len(tok) < 4:  # magic, width, height, maxval separated by whitespace (comments allowed)
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            while pos < len(data) and data[pos:pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos:pos + 1].isspace():
            pos += 1
        if start == pos:
            raise bad_file(p, "truncated PGM header")
        tok.append(data[start:pos])
    pos += 1  # exactly one whitespace byte before the samples
    if tok[0] != b"P5":
        raise bad_file(p, f"expected a binary PGM (P5), got magic {tok[0]!r}")
    try:
        w, h, maxval = (int(t) for t in tok[1:])
    except ValueError:
        raise bad_file(p, f"PGM header: expected integers, got {tok[1:]}") from None
    if maxval < 256:
        raise bad_file(p, f"expected 16-bit samples (maxval > 255), got maxval {maxval}")
    need = 2 * w * h
    if len(data) - pos < need:
        raise bad_file(p, f"truncated: {w}x{h} 16-bit samples need {need} bytes, file has {len(data) - pos}")
    return np.frombuffer(data, "<u2", count=w * h, offset=pos).reshape(h, w).copy()


def nyu_disparity_to_metres(raw: np.ndarray, calib: dict = NYU_CALIB) -> np.ndarray:
    """``(h, w)`` float32 metres ``= 351.3 / (1092.5 - d)``; the no-reading code (2047) and values outside
    ``[min_depth, max_depth]`` (0.3-10 m, as the toolbox) become NaN."""
    d = np.asarray(raw, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = calib["depth_param1"] / (calib["depth_param2"] - d)
    ok = (d != calib["no_reading"]) & np.isfinite(z) & (z >= calib["min_depth"]) & (z <= calib["max_depth"])
    return np.where(ok, z, np.nan).astype(np.float32)


def _k(vals) -> np.ndarray:
    fx, fy, cx, cy = vals
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def nyu_depth_to_rgb_transform(calib: dict = NYU_CALIB) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), T (3,))`` with ``p_rgb = R @ p_depth + T`` (metres, camera frames x right, y down, z forward)."""
    v = np.asarray(calib["rotation_rows"], np.float64).reshape(3, 3)
    return np.linalg.inv(v), -np.array([calib["t_x"], calib["t_z"], calib["t_y"]])


def register_nyu_depth(depth_m: np.ndarray, calib: dict = NYU_CALIB, out_shape: tuple[int, int] | None = None) -> np.ndarray:
    """Raw-camera depth (metres, NaN = none) -> depth registered to the undistorted colour image.

    Each depth pixel centre is undistorted with the depth camera's model (``cv2.undistortPoints``), lifted to
    ``z * (x_n, y_n, 1)``, moved by :func:`nyu_depth_to_rgb_transform`, projected with the colour intrinsics and
    rounded to the nearest pixel; where several land on one pixel the nearest (smallest z) wins. Pixels nothing
    lands on stay NaN (no interpolation: depth is never blended across an edge).

    Returns ``(H, W)`` float32 metres along the colour camera's z axis, ``out_shape`` default the input's.
    """
    import cv2

    depth_m = np.asarray(depth_m, np.float64)
    if depth_m.ndim != 2:
        raise ValueError(f"depth_m: expected (h, w), got shape {depth_m.shape}")
    h, w = depth_m.shape
    H, W = out_shape or (h, w)
    vv, uu = np.nonzero(np.isfinite(depth_m) & (depth_m > 0))
    z = depth_m[vv, uu]
    pix = np.stack([uu, vv], -1).astype(np.float64).reshape(-1, 1, 2)
    norm = cv2.undistortPoints(pix, _k(calib["depth_intrinsics"]), np.asarray(calib["depth_distortion"])).reshape(-1, 2)
    p = np.column_stack([norm * z[:, None], z])
    R, T = nyu_depth_to_rgb_transform(calib)
    q = p @ R.T + T
    fx, fy, cx, cy = calib["rgb_intrinsics"]
    front = q[:, 2] > 1e-6
    q = q[front]
    u = np.rint(fx * q[:, 0] / q[:, 2] + cx).astype(np.int64)
    v = np.rint(fy * q[:, 1] / q[:, 2] + cy).astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, zq = u[inside], v[inside], q[inside, 2]
    out = np.full(H * W, np.inf)
    np.minimum.at(out, v * W + u, zq)
    out = np.where(np.isfinite(out), out, np.nan)
    return out.reshape(H, W).astype(np.float32)


def load_nyu_raw_frame(color_ppm, depth_pgm, calib: dict = NYU_CALIB) -> RGBDFrame:
    """A raw NYU Depth v2 frame, registered (see the module docstring): colour undistorted with the colour
    camera's model, depth from disparity (:func:`nyu_disparity_to_metres`) registered by
    :func:`register_nyu_depth`; intrinsics the colour camera's (``calib["rgb_intrinsics"]``)."""
    import cv2

    rgb = read_rgb8(color_ppm)
    raw = read_nyu_raw_depth(depth_pgm)
    h, w = rgb.shape[:2]
    if raw.shape != (h, w):
        raise bad_file(depth_pgm, f"depth size {raw.shape[1]}x{raw.shape[0]} differs from colour {color_ppm} size {w}x{h}")
    k = _k(calib["rgb_intrinsics"])
    rgb_u = cv2.undistort(rgb, k, np.asarray(calib["rgb_distortion"]), None, k)
    depth = register_nyu_depth(nyu_disparity_to_metres(raw, calib), calib, (h, w))
    return frame_from_numpy(np.ascontiguousarray(rgb_u), depth, _intr(calib["rgb_intrinsics"], w, h))


# ------------------------------------------------------------------------------------------------ all of them
def real_rgbd_frames(data_dir, datasets=DATASETS) -> list[NamedFrame]:
    """Every real RGB-D frame under ``data_dir`` (the shared data folder) as :class:`NamedFrame`s, in the order
    of :data:`DATASETS` (frames within a dataset by name). Frame names: the PCL tiff stem (``frame_<time>``),
    ``five_people``, ``office1``, ``home`` ``"1"``..``"5"``, ``tum_fr2_desk`` ``"1"``, ``"2"``, ``nyu_basement``
    ``"basement"``.

    Raises:
      ValueError: an unknown dataset name. FileNotFoundError: a dataset's files are missing.
    """
    data_dir = Path(data_dir)
    unknown = [d for d in datasets if d not in DATASETS]
    if unknown:
        raise ValueError(f"datasets: expected names from {DATASETS}, got {unknown}")
    out = []
    for ds in datasets:
        if ds == "pcl_seq":
            pairs = list_pcl_frames(data_dir / "pcl")
            if not pairs:
                raise FileNotFoundError(f"{data_dir / 'pcl'}: no *_rgb.tiff / *_depth.tiff pairs")
            out += [NamedFrame(ds, p.stem, load_pcl_frame(p.rgb, p.depth)) for p in pairs]
        elif ds in ("five_people", "office1"):
            out.append(NamedFrame(ds, ds, load_pcd_frame(data_dir / "pcl" / f"{ds}.pcd")))
        elif ds == "home":
            folder = data_dir / "rgbd" / "home"
            idx = sorted(int(p.stem) for p in (folder / "color").glob("*.png") if p.stem.isdigit()) if folder.is_dir() else []
            if not idx:
                raise FileNotFoundError(f"{folder / 'color'}: no <i>.png frames")
            out += [NamedFrame(ds, str(i), load_home_frame(folder, i)) for i in idx]
        elif ds == "tum_fr2_desk":
            folder = data_dir / "rgbd" / "tum_fr2_desk"
            idx = sorted(int(p.stem) for p in folder.glob("*.png") if p.stem.isdigit()) if folder.is_dir() else []
            if not idx:
                raise FileNotFoundError(f"{folder}: no <i>.png frames")
            out += [NamedFrame(ds, str(i), load_tum_pair(folder / f"{i}.png", folder / f"{i}_depth.png")) for i in idx]
        else:  # nyu_basement
            folder = data_dir / "rgbd" / "nyu_basement"
            out.append(NamedFrame(ds, "basement", load_nyu_raw_frame(folder / "NYU_color.ppm", folder / "NYU_depth.pgm")))
    return out
