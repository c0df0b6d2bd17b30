"""Colour floor segmentation end to end on an analytic corridor, plus ROI, floor map and metrics."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _colour_scene import _slab, corridor
from helpers import assert_close
from sklearn.metrics import f1_score, jaccard_score, precision_score, recall_score

from floorjax.colour import segment as S
from floorjax.colour.floormap import (
    FloorMapConfig,
    cell_centres,
    floor_map,
    pixels_to_plane,
)
from floorjax.colour.roi import (
    ROI_NO_FLOOR,
    ROI_NO_WALLS,
    ROI_OK,
    RoiConfig,
    region_of_interest,
)
from floorjax.core import metrics
from floorjax.core.camera import RGBDFrame, project
from floorjax.core.geometry import Plane
from floorjax.depth import planes as P

# raw features (smooth 0): on this 48 x 64 scene a 3 x 3 mean mixes the floor's one-pixel border with the walls and
# the box, a large share of its floor (measured: F 0.92, recall 0.85 with smooth 1; 1.0 raw); smoothing has its own
# tests below and is scored on the real 640 x 480 frames (experiments/colour_spaces.py)
CFG = S.SegmentConfig(space="lab", threshold=3.5, erode=1, stride=1, min_points=4.0, smooth=0,
                      map=FloorMapConfig(rows=80, cols=200, resolution=0.05, x_min=0.0, y_min=-2.0))
PAPER = dataclasses.replace(CFG, obstacle_k=0)  # the paper's method: no obstacle colour model
SEG = jax.jit(S.segment_frame)


@pytest.fixture(scope="module")
def scene():
    rgb, depth, intr, coeffs, walls, floor = corridor()
    frame = RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr)
    return frame, Plane.from_coefficients(coeffs), P.Walls.from_coefficients(walls), floor


# ------------------------------------------------------------------------------------------------- metrics
def test_metrics_match_sklearn(rng):
    t = rng.random((20, 30)) < 0.4
    p = rng.random((20, 30)) < 0.5
    m = rng.random((20, 30)) < 0.8
    s = metrics.scores(jnp.asarray(p), jnp.asarray(t), jnp.asarray(m))
    assert_close(s.precision, precision_score(t[m], p[m]), rtol=1e-6)
    assert_close(s.recall, recall_score(t[m], p[m]), rtol=1e-6)
    assert_close(s.f, f1_score(t[m], p[m]), rtol=1e-6)
    assert_close(s.iou, jaccard_score(t[m], p[m]), rtol=1e-6)
    # by-threshold == one call per threshold
    d = rng.random((20, 30)).astype(np.float32) * 5
    ths = np.linspace(0.5, 4.5, 5).astype(np.float32)
    sb = metrics.scores_by_threshold(jnp.asarray(d), jnp.asarray(ths), jnp.asarray(t), jnp.asarray(m))
    for i, th in enumerate(ths):
        one = metrics.scores(jnp.asarray(d < th), jnp.asarray(t), jnp.asarray(m))
        assert_close(sb.f[i], one.f, rtol=1e-6)  # assert_close returns None: one call per check
        assert_close(sb.precision[i], one.precision, rtol=1e-6)


def test_metrics_empty_cases_are_zero_not_nan():
    z = jnp.zeros((4, 4), bool)
    s = metrics.scores(z, z)
    assert all(float(v) == 0.0 for v in (s.precision, s.recall, s.f, s.iou))
    with pytest.raises(ValueError, match="truth"):
        metrics.scores(z, jnp.zeros((4, 5), bool))


# ------------------------------------------------------------------------------------------- floor map, ROI
def test_floor_map_is_eqs_6_to_8_for_a_level_camera(scene):
    frame, floor, _, _ = scene
    intr = frame.intrinsics
    xy, hit, pts = pixels_to_plane(intr, floor)
    v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float64)
    below = v > float(intr.cy)
    Y = 1.0  # eq. 6: Y = -d/b for the plane -y + 1 = 0
    Z = float(intr.fy) * Y / np.where(below, v - float(intr.cy), 1.0)  # eq. 7
    X = (u - float(intr.cx)) * Z / float(intr.fx)  # eq. 8
    assert np.array_equal(np.asarray(hit), below)
    # ground frame: x forward = Z, y left = -X
    assert_close(np.asarray(xy)[below], np.stack([Z, -X], -1)[below], rtol=1e-5, atol=1e-4)
    assert_close(np.asarray(pts)[below][:, 1], np.ones(below.sum()), rtol=1e-5)


def test_floor_map_general_plane_round_trip(scene):
    frame, _, _, _ = scene
    intr = frame.intrinsics
    # a pitched and rolled camera: the floor is any plane below it
    n = np.array([0.1, -0.9, -0.35])
    n /= np.linalg.norm(n)
    plane = Plane(jnp.asarray(n, jnp.float32), jnp.asarray(1.3, jnp.float32))
    xy, hit, pts = pixels_to_plane(intr, plane)
    p = np.asarray(pts)[np.asarray(hit)]
    assert_close(p @ n + 1.3, np.zeros(len(p)), atol=1e-4)  # on the plane
    uv, front = project(jnp.asarray(p), intr)  # and back onto their own pixels
    v, u = np.nonzero(np.asarray(hit))
    assert np.all(np.asarray(front))
    assert_close(np.asarray(uv), np.stack([u, v], -1).astype(np.float64), atol=2e-3)
    # the map frame is orthonormal on the plane: distances on the map equal distances in 3-D
    i, j = 0, len(p) - 1
    assert_close(np.linalg.norm(np.asarray(xy)[np.asarray(hit)][i] - np.asarray(xy)[np.asarray(hit)][j]),
                 np.linalg.norm(p[i] - p[j]), rtol=1e-4)


def test_floor_map_occupancy_is_in_the_localizers_ground_frame():
    """A floor patch at a known robot-frame position (x forward, y left; camera mounted at the robot's origin, so
    the ground frame is the robot frame the particle filter reads) lands on the same cells of the floor map's
    occupancy grid; the robot-frame truth comes from the mount's 4x4 transform in numpy, not from the map code."""
    from floorjax.colour.floormap import floor_map
    from floorjax.core.camera import Intrinsics
    from floorjax.core.mount import (
        CameraExtrinsics,
        camera_extrinsics_to_floor_plane,
        camera_to_robot,
        ground_frame,
    )

    intr = Intrinsics(110.0, 110.0, 59.5, 44.5, 120, 90)
    ex = CameraExtrinsics(height_m=0.6, pitch_deg=25.0, roll_deg=4.0)
    plane = camera_extrinsics_to_floor_plane(ex.height_m, ex.pitch_deg, ex.roll_deg)
    # numpy truth: every pixel's ray through T_robot_cam to the floor z = 0 of the robot frame
    t = np.asarray(camera_to_robot(ex), np.float64)
    v, u = np.mgrid[0:90, 0:120].astype(np.float64)
    ray_c = np.stack([(u - 59.5) / 110.0, (v - 44.5) / 110.0, np.ones_like(u)], -1)
    ray_r = ray_c @ t[:3, :3].T
    lam = np.where(ray_r[..., 2] < -1e-9, -t[2, 3] / np.where(ray_r[..., 2] < -1e-9, ray_r[..., 2], -1.0), np.nan)
    hit_r = t[:3, 3] + lam[..., None] * ray_r
    patch = (hit_r[..., 0] > 2.0) & (hit_r[..., 0] < 2.4) & (hit_r[..., 1] > 0.3) & (hit_r[..., 1] < 0.7)
    assert patch.sum() > 30
    cfg = FloorMapConfig(rows=40, cols=60, resolution=0.05, x_min=0.0, y_min=-1.0)
    fm = floor_map(jnp.asarray(patch), jnp.ones((90, 120), bool), intr, plane, cfg)
    omap = fm.occupancy()
    grid = np.asarray(omap.grid)
    ix, iy = np.floor(np.asarray(omap.world_to_cell(jnp.array([[2.2, 0.5], [2.2, -0.5]])))).astype(int).T
    assert grid[iy[0], ix[0]] == 0  # the patch (left of the robot) is free in the map ...
    assert grid[iy[1], ix[1]] == 1  # ... and its mirror image (right) is seen, not floor
    free = np.argwhere(grid == 0)[:, ::-1]  # (ix, iy)
    centres = np.asarray(omap.cell_to_world(free))
    assert np.all((centres[:, 0] > 2.0 - 0.05) & (centres[:, 0] < 2.4 + 0.05))
    assert np.all((centres[:, 1] > 0.3 - 0.05) & (centres[:, 1] < 0.7 + 0.05))
    # the localizer's ground frame of the same plane maps the patch's camera-frame points to the robot frame
    pts_c = lam[patch][:, None] * ray_c[patch]
    g = np.asarray(ground_frame(plane).cam_to_ground(jnp.asarray(pts_c, jnp.float32)))
    assert_close(g[:, :2], hit_r[patch][:, :2], atol=1e-4)
    assert_close(g[:, 2], 0.0, atol=1e-4)


