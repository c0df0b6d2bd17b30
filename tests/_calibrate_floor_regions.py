"""Independent floor references for the real-frame calibration tests (issue 18), frozen as data.

Each real frame of ``../shared/data`` with a visible floor gets hand-picked pixel boxes ``(row0, row1, col0, col1)``
(half-open) that lie on bare floor: chosen by eye on the colour image and its depth map, and checked by overlay
(``experiments/calibrate_real.py --regions`` draws them). The reference floor is a **plain numpy SVD plane fit** of
the boxes' back-projected pixels (total least squares, no RANSAC, no floorjax code beyond the file loader), then
``TRIM_ROUNDS`` trims: pixels more than ``TRIM_M`` from the last fit (mis-registered depth at an edge, a stray
foot) are dropped and the plane refitted on the rest. The fraction trimmed is reported so a box that strays off the floor shows.

Frames: the three PCL tiff frames, five_people, office1 (PCL), home 1..5 (16-bit PGM mm, 518/519/325.5/253.5) and
the two TUM freiburg2 desk frames (PNG / 5000, 520.9/521.0/325.1/249.7).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TRIM_M = 0.04
TRIM_ROUNDS = 5
HOME_INTR = (518.0, 519.0, 325.5, 253.5)
DESK_INTR = (520.9, 521.0, 325.1, 249.7)
_STAMPS = ("20121214T142255.814212", "20121214T142256.068683", "20121214T142256.332395")

#: name -> (loader kwargs relative to the data folder, floor boxes (r0, r1, c0, c1))
FRAMES = {
    **{f"pcl_{s[-6:]}": (dict(path=f"pcl/frame_{s}_rgb.tiff"), [(330, 465, 40, 580)]) for s in _STAMPS},
    "five_people": (dict(path="pcl/five_people.pcd"), [(330, 470, 215, 295), (350, 440, 335, 375), (360, 470, 560, 600)]),
    "office1": (dict(path="pcl/office1.pcd"), [(405, 470, 272, 378)]),
    "home1": (dict(rgb="rgbd/home/color/1.png", depth="rgbd/home/depth/1.pgm", intrinsics=HOME_INTR),
              [(300, 470, 75, 140)]),
    "home2": (dict(rgb="rgbd/home/color/2.png", depth="rgbd/home/depth/2.pgm", intrinsics=HOME_INTR),
              [(340, 470, 285, 415)]),
    "home3": (dict(rgb="rgbd/home/color/3.png", depth="rgbd/home/depth/3.pgm", intrinsics=HOME_INTR),
              [(300, 470, 265, 450)]),
    "home4": (dict(rgb="rgbd/home/color/4.png", depth="rgbd/home/depth/4.pgm", intrinsics=HOME_INTR),
              [(345, 470, 185, 475)]),
    "home5": (dict(rgb="rgbd/home/color/5.png", depth="rgbd/home/depth/5.pgm", intrinsics=HOME_INTR),
              [(345, 470, 205, 535)]),
    "desk1": (dict(rgb="rgbd/tum_fr2_desk/1.png", depth="rgbd/tum_fr2_desk/1_depth.png", intrinsics=DESK_INTR,
                   depth_scale=1 / 5000), [(450, 475, 20, 200), (150, 230, 490, 600)]),
    "desk2": (dict(rgb="rgbd/tum_fr2_desk/2.png", depth="rgbd/tum_fr2_desk/2_depth.png", intrinsics=DESK_INTR,
                   depth_scale=1 / 5000), [(435, 470, 20, 200), (150, 260, 540, 610)]),
}


def load(name: str, data_dir):
    """``(RGBDFrame, source)`` of one reference frame through :func:`floorjax.io.load_rgbd`."""
    from floorjax.io import load_rgbd

    kw = dict(FRAMES[name][0])
    data_dir = Path(data_dir)
    for k in ("path", "rgb", "depth"):
        if k in kw:
            kw[k] = str(data_dir / kw[k])
    return load_rgbd(kw.pop("path", None), **kw)


def region_mask(name: str, shape=(480, 640)) -> np.ndarray:
    m = np.zeros(shape, bool)
    for r0, r1, c0, c1 in FRAMES[name][1]:
        m[r0:r1, c0:c1] = True
    return m


def svd_floor(depth: np.ndarray, intr, mask: np.ndarray):
    """Plain TLS plane of the masked pixels (numpy float64): ``(normal (3,) up towards the camera, d > 0 the
    camera height, number of points used, fraction trimmed)``; camera frame x right, y down, z forward."""
    fx, fy, cx, cy = (float(getattr(intr, k)) for k in ("fx", "fy", "cx", "cy"))
    z = np.asarray(depth, np.float64)
    vv, uu = np.nonzero(mask & np.isfinite(z) & (z > 0))
    zz = z[vv, uu]
    p = np.stack([(uu - cx) / fx * zz, (vv - cy) / fy * zz, zz], 1)

    def fit(q):
        c = q.mean(0)
        n = np.linalg.svd(q - c, full_matrices=False)[2][-1]
        d = -n @ c
        return (n, d) if d > 0 else (-n, -d)

    n, d = fit(p)
    keep = np.ones(len(p), bool)
    for _ in range(TRIM_ROUNDS):
        keep = np.abs(p @ n + d) <= TRIM_M
        n, d = fit(p[keep])
    return n, float(d), int(keep.sum()), float(1 - keep.mean())


def hpr(n, d):
    """Height (m), pitch and roll (deg) of a camera-frame floor ``n . p + d = 0`` (n up): the conventions of
    :mod:`floorjax.calibrate.params` (``n = (-sin r cos p, -cos r cos p, -sin p)``), written out in numpy."""
    n = np.asarray(n, np.float64) / np.linalg.norm(n)
    pitch = np.degrees(np.arctan2(-n[2], np.hypot(n[0], n[1])))
    roll = np.degrees(np.arctan2(-n[0], -n[1]))
    return float(d), float(pitch), float(roll)
