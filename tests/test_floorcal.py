"""Floor calibration: chessboard corners -> plane (optimistix vs scipy), PnP vs OpenCV projection, ground frame vs
the synthetic rig's robot frame, and the synthetic board on the floor (known plane)."""

from __future__ import annotations

import math

import _rgbd_synth as S
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from helpers import assert_close

from floorjax import synth
from floorjax.core.geometry import Plane
from floorjax.core.mount import ground_frame
from floorjax.localize import floorcal


def _angle_deg(n1, n2):
    """Angle between two lines' directions (degrees), precise near 0 (atan2 of |cross| and |dot|)."""
    a, b = np.asarray(n1, np.float64), np.asarray(n2, np.float64)
    return math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), abs(float(a @ b))))


# ---------------------------------------------------------------------------------- synthetic board on the floor


@pytest.fixture(scope="module")
def board_frame():
    return S.frame(S.start_pose())


def test_calibration_recovers_rendered_floor_plane(board_frame):
    f = board_frame
    intr = S.intrinsics()
    board = S.scene().chessboard
    cal = floorcal.calibrate_floor(np.asarray(f.rgb), np.asarray(f.depth), intr, board.pattern_size, method="depth")
    assert cal.status == floorcal.STATUS_OK and cal.method == "depth"
    # detected corners match the renderer's corner ground truth (OpenCV's order may differ: nearest neighbours,
    # one-to-one)
    truth_uv = np.asarray(f.board.corners_uv)
    dist = np.linalg.norm(cal.corners_uv[:, None] - truth_uv[None], axis=-1)
    nearest = dist.argmin(1)
    assert len(set(nearest.tolist())) == board.num_corners
    # 160x120: squares of ~14 x 6 pixels; the depth route does not need exact corners (every pixel of the board
    # lies on the floor), the PnP route does
    err = dist.min(1)
    assert np.median(err) < 0.5 and np.percentile(err, 90) < 1.0, err
    assert cal.corners_valid.sum() == board.num_corners
    truth = f.floor_plane
    assert _angle_deg(cal.frame.plane.normal, truth.normal) < 1.0
    assert abs(float(cal.frame.plane.offset - truth.offset)) < 0.01
    assert float(cal.frame.plane.normal @ truth.normal) > 0  # oriented up, like the synth plane
    assert cal.rms_m < 0.01


def test_pnp_route_recovers_rendered_floor_plane(board_frame):
    f = board_frame
    board = S.scene().chessboard
    cal = floorcal.calibrate_floor(np.asarray(f.rgb), None, S.intrinsics(), board.pattern_size, square_m=S.SQUARE_M)
    assert cal.status == floorcal.STATUS_OK and cal.method == "pnp"
    assert cal.reprojection_rms_px < 1.0
    # PnP from 160x120 corners (measured 0.7 deg, 6 mm): looser than the depth route (0.03 deg, < 1 mm)
    assert _angle_deg(cal.frame.plane.normal, f.floor_plane.normal) < 1.5
    assert abs(float(cal.frame.plane.offset - f.floor_plane.offset)) < 0.015


def test_board_not_found_is_a_status():
    rgb = np.full((S.H, S.W, 3), 128, np.uint8)
    cal = floorcal.calibrate_floor(rgb, np.ones((S.H, S.W), np.float32), S.intrinsics(), (7, 5))
    assert cal.status == floorcal.STATUS_NOT_FOUND
    assert not bool(cal.frame.ok)


# ---------------------------------------------------------------------------------------- least-squares plane


def _noisy_corners(rng, plane_n, plane_d, intr, n=35, sigma=0.004):
    """Pixels on a grid, their rays meeting the plane, depths with noise along the ray (the Kinect model)."""
    u = rng.uniform(20, intr.width - 20, n)
    v = rng.uniform(intr.height / 2, intr.height - 10, n)
    r = np.stack([(u - float(intr.cx)) / float(intr.fx), (v - float(intr.cy)) / float(intr.fy), np.ones(n)], 1)
    z = -plane_d / (r @ plane_n)
    z_noisy = z + sigma * rng.standard_normal(n)
    return (r * z_noisy[:, None]).astype(np.float32), z


def _scipy_depth_fit(points, cfg):
    """float64 transcription of the "depth" residual with scipy's least_squares (LM), spherical normal."""
    p = points.astype(np.float64)
    z = p[:, 2]
    ray = p / z[:, None]
    sig = float(cfg.sigma_a) + float(cfg.sigma_b) * (z - float(cfg.sigma_z0)) ** 2
    u, s, vt = np.linalg.svd(p - p.mean(0))
    n0 = vt[-1] * (1 if -(vt[-1] @ p.mean(0)) > 0 else -1)

    def nd(y):
        n = np.array([math.sin(y[0]) * math.cos(y[1]), math.sin(y[0]) * math.sin(y[1]), math.cos(y[0])])
        return n, y[2]

    def res(y):
        n, d = nd(y)
        return (z - (-d / (ray @ n))) / sig

    y0 = [math.acos(n0[2]), math.atan2(n0[1], n0[0]), -(n0 @ p.mean(0))]
    sol = scipy.optimize.least_squares(res, y0, method="lm", xtol=1e-12, ftol=1e-12)
    return nd(sol.x)