def _np_floor_map(labels, region, intr, n, d, cfg, nearest=False):
    """numpy transcription of the backward floor map (module docstring of floorjax.colour.floormap): ground
    frame from its definition, sub-cell points -> camera -> pixels, bilinear (or nearest) lookup by hand."""
    n = np.asarray(n, np.float64)
    n, d = n / np.linalg.norm(n), d / np.linalg.norm(n)
    if d < 0:
        n, d = -n, -d
    ex = np.array([0.0, 0.0, 1.0]) - n[2] * n
    ex /= np.linalg.norm(ex)
    rot = np.stack([ex, np.cross(n, ex), n])
    s, res = cfg.samples, float(cfg.resolution)
    off = (np.arange(s) + 0.5) / s
    gx = float(cfg.x_min) + (np.arange(cfg.cols)[:, None] + off) * res  # (c, s)
    gy = float(cfg.y_min) + (np.arange(cfg.rows)[:, None] + off) * res  # (r, s)
    X = np.broadcast_to(gx[None, :, None, :], (cfg.rows, cfg.cols, s, s)).reshape(cfg.rows, cfg.cols, -1)
    Y = np.broadcast_to(gy[:, None, :, None], (cfg.rows, cfg.cols, s, s)).reshape(cfg.rows, cfg.cols, -1)
    pc = np.stack([X, Y, np.zeros_like(X)], -1) @ rot - d * n
    fx, fy, cx, cy = (float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy))
    H, W = labels.shape
    z = pc[..., 2]
    zs = np.where(z > 1e-6, z, 1.0)
    u, v = fx * pc[..., 0] / zs + cx, fy * pc[..., 1] / zs + cy
    valid = (z > 1e-6) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    valid &= d >= np.sin(np.radians(float(cfg.horizon_margin_deg))) * np.linalg.norm(pc, axis=-1)

    def look(img):
        img = img.astype(np.float64)
        uu, vv = np.clip(u, 0, W - 1), np.clip(v, 0, H - 1)
        if nearest:
            return img[np.floor(vv + 0.5).astype(int), np.floor(uu + 0.5).astype(int)]
        u0, v0 = np.minimum(np.floor(uu).astype(int), W - 2), np.minimum(np.floor(vv).astype(int), H - 2)
        a, b = uu - u0, vv - v0
        return ((1 - a) * (1 - b) * img[v0, u0] + a * (1 - b) * img[v0, u0 + 1] + (1 - a) * b * img[v0 + 1, u0]
                + a * b * img[v0 + 1, u0 + 1])

    seen = np.where(valid, look(region), 0.0).mean(-1)
    floor = np.where(valid, look(labels & region), 0.0).mean(-1)
    xc = float(cfg.x_min) + (np.arange(cfg.cols) + 0.5) * res
    yc = float(cfg.y_min) + (np.arange(cfg.rows) + 0.5) * res
    rng = np.hypot(xc[None, :], yc[:, None])
    free = (seen >= float(cfg.min_support)) & (floor >= float(cfg.min_fraction) * seen)
    return floor, seen, float(np.max(np.where(free, rng, 0.0)))


@pytest.mark.parametrize("interp", ["bilinear", "nearest"])
def test_floor_map_backward_matches_numpy(rng, interp):
    from floorjax.core.camera import Intrinsics

    intr = Intrinsics(70.0, 72.0, 39.0, 28.5, 80, 60)
    n = np.array([0.08, -0.85, -0.42])  # pitched down and rolled
    labels = rng.random((60, 80)) < 0.6
    region = rng.random((60, 80)) < 0.8
    cfg = FloorMapConfig(rows=30, cols=40, resolution=0.15, x_min=0.0, y_min=-2.2, samples=2, interpolation=interp,
                         horizon_margin_deg=4.0)
    plane = Plane(jnp.asarray(n / np.linalg.norm(n), jnp.float32), jnp.asarray(0.9, jnp.float32))
    fm = jax.jit(floor_map)(jnp.asarray(labels), jnp.asarray(region), intr, plane, cfg)
    floor, seen, reach = _np_floor_map(labels, region, intr, n / np.linalg.norm(n), 0.9, cfg,
                                       nearest=interp == "nearest")
    assert (seen > 0).sum() > 200 and (seen == 0).sum() > 50  # the test covers seen and unseen cells
    assert_close(np.asarray(fm.seen), seen, atol=2e-5)
    assert_close(np.asarray(fm.floor), floor, atol=2e-5)
    assert_close(float(fm.max_floor_range), reach, atol=1e-4)
    # the footprint area of a cell in pixels^2: res^2 fx fy h / Z^3 at its centre (finite differences of the
    # projection give the same Jacobian)
    pix = np.asarray(fm.pixels)
    iy, ix = np.argwhere(seen > 0)[len(np.argwhere(seen > 0)) // 2]
    g = np.asarray(cfg.x_min) + (ix + 0.5) * 0.15, np.asarray(cfg.y_min) + (iy + 0.5) * 0.15
    from floorjax.core.mount import ground_frame

    gf = ground_frame(plane)

    def uv(x, y):
        p = np.asarray(gf.ground_to_cam(jnp.array([x, y, 0.0], jnp.float32)), np.float64)
        return np.array([70.0 * p[0] / p[2], 72.0 * p[1] / p[2]])

    e = 1e-2
    jac = np.stack([(uv(g[0] + e, g[1]) - uv(g[0] - e, g[1])) / (2 * e),
                    (uv(g[0], g[1] + e) - uv(g[0], g[1] - e)) / (2 * e)], -1)
    assert_close(pix[iy, ix], abs(np.linalg.det(jac)) * 0.15 ** 2, rtol=2e-3)


def test_floor_map_on_exact_corridor_floor(scene):
    """The renderer's exact floor mask as labels: the corridor floor (|y| < 1.5 m, up to the far wall at 9 m) is
    free, the floor behind the walls (whose pixels are wall) is occupied, no cell of the strip is skipped, and the
    reach is the far wall's foot within one pixel's footprint there; wall pixels labelled floor reach no farther
    than the horizon margin allows."""
    frame, floor, _, truth = scene
    intr = frame.intrinsics
    cfg = FloorMapConfig(rows=100, cols=260, resolution=0.1, x_min=0.0, y_min=-5.0)
    fm = floor_map(jnp.asarray(truth), jnp.ones(truth.shape, bool), intr, floor, cfg)
    c = np.asarray(cell_centres(cfg))
    seen, fl = np.asarray(fm.seen), np.asarray(fm.floor)
    near = 1.0 * 50.0 / (intr.height - 1 - float(intr.cy))  # the bottom row's floor range (level camera, h = 1)

    def visible(x, y):  # exact: corridor floor whose ray from the camera passes the blue box (numpy slab test)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.stack([-y / x, 1.0 / x, np.ones_like(x)], -1)  # camera-frame rays, scaled to z = 1
        tn, tf = _slab(r, np.array([0.3, 0.5, 2.4]), np.array([0.8, 1.0, 2.9]))
        return (np.abs(y) < 1.5) & (x < 9.0) & ~((tn <= tf) & (tn > 0) & (tn < x))

    half = 0.05
    full = np.ones(c.shape[:2], bool)  # the whole cell is visible floor (its four corners)
    for dx in (-half, half):
        for dy in (-half, half):
            full &= visible(c[..., 0] + dx, c[..., 1] + dy)
    strip = full & (c[..., 0] > near + 0.2) & (c[..., 0] < 8.0)
    assert strip.sum() > 800 and seen[strip].min() == 1.0 and fl[strip].min() >= 0.5
    behind = (np.abs(c[..., 1]) > 1.7) & (seen > 0)
    assert behind.sum() > 500 and fl[behind].max() < 0.5
    footprint = 9.0 ** 2 / (50.0 * 1.0)  # metres of floor along one pixel row at 9 m
    assert abs(float(fm.max_floor_range) - 9.0) < footprint
    # every pixel labelled floor (walls too): the reach stops at the horizon margin, h / tan(margin)
    for margin in (10.0, 20.0):
        m = floor_map(jnp.ones(truth.shape, bool), jnp.ones(truth.shape, bool), intr, floor,
                      dataclasses.replace(cfg, horizon_margin_deg=margin))
        lim = 1.0 / np.tan(np.radians(margin))
        assert lim - 0.15 < float(m.max_floor_range) <= lim + 0.1
        assert np.asarray(m.seen)[np.hypot(c[..., 0], c[..., 1]) > lim + 0.15].max() == 0.0


def test_roi_between_walls_below_horizon(scene):
    frame, floor, walls, truth = scene
    intr = frame.intrinsics
    roi = region_of_interest(intr, floor, walls.planes, walls.valid, RoiConfig(wall_margin=0.0))
    m = np.asarray(roi.mask)
    assert int(roi.status) == ROI_OK and int(roi.num_walls) == 2
    # every true floor pixel is in the ROI; wall pixels are not (their rays meet the floor behind the walls)
    assert m[truth].mean() > 0.98
    v = np.arange(intr.height)[:, None] * np.ones((1, intr.width))
    walls_px = ~truth & (v > float(intr.cy)) & np.isfinite(np.asarray(frame.depth))
    wall_only = walls_px & (np.asarray(frame.rgb)[..., 2] > 200)
    assert m[wall_only].mean() < 0.1
    # no walls: below the horizon; no floor: the lower image
    r2 = region_of_interest(intr, floor, P.Walls.none().planes, P.Walls.none().valid, RoiConfig(max_range=1e6))
    assert int(r2.status) == ROI_NO_WALLS and np.array_equal(np.asarray(r2.mask), v > float(intr.cy))
    bad = Plane(jnp.zeros(3), jnp.zeros(()))
    r3 = region_of_interest(intr, bad, walls.planes, walls.valid, RoiConfig(lower_fraction=0.5))
    assert int(r3.status) == ROI_NO_FLOOR and np.array_equal(np.asarray(r3.mask), v >= 0.5 * intr.height)


# ------------------------------------------------------------------------------------------------ pipeline
def test_segment_frame_on_the_corridor(scene, getkey):
    frame, floor, walls, truth = scene
    seg = SEG(getkey(), frame, floor, walls, CFG)
    assert int(seg.status) == S.OK
    lab = np.asarray(seg.labels)
    known = np.isfinite(np.asarray(frame.depth))
    sc = S.evaluate(seg.labels, jnp.asarray(truth), frame.depth)
    assert float(sc.f) > 0.95
    # the training pixels are depth floor pixels, never more
    assert np.all(truth[np.asarray(seg.train)])
    # colour reaches beyond the depth range (4 m): floor labelled where depth is NaN, and the map goes farther
    assert (lab & ~known & truth).sum() > 20
    z_known = float(np.nanmax(np.where(truth, np.asarray(frame.depth), np.nan)))
    assert float(seg.map.max_floor_range) > z_known + 1.0
    # the backward map has no stripes: every cell of the corridor strip between the nearest visible floor and
    # 1 m short of the reach is seen (forward splatting leaves empty rows of cells there)
    centres = np.asarray(cell_centres(CFG.map))
    strip = (np.abs(centres[..., 1]) < 1.4) & (centres[..., 0] > 2.3) & (centres[..., 0] < float(seg.map.max_floor_range) - 1.0)
    assert strip.sum() > 500 and np.asarray(seg.map.seen)[strip].min() >= 0.5
    assert np.isfinite(np.asarray(seg.distance)[lab]).all()


def test_floor_coloured_obstacle_is_the_papers_failure(getkey):
    # a box with the floor's colour: colour alone cannot tell it from the floor (paper, section 4). The paper's
    # method (no obstacle model) labels it floor; floorjax's obstacle model cannot separate identical colours
    # either (measured: it then halves the box's floor labels but also loses ~30 % of the floor's recall)
    rgb, depth, intr, coeffs, walls, floor = corridor(floor_box=True)
    frame = RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr)
    seg = SEG(getkey(), frame, Plane.from_coefficients(coeffs), P.Walls.from_coefficients(walls), PAPER)
    box = (np.abs(np.asarray(rgb, float) - [150, 120, 90]).max(-1) < 40) & ~floor & np.isfinite(depth)
    assert box.sum() > 50 and np.asarray(seg.labels)[box].mean() > 0.9
    sc = S.evaluate(seg.labels, jnp.asarray(floor), frame.depth)
    assert float(sc.recall) > 0.95 and float(sc.precision) < 0.85


