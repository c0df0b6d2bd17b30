"""Floor ground truth on the five real RGB-D frames, computed once (numpy/scipy only, no Open3D, no floorjax RANSAC).

Used by the PCAM, colour-segmentation and plane experiments/tests to score floor masks and floor planes.

    from _floor_truth import real_frames, floor_truth, score_mask
    for dataset, name, rgb, depth, intr in real_frames(data_dir, PCL_DATASETS):
        coeffs, mask = floor_truth(name, rgb, depth, intr)

``real_frames(data_dir, datasets=ALL_DATASETS)`` -> list of ``RealFrame(dataset, name, rgb, depth, intr)``:
  dataset: ``pcl_seq``, ``five_people``, ``office1``, ``home``, ``tum_fr2_desk``, ``nyu_basement``;
  name: ``"five_people"``, ``"office1"``, ``"frame_20121214T142255.814212"`` (and the two other tiff frames),
  ``home`` ``"1"``..``"5"``, ``tum_fr2_desk`` ``"1"``, ``"2"``, ``nyu_basement`` ``"basement"``;
  rgb: ``(H, W, 3)`` uint8, RGB order; depth: ``(H, W)`` float32 metres along z, NaN = no reading;
  intr: :class:`floorjax.core.camera.Intrinsics` (525/525, principal point from the loader).

``floor_truth(name, rgb, depth, intr)`` -> ``(coeffs, mask)``:
  coeffs: ``(4,)`` float64 ``a b c d`` with a unit normal pointing up, towards the camera, so ``d > 0`` is the
  camera height above the floor (metres); camera frame (x right, y down, z forward). PCL's convention for
  five_people has the opposite sign: compare with the angle between normals and ``|d|``.
  mask: ``(H, W)`` bool, True where the pixel's 3-D point is on the floor. Pixels without depth are False
  (unknown, not "not floor"): score on ``np.isfinite(depth)`` pixels, see :func:`score_mask`.
Results are cached in ``results/floor_truth/<name>.npz`` (keyed by a digest of the depth image and METHOD_VERSION).

Method ("careful fit", independent of floorjax and Open3D):
  1. back-project the valid depth pixels; sequential RANSAC (numpy, fixed seed, 3000 hypotheses, 2 cm) over a
     30k-point subsample extracts up to 8 candidate planes of >= 1.5 % of the points;
  2. each candidate is oriented towards the camera; floor candidates have a normal within 60 degrees of the
     image's "up" (-y: the camera is upright, its pitch may be anything in [-60, 60] degrees: the tiff frames look
     down ~45 degrees, so their far wall's normal points to +y and is excluded) and almost no points below them
     (a supporting plane: < 1 % of the points more than 5 cm under it);
     the floor is the lowest (largest d) such candidate;
  3. refinement: 5 rounds of total least squares (eigh of the inlier scatter) over ALL valid pixels within 2 cm
     of the plane whose local surface normal (eigenvector of a 9x9 window's scatter) is defined, then a fixed point:
     the plane is the TLS fit of exactly the pixels it labels floor (iterated until the mask stops changing);
  4. mask: ``|distance| <= 1.5 cm + 3 sigma_perp(z)``, with Kinect depth noise sigma_z = 1.425e-3 z^2
     (Khoshelham & Elberink 2012) projected on the plane normal (sigma_perp = sigma_z |n . (x/z, y/z, 1)|), and
     local normal within 35 degrees of the plane's where the window gives one (so the lower few centimetres
     of boxes, feet and walls are not floor); connected components under 60 pixels are dropped.

Conditioning: office1's floor is seen only 3-5 m away, so its offset *at the camera origin* moves by 2-4 cm
between fits to the near and far halves of the floor (0.4-0.6 degrees); at the floor's centroid the halves agree
within 6 mm. ``plane_error(..., point=centroid)`` measures there; the tiff frames and five_people are well
conditioned (halves agree within 5 mm at the origin).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the cache of :func:`floor_truth`; under ``$FLOORJAX_RESULTS_DIR`` when set (a smoke run writes nothing in the repo)
CACHE = Path(os.environ.get("FLOORJAX_RESULTS_DIR") or ROOT / "results") / "floor_truth"
METHOD_VERSION = 1

#: the frozen per-pixel truth (made once by experiments/make_floor_truth.py): <dataset>/<frame>.png + .json
TRUTH_DIR = ROOT / "tests" / "data" / "truth"
TRUTH_FLOOR, TRUTH_NOT_FLOOR, TRUTH_UNKNOWN = 255, 0, 128

TIFF_STAMPS = ("20121214T142255.814212", "20121214T142256.068683", "20121214T142256.332395")


# ----------------------------------------------------------------------------------------------- loading
#: every real dataset (floorjax.io.datasets.DATASETS order) and the original five-frame PCL subset
ALL_DATASETS = ("pcl_seq", "five_people", "office1", "home", "tum_fr2_desk", "nyu_basement")
PCL_DATASETS = ("pcl_seq", "five_people", "office1")


class RealFrame(NamedTuple):
    """One real frame: ``dataset`` (one of :data:`ALL_DATASETS`), ``name`` (unique within its dataset; the PCL
    frames keep their historical names), ``rgb`` (H, W, 3) uint8 RGB, ``depth`` (H, W) float32 m NaN = none,
    ``intr`` :class:`floorjax.core.camera.Intrinsics`."""

    dataset: str
    name: str
    rgb: np.ndarray
    depth: np.ndarray
    intr: object


def real_frames(data_dir, datasets=ALL_DATASETS) -> list[RealFrame]:
    """The real frames of ``datasets`` (default all six; 14 frames) as :class:`RealFrame`s, loaded by
    :func:`floorjax.io.real_rgbd_frames` (the NYU frame registered with the NYU toolbox calibration)."""
    from floorjax.io import real_rgbd_frames

    return [RealFrame(f.dataset, f.name, np.asarray(f.frame.rgb), np.asarray(f.frame.depth, np.float32),
                      f.frame.intrinsics) for f in real_rgbd_frames(Path(data_dir), datasets)]


# ----------------------------------------------------------------------------------------------- geometry
def _points(depth, intr):
    h, w = depth.shape
    fx, fy, cx, cy = (float(getattr(intr, k)) for k in ("fx", "fy", "cx", "cy"))
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth.astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 0.0)
    rays = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], -1)
    return rays * z[..., None], valid, rays


def _local_normals(xyz, valid, size=9):
    """Per-pixel normals: smallest-eigenvalue eigenvector of the scatter of the valid points in a ``size x size``
    window (box moments via ``scipy.ndimage.uniform_filter``). ``ok`` is False with fewer than 60 % valid
    neighbours or when the window is not planar (smallest eigenvalue > 20 % of the middle one)."""
    from scipy.ndimage import uniform_filter

    w = valid.astype(np.float64)
    p = np.where(valid[..., None], xyz, 0.0)
    m0 = uniform_filter(w, size, mode="constant")
    safe = np.maximum(m0, 1e-9)
    mean = np.stack([uniform_filter(p[..., i], size, mode="constant") for i in range(3)], -1) / safe[..., None]
    cov = np.empty(xyz.shape[:2] + (3, 3))
    for i in range(3):
        for j in range(i, 3):
            c = uniform_filter(p[..., i] * p[..., j], size, mode="constant") / safe - mean[..., i] * mean[..., j]
            cov[..., i, j] = cov[..., j, i] = c
    vals, vecs = np.linalg.eigh(cov)
    n = vecs[..., :, 0]
    ok = valid & (m0 >= 0.6) & (vals[..., 0] <= 0.2 * np.maximum(vals[..., 1], 1e-12))
    return np.where(ok[..., None], n, 0.0), ok


def _fit_tls(p):
    c = p.mean(0)
    q = p - c
    _, vecs = np.linalg.eigh(q.T @ q)
    n = vecs[:, 0]
    return n, -n @ c


def _orient_up(n, d):
    # towards the camera (origin): signed distance of the origin = d must be positive
    return (n, d) if d >= 0 else (-n, -d)


def _ransac_candidates(pts, rng, *, n_planes=8, hyps=3000, thr=0.02, min_frac=0.015):
    planes = []
    remaining = np.ones(len(pts), bool)
    min_size = int(min_frac * len(pts))
    for _ in range(n_planes):
        idx = np.flatnonzero(remaining)
        if len(idx) < max(min_size, 3):
            break
        P = pts[idx]
        s = rng.integers(0, len(P), size=(hyps, 3))
        a, b, c = P[s[:, 0]], P[s[:, 1]], P[s[:, 2]]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n, axis=1)
        good = nn > 1e-9
        n = n[good] / nn[good, None]
        d = -np.sum(n * a[good], 1)
        best, best_cnt = None, -1
        for i0 in range(0, len(n), 500):
            dist = np.abs(P @ n[i0:i0 + 500].T + d[i0:i0 + 500])
            cnt = (dist < thr).sum(0)
            j = int(cnt.argmax())
            if cnt[j] > best_cnt:
                best_cnt, best = cnt[j], (n[i0 + j], d[i0 + j])
        if best_cnt < min_size:
            break
        inl = np.abs(P @ best[0] + best[1]) < thr
        nr, dr = _fit_tls(P[inl])
        inl = np.abs(P @ nr + dr) < thr
        planes.append((*_orient_up(nr, dr), int(inl.sum())))
        remaining[idx[inl]] = False
    return planes


def compute_floor_truth(rgb, depth, intr, *, seed: int = 0, below_max: float = 0.01, hyps: int = 3000):
    """The uncached computation (see the module docstring). Returns ``(coeffs (4,), mask (H, W), info dict)``.

    ``below_max``: the largest fraction of points more than 5 cm under a floor candidate (step 2; 0.01 here,
    0.03 in ``make_floor_truth.py``, where TUM fr2's noisy far floor puts 1.9 % of the points under its own plane).
    ``hyps``: RANSAC hypotheses per candidate plane (step 1; the frozen truth uses 3000, smoke runs fewer)."""
    from scipy import ndimage

    depth = np.asarray(depth, np.float32)
    xyz, valid, rays = _points(depth, intr)
    pts_all = xyz[valid]
    if len(pts_all) < 100:
        raise ValueError(f"depth: expected >= 100 valid pixels, got {len(pts_all)}")
    rng = np.random.default_rng(seed)
    sub = pts_all[rng.choice(len(pts_all), size=min(30000, len(pts_all)), replace=False)]
    cands = _ransac_candidates(sub, rng, hyps=hyps)
    up_img = np.array([0.0, -1.0, 0.0])
    floor = None
    info = {"candidates": []}
    for n, d, cnt in cands:
        below = np.mean(sub @ n + d < -0.05)
        ok = (n @ up_img > np.cos(np.radians(60))) and below < below_max
        info["candidates"].append({"normal": n.tolist(), "d": float(d), "inliers": cnt, "below": float(below), "floor_ok": bool(ok)})
        if ok and (floor is None or d > floor[1]):
            floor = (n, d)
    if floor is None:
        raise RuntimeError("no floor candidate found")
    n, d = floor
    normals, nok = _local_normals(xyz, valid)
    for _ in range(5):
        dist = xyz @ n + d
        agree = ~nok | (np.abs(normals @ n) > np.cos(np.radians(30)))
        inl = valid & (np.abs(dist) < 0.02) & agree & nok
        n, d = _orient_up(*_fit_tls(xyz[inl]))
    def label(n, d):
        dist = xyz @ n + d
        sigma_perp = 1.425e-3 * np.nan_to_num(depth.astype(np.float64)) ** 2 * np.abs(rays @ n)
        tol = 0.015 + 3.0 * sigma_perp
        agree = ~nok | (np.abs(normals @ n) > np.cos(np.radians(35)))
        mask = valid & (np.abs(dist) <= tol) & agree
        lab, nlab = ndimage.label(mask)
        if nlab:
            sizes = ndimage.sum(mask, lab, index=np.arange(1, nlab + 1))
            keep = np.zeros(nlab + 1, bool)
            keep[1:] = sizes >= 60
            mask = keep[lab]
        return mask, dist

    # fixed point: the plane is the TLS fit of the pixels it labels floor (stops when the mask stops changing)
    mask, dist = label(n, d)
    for _ in range(10):
        n, d = _orient_up(*_fit_tls(xyz[mask]))
        new_mask, dist = label(n, d)
        changed = int(np.sum(new_mask != mask))
        mask = new_mask
        if changed == 0:
            break
    info["mask_changed_last"] = changed
    info.update(fit_inliers=int(inl.sum()), mask_pixels=int(mask.sum()), rms=float(np.sqrt(np.mean(dist[mask] ** 2))))
    info.update(normals=normals, normals_ok=nok)
    return np.concatenate([n, [d]]), mask, info


def _digest(depth) -> str:
    d = np.nan_to_num(np.asarray(depth, np.float32), nan=-1.0)
    return hashlib.sha1(d.tobytes()).hexdigest()[:16] + f"-v{METHOD_VERSION}"


def floor_truth(name: str, rgb, depth, intr, *, cache_dir: Path | None = None, recompute: bool = False):
    """``(coeffs (4,) float64 unit normal up / towards the camera with d > 0, mask (H, W) bool)``; cached."""
    cache_dir = Path(cache_dir) if cache_dir is not None else CACHE
    path = cache_dir / f"{name}.npz"
    key = _digest(depth)
    if path.exists() and not recompute:
        z = np.load(path)
        if str(z["key"]) == key:
            return z["coeffs"], z["mask"]
    coeffs, mask, _ = compute_floor_truth(rgb, depth, intr)
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, coeffs=coeffs, mask=mask, key=np.array(key))
    tmp.replace(path)
    return coeffs, mask


class Truth(NamedTuple):
    """A frozen truth: ``labels`` (H, W) uint8 (255 floor, 0 not floor, 128 unknown), ``plane`` (4,) float64
    ``a b c d`` (camera frame, unit normal up towards the camera, ``d`` camera height m), ``meta`` (the JSON)."""

    labels: np.ndarray
    plane: np.ndarray
    meta: dict

    @property
    def floor(self) -> np.ndarray:
        """(H, W) bool: truth says floor."""
        return self.labels == TRUTH_FLOOR

    @property
    def known(self) -> np.ndarray:
        """(H, W) bool: truth says floor or not floor (not unknown)."""
        return self.labels != TRUTH_UNKNOWN


def load_truth(dataset: str, frame: str, truth_dir: Path | None = None) -> Truth:
    """The frozen truth of one real frame (``tests/data/truth/<dataset>/<frame>.png`` and ``.json``).

    Raises FileNotFoundError naming the file when it is missing, ValueError when the PNG is not a one-channel
    uint8 image of the three values."""
    import json

    import cv2

    base = Path(truth_dir) if truth_dir is not None else TRUTH_DIR
    png, js = base / dataset / f"{frame}.png", base / dataset / f"{frame}.json"
    for p in (png, js):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no frozen truth (run experiments/make_floor_truth.py)")
    labels = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    if labels is None or labels.ndim != 2 or labels.dtype != np.uint8:
        raise ValueError(f"{png}: expected a one-channel uint8 PNG")
    bad = ~np.isin(labels, (TRUTH_FLOOR, TRUTH_NOT_FLOOR, TRUTH_UNKNOWN))
    if bad.any():
        raise ValueError(f"{png}: expected only the values 0, 128, 255, got {np.unique(labels[bad])[:5]}")
    meta = json.loads(js.read_text())
    return Truth(labels, np.asarray(meta["plane"], np.float64), meta)


def score_mask(pred, truth, depth) -> dict:
    """Precision, recall, IoU, F1 of a predicted floor mask against the truth on pixels that have depth."""
    known = np.isfinite(np.asarray(depth)) & (np.asarray(depth) > 0)
    p = np.asarray(pred, bool) & known
    t = np.asarray(truth, bool) & known
    tp = float(np.sum(p & t))
    fp = float(np.sum(p & ~t))
    fn = float(np.sum(~p & t))
    prec = tp / max(tp + fp, 1.0)
    rec = tp / max(tp + fn, 1.0)
    return {
        "precision": prec, "recall": rec, "iou": tp / max(tp + fp + fn, 1.0),
        "f1": 2 * prec * rec / max(prec + rec, 1e-12), "pixels": int(known.sum()),
    }


def plane_error(coeffs, truth_coeffs, point=None) -> tuple[float, float]:
    """``(angle_deg, offset_m)`` between two planes, orientation ignored.

    offset: difference of the planes' distances to ``point`` (default: the camera origin), i.e. ``| |d1| - |d2| |``
    for unit normals oriented the same way."""
    a = np.asarray(coeffs, np.float64)
    b = np.asarray(truth_coeffs, np.float64)
    a = a / np.linalg.norm(a[:3])
    b = b / np.linalg.norm(b[:3])
    if a[:3] @ b[:3] < 0:
        a = -a
    ang = float(np.degrees(np.arccos(np.clip(a[:3] @ b[:3], -1.0, 1.0))))
    p = np.zeros(3) if point is None else np.asarray(point, np.float64)
    return ang, float(abs((a[:3] @ p + a[3]) - (b[:3] @ p + b[3])))


if __name__ == "__main__":  # recompute and print a summary; overlays with --png DIR
    import argparse
    import sys

    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--png", default=None)
    args = ap.parse_args()
    for _, name, rgb, depth, intr in real_frames(args.data, PCL_DATASETS):
        coeffs, mask, info = compute_floor_truth(rgb, depth, intr)
        floor_truth(name, rgb, depth, intr, recompute=True)
        print(name, np.round(coeffs, 5), info["mask_pixels"], "rms", round(info["rms"], 4), "changed", info["mask_changed_last"])
        for c in info["candidates"]:
            print("   ", np.round(c["normal"], 3), round(c["d"], 3), c["inliers"], round(c["below"], 3), c["floor_ok"])
        if args.png:
            import cv2

            over = rgb.copy()
            over[mask] = (0.5 * over[mask] + [0, 127, 0]).astype(np.uint8)
            over[~np.isfinite(depth)] = (0.5 * over[~np.isfinite(depth)] + [60, 0, 60]).astype(np.uint8)
            cv2.imwrite(str(Path(args.png) / f"{name}.png"), over[..., ::-1])