def test_fit_plane_matches_scipy_and_truth(rng):
    intr = S.intrinsics()
    truth = synth.camera_extrinsics_to_floor_plane(0.6, 22.0, 3.0)
    n_true, d_true = np.asarray(truth.normal, np.float64), float(truth.offset)
    pts, _ = _noisy_corners(rng, n_true, d_true, intr)
    cfg = floorcal.PlaneFitConfig()
    fit = jax.jit(floorcal.fit_plane)(jnp.asarray(pts), jnp.ones(len(pts), bool), cfg)
    assert int(fit.status) == floorcal.STATUS_OK
    n_ref, d_ref = _scipy_depth_fit(pts, cfg)
    n_ref, d_ref = (n_ref, d_ref) if d_ref > 0 else (-n_ref, -d_ref)
    assert _angle_deg(fit.plane.normal, n_ref) < 0.01
    assert abs(float(fit.plane.offset) - d_ref) < 1e-4
    assert _angle_deg(fit.plane.normal, n_true) < 1.0
    assert abs(float(fit.plane.offset) - d_true) < 0.01
    # "point" residual = total least squares = numpy SVD
    fit_p = jax.jit(floorcal.fit_plane)(jnp.asarray(pts), jnp.ones(len(pts), bool), floorcal.PlaneFitConfig(residual="point"))
    _, _, vt = np.linalg.svd(pts - pts.mean(0))
    assert _angle_deg(fit_p.plane.normal, vt[-1]) < 0.01


def test_fit_plane_mask_jit_vmap(rng):
    intr = S.intrinsics()
    truth = synth.camera_extrinsics_to_floor_plane(0.5, 25.0, 0.0)
    sets = [_noisy_corners(rng, np.asarray(truth.normal, float), float(truth.offset), intr)[0] for _ in range(3)]
    pts = jnp.asarray(np.stack(sets))
    valid = jnp.ones(pts.shape[:2], bool).at[1, :5].set(False)
    cfg = floorcal.PlaneFitConfig()
    fit = jax.jit(floorcal.fit_plane)
    batched = jax.vmap(fit, in_axes=(0, 0, None))(pts, valid, cfg)
    for i in range(3):
        one = fit(pts[i], valid[i], cfg)
        assert_close(batched.plane.normal[i], one.plane.normal, atol=1e-5)
        assert_close(batched.plane.offset[i], one.plane.offset, atol=1e-5)
    # masked rows: garbage there changes nothing
    garbage = pts.at[1, :5].set(100.0)
    g = fit(garbage[1], valid[1], cfg)
    assert_close(g.plane.normal, batched.plane.normal[1], atol=1e-5)
    # (no eager run: op-by-op optimistix costs more test time than it checks; ground_frame is compared eagerly)


def test_fit_plane_too_few_points_is_nan_free():
    pts = jnp.zeros((10, 3), jnp.float32)
    fit = jax.jit(floorcal.fit_plane)(pts, jnp.zeros(10, bool).at[:2].set(True), floorcal.PlaneFitConfig())
    assert int(fit.status) == floorcal.STATUS_TOO_FEW_POINTS
    assert np.all(np.isfinite(np.asarray(fit.plane.normal))) and np.isfinite(float(fit.rms_m))
    with pytest.raises(ValueError, match="points"):
        floorcal.fit_plane(jnp.zeros((10, 2)), jnp.ones(10, bool), floorcal.PlaneFitConfig())
    with pytest.raises(ValueError, match="residual"):
        floorcal.validate_fit_config(floorcal.PlaneFitConfig(residual="huber"))