def test_jit_equals_eager(scene, getkey):
    # the loop-free stages op by op against their jitted versions (the full pipeline is jitted everywhere else)
    frame, floor, walls, _ = scene
    key = getkey()
    seg = SEG(key, frame, floor, walls, CFG)
    from floorjax.colour import spaces as colour

    feats = colour.features(frame.rgb, CFG.space)
    obs_px = S.obstacle_pixels(frame.depth, frame.intrinsics, floor, seg.roi.mask, CFG)
    obs = S.fit_obstacles(jax.random.split(key)[1], feats, obs_px, CFG)  # segment_frame's key split
    veto = S.depth_veto(frame.depth, frame.intrinsics, floor, CFG)
    a = jax.jit(S.label_frame)(feats, seg.gaussians, seg.roi.mask, CFG, obs, seg.train, veto)
    b = S.label_frame(feats, seg.gaussians, seg.roi.mask, CFG, obs, seg.train, veto)
    assert np.array_equal(np.asarray(a[0]), np.asarray(b[0]))
    assert np.array_equal(np.asarray(a[0]), np.asarray(seg.labels))
    t_eager = S.training_pixels(frame.depth, frame.intrinsics, floor, CFG, jnp.asarray(True))
    assert np.array_equal(np.asarray(t_eager), np.asarray(seg.train))
    r_eager = region_of_interest(frame.intrinsics, floor, walls.planes, walls.valid, CFG.roi)
    assert np.array_equal(np.asarray(r_eager.mask), np.asarray(seg.roi.mask))


def test_degenerate_frames_flags_and_no_nan(scene, getkey):
    frame, floor, walls, _ = scene
    # no floor plane
    seg = SEG(getkey(), frame, Plane(jnp.zeros(3), jnp.zeros(())), walls, CFG)
    assert int(seg.status) & S.NO_FLOOR and int(seg.status) & S.NO_MODEL and int(seg.status) & S.ROI_FALLBACK
    assert not np.asarray(seg.labels).any()
    # no depth at all (NaN everywhere): no training pixels
    nan = RGBDFrame(frame.rgb, jnp.full(frame.depth.shape, jnp.nan, jnp.float32), frame.intrinsics)
    seg = SEG(getkey(), nan, floor, walls, CFG)
    assert int(seg.status) & S.FEW_POINTS and int(seg.status) & S.NO_MODEL
    assert not np.asarray(seg.labels).any() and not np.isnan(np.asarray(seg.distance)).any()
    # too few floor pixels for k clusters: a depth image with 2 floor pixels
    d = np.full(frame.depth.shape, np.nan, np.float32)
    d[-1, 10:12] = np.asarray(frame.depth)[-1, 10:12]
    few = RGBDFrame(frame.rgb, jnp.asarray(d), frame.intrinsics)
    seg = SEG(getkey(), few, floor, walls, CFG)
    assert int(seg.status) & S.FEW_POINTS and not np.isnan(np.asarray(seg.distance)).any()
    # a uniform colour: singular covariance without the regulariser; the model stays usable (paper's method:
    # with an obstacle model of the same single colour the two models tie); one colour for k = 3 seeds: the
    # k-means++ fallback is flagged
    flat = RGBDFrame(jnp.full_like(frame.rgb, 100), frame.depth, frame.intrinsics)
    seg = SEG(getkey(), flat, floor, walls, PAPER)
    assert int(seg.status) == S.KMEANS_SEEDS_BY_WEIGHT and np.asarray(seg.labels)[np.asarray(seg.roi.mask)].all()


