"""Synthetic scenes: determinism, ground-truth self-consistency against analytic geometry, OpenCV's chessboard
detector and shapely's polygon overlaps, folder round trip (and the TUM loader), jit == eager, lax.map == loop.

Shapes are few and small (80x60 for most, 320x240 for the chessboard) so the renderer compiles a handful of times.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from floorjax.core.camera import back_project, pixel_grid
from floorjax.core.odometry import noisy_odometry
from floorjax.core.pose import Pose2
from floorjax.synth import (
    LABEL_CEILING,
    LABEL_FLOOR,
    LABEL_OBSTACLE,
    LABEL_WALL,
    CameraExtrinsics,
    RenderConfig,
    build_scene,
    camera_extrinsics_to_floor_plane,
    camera_to_world,
    depth_sigma,
    floor_plane_to_camera_extrinsics,
    kinect_intrinsics,
    make_scene,
    make_sequence,
    occupancy_map,
    read_sequence,
    render_frame,
    rotation_to_quaternion,
    write_sequence,
)
from floorjax.synth.sequence import _path_poses_jit, _render_frames_jit

SMALL = kinect_intrinsics(80, 60)
EXTR = CameraExtrinsics(0.6, 20.0, 1.5)
render_jit = jax.jit(render_frame)


def _start_pose(scene) -> Pose2:
    return Pose2(_path_poses_jit(scene, 1).xyt[0])


@pytest.fixture(scope="module")
def room():
    return make_scene("room", 0)


@pytest.fixture(scope="module")
def noisy_frame(room):
    return render_jit(jax.random.key(1), room, _start_pose(room), EXTR, SMALL, RenderConfig())


@pytest.fixture(scope="module")
def clean_frame(room):
    return render_jit(jax.random.key(1), room, _start_pose(room), EXTR, SMALL, RenderConfig.noise_free())


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    same_tree = jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    return same_tree and all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in zip(la, lb))


# ------------------------------------------------------------------------------------------ scenes, frames


def test_make_scene_is_deterministic_and_shapes_are_shared():
    for kind in ("room", "corridor"):
        assert _leaves_equal(make_scene(kind, 7), make_scene(kind, 7))
        assert not _leaves_equal(make_scene(kind, 7), make_scene(kind, 8))
    r, c = make_scene("room", 1), make_scene("corridor", 1)
    assert jax.tree_util.tree_structure(r) == jax.tree_util.tree_structure(c)
    assert [x.shape for x in jax.tree_util.tree_leaves(r)] == [x.shape for x in jax.tree_util.tree_leaves(c)]
    # a disabled chessboard keeps the structure and the obstacles
    b = make_scene("room", 1, chessboard=True)
    assert jax.tree_util.tree_structure(b) == jax.tree_util.tree_structure(r)
    assert bool(b.chessboard.valid) and not bool(r.chessboard.valid)
    assert _leaves_equal(b.boxes, r.boxes) and _leaves_equal(b.cylinders, r.cylinders)
    with pytest.raises(ValueError, match="kind"):
        make_scene("garage", 0)


def test_render_is_deterministic(room, noisy_frame):
    again = render_jit(jax.random.key(1), room, _start_pose(room), EXTR, SMALL, RenderConfig())
    assert _leaves_equal(noisy_frame, again)
    other = render_jit(jax.random.key(2), room, _start_pose(room), EXTR, SMALL, RenderConfig())
    assert not np.array_equal(np.asarray(other.depth), np.asarray(noisy_frame.depth), equal_nan=True)


def test_frame_content_is_a_room_view(noisy_frame, clean_frame):
    lab = np.asarray(clean_frame.labels)
    assert np.array_equal(lab == LABEL_FLOOR, np.asarray(clean_frame.floor_mask))
    counts = {k: int((lab == k).sum()) for k in (LABEL_FLOOR, LABEL_WALL, LABEL_CEILING, LABEL_OBSTACLE)}
    assert counts[LABEL_FLOOR] > 0.3 * lab.size and counts[LABEL_WALL] > 0.05 * lab.size
    assert lab.max() <= LABEL_OBSTACLE and lab.min() >= LABEL_FLOOR  # closed room: every ray hits something
    # the floor is below the walls in the image: floor pixels' mean row is lower than wall pixels'
    rows = np.arange(lab.shape[0])[:, None] * np.ones(lab.shape)
    assert rows[lab == LABEL_FLOOR].mean() > rows[lab == LABEL_WALL].mean()
    rgb = np.asarray(noisy_frame.rgb)
    assert rgb.dtype == np.uint8 and rgb.shape == (60, 80, 3) and rgb.std() > 5  # textured, not flat


def _reference_cast(scene, t_wc, intr):
    """Plain numpy transcription of the ray geometry (room faces, yawed boxes, vertical cylinders): depth, label."""
    h, w = intr.height, intr.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    d_cam = np.stack([(u - float(intr.cx)) / float(intr.fx), (v - float(intr.cy)) / float(intr.fy), np.ones_like(u)], -1)
    r, o = np.asarray(t_wc, np.float64)[:3, :3], np.asarray(t_wc, np.float64)[:3, 3]
    d = d_cam.reshape(-1, 3) @ r.T
    lo = np.array([*np.asarray(scene.room_min, float), 0.0])
    hi = np.array([*np.asarray(scene.room_max, float), float(scene.height)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    axis = t_axes.argmin(1)
    t_room = t_axes.min(1)
    up = d[np.arange(len(d)), axis] > 0
    label = np.where(axis == 2, np.where(up, LABEL_CEILING, LABEL_FLOOR), LABEL_WALL)
    t_best = t_room.copy()
    bx = scene.boxes
    for k in np.flatnonzero(np.asarray(bx.valid)):
        c, s_ = math.cos(float(bx.yaw[k])), math.sin(float(bx.yaw[k]))
        rot = np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1.0]])  # world -> box frame
        ob = rot @ (o - np.array([*np.asarray(bx.center[k], float), 0.0]))
        db = d @ rot.T
        half = np.array([*np.asarray(bx.half_size[k], float)])
        blo = np.array([-half[0], -half[1], float(bx.z_range[k, 0])])
        bhi = np.array([half[0], half[1], float(bx.z_range[k, 1])])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (blo - ob) / db, (bhi - ob) / db
        tn = np.nanmax(np.minimum(t1, t2), 1)
        tf = np.nanmin(np.maximum(t1, t2), 1)
        hit = (tn <= tf) & (tn > 1e-5) & (tn < t_best)
        t_best[hit] = tn[hit]
        label[hit] = LABEL_OBSTACLE
    cy = scene.cylinders
    for k in np.flatnonzero(np.asarray(cy.valid)):
        cx_, cy_ = np.asarray(cy.center[k], float)
        rad, z0, z1 = float(cy.radius[k]), float(cy.z_range[k, 0]), float(cy.z_range[k, 1])
        ox, oy = o[0] - cx_, o[1] - cy_
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (ox * d[:, 0] + oy * d[:, 1])
        disc = b * b - 4 * a * (ox * ox + oy * oy - rad * rad)
        with np.errstate(invalid="ignore", divide="ignore"):
            ts = (-b - np.sqrt(disc)) / (2 * a)
        zs = o[2] + ts * d[:, 2]
        cand = [np.where((disc >= 0) & (ts > 1e-5) & (zs >= z0) & (zs <= z1), ts, np.inf)]
        for zc, ok in ((z1, o[2] > z1), (z0, o[2] < z0)):
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (zc - o[2]) / d[:, 2]
            px, py = ox + tc * d[:, 0], oy + tc * d[:, 1]
            cand.append(np.where(ok & (tc > 1e-5) & (px * px + py * py <= rad * rad), tc, np.inf))
        tk = np.min(cand, axis=0)
        hit = tk < t_best
        t_best[hit] = tk[hit]
        label[hit] = LABEL_OBSTACLE
    return t_best.reshape(h, w), label.reshape(h, w)


@pytest.mark.parametrize("kind", ["room", "corridor"])
def test_depth_and_labels_match_a_numpy_ray_caster(kind, room, clean_frame):
    if kind == "room":
        scene, fr = room, clean_frame
    else:  # a corridor pose looking at obstacles: the same compiled renderer (shared tree structure)
        scene = make_scene("corridor", 3)
        fr = render_jit(jax.random.key(0), scene, Pose2(_path_poses_jit(scene, 40, step_m=0.25).xyt[-1]), EXTR, SMALL,
                        RenderConfig.noise_free())
    z_ref, lab_ref = _reference_cast(scene, fr.camera_to_world, SMALL)
    lab = np.asarray(fr.labels)
    same = lab == lab_ref
    assert same.mean() > 0.997  # only exact ties at edges may differ
    assert_close(np.asarray(fr.depth_true)[same], z_ref[same], atol=2e-4, rtol=1e-5)
    assert (lab_ref == LABEL_OBSTACLE).sum() > 50  # the view contains obstacles



def test_floor_pixels_back_project_onto_the_floor_plane(clean_frame):
    plane = clean_frame.floor_plane
    mask = np.asarray(clean_frame.floor_mask)
    pts = np.asarray(back_project(pixel_grid(60, 80), clean_frame.depth_true, SMALL))
    dist = np.asarray(plane.signed_distance(jnp.asarray(pts)))
    assert mask.sum() > 1000
    assert np.abs(dist[mask]).max() < 1e-4
    assert dist[~mask].min() > -1e-4  # nothing is below the floor
    assert np.median(dist[~mask]) > 0.3
    # noise-free sensor depth equals the truth wherever there is a reading
    d = np.asarray(clean_frame.depth)
    ok = np.isfinite(d)
    assert ok.mean() > 0.5
    assert_close(d[ok], np.asarray(clean_frame.depth_true)[ok], atol=1e-6, rtol=0)


def test_noisy_floor_points_follow_the_kinect_model(noisy_frame):
    cfg = RenderConfig()
    d = np.asarray(noisy_frame.depth)
    z = np.asarray(noisy_frame.depth_true)
    mask = np.asarray(noisy_frame.floor_mask) & np.isfinite(d)
    pts = back_project(pixel_grid(60, 80), jnp.asarray(np.nan_to_num(d)), SMALL)
    dist = np.asarray(noisy_frame.floor_plane.signed_distance(pts))[mask]
    # a depth error e moves the point along the ray (x/z, y/z, 1) by e, so its plane distance by e (n . ray)
    uv = np.asarray(pixel_grid(60, 80))
    ray = np.stack([(uv[..., 0] - 40.0) / float(SMALL.fx), (uv[..., 1] - 30.0) / float(SMALL.fy), np.ones((60, 80))], -1)
    gain = np.abs(ray @ np.asarray(noisy_frame.floor_plane.normal))[mask]
    r = dist / (np.asarray(depth_sigma(jnp.asarray(z[mask]), cfg)) * gain)
    assert 0.85 < r.std() < 1.15 and abs(r.mean()) < 0.15 and np.abs(r).max() < 6.0
    # no reading beyond the range and at the configured dropout rate
    assert not np.any(np.isfinite(d) & (z > float(cfg.max_range_m)))
    near = z < 3.5
    assert 0.0 < np.mean(~np.isfinite(d[near])) < 0.02


@pytest.mark.parametrize("height,pitch,roll", [(0.5, 20.0, 0.0), (1.1, 38.0, -4.0), (0.3, 10.0, 7.5), (0.8, -5.0, 2.0)])
def test_floor_plane_closed_form_matches_the_transform(height, pitch, roll):
    ex = CameraExtrinsics(height, pitch, roll, yaw_deg=31.0, x_m=0.12, y_m=-0.05)
    t = np.asarray(camera_to_world(Pose2.from_xyt(1.3, -0.7, 2.1), ex), np.float64)
    plane = camera_extrinsics_to_floor_plane(height, pitch, roll)
    # world up expressed in the camera frame, and the camera centre's height
    assert_close(plane.normal, t[:3, :3].T @ np.array([0.0, 0.0, 1.0]), atol=1e-6)
    assert_close(plane.offset, t[2, 3], atol=1e-6)
    assert_close(plane.offset, height, atol=1e-7)
    # positive pitch looks down: the optical axis has a negative world z of -sin(pitch)
    assert_close(t[2, 2], -math.sin(math.radians(pitch)), atol=1e-6)
    # positive roll dips the camera x axis (image right) toward the floor
    assert_close(t[2, 0], -math.sin(math.radians(roll)) * math.cos(math.radians(pitch)), atol=1e-6)
    assert_close(np.stack(floor_plane_to_camera_extrinsics(plane)), [height, pitch, roll], atol=1e-4)
    # a flipped plane gives the same extrinsics
    flipped = type(plane)(-plane.normal, -plane.offset)
    assert_close(np.stack(floor_plane_to_camera_extrinsics(flipped)), [height, pitch, roll], atol=1e-4)
    # jit == eager
    pj = jax.jit(camera_extrinsics_to_floor_plane)(height, pitch, roll)
    assert_close(pj.coefficients(), plane.coefficients(), atol=1e-7)


def test_camera_mount_on_the_robot():
    # robot at (1, 2) facing +y; camera 0.2 m forward, 0.1 m left, yawed 90 degrees left -> looks along world -x
    ex = CameraExtrinsics(0.4, 0.0, 0.0, yaw_deg=90.0, x_m=0.2, y_m=0.1)
    t = np.asarray(camera_to_world(Pose2.from_xyt(1.0, 2.0, math.pi / 2), ex))
    assert_close(t[:3, 3], [1.0 - 0.1, 2.0 + 0.2, 0.4], atol=1e-6)
    assert_close(t[:3, 2], [-1.0, 0.0, 0.0], atol=1e-6)  # optical axis
    assert_close(t[:3, 0], [0.0, 1.0, 0.0], atol=1e-6)  # image right
    assert_close(t[:3, 1], [0.0, 0.0, -1.0], atol=1e-6)  # image down


def test_box_and_cylinder_depth_match_analytic_geometry():
    scene = build_scene(
        (0.0, 0.0), (10.0, 6.0), 2.6,
        boxes=[dict(center=(4.0, 3.0), size=(1.0, 2.0, 1.0))],
        cylinders=[dict(center=(3.0, 5.0), radius=0.25, z_range=(0.0, 1.2))],
    )
    cfg = RenderConfig.noise_free()
    ex = CameraExtrinsics(0.5, 0.0, 0.0)
    fr = render_jit(jax.random.key(0), scene, Pose2.from_xyt(1.0, 3.0, 0.0), ex, SMALL, cfg)
    uv = np.asarray(pixel_grid(60, 80))
    xr, yr = (uv[..., 0] - 40.0) / float(SMALL.fx), (uv[..., 1] - 30.0) / float(SMALL.fy)
    # camera at (1, 3, 0.5) looking +x: depth 2.5 reaches the face x = 3.5 at world y = 3 - 2.5 xr, z = 0.5 - 2.5 yr
    wy, wz = 3.0 - 2.5 * xr, 0.5 - 2.5 * yr
    inside = (np.abs(wy - 3.0) < 0.98) & (wz > 0.02) & (wz < 0.98)
    outside = (np.abs(wy - 3.0) > 1.02) | (wz < -0.02) | (wz > 1.02)
    lab, z = np.asarray(fr.labels), np.asarray(fr.depth_true)
    assert inside.sum() > 100
    assert np.all(lab[inside] == LABEL_OBSTACLE)
    assert_close(z[inside], 2.5, atol=1e-4, rtol=0)
    assert not np.any((lab[outside] == LABEL_OBSTACLE) & (np.abs(z[outside] - 2.5) < 1e-3))
    # the far wall x = 10 above the box: depth 9 exactly
    wz9, wy9 = 0.5 - 9.0 * yr, 3.0 - 9.0 * xr
    above = (wz > 1.02) & (wz9 < 2.55) & (np.abs(wy9 - 3.0) < 2.9)
    assert above.sum() > 30
    assert_close(z[above], 9.0, atol=1e-4, rtol=0)
    assert np.all(lab[above] == LABEL_WALL)
    # looking +y from (3, 3): the cylinder's nearest point is 1.75 m ahead on the central column
    fr2 = render_jit(jax.random.key(0), scene, Pose2.from_xyt(3.0, 3.0, math.pi / 2), ex, SMALL, cfg)
    z2, lab2 = np.asarray(fr2.depth_true), np.asarray(fr2.labels)
    col = 40  # u = cx: the ray of this column is straight ahead in x, so it meets the cylinder at y = 5 - 0.25
    wz2 = 0.5 - 1.75 * yr[:, col]
    rows = (wz2 > 0.05) & (wz2 < 1.15)
    assert rows.sum() > 10
    assert np.all(lab2[rows, col] == LABEL_OBSTACLE)
    assert_close(z2[rows, col], 1.75, atol=1e-4, rtol=0)


def test_occupancy_map_is_exact(room):
    shapely = pytest.importorskip("shapely")
    from shapely.geometry import Point, Polygon
    from shapely.geometry import box as sbox

    assert int(shapely.__version__.split('.')[0]) >= 2

    scene = build_scene(
        (0.0, 0.0), (3.0, 2.0), 2.5,
        boxes=[dict(center=(1.0, 1.0), size=(0.4, 0.3, 0.5)), dict(center=(2.2, 0.7), size=(0.5, 0.2, 0.5), yaw=0.6)],
        cylinders=[dict(center=(2.0, 1.5), radius=0.2, z_range=(0.0, 0.6))],
    )
    occ = occupancy_map(scene, 0.05)
    grid = np.asarray(occ.grid)
    ox, oy = np.asarray(occ.origin)[:2]
    assert_close([ox, oy], [-0.25, -0.25], atol=1e-6)
    c, s = math.cos(0.6), math.sin(0.6)
    corners = [(2.2 + c * u - s * v, 0.7 + s * u + c * v) for u, v in ((-0.25, -0.1), (0.25, -0.1), (0.25, 0.1), (-0.25, 0.1))]
    shapes = [sbox(0.8, 0.85, 1.2, 1.15), Polygon(corners)]
    room_poly = sbox(0.0, 0.0, 3.0, 2.0)
    h, w = grid.shape
    iy, ix = np.mgrid[0:h, 0:w]
    x0, y0 = ox + ix * 0.05, oy + iy * 0.05
    cells = shapely.box(x0, y0, x0 + 0.05, y0 + 0.05)
    # areas below 1e-7 m^2 are float32 slivers of edges lying on cell lines (room walls, the aligned box)
    hit = (shapely.area(shapely.difference(cells, room_poly)) > 1e-7) | (shapely.area(shapely.intersection(cells, shapes[0])) > 1e-7)
    hit |= shapely.area(shapely.intersection(cells, shapes[1])) > 1e-12  # yawed box: no edge on a cell line
    # disc: the exact closest-point test, and a fine polygonal disc must agree away from grazing cells
    qx, qy = np.clip(2.0, x0, x0 + 0.05), np.clip(1.5, y0, y0 + 0.05)
    hit |= (qx - 2.0) ** 2 + (qy - 1.5) ** 2 < 0.2**2 - 1e-9
    assert np.array_equal(grid, hit.astype(grid.dtype))
    disc_area = shapely.area(shapely.intersection(cells, Point(2.0, 1.5).buffer(0.2, quad_segs=256)))
    assert np.all(grid[disc_area > 1e-5] == 1)
    # generated scenes: the path keeps clear of obstacles and walls
    occ_room = occupancy_map(room)
    poses = np.asarray(_path_poses_jit(room, 150, step_m=0.12).xyt)
    cells = np.floor((poses[:, :2] - np.asarray(occ_room.origin)[:2]) / 0.05).astype(int)
    assert not np.any(np.asarray(occ_room.grid)[cells[:, 1], cells[:, 0]])


def test_occupancy_map_walls_on_cell_lines_despite_float32_rounding():
    """Regression: walls and box edges meant on cell lines but rounded in float32 (4.85 -> 4.8499999 down, 4.15 ->
    4.1500001 up, 2.6 -> 2.5999999) must not occupy the free cell beside them nor add a row or column."""
    lo, hi = (4.15, 0.35), (13.85, 4.85)
    for v, sign in ((4.85, -1), (4.15, 1), (2.6, -1)):  # the premise: these coordinates do round in float32
        assert np.sign(float(np.float32(v)) - v) == sign
    scene = build_scene(lo, hi, 2.5, boxes=[dict(center=(8.0, 2.6), size=(1.0, 0.5, 0.6))])
    occ = occupancy_map(scene, 0.05)  # margin 0.25 m = 5 cells
    grid = np.asarray(occ.grid)
    assert grid.shape == (90 + 10, 194 + 10)
    assert_close(np.asarray(occ.origin)[:2], [3.9, 0.1], atol=1e-6)
    iy, ix = np.mgrid[0 : grid.shape[0], 0 : grid.shape[1]]
    inside = (ix >= 5) & (ix < 5 + 194) & (iy >= 5) & (iy < 5 + 90)
    in_box = (ix >= 5 + 67) & (ix < 5 + 87) & (iy >= 5 + 40) & (iy < 5 + 50)  # x 7.5..8.5, y 2.35..2.85
    expect = (~inside | in_box).astype(grid.dtype)
    assert np.array_equal(grid, expect)
    assert np.all(grid[5 + 89, 5:-5] == 0) and np.all(grid[5 + 90, :] == 1)  # the row just inside y = 4.85 is free
    # the generated room with its wall at y = 4.85 m: the row below the wall is free away from obstacles
    room = make_scene("room", 0)
    assert math.isclose(float(room.room_max[1]), 4.85, abs_tol=1e-6)
    g = np.asarray(occupancy_map(room, 0.05).grid)
    assert g.shape[0] == 97 + 10 and (g[5 + 96] == 0).sum() > 0.5 * (g.shape[1] - 10)


def test_chessboard_corners_match_opencv():
    cv2 = pytest.importorskip("cv2")
    scene = make_scene("room", 0, chessboard=True)
    intr = kinect_intrinsics(320, 240)
    fr = jax.jit(render_frame)(jax.random.key(0), scene, _start_pose(scene), CameraExtrinsics(0.6, 35.0, 2.0), intr,
                                RenderConfig(supersample=2))
    board = scene.chessboard
    bt = fr.board
    assert bool(np.all(np.asarray(bt.visible)))
    gray = cv2.cvtColor(np.asarray(fr.rgb), cv2.COLOR_RGB2GRAY)
    ok, found = cv2.findChessboardCorners(gray, board.pattern_size)
    assert ok
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    found = cv2.cornerSubPix(gray, found, (3, 3), (-1, -1), crit).reshape(-1, 2)
    uv = np.asarray(bt.corners_uv)
    d = np.linalg.norm(found[:, None] - uv[None], axis=-1)
    assert len(set(d.argmin(1))) == board.num_corners  # one-to-one
    assert d.min(1).max() < 1.0 and d.min(1).mean() < 0.4
    # world corners lie on the floor, square_m apart; camera-frame corners lie on the frame's floor plane
    pw = np.asarray(bt.corners_world)
    assert_close(pw[:, 2], 0.0, atol=1e-7)
    assert_close(np.linalg.norm(pw[1] - pw[0]), float(board.square_m), atol=1e-6)
    assert_close(fr.floor_plane.signed_distance(bt.corners_cam), 0.0, atol=1e-5)
    # corners are on the floor mask at their (rounded) pixels
    iu, iv = np.round(uv).astype(int).T
    assert np.all(np.asarray(fr.floor_mask)[iv, iu])


# ------------------------------------------------------------------------------------- sequences, odometry


def test_odometry_model():
    scene = make_scene("corridor", 2)
    poses = _path_poses_jit(scene, 60, step_m=0.1)
    step = np.linalg.norm(np.diff(np.asarray(poses.xyt)[:, :2], axis=0), axis=1)
    assert np.all(step <= 0.1 + 1e-4) and np.median(step) > 0.099
    run = jax.jit(jax.vmap(lambda k, a: noisy_odometry(k, poses, a), in_axes=(0, None)))
    keys = jax.random.split(jax.random.key(3), 400)
    od = run(keys, jnp.zeros(4))
    err = np.asarray(od.poses.xyt[0]) - np.asarray(poses.xyt)
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err).max() < 1e-4
    assert_close(od.increments.xyt[0, 0], [0.0, 0.0, 0.0], atol=0)
    # with noise: the translation error of each increment has std trans_trans * trans (rotation noise off)
    noise = jnp.array([0.0, 0.0, 0.1, 0.0])  # alphas (a1, a2, a3, a4): a3 = trans_trans
    inc_all = run(keys, noise).increments.xyt
    inc = np.asarray(inc_all)
    trans = np.linalg.norm(inc[:, 1:, :2], axis=-1)
    r = (trans - step) / (0.1 * step)
    assert 0.95 < r.std() < 1.05 and abs(r.mean()) < 0.02
    # eager == jit (the vmapped, jitted run above)
    eager = noisy_odometry(keys[7], poses, noise)
    assert_close(eager.increments.xyt, inc_all[7], atol=1e-6)


def test_render_frames_equals_loop(room):
    poses = _path_poses_jit(room, 3, step_m=0.8)
    key = jax.random.key(5)
    cfg = RenderConfig()
    ex3 = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (3,)), EXTR)  # as make_sequence passes it
    batched = _render_frames_jit(key, room, poses, ex3, SMALL, cfg)
    keys = jax.random.split(key, 3)
    for k in range(3):
        single = render_jit(keys[k], room, Pose2(poses.xyt[k]), EXTR, SMALL, cfg)
        one = jax.tree_util.tree_map(lambda a: a[k], batched)
        assert np.array_equal(np.asarray(one.rgb), np.asarray(single.rgb))
        assert np.array_equal(np.asarray(one.labels), np.asarray(single.labels))
        np.testing.assert_allclose(np.asarray(one.depth), np.asarray(single.depth), atol=1e-5, equal_nan=True)
        np.testing.assert_allclose(np.asarray(one.depth_true), np.asarray(single.depth_true), atol=1e-5)


# ------------------------------------------------------------------------------------------ folder round trip


def test_cli_writes_a_folder_that_reads_back(tmp_path, room, capsys):
    from floorjax.cli import main
    from floorjax.io import load_tum_sequence, read_map, read_tum_trajectory

    out = tmp_path / "seq"
    rc = main(["synth", str(out), "--scene", "room", "--frames", "3", "--seed", "0", "--size", "80x60",
               "--camera-height", "0.6", "--pitch", "20", "--roll", "1.5", "--step", "0.1", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["num_frames"] == 3 and summary["width"] == 80 and "map.yaml" in summary["files"]
    assert main(["synth", str(tmp_path / "x"), "--size", "80by60"]) == 2
    assert "--size" in capsys.readouterr().err and not (tmp_path / "x").exists()
    seq = make_sequence(jax.random.key(0), room, 3, intrinsics=SMALL, extrinsics=EXTR, step_m=0.1, scene_kind="room", seed=0)
    back = read_sequence(out)
    assert len(back) == 3 and back.meta["kind"] == "floorjax-synth" and back.meta["scene_kind"] == "room"
    assert back.meta["depth_scale"] == 0.001
    assert back.extrinsics.to_dict() == pytest.approx(EXTR.to_dict())
    # the CLI and the library give identical frames for the same seed
    assert np.array_equal(back.rgb, np.asarray(seq.frames.rgb))
    d, dt = back.depth, np.asarray(seq.frames.depth)
    assert np.array_equal(np.isnan(d), np.isnan(dt))
    assert np.nanmax(np.abs(d - dt)) <= 0.0005 + 1e-6
    assert np.array_equal(back.floor_mask, np.asarray(seq.frames.floor_mask))
    assert np.array_equal(back.labels, np.asarray(seq.frames.labels))
    assert_close(back.poses, seq.poses.xyt, atol=1e-6)
    assert_close(back.odometry, seq.odometry.poses.xyt, atol=1e-6)
    assert_close(back.floor_planes, seq.frames.floor_plane.coefficients(), atol=1e-6)
    assert_close(back.camera_to_world, seq.frames.camera_to_world, atol=1e-6)
    assert np.array_equal(np.asarray(back.occupancy.grid), np.asarray(occupancy_map(room).grid))
    assert np.array_equal(np.asarray(read_map(out / "map.yaml").grid), np.asarray(occupancy_map(room).grid))
    # TUM views of the same folder
    assert_close(read_tum_trajectory(out / "poses.txt").xyt(), seq.poses.xyt, atol=1e-5)
    tum = load_tum_sequence(out)
    assert len(tum) == 3 and tum.depth_scale == 0.001
    np.testing.assert_allclose(np.asarray(tum.frame(1).depth), back.depth[1], equal_nan=True)
    gt = read_tum_trajectory(out / "groundtruth.txt")
    assert_close(gt.positions, np.asarray(seq.frames.camera_to_world)[:, :3, 3], atol=1e-5)
    q = np.stack([rotation_to_quaternion(r) for r in np.asarray(seq.frames.camera_to_world)[:, :3, :3]])
    assert_close(np.abs(np.sum(gt.quaternions * q, axis=1)), 1.0, atol=1e-6)
    assert not list(out.rglob("*.tmp"))  # atomic writes leave no temporary files


def test_chessboard_json_and_bad_folders(tmp_path):
    scene = make_scene("corridor", 1, chessboard=True)
    seq = make_sequence(jax.random.key(0), scene, 3, intrinsics=SMALL, extrinsics=EXTR, scene_kind="corridor", seed=1)
    info = write_sequence(tmp_path / "c", seq, labels=False)
    assert info["chessboard"] and "chessboard.json" in info["files"]
    back = read_sequence(tmp_path / "c")
    assert back.labels is None
    cj = back.chessboard
    assert cj["pattern_size"] == [7, 5] and len(cj["corners_world"]) == 35
    assert_close(np.asarray(cj["frames"][2]["corners_uv"]), seq.frames.board.corners_uv[2], atol=1e-4)
    with pytest.raises(FileNotFoundError):
        read_sequence(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "meta.json").write_text(json.dumps({"kind": "something-else"}))
    with pytest.raises(ValueError, match="kind"):
        read_sequence(tmp_path / "bad")
    # a truncated image is reported with its file name
    (tmp_path / "c" / "rgb" / "000001.png").write_bytes(b"\x89PNG\r\n")
    with pytest.raises(ValueError, match="000001.png"):
        read_sequence(tmp_path / "c")