def test_sample_depth_is_exact_on_a_plane():
    """Inverse-depth interpolation reproduces a plane's depth at sub-pixel positions (and skips NaN holes)."""
    intr = S.intrinsics()
    plane = synth.camera_extrinsics_to_floor_plane(0.5, 30.0, 5.0)
    from floorjax.core.camera import pixel_grid, pixel_rays

    r = pixel_rays(pixel_grid(S.H, S.W), intr)
    z = -plane.offset / (r @ plane.normal)
    z = jnp.where(z > 0, z, jnp.nan).at[100, 50].set(jnp.nan)
    uv = jnp.array([[40.3, 90.7], [50.5, 99.5], [10.0, 119.0]])
    zs, ok = floorcal.sample_depth(z, uv)
    expect = -plane.offset / (pixel_rays(uv, intr) @ plane.normal)
    assert bool(jnp.all(ok))
    assert_close(zs[jnp.array([0, 2])], expect[jnp.array([0, 2])], rtol=1e-5)
    # next to a hole the valid neighbours' weights are renormalised: no longer exact, but close and finite
    assert abs(float(zs[1] - expect[1])) < 0.01 * float(expect[1])
    _, ok_out = floorcal.sample_depth(z, jnp.array([[-3.0, 5.0]]))
    assert not bool(ok_out[0])


# ---------------------------------------------------------------------------------------------------- PnP


def test_pnp_recovers_plane_of_projected_board():
    intr = synth.kinect_intrinsics(640, 480)
    obj = floorcal.board_object_points((7, 5), 0.08)
    rvec = np.array([1.9, 0.2, -0.1])
    tvec = np.array([-0.25, 0.15, 1.3])
    uv, _ = __import__("cv2").projectPoints(obj, rvec, tvec, np.asarray(intr.matrix(), np.float64), np.zeros(5))
    res = floorcal.calibrate_pnp(uv.reshape(-1, 2), (7, 5), 0.08, intr)
    rot, _ = __import__("cv2").Rodrigues(rvec)
    n = rot[:, 2]
    d = -float(n @ tvec)
    n, d = (n, d) if d > 0 else (-n, -d)
    assert res.ok and res.reprojection_rms_px < 1e-3
    assert _angle_deg(res.plane.normal, n) < 1e-3
    assert abs(float(res.plane.offset) - d) < 1e-5
    # reversed corner order: the same plane
    rev = floorcal.calibrate_pnp(uv.reshape(-1, 2)[::-1], (7, 5), 0.08, intr)
    assert _angle_deg(rev.plane.normal, n) < 1e-3 and abs(float(rev.plane.offset) - d) < 1e-5
    with pytest.raises(ValueError, match="uv"):
        floorcal.calibrate_pnp(uv.reshape(-1, 2)[:5], (7, 5), 0.08, intr)


# ------------------------------------------------------------------------------------------- ground frame


@pytest.mark.parametrize("pitch,roll", [(25.0, 0.0), (15.0, 4.0), (40.0, -7.0)])
def test_ground_frame_equals_rig_robot_frame(pitch, roll):
    """For a camera over the robot's origin looking ahead, the ground frame is the robot frame shifted up by the
    camera height: ``cam_to_ground(p) = T_robot_cam p - (0, 0, h)``... the origin is the camera's foot."""
    ex = synth.CameraExtrinsics(0.5, pitch, roll)
    plane = synth.camera_extrinsics_to_floor_plane(ex.height_m, ex.pitch_deg, ex.roll_deg)
    fr = jax.jit(ground_frame)(plane)
    t = np.asarray(synth.camera_to_robot(ex))
    pts = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    robot = pts @ t[:3, :3].T + t[:3, 3]
    assert_close(fr.cam_to_ground(jnp.asarray(pts)), robot, atol=1e-5)
    r = np.asarray(fr.rotation)
    assert_close(r @ r.T, np.eye(3), atol=1e-6)
    assert abs(np.linalg.det(r) - 1.0) < 1e-5  # right-handed
    assert_close(fr.ground_to_cam(fr.cam_to_ground(jnp.asarray(pts))), pts, atol=1e-5)
    m = np.asarray(fr.matrix()) @ np.asarray(fr.inverse_matrix())
    assert_close(m, np.eye(4), atol=1e-6)
    # a flipped plane gives the same frame
    flipped = ground_frame(Plane(-plane.normal, -plane.offset))
    assert_close(flipped.rotation, fr.rotation, atol=1e-6)


def test_ground_frame_vmap_and_degenerate():
    planes = synth.camera_extrinsics_to_floor_plane(jnp.array([0.4, 0.6]), jnp.array([10.0, 89.999]), jnp.array([0.0, 3.0]))
    frs = jax.vmap(ground_frame)(planes)
    for i in range(2):
        one = ground_frame(Plane(planes.normal[i], planes.offset[i]))
        assert_close(frs.rotation[i], one.rotation, atol=1e-6)
    # looking straight down: x falls back to image-up, still orthonormal
    down = ground_frame(Plane(jnp.array([0.0, 0.0, -1.0]), jnp.array(0.5)))
    assert_close(down.rotation @ down.rotation.T, np.eye(3), atol=1e-6)
    bad = ground_frame(Plane(jnp.zeros(3), jnp.zeros(())))
    assert not bool(bad.ok) and np.all(np.isfinite(np.asarray(bad.rotation)))