def test_engine_colour_sweep_matches_segment_frame(scene, getkey):
    from floorjax import sweep
    from floorjax.sweep import stages

    frame, floor, walls, truth = scene
    rgb2, depth2, intr2, c2, w2, truth2 = corridor(seed=1)
    frame2 = RGBDFrame(jnp.asarray(rgb2), jnp.asarray(depth2), intr2)
    ins = [S.sweep_inputs(frame, floor, walls, truth, CFG),
           S.sweep_inputs(frame2, Plane.from_coefficients(c2), S.Walls.from_coefficients(w2), truth2, CFG)]
    ds = sweep.Dataset(["a", "b"], lambda i: stages.colour_frame(jax.device_get(ins[i])))
    points = stages.colour_grid(("hsv", "lab"), steps=4)  # the paper's grids (HSV x10), 4 thresholds each
    key = getkey()
    res = sweep.run_sweep(stages.colour_stage(CFG), ds, points, vmap_block=(4, 2), progress=False, key=key)
    assert len(res.table) == 2 * 8 * 5
    # a sweep entry == segmenting that frame (with its key, fold_in(key, position)) at that space and threshold
    for ci in (1, 6):
        p = points[ci]
        th = p["threshold"] / S.distance_scale(p["space"])
        for b, (fr, fl, wl, tr) in enumerate([(frame, floor, walls, truth),
                                               (frame2, Plane.from_coefficients(c2), S.Walls.from_coefficients(w2),
                                                truth2)]):
            seg = SEG(jax.random.fold_in(key, b), fr, fl, wl, dataclasses.replace(CFG, space=p["space"], threshold=th))
            direct = S.evaluate(seg.labels, jnp.asarray(tr), fr.depth)
            got = {r[-2]: r[-1] for r in res.table.where(config=ci, frame="ab"[b]).rows}
            assert_close(got["f"], direct.f, rtol=1e-5, atol=1e-6)
            assert_close(got["precision"], direct.precision, rtol=1e-5, atol=1e-6)
    best = sweep.best_along(res.table)
    assert set(best) == {"hsv", "lab"}
    # the selection picks the threshold with the best mean F over the frames, recomputed here from the table rows
    cols = res.table.columns
    isp, ith, im, iv = (cols.index(c) for c in ("space", "threshold", "metric", "value"))
    mean_f: dict = {}
    for r in res.table.rows:
        if r[im] == "f":
            mean_f.setdefault(r[isp], {}).setdefault(float(r[ith]), []).append(float(r[iv]))
    for sp, by_th in mean_f.items():
        means = {t: float(np.mean(v)) for t, v in by_th.items()}
        assert len(means) == 4 and len({round(m, 6) for m in means.values()}) > 1  # a choice to get wrong
        th_best = max(means, key=lambda t: (means[t], -list(means).index(t)))
        assert float(best[sp]["threshold"]) == th_best
        assert abs(best[sp]["f"] - means[th_best]) < 1e-6 and best[sp]["f"] >= max(means.values()) - 1e-9


def test_threshold_scores_equal_per_threshold_comparison(rng):
    """The histogram scores == one comparison per threshold, unsorted and repeated thresholds, inf/NaN, vmap."""
    d = (rng.random((3, 17, 23)) * 6).astype(np.float32)
    d[0, 0, :4] = [np.inf, np.nan, 2.0, 3.5]  # exactly on thresholds below
    t = rng.random((3, 17, 23)) < 0.4
    m = rng.random((3, 17, 23)) < 0.85
    ths = np.array([3.5, 0.5, 2.0, 5.0, 2.0, 7.0], np.float32)
    got = jax.jit(jax.vmap(S.threshold_scores, in_axes=(0, None, 0, 0)))(jnp.asarray(d), jnp.asarray(ths),
                                                                        jnp.asarray(t), jnp.asarray(m))
    for b in range(3):
        for i, th in enumerate(ths):
            pred = d[b] < th  # NaN < th is False
            tp = np.sum(pred & t[b] & m[b])
            fp = np.sum(pred & ~t[b] & m[b])
            fn = np.sum(~pred & t[b] & m[b])
            assert (float(got.tp[b, i]), float(got.fp[b, i]), float(got.fn[b, i])) == (tp, fp, fn)
            assert float(got.tn[b, i]) == np.sum(~pred & ~t[b] & m[b])
            assert_close(got.f[b, i], 2 * tp / max(2 * tp + fp + fn, 1), rtol=1e-6)
    ref = metrics.scores_by_threshold(jnp.asarray(d[1]), jnp.asarray(ths), jnp.asarray(t[1]), jnp.asarray(m[1]))
    assert np.array_equal(np.asarray(ref.f), np.asarray(got.f[1]))


def test_threshold_scores_more_thresholds_than_one_reduction(rng):
    """Thresholds beyond one fused reduction (``_SCORE_CHUNK``) are counted in further chunks: the same counts as
    numpy's per-threshold comparison; no threshold gives empty fields."""
    d = (rng.random((19, 21)) * 6).astype(np.float32)
    t = rng.random((19, 21)) < 0.5
    m = rng.random((19, 21)) < 0.9
    ths = rng.permutation(np.linspace(0.0, 6.0, 2 * S._SCORE_CHUNK + 3)).astype(np.float32)
    got = jax.jit(S.threshold_scores)(jnp.asarray(d), jnp.asarray(ths), jnp.asarray(t), jnp.asarray(m))
    pred = d[None] < ths[:, None, None]
    assert np.array_equal(np.asarray(got.tp), np.sum(pred & (t & m)[None], axis=(1, 2)))
    assert np.array_equal(np.asarray(got.fp), np.sum(pred & (~t & m)[None], axis=(1, 2)))
    assert np.array_equal(np.asarray(got.fn), np.sum(~pred & (t & m)[None], axis=(1, 2)))
    assert np.array_equal(np.asarray(got.tn), np.sum(~pred & (~t & m)[None], axis=(1, 2)))
    none = S.threshold_scores(jnp.asarray(d), jnp.zeros((0,), jnp.float32), jnp.asarray(t), jnp.asarray(m))
    assert none.tp.shape == (0,) and none.f.shape == (0,)


def test_sequence_learning(scene, getkey):
    frame, floor, walls, truth = scene
    frames = jax.tree_util.tree_map(lambda x: jnp.stack([x, x, x]), frame)
    floors = jax.tree_util.tree_map(lambda x: jnp.stack([x, x, x]), floor)
    from floorjax.colour.gaussians import ModelConfig

    _, info = jax.jit(S.segment_sequence)(getkey(), frames, floors, walls, CFG, ModelConfig(capacity=6))
    assert info.labels.shape == (3,) + truth.shape
    assert np.all(np.asarray(info.status) == S.OK)
    assert int(info.update.num_valid[-1]) >= 1
    assert np.asarray(info.update.merged)[1:].any()  # the same frame again merges
    f = [float(S.evaluate(info.labels[i], jnp.asarray(truth), frame.depth).f) for i in range(3)]
    assert min(f) > 0.9


def test_sequence_learning_with_texture(scene, getkey):
    """The learned model over a sequence carries the texture dimension (4-d Gaussians) and still labels the
    corridor (flat colours: the texture channel is ~0 everywhere, so colour decides)."""
    frame, floor, walls, truth = scene
    frames = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), frame)
    floors = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), floor)
    from floorjax.colour.gaussians import ModelConfig

    cfg = dataclasses.replace(CFG, texture="logstd")
    state, info = jax.jit(S.segment_sequence)(getkey(), frames, floors, walls, cfg, ModelConfig(capacity=4))
    assert state.gaussians.mean.shape == (4, 4) and state.gaussians.cov.shape == (4, 4, 4)
    assert np.all(np.asarray(info.status) == S.OK)
    assert float(S.evaluate(info.labels[-1], jnp.asarray(truth), frame.depth).f) > 0.9


def test_bounding_walls_and_floor_refinement(scene):
    from floorjax.colour.roi import bounding_walls

    frame, floor, walls, truth = scene
    from floorjax.core.camera import depth_to_points

    xyz = np.asarray(depth_to_points(frame.depth, frame.intrinsics)[0]).reshape(-1, 3)
    fl = jnp.asarray(truth.reshape(-1) & np.isfinite(np.asarray(frame.depth)).reshape(-1))
    # the corridor's walls bound the floor; a "wall" at z = 2 m (e.g. people's backs) has floor behind it
    extra = Plane(jnp.concatenate([walls.planes.normal, jnp.array([[0.0, 0.0, -1.0]])]),
                  jnp.concatenate([walls.planes.offset, jnp.array([2.0])]))
    keep = bounding_walls(extra, jnp.ones(3, bool), jnp.asarray(xyz), fl)
    assert np.array_equal(np.asarray(keep), [True, True, False])
    # a floor plane tilted by 1 degree and 2 cm off is pulled back onto the depth floor by the frame refinement
    # of detect_planes (ransac.refine_plane on every pixel, 3 rounds)
    from floorjax.depth import ransac as R

    a = np.radians(1.0)
    off = Plane(jnp.asarray([0.0, -np.cos(a), -np.sin(a)], jnp.float32), jnp.asarray(1.02, jnp.float32))
    cloud = frame.to_cloud()
    ref = R.refine_plane(off, cloud, R.RansacConfig(distance=0.03), iterations=3)
    assert np.degrees(float(ref.angle_to(floor))) < 0.1
    assert abs(float(ref.offset) - 1.0) < 5e-3
    # detect_planes finds the corridor's floor and both side walls (x = -1.5, x = +1.5) among its vertical planes
    fp = jax.jit(P.detect_planes, static_argnames=("stride", "max_planes"))(jax.random.key(0), frame, stride=1,
                                                                            min_inliers=50)
    assert bool(fp.floor_ok) and int(fp.status) == P.OK
    found = np.asarray(fp.walls.planes.coefficients())[np.asarray(fp.walls.valid)]
    for side in (-1.0, 1.0):  # camera-facing normal -side x, d = 1.5
        assert np.any((found[:, 0] * -side > 0.9998) & (np.abs(found[:, 3] - 1.5) < 0.01)), (side, found)
    assert np.degrees(float(fp.floor.angle_to(floor))) < 0.1 and abs(abs(float(fp.floor.offset)) - 1.0) < 5e-3


