"""A tiny analytic RGB-D corridor for the colour-segmentation tests (numpy ray casting, exact floor truth).

Level camera 1 m above the floor (camera frame: floor y = +1), walls at x = -1.5 and x = +1.5, far wall at
z = 9, a blue box on the floor and optionally a floor-coloured box. Depth beyond ``max_depth`` is NaN (out of
the sensor's range), so colour can reach farther than depth.
"""

import numpy as np

from floorjax.core.camera import Intrinsics

FLOOR_RGB = (150, 120, 90)
WALL_RGB = (215, 215, 225)
BOX_RGB = (40, 60, 170)


def _slab(o_r, lo, hi):
    # rays from the origin: p = t r; returns (t_near, t_far) per pixel for an axis-aligned box
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = lo[None, None] / o_r
        t2 = hi[None, None] / o_r
    tn = np.nanmax(np.minimum(t1, t2), axis=-1)
    tf = np.nanmin(np.maximum(t1, t2), axis=-1)
    return tn, tf


def corridor(h=48, w=64, *, seed=0, max_depth=4.0, floor_box=False, noise=6.0):
    intr = Intrinsics(50.0, 50.0, (w - 1) / 2.0, (h - 1) / 2.0, w, h)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    r = np.stack([(u - float(intr.cx)) / 50.0, (v - float(intr.cy)) / 50.0, np.ones_like(u)], -1)
    inf = np.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(r[..., 1] > 0, 1.0 / r[..., 1], inf)
        t_ceil = np.where(r[..., 1] < 0, -1.5 / r[..., 1], inf)
        t_wl = np.where(r[..., 0] < 0, -1.5 / r[..., 0], inf)
        t_wr = np.where(r[..., 0] > 0, 1.5 / r[..., 0], inf)
    t_far = np.full((h, w), 9.0)
    surf = np.stack([t_floor, t_ceil, t_wl, t_wr, t_far], -1)
    boxes = [(np.array([0.3, 0.5, 2.4]), np.array([0.8, 1.0, 2.9]), BOX_RGB)]
    if floor_box:
        boxes.append((np.array([-0.9, 0.6, 2.0]), np.array([-0.5, 1.0, 2.4]), FLOOR_RGB))
    box_t = []
    for lo, hi, _ in boxes:
        tn, tf = _slab(r, lo, hi)
        box_t.append(np.where((tn <= tf) & (tn > 0), tn, inf))
    allt = np.concatenate([surf, np.stack(box_t, -1)], -1)
    idx = np.argmin(allt, -1)
    t = np.min(allt, -1)
    rng = np.random.default_rng(seed)
    cols = [FLOOR_RGB, WALL_RGB, WALL_RGB, WALL_RGB, WALL_RGB] + [b[2] for b in boxes]
    rgb = np.asarray(cols, np.float64)[idx] + rng.normal(0, noise, (h, w, 3))
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    depth = t.astype(np.float32)  # z = t because r_z = 1
    floor = idx == 0
    depth[depth > max_depth] = np.nan
    coeffs = np.array([0.0, -1.0, 0.0, 1.0])  # n . p + d = 0 with n up (towards the camera): -y + 1 = 0
    walls = np.array([[1.0, 0.0, 0.0, 1.5], [-1.0, 0.0, 0.0, 1.5]])
    return rgb, depth, intr, coeffs, walls, floor