@pytest.mark.slow
def test_cli_segment_and_sweep(tmp_path, scene, capsys):
    import csv
    import json

    import cv2

    from floorjax.cli import main

    rgb, depth, intr, *_ = corridor(h=96, w=128, max_depth=6.0)
    cv2.imwrite(str(tmp_path / "c.png"), rgb[..., ::-1])
    cv2.imwrite(str(tmp_path / "d.png"), np.nan_to_num(depth * 1000.0).astype(np.uint16))
    intr_s = f"{float(intr.fx)},{float(intr.fy)},{float(intr.cx)},{float(intr.cy)}"
    common = ["--rgb", str(tmp_path / "c.png"), "--depth", str(tmp_path / "d.png"), "--intrinsics", intr_s]
    capsys.readouterr()
    assert main(["segment"] + common + ["--json", "--mask", str(tmp_path / "m.png"), "--map", str(tmp_path / "map.png")]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("floor_plane", "gaussians", "floor_pixels", "precision", "recall", "f", "iou"):
        assert k in out
    assert out["f"] > 0.9 and len(out["floor_plane"]) == 4 and {"mean", "cov", "mass"} <= set(out["gaussians"][0])
    m = cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_UNCHANGED)
    assert m.shape == (96, 128) and set(np.unique(m)) <= {0, 255}
    # bad input: one clear line, exit 2
    assert main(["segment", str(tmp_path / "nope.pcd")]) == 2
    assert "no such file" in capsys.readouterr().err
    # the sweep CLI on two PCL-style tiff pairs (intrinsics XML beside them): one row per frame x space x th
    xml = (f"<rgb><focal_length_x>{float(intr.fx)}</focal_length_x><focal_length_y>{float(intr.fy)}</focal_length_y>"
           f"<principal_point_x>{float(intr.cx)}</principal_point_x><principal_point_y>{float(intr.cy)}"
           f"</principal_point_y></rgb><depth><focal_length_x>{float(intr.fx)}</focal_length_x><focal_length_y>"
           f"{float(intr.fy)}</focal_length_y><principal_point_x>{float(intr.cx)}</principal_point_x>"
           f"<principal_point_y>{float(intr.cy)}</principal_point_y><z_multiplication_factor>0.001"
           f"</z_multiplication_factor></depth>")
    (tmp_path / "grabber_intrinsics.xml").write_text(xml)
    for stem in ("a", "b"):
        cv2.imwrite(str(tmp_path / f"{stem}_rgb.tiff"), rgb[..., ::-1])
        cv2.imwrite(str(tmp_path / f"{stem}_depth.tiff"), np.nan_to_num(depth * 1000.0).astype(np.uint16))
    table = tmp_path / "t.csv"
    # two spaces keep the compile short; the three-space sweep is tested in-library above
    assert main(["sweep", str(tmp_path / "a_rgb.tiff"), str(tmp_path / "b_depth.tiff"), "--spaces", "hsv,lab",
                 "--out", str(table), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # the CSV is the engine's tidy table: one row per frame x (space, threshold) x metric
    rows = list(csv.DictReader(table.open()))
    assert list(rows[0]) == ["config", "frame", "space", "threshold", "metric", "value"]
    assert len(rows) == 2 * 2 * 10 * 5 == summary["rows"]
    assert {r_["space"] for r_ in rows} == {"hsv", "lab"} and {r_["frame"] for r_ in rows} == {"a_rgb", "b_depth"}
    assert summary["frames"] == ["a_rgb", "b_depth"] and summary["spaces"] == ["hsv", "lab"]
    hsv_th = sorted({float(r_["threshold"]) for r_ in rows if r_["space"] == "hsv"})
    assert hsv_th[0] == 20.0 and hsv_th[-1] == 50.0 and summary["thresholds"]["hsv"] == hsv_th
    f_rows = [r_ for r_ in rows if r_["metric"] == "f"]
    assert all(0.0 <= float(r_["value"]) <= 1.0 for r_ in f_rows)
    assert max(float(r_["value"]) for r_ in f_rows if r_["space"] == "lab") > 0.9
    # best per space: the threshold with the best mean F over the two frames, recomputed from the CSV
    for sp in ("hsv", "lab"):
        mean_f = {}
        for r_ in f_rows:
            if r_["space"] == sp:
                mean_f.setdefault(float(r_["threshold"]), []).append(float(r_["value"]))
        th_best = max(mean_f, key=lambda t: np.mean(mean_f[t]))
        b = summary["best"][sp]
        assert b["threshold"] == th_best and abs(b["f"] - np.mean(mean_f[th_best])) < 1e-6
        assert {"precision", "recall", "per_frame_f"} <= set(b)
    from floorjax.cli._common import parse_grid, parse_spaces

    with pytest.raises(ValueError, match="--spaces"):
        parse_spaces("rgb,xyz")
    with pytest.raises(ValueError, match="LO:HI:N"):
        parse_grid("2-5", "--thresholds")


def test_connected_distance_is_seeded_components_at_every_threshold(rng):
    """D < th == the 8-connected components of dist < th that hold a seed (scipy.ndimage.label), for every th,
    on a random field with winding paths (more turns than one row/column sweep covers)."""
    from scipy import ndimage

    d = rng.random((30, 40)).astype(np.float32) * 4.0
    d[rng.random((30, 40)) < 0.1] = np.inf  # outside the ROI
    # a spiral corridor of low distance that needs many rounds
    d[5, 2:38] = 0.5
    d[5:25, 37] = 0.5
    d[24, 3:38] = 0.5
    d[9:25, 3] = 0.5
    d[9, 3:30] = 0.5
    seeds = np.zeros((30, 40), bool)
    seeds[5, 2] = True
    seeds[rng.integers(0, 30, 3), rng.integers(0, 40, 3)] = True
    D = np.asarray(jax.jit(S.connected_distance)(jnp.asarray(d), jnp.asarray(seeds)))
    assert np.all(D >= np.where(np.isfinite(d), d, np.inf)) and not np.isnan(D).any()
    for th in (0.6, 1.0, 2.0, 2.9, 3.5):
        lab, _ = ndimage.label(d < th, structure=np.ones((3, 3)))
        keep = np.setdiff1d(np.unique(lab[seeds & (d < th)]), [0])
        assert np.array_equal(D < th, np.isin(lab, keep) & (lab > 0)), th
    assert D[9, 29] == 0.5  # the end of the spiral is reached through every turn
    # the seed erosion: a lone training pixel seeds nothing, a 5x5 block seeds its centre
    t = np.zeros((12, 12), bool)
    t[1, 1] = True
    t[4:9, 4:9] = True
    sd = np.asarray(S.seed_pixels(jnp.asarray(t), 2))
    assert sd.sum() == 1 and sd[6, 6]


def test_connectivity_drops_floor_coloured_regions_off_the_floor(getkey):
    """A floor-coloured box standing in the corridor, seen with a band of wall between it and the floor: with
    connectivity it is not floor; the floor's labels are unchanged."""
    rgb, depth, intr, coeffs, walls, floor = corridor(floor_box=True)
    rgb = rgb.copy()
    box = (np.abs(rgb.astype(float) - [150, 120, 90]).max(-1) < 40) & ~floor & np.isfinite(depth)
    # outline the box with a 2-pixel red ring (a dark skirting board, a shadow): no floor-coloured path joins it
    ring = np.asarray(S.dilate_mask(jnp.asarray(box), 2)) & ~box
    rgb[ring] = (200, 30, 30)
    frame = RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr)
    pl, wl = Plane.from_coefficients(coeffs), P.Walls.from_coefficients(walls)
    cfg = dataclasses.replace(PAPER, erode=3)  # the ring does not teach the floor model
    on = SEG(getkey(), frame, pl, wl, dataclasses.replace(cfg, connected=True))
    off = SEG(getkey(), frame, pl, wl, dataclasses.replace(cfg, connected=False))
    assert box.sum() > 30 and np.asarray(off.labels)[box].mean() > 0.9 and not np.asarray(on.labels)[box].any()
    # the floor right of the box (left of it the ring and the box cut a corner of floor off in the image:
    # connectivity drops it, as it should)
    right = np.arange(box.shape[1])[None, :] > np.nonzero(ring.any(0))[0].max()
    rest = floor & np.isfinite(depth) & right
    assert rest.sum() > 300
    assert np.asarray(on.labels)[rest].mean() >= np.asarray(off.labels)[rest].mean() - 0.01 > 0.9


def test_obstacle_pixels_are_clearly_above_the_floor():
    """Obstacle teachers: above the plane by more than height + k sigma_perp(z); points under the plane only with
    ``below``; ``below=True, num_sigmas=0`` is :func:`above_floor`."""
    from floorjax.core.camera import Intrinsics

    intr = Intrinsics(50.0, 50.0, 2.5, 0.5, 6, 2)
    # a "floor" facing the camera: the plane z = 4 m (normal (0, 0, -1), offset 4: the camera side is up), so a
    # point at depth z stands 4 - z above it and sigma_perp = 1.425e-3 z |n . p| = 1.425e-3 z^2 on every pixel
    floor = Plane.from_coefficients(jnp.asarray([0.0, 0.0, -1.0, 4.0]))
    z = np.array([[3.97, 3.90, 3.80, 4.08, 4.20, np.nan], [1.0, 3.94, 3.5, 3.0, 4.5, 2.0]], np.float32)
    d = jnp.asarray(z)
    height = 4.0 - z.astype(np.float64)
    sigma = 1.425e-3 * z.astype(np.float64) ** 2
    got = np.asarray(S.clearly_above_floor(d, intr, floor, 0.05, 3.0))
    want = np.nan_to_num(height, nan=-1.0) > 0.05 + 3.0 * np.nan_to_num(sigma)
    assert np.array_equal(got, want) and want.sum() >= 3 and not want[0, 1]  # 10 cm at 3.9 m is within the noise
    fixed = np.asarray(S.clearly_above_floor(d, intr, floor, 0.05, 0.0))
    assert fixed[0, 1] and not fixed[0, 3] and not fixed[0, 4]  # under the plane: never, whatever its distance
    unsigned = np.asarray(S.clearly_above_floor(d, intr, floor, 0.05, 0.0, below=True))
    assert np.array_equal(unsigned, np.asarray(S.above_floor(d, intr, floor, 0.05)))
    assert unsigned[0, 3] and unsigned[0, 4] and not unsigned[0, 5]  # |4 - z| > 5 cm; NaN depth never


def test_depth_veto_drops_floor_coloured_obstacle_and_keeps_the_floor(getkey):
    """The floor-coloured box of the paper's failure: with ``veto_height`` 10 cm no box pixel whose own depth point
    stands more than 10 cm above the plane is floor, the floor's labels are unchanged; the default (inf) vetoes
    nothing."""
    rgb, depth, intr, coeffs, walls, floor = corridor(floor_box=True)
    frame = RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr)
    pl, wl = Plane.from_coefficients(coeffs), P.Walls.from_coefficients(walls)
    off = SEG(getkey(), frame, pl, wl, PAPER)
    on = SEG(getkey(), frame, pl, wl, dataclasses.replace(PAPER, veto_height=0.10))
    # the camera is 1 m above the floor (y = +1 down): a point's height is 1 - y = 1 - (v - cy) z / fy
    v = np.mgrid[0:intr.height, 0:intr.width][0]
    height = 1.0 - (v - float(intr.cy)) * depth / float(intr.fy)
    box = (np.abs(np.asarray(rgb, float) - [150, 120, 90]).max(-1) < 40) & ~floor & np.isfinite(depth)
    high = box & (np.nan_to_num(height) > 0.11)
    assert high.sum() > 30 and np.asarray(off.labels)[high].mean() > 0.9 and not np.asarray(on.labels)[high].any()
    fl = floor & np.isfinite(depth)
    assert np.asarray(on.labels)[fl].mean() >= np.asarray(off.labels)[fl].mean() - 0.01 > 0.9
    assert not np.asarray(S.depth_veto(frame.depth, intr, pl, PAPER)).any()
    want = np.asarray(S.clearly_above_floor(frame.depth, intr, pl, 0.10, 0.0))
    assert np.array_equal(np.asarray(S.depth_veto(frame.depth, intr, pl, dataclasses.replace(PAPER, veto_height=0.1))),
                          want)


def test_luminance_scale_labels_shaded_far_floor(getkey):
    """The floor beyond the depth range 15 % darker (shade): with the floor and obstacle models tolerant along
    luminance (``luminance_scale`` 4) colour labels most of it, the plain model much less; walls and the box stay
    off the floor either way."""
    rgb, depth, intr, coeffs, walls, floor = corridor()
    far = floor & ~np.isfinite(depth)
    rgb = rgb.copy()
    rgb[far] = (rgb[far] * 0.85).astype(np.uint8)
    frame = RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr)
    pl, wl = Plane.from_coefficients(coeffs), P.Walls.from_coefficients(walls)
    plain = SEG(getkey(), frame, pl, wl, dataclasses.replace(CFG, luminance_scale=1.0))
    tol = SEG(getkey(), frame, pl, wl, dataclasses.replace(CFG, luminance_scale=4.0))
    r_plain, r_tol = (float(np.asarray(s.labels)[far].mean()) for s in (plain, tol))
    # measured: 0.01 plain, 0.79 tolerant (0.9 shade: 0.51, 0.95; unshaded both 1.0)
    assert far.sum() > 100 and r_tol > 0.7 and r_tol > r_plain + 0.5, (r_plain, r_tol)
    assert not np.asarray(tol.labels)[~floor].any()


def test_bridge_radius_cuts_thin_floor_coloured_bridges(getkey):
    """The floor-coloured box behind a 4-pixel red ring that a 1-pixel floor-coloured bridge crosses: plain
    connectivity follows the bridge onto the box, ``bridge_radius`` 2 (connectivity through the 5x5 median of the
    distance map) does not; the floor's labels right of the box stay; median_window against numpy."""
    rgb, depth, intr, coeffs, walls, floor = corridor(floor_box=True)
    rgb = rgb.copy()
    box = (np.abs(rgb.astype(float) - [150, 120, 90]).max(-1) < 40) & ~floor & np.isfinite(depth)
    ring = np.asarray(S.dilate_mask(jnp.asarray(box), 4)) & ~box
    rgb[ring] = (200, 30, 30)
    rows, cols = np.nonzero(box)
    r0 = int(np.median(rows))  # a horizontal bridge from the box's right side to the floor
    bridge = ring & (np.arange(box.shape[0])[:, None] == r0) & (np.arange(box.shape[1])[None, :] > cols.max())
    rgb[bridge] = (150, 120, 90)
    frame = RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr)
    pl, wl = Plane.from_coefficients(coeffs), P.Walls.from_coefficients(walls)
    cfg = dataclasses.replace(PAPER, erode=3)  # as the connectivity test: one compilation shared
    plain = SEG(getkey(), frame, pl, wl, dataclasses.replace(cfg, bridge_radius=0))
    cut = SEG(getkey(), frame, pl, wl, dataclasses.replace(cfg, bridge_radius=2))
    assert bridge.sum() == 4 and np.asarray(plain.labels)[box].mean() > 0.9 and not np.asarray(cut.labels)[box].any()
    right = np.arange(box.shape[1])[None, :] > np.nonzero(ring.any(0))[0].max()
    rest = floor & np.isfinite(depth) & right
    assert rest.sum() > 250 and np.asarray(cut.labels)[rest].mean() > 0.9
    x = np.random.default_rng(0).random((7, 9)).astype(np.float32)
    pad = np.pad(x, 2, constant_values=np.inf)
    want = np.array([[np.median(pad[i:i + 5, j:j + 5]) for j in range(9)] for i in range(7)])
    np.testing.assert_array_equal(np.asarray(S.median_window(jnp.asarray(x), 2)), want)  # corners: +inf


def test_validate_new_knobs():
    for name, bad in (("luminance_scale", 0.5), ("veto_height", 0.0), ("bridge_radius", -1)):
        with pytest.raises(ValueError, match=name):
            S.validate(S.SegmentConfig(**{name: bad}))
    S.validate(S.SegmentConfig(veto_height=float("inf"), luminance_scale=1.0))


# ------------------------------------------------- smoothed features and row-balanced training (issue 13)
def test_box_mean_matches_numpy(rng):
    """box_mean == the mean over the window clipped to the image (numpy slices), per channel, r = 1 and 2."""
    x = rng.random((7, 9, 3)).astype(np.float32) * 255
    for r in (1, 2):
        want = np.array([[x[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1].reshape(-1, 3).mean(0)
                          for j in range(9)] for i in range(7)])
        assert_close(S.box_mean(jnp.asarray(x), r), want, rtol=1e-5, atol=1e-3)


def test_frame_features_smooth_is_box_mean_of_features(rng):
    from floorjax.colour import spaces as colour

    rgb = jnp.asarray(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8))
    raw = colour.features(rgb, "lab")
    np.testing.assert_array_equal(np.asarray(S.frame_features(rgb, S.SegmentConfig(smooth=0))), np.asarray(raw))
    assert_close(S.frame_features(rgb, S.SegmentConfig(smooth=1)), S.box_mean(raw, 1), rtol=1e-6, atol=1e-4)


def test_row_balance_weights_match_numpy(rng):
    """Each band with mask pixels gets the same total weight N / B' unless capped; 0 off the mask; one empty band."""
    h, w, bands = 24, 10, 6
    dens = np.repeat([0.05, 0.0, 0.3, 0.6, 0.9, 1.0], 4)[:, None]
    mask = rng.random((h, w)) < dens
    got = np.asarray(S.row_balance_weights(jnp.asarray(mask), bands))
    band = np.arange(h) * bands // h
    n_b = np.array([mask[band == b].sum() for b in range(bands)], float)
    want_b = np.minimum(mask.sum() / ((n_b > 0).sum() * np.maximum(n_b, 1)), S.ROW_WEIGHT_CAP)
    assert_close(got, mask * want_b[band][:, None], rtol=1e-6, atol=1e-6)
    totals = np.array([got[band == b].sum() for b in range(bands)])
    uncapped = (n_b > 0) & (want_b < S.ROW_WEIGHT_CAP)
    assert n_b[1] == 0 and totals[1] == 0 and uncapped.sum() >= 4
    assert_close(totals[uncapped], np.full(uncapped.sum(), mask.sum() / (n_b > 0).sum()), rtol=1e-5)


def test_row_bands_give_the_far_floor_a_usable_gaussian(getkey):
    """Far floor of its own colour in the top band (16 training pixels) under 896 near-floor pixels of two colours:
    unweighted, its cluster holds 2 % of the mass and is dropped by ``min_mass_fraction`` 0.1; with ``row_bands`` 8
    the band weighs as much as a near band (capped) and the far colour keeps a usable Gaussian."""
    from floorjax.colour import gaussians as G

    r = np.random.default_rng(1)
    h, w = 32, 32
    feats = np.zeros((h, w, 3), np.float32)
    near_a, near_b, far = np.array([60.0, 140, 130]), np.array([90.0, 150, 140]), np.array([140.0, 120, 110])
    feats[:] = np.where((np.arange(w) % 2 == 0)[None, :, None], near_a, near_b)
    feats += r.normal(0, 1.5, feats.shape).astype(np.float32)
    train = np.zeros((h, w), bool)
    train[4:] = True
    train[1, 8:24] = True
    feats[1, 8:24] = far + r.normal(0, 1.5, (16, 3))
    cfg = S.SegmentConfig(k=3, stride=1, fit_samples=0, min_points=4.0)
    key = getkey()
    for bands, want in ((0, False), (8, True)):
        c = dataclasses.replace(cfg, row_bands=bands)
        g = S.fit_model(key, jnp.asarray(feats), jnp.asarray(train), c).gaussians
        use = np.asarray(G.usable(g, cfg.min_mass_fraction))
        near_far = np.linalg.norm(np.asarray(g.mean) - far, axis=1) < 3.0
        assert bool(np.any(use & near_far)) is want, (bands, np.asarray(g.mean), np.asarray(g.mass), use)


def test_unsmoothed_preset_and_new_knob_checks():
    old, new = S.SegmentConfig.unsmoothed(), S.SegmentConfig()
    assert (old.smooth, old.row_bands, float(old.luminance_scale), float(old.threshold)) == (
        0, 0, 3.0, S.UNSMOOTHED_THRESHOLDS["lab"])
    assert (new.smooth, new.row_bands, float(new.luminance_scale)) == (1, 8, 4.0)
    assert float(S.SegmentConfig.unsmoothed("hsv").threshold) == S.UNSMOOTHED_THRESHOLDS["hsv"]
    for name in ("smooth", "row_bands"):
        with pytest.raises(ValueError, match=name):
            S.validate(S.SegmentConfig(**{name: -1}))


@jax.jit
def _fit_both(key, rgb, train, cfg):
    """fit_model on frame_features vs on fit_features (strided=True), and both feature sets, one compilation."""
    feats = S.frame_features(rgb, cfg)
    strided = S.fit_features(rgb, feats, cfg)
    full = S.fit_model(key, feats, train, cfg).gaussians
    part = S.fit_model(key, strided, train, cfg, strided=True).gaussians
    return feats[::cfg.stride, ::cfg.stride], strided, full, part


@pytest.mark.parametrize("smooth", [0, 1])
def test_fit_features_are_the_strided_frame_features(rng, smooth):
    """fit_features == frame_features[::stride, ::stride] bit for bit (unsmoothed: converted at those pixels only),
    and fit_model on them (strided=True) == fit_model on the full features, odd image sizes included."""
    rgb = jnp.asarray(rng.integers(0, 256, (15, 21, 3), dtype=np.uint8))
    train = jnp.asarray(rng.random((15, 21)) < 0.7)
    cfg = S.SegmentConfig(space="lab", smooth=smooth, stride=2, min_points=2.0, fit_samples=64, row_bands=2)
    want, got, full, part = _fit_both(jax.random.key(0), rgb, train, cfg)
    assert got.shape == (8, 11, 3)
    np.testing.assert_array_equal(np.asarray(got).view(np.uint32), np.asarray(want).view(np.uint32))
    for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(part)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="feats"):
        S.fit_model(jax.random.key(0), want[:-1], train, cfg, strided=True)


# ------------------------------------ windowed floor/obstacle decision and the edge barrier (issue 13, colour)
def _one(mean, var):
    from floorjax.colour import gaussians as G

    return G.Gaussians(jnp.asarray([mean], jnp.float32), jnp.asarray([np.diag(var)], jnp.float32),
                         jnp.ones((1,), jnp.float32), jnp.ones((1,), bool))


def test_ratio_smooth_is_the_windowed_likelihood_ratio():
    """``ratio_smooth``: the floor wins where the window mean of the clipped ``nll_obstacle - nll_floor`` is >= 0,
    against numpy (d^2 + log det per model, clipped, mean over the window clipped to the image): a one-pixel
    obstacle-coloured speck in the floor is floor, a 5x5 obstacle-coloured patch keeps its centre; off, the speck
    is not floor."""
    h, w = 15, 18
    feats = np.tile(np.float32([50.0, 0, 0]), (h, w, 1))
    feats[3, 4] = [80.0, 20, 0]  # a speck
    feats[8:13, 10:15] = [80.0, 20, 0]  # a patch
    feats += np.random.default_rng(0).normal(0, 1, feats.shape).astype(np.float32)
    fl, ob = ([50.0, 0, 0], [30.0, 4, 4]), ([80.0, 20, 0], [60.0, 9, 9])
    cfg = S.SegmentConfig(luminance_scale=1.0, connected=False, min_mass_fraction=0.0)
    roi = jnp.ones((h, w), bool)

    def nll(m, v):
        return np.sum((feats - m) ** 2 / np.asarray(v), -1) + np.sum(np.log(v))

    margin = np.clip(nll(*ob) - nll(*fl), -S.RATIO_CLIP, S.RATIO_CLIP)
    d_f = np.sqrt(np.sum((feats - fl[0]) ** 2 / np.asarray(fl[1]), -1))
    for r in (0, 2):
        got = np.asarray(S.floor_distance(jnp.asarray(feats), _one(*fl), roi, dataclasses.replace(cfg, ratio_smooth=r),
                                          _one(*ob)))
        mean = margin if r == 0 else np.array([[margin[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1].mean()
                                                for j in range(w)] for i in range(h)])
        want = np.where(mean >= 0, d_f, np.inf)
        assert np.array_equal(np.isinf(got), np.isinf(want))
        assert_close(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-4, atol=1e-4)
        assert np.isinf(got[3, 4]) == (r == 0) and np.isinf(got[10, 12])
    # no usable model anywhere: never NaN
    m = np.asarray(S.ratio_margin(jnp.asarray([np.inf, np.inf, 1.0]), jnp.asarray([np.inf, 2.0, np.inf]), 0.0))
    assert np.array_equal(m, [-S.RATIO_CLIP, -S.RATIO_CLIP, S.RATIO_CLIP])


def test_edge_barrier_cuts_connectivity_at_colour_edges():
    """Two floor-coloured halves (LAB L 40 | 60, one wide floor Gaussian) seeded on the left: the connectivity
    crosses their 10-units-per-pixel edge with the barrier off or at 12, not at 8 (the edge pixel on the seeded
    side is still labelled); :func:`edge_strength` against numpy central differences."""
    h, w = 10, 24
    feats = np.zeros((h, w, 3), np.float32)
    feats[:, : w // 2, 0], feats[:, w // 2:, 0] = 40.0, 60.0
    g = _one([50.0, 0, 0], [400.0, 1, 1])
    seeds = np.zeros((h, w), bool)
    seeds[:, :5] = True
    roi = jnp.ones((h, w), bool)
    for r in (0, 2):
        cfg = S.SegmentConfig(luminance_scale=1.0, obstacle_k=0, seed_erode=0, bridge_radius=r, ratio_smooth=0)
        got = {b: np.asarray(S.floor_distance(jnp.asarray(feats), g, roi, dataclasses.replace(cfg, edge_barrier=b),
                                              None, jnp.asarray(seeds))) for b in (float("inf"), 12.0, 8.0)}
        assert np.all(np.isfinite(got[float("inf")])) and np.all(np.isfinite(got[12.0]))
        assert np.all(np.isfinite(got[8.0][:, : w // 2])) and np.all(np.isinf(got[8.0][:, w // 2 + r + 1:]))
    p = np.pad(feats, ((1, 1), (1, 1), (0, 0)), mode="edge")
    want = 0.5 * np.sqrt(np.sum((p[1:-1, 2:] - p[1:-1, :-2]) ** 2 + (p[2:, 1:-1] - p[:-2, 1:-1]) ** 2, -1))
    assert_close(S.edge_strength(jnp.asarray(feats)), want, rtol=1e-6, atol=1e-5)
    assert float(np.max(want)) == 10.0


def test_validate_coherence_knobs():
    for name, bad in (("ratio_smooth", -1), ("edge_barrier", 0.0), ("obstacle_bias", float("nan")),
                      ("compare", "bayes")):
        with pytest.raises(ValueError, match=name):
            S.validate(S.SegmentConfig(**{name: bad}))
    S.validate(S.SegmentConfig(compare="mixture", edge_barrier=8.0, ratio_smooth=0, obstacle_bias=-1.0))


# ------------------------------------------------------------------------------- texture feature (issue 13)
def test_texture_feature_is_local_std_of_l(rng):
    """texture_feature == the population std of LAB L over the window clipped to the image (numpy slices), "std"
    and "logstd" (LOGSTD_UNITS ln(1 + std)); with texture on, frame_features gains it as channel 3 and keeps the
    colour channels bit for bit."""
    from floorjax.colour import spaces as colour

    rgb = jnp.asarray(rng.integers(0, 256, (7, 9, 3), dtype=np.uint8))
    L = np.asarray(colour.features(rgb, "lab"))[..., 0].astype(np.float64)
    r = 2
    want = np.array([[L[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1].std() for j in range(9)] for i in range(7)])
    assert_close(S.texture_feature(rgb, S.SegmentConfig(texture="std", texture_radius=r)), want, rtol=1e-4, atol=2e-3)
    assert_close(S.texture_feature(rgb, S.SegmentConfig(texture="logstd")), S.LOGSTD_UNITS * np.log1p(want),
                 rtol=1e-4, atol=2e-3)
    m3 = np.array([[L[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].mean() for j in range(9)] for i in range(7)])
    hp2 = (L - m3) ** 2
    rms = np.sqrt([[hp2[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1].mean() for j in range(9)] for i in range(7)])
    assert_close(S.texture_feature(rgb, S.SegmentConfig(texture="grain")), S.GRAIN_UNITS * rms / (want + 0.5),
                 rtol=1e-4, atol=2e-3)
    cfg = S.SegmentConfig(texture="std")
    f4 = np.asarray(S.frame_features(rgb, cfg))
    assert f4.shape == (7, 9, 4) and S.num_features(cfg) == 4 and S.num_features(S.SegmentConfig()) == 3
    np.testing.assert_array_equal(f4[..., :3], np.asarray(S.frame_features(rgb, S.SegmentConfig())))
    for v in (0, 128, 255):  # flat images: std 0 up to float32 rounding, never NaN
        t = np.asarray(S.texture_feature(jnp.full((5, 5, 3), v, jnp.uint8), cfg))
        assert np.all(np.isfinite(t)) and np.all(t < 0.05), (v, t.max())


def test_texture_separates_flat_face_from_carpet_of_its_colour():
    """Left half textured grey (carpet: L noise), right half the same mean grey, flat (a box face). Colour alone
    cannot tell them apart: with the obstacle model taught on the right, texture "none" labels the carpet's pixels
    as the obstacle's about as often as the floor's. With texture "std" the untaught carpet rows are floor and the
    untaught face rows are not."""
    h, w = 24, 32
    g = np.random.default_rng(3)
    rgb = np.full((h, w, 3), 120.0)
    rgb[:, : w // 2] += g.normal(0.0, 8.0, (h, w // 2, 1))
    rgb = jnp.asarray(np.clip(rgb + 0.5, 0, 255).astype(np.uint8))
    train = np.zeros((h, w), bool)
    train[h // 2:, 2: w // 2 - 3] = True  # lower carpet teaches the floor model
    obst = np.zeros((h, w), bool)
    obst[h // 2:, w // 2 + 3: w - 2] = True  # lower face teaches the obstacle model
    roi = jnp.ones((h, w), bool)
    top = np.zeros((h, w), bool)
    top[2: h // 2 - 2] = True  # untaught rows

    def run(texture, texture_distance=True, values=False):
        cfg = S.SegmentConfig(texture=texture, k=1, obstacle_k=1, stride=1, fit_samples=0, smooth=0, row_bands=0,
                              connected=False, ratio_smooth=0, luminance_scale=1.0, min_points=4.0,
                              texture_distance=texture_distance)
        feats = S.frame_features(rgb, cfg)
        fl = S.fit_model(jax.random.key(0), feats, jnp.asarray(train), cfg).gaussians
        ob = S.fit_obstacles(jax.random.key(1), feats, jnp.asarray(obst), cfg)
        d = np.asarray(S.floor_distance(feats, fl, roi, cfg, ob))
        return (d, np.asarray(feats), fl) if values else np.isfinite(d)

    with_tex = run("std")
    # texture_distance False: the same floor/obstacle decision, the distance of the colour marginal (numpy)
    d, feats, fl = run("std", texture_distance=False, values=True)
    np.testing.assert_array_equal(np.isfinite(d), with_tex)
    mu, ci = np.asarray(fl.mean[0, :3], np.float64), np.linalg.inv(np.asarray(fl.cov[0, :3, :3], np.float64))
    r = feats[..., :3] - mu
    want = np.sqrt(np.einsum("hwi,ij,hwj->hw", r, ci, r))
    assert_close(d[with_tex], want[with_tex], rtol=1e-3, atol=1e-3)
    carpet, face = top[:, 3: w // 2 - 3], top[:, w // 2 + 3: w - 3]
    assert with_tex[:, 3: w // 2 - 3][carpet].mean() > 0.95
    assert with_tex[:, w // 2 + 3: w - 3][face].mean() < 0.05
    no_tex = run("none")
    assert no_tex[:, 3: w // 2 - 3][carpet].mean() < 0.9  # colour alone loses part of the carpet


def test_validate_texture_knobs():
    for name, bad in (("texture", "gabor"), ("texture_radius", 0), ("texture_scale", 0.5)):
        with pytest.raises(ValueError, match=name):
            S.validate(S.SegmentConfig(**{name: bad}))
    S.validate(S.SegmentConfig(texture="logstd", texture_radius=1, texture_scale=4.0))
