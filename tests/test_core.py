"""Core data model: projection round trips, planes, SE(2) poses, occupancy maps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

from floorjax import (
    Intrinsics,
    OccupancyMap,
    Plane,
    PointCloud,
    Pose2,
    RGBDFrame,
    fit_plane_lstsq,
)
from floorjax.core.camera import (
    back_project,
    depth_to_points,
    frame_from_numpy,
    in_image,
    pixel_grid,
    pixel_rays,
    project,
)
from floorjax.core.pose import sincos, wrap_angle

INTR = Intrinsics(525.0, 525.0, 320.0, 240.0, 64, 48)


def test_project_back_project_round_trip_exact_on_synthetic_depth(rng):
    depth = rng.uniform(0.5, 4.0, size=(48, 64)).astype(np.float32)
    xyz, valid = depth_to_points(jnp.asarray(depth), INTR)
    uv, in_front = project(xyz, INTR)
    assert bool(valid.all()) and bool(in_front.all())
    assert_close(uv, pixel_grid(48, 64), atol=2e-4, rtol=0)
    # back-projection of the projected pixels returns the points
    assert_close(back_project(uv, xyz[..., 2], INTR), xyz, atol=1e-5, rtol=0)


def test_pixel_rays_are_the_inverse_camera_matrix(rng):
    """Rays are K^-1 (u, v, 1) (numpy inverse as the reference), batched over any leading shape."""
    intr = Intrinsics(500.0, 480.0, 31.5, 22.0, 64, 48)
    uv = rng.uniform([-5, -5], [70, 50], size=(4, 6, 2)).astype(np.float32)
    Kinv = np.linalg.inv(np.asarray(intr.matrix(), np.float64))
    ref = np.einsum("ij,...j->...i", Kinv, np.concatenate([uv, np.ones((4, 6, 1), np.float32)], -1))
    r = pixel_rays(jnp.asarray(uv), intr)
    assert r.shape == (4, 6, 3)
    assert_close(r, ref, atol=1e-6, rtol=1e-5)
    grid = pixel_rays(pixel_grid(48, 64), intr)
    assert grid.shape == (48, 64, 3) and float(grid[0, 0, 0]) == pytest.approx(-31.5 / 500.0)


def test_projection_matches_opencv_projectpoints(rng):
    import cv2

    pts = rng.uniform([-1, -1, 0.5], [1, 1, 5], size=(50, 3)).astype(np.float64)
    K = np.asarray(INTR.matrix(), np.float64)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, None)
    uv, _ = project(jnp.asarray(pts, jnp.float32), INTR)
    assert_close(uv, ref[:, 0, :], atol=1e-3, rtol=1e-5)


def test_points_behind_camera_are_flagged_and_finite():
    pts = jnp.array([[0.1, 0.2, -1.0], [0.0, 0.0, 0.0], [0.1, 0.1, 1.0]])
    uv, in_front = project(pts, INTR)
    assert in_front.tolist() == [False, False, True]
    assert np.all(np.isfinite(np.asarray(uv)))
    g = jax.grad(lambda p: project(p, INTR)[0].sum())(pts)
    assert np.all(np.isfinite(np.asarray(g)))  # safe-divide: no NaN gradients at z = 0


def test_in_image_bounds():
    uv = jnp.array([[-0.6, 0.0], [0.0, 0.0], [63.4, 47.4], [63.6, 10.0]])
    assert in_image(uv, INTR).tolist() == [False, True, True, False]


def test_depth_invalid_pixels_become_invalid_zero_points():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[0, 0] = np.nan
    depth[1, 1] = 0.0
    xyz, valid = depth_to_points(jnp.asarray(depth), INTR)
    assert not bool(valid[0, 0]) and not bool(valid[1, 1]) and int(valid.sum()) == 48 * 64 - 2
    assert np.all(np.asarray(xyz[0, 0]) == 0) and np.all(np.isfinite(np.asarray(xyz)))


def test_rgbd_frame_checks_and_cloud():
    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.full((48, 64), 1.5, np.float32)
    depth[:5] = 0
    f = frame_from_numpy(rgb, depth, INTR)
    assert int(f.num_valid()) == 48 * 64 - 5 * 64
    cloud = f.to_cloud()
    assert cloud.capacity == 48 * 64 and int(cloud.num_valid()) == 48 * 64 - 5 * 64
    with pytest.raises(ValueError, match="rgb"):
        RGBDFrame(jnp.zeros((48, 64, 3), jnp.float32), jnp.asarray(depth), INTR)
    with pytest.raises(ValueError, match="intrinsics"):
        RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), Intrinsics(1, 1, 1, 1, 10, 10))


def test_functions_work_under_jit_and_vmap(rng):
    depth = jnp.asarray(rng.uniform(0.5, 4.0, size=(3, 48, 64)).astype(np.float32))
    f = jax.jit(jax.vmap(lambda d: depth_to_points(d, INTR)))
    xyz_b, valid_b = f(depth)
    for i in range(3):
        xyz, valid = depth_to_points(depth[i], INTR)
        assert_close(xyz_b[i], xyz, atol=1e-6, rtol=0)
    # intrinsics are leaves: vmap over focal lengths
    intrs = jax.vmap(lambda fx: Intrinsics(fx, fx, 32.0, 24.0, 64, 48))(jnp.array([400.0, 500.0]))
    uv, _ = jax.vmap(lambda i: project(jnp.array([0.1, 0.0, 1.0]), i))(intrs)
    assert_close(uv[:, 0], [72.0, 82.0], atol=1e-4, rtol=0)


def test_point_cloud_from_numpy_masks_nan_and_pads():
    xyz = np.array([[0, 0, 1], [np.nan, 0, 1], [1, 2, 3]], np.float32)
    c = PointCloud.from_numpy(xyz, capacity=5)
    assert c.valid.tolist() == [True, False, True, False, False]
    assert np.all(np.isfinite(np.asarray(c.xyz)))
    with pytest.raises(ValueError, match="capacity"):
        PointCloud.from_numpy(xyz, capacity=2)
    with pytest.raises(ValueError, match=r"xyz: expected shape \(n, 3\)"):
        PointCloud.from_numpy(np.zeros((4, 2), np.float32))


def test_plane_normalisation_distance_and_lstsq_fit(rng):
    p = Plane.from_coefficients(jnp.array([0.0, 2.0, 0.0, -2.0]))
    assert_close(p.coefficients(), [0, 1, 0, -1])
    assert_close(p.signed_distance(jnp.array([[0.0, 3.0, 1.0]])), [2.0])
    assert not bool(Plane.from_coefficients(jnp.zeros(4)).is_valid())
    # point-normal form and orthogonal projection onto the plane
    q = Plane.from_point_normal(jnp.array([0.0, 1.0, 0.0]), jnp.array([0.0, 3.0, 0.0]))
    assert_close(q.coefficients(), [0, 1, 0, -1])
    pts = jnp.array([[0.5, 3.0, 2.0], [1.0, -1.0, 0.0]])
    assert_close(q.project_points(pts), [[0.5, 1.0, 2.0], [1.0, 1.0, 0.0]])
    assert_close(q.signed_distance(q.project_points(pts)), [0.0, 0.0], atol=1e-6)
    # least squares vs numpy SVD on noisy points of a tilted plane
    n = np.array([0.1, -0.95, 0.3])
    n /= np.linalg.norm(n)
    u = np.cross(n, [1, 0, 0]); u /= np.linalg.norm(u)
    v = np.cross(n, u)
    ab = rng.uniform(-2, 2, size=(500, 2))
    pts = ab[:, :1] * u + ab[:, 1:] * v + n * 1.3 + rng.normal(0, 0.005, size=(500, 1)) * n
    c = pts.mean(0)
    ref_n = np.linalg.svd(pts - c)[2][-1]
    fit = fit_plane_lstsq(jnp.asarray(pts, jnp.float32), jnp.ones(500))
    assert float(fit.angle_to(Plane(jnp.asarray(ref_n, jnp.float32), jnp.asarray(0.0)))) < 1e-3
    assert abs(abs(float(fit.offset)) - abs(ref_n @ c)) < 1e-4
    assert not bool(fit_plane_lstsq(jnp.zeros((5, 3)), jnp.array([1.0, 1, 0, 0, 0])).is_valid())


pose_st = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-3.1, 3.1))


@settings(deadline=None, max_examples=30)
@given(pose_st, pose_st)
def test_pose_group_axioms(a, b):
    A, B = Pose2(jnp.array(a)), Pose2(jnp.array(b))
    ident = A.compose(A.inverse())
    assert_close(ident.xyt, [0, 0, 0], atol=1e-4)
    # between inverts compose
    assert_close(A.between(A.compose(B)).xyt, B.xyt, atol=1e-3)
    # apply agrees with composing a point-pose
    pt = jnp.array([0.3, -0.7])
    assert_close(A.apply(pt), A.compose(Pose2(jnp.array([0.3, -0.7, 0.0]))).translation, atol=1e-4)


_sincos = jax.jit(sincos)
_wrap = jax.jit(wrap_angle)


@pytest.mark.parametrize("bound", [np.pi, 100.0, 1e6])
def test_sincos_matches_float64_sin_cos(bound):
    """The vectorised float32 sin / cos against numpy's float64 ones: within 1.1e-7 absolute (numpy's own float32
    sin / cos: 7e-8), quadrant boundaries and the reduction's hard cases included."""
    rng = np.random.default_rng(0)
    k = np.arange(-8, 9)
    x = np.concatenate([rng.uniform(-bound, bound, 200_000), np.linspace(-bound, bound, 20_001),
                        k * np.pi / 4, np.nextafter(k * np.pi / 4, 100.0)]).astype(np.float32)
    s, c = (np.asarray(v, np.float64) for v in _sincos(jnp.asarray(x)))
    x64 = x.astype(np.float64)
    assert np.max(np.abs(s - np.sin(x64))) <= 1.1e-7
    assert np.max(np.abs(c - np.cos(x64))) <= 1.1e-7


def test_sincos_beyond_1e6_stays_within_the_angles_own_spacing_and_non_finite_is_nan():
    x = np.random.default_rng(1).uniform(-1e7, 1e7, 100_000).astype(np.float32)
    s, c = (np.asarray(v, np.float64) for v in _sincos(jnp.asarray(x)))
    err = np.maximum(np.abs(s - np.sin(x.astype(np.float64))), np.abs(c - np.cos(x.astype(np.float64))))
    assert np.all(err <= 0.2 * np.spacing(np.abs(x)))
    s, c = _sincos(jnp.asarray([np.nan, np.inf, -np.inf], jnp.float32))
    assert np.all(np.isnan(np.asarray(s))) and np.all(np.isnan(np.asarray(c)))
    # float64 (gradient checks) goes to jnp.sin / jnp.cos; the gradient of the float32 path is cos / -sin
    with jax.enable_x64(True):
        s64, _ = sincos(jnp.asarray([0.5], jnp.float64))
        assert s64.dtype == jnp.float64 and float(s64[0]) == np.sin(0.5)
    assert_close(jax.grad(lambda t: sincos(t)[0])(jnp.float32(0.3)), np.cos(0.3), atol=1e-7)
    assert_close(jax.grad(lambda t: sincos(t)[1])(jnp.float32(0.3)), -np.sin(0.3), atol=1e-7)


def test_wrap_angle_range_and_reference():
    x = np.concatenate([np.linspace(-60.0, 60.0, 400_001), np.pi * np.arange(-9, 10)]).astype(np.float32)
    w = np.asarray(_wrap(jnp.asarray(x)))
    assert np.all(w >= -np.float32(np.pi)) and np.all(w < np.float32(np.pi))
    ref = np.mod(x.astype(np.float64) + np.pi, 2 * np.pi) - np.pi  # same angle modulo 2 pi (float64 reference)
    d = np.abs(w - ref)
    assert np.all(np.minimum(d, np.abs(d - 2 * np.pi)) <= 1e-5)
    inside = np.linspace(-3.14, 3.14, 10_001).astype(np.float32)
    assert np.array_equal(np.asarray(_wrap(jnp.asarray(inside))), inside)  # angles already inside: unchanged
    assert float(wrap_angle(3)) == 3.0 and np.isnan(float(_wrap(jnp.float32(np.nan))))


def test_pose_batching_apply_many():
    poses = Pose2.from_xyt(jnp.array([0.0, 1.0]), jnp.array([0.0, 2.0]), jnp.array([0.0, jnp.pi / 2]))
    pts = jnp.array([[1.0, 0.0], [0.0, 1.0]])
    out = poses.apply_many(pts)
    assert out.shape == (2, 2, 2)
    assert_close(out[1], [[1.0, 3.0], [0.0, 2.0]], atol=1e-6)


def test_occupancy_from_points_and_cell_mapping():
    xy = np.array([[0.0, 0.0], [1.0, 0.5]])
    m = OccupancyMap.from_points(xy, 0.1, margin=0.2)
    assert m.grid.dtype == jnp.int8
    cells = np.floor(np.asarray(m.world_to_cell(jnp.asarray(xy, jnp.float32)))).astype(int)
    assert all(int(m.grid[iy, ix]) == 1 for ix, iy in cells)
    assert int((m.grid == 1).sum()) == 2
    # cell_to_world is the cell's centre, origin + (index + 0.5) * resolution, and each point lies in its cell
    centres = np.asarray(m.cell_to_world(jnp.asarray(cells)))
    assert_close(centres, np.asarray(m.origin[:2]) + (cells + 0.5) * 0.1, atol=1e-6)
    assert np.all(np.abs(centres - xy) <= 0.05 + 1e-6)


# ------------------------------------------------------------------------------ odometry model, chunked map
def _np_sample_motion(u, alphas, e):
    """numpy float64 transcription of the odometry motion model (Probabilistic Robotics, sec. 5.4, alphas as
    standard deviations) for given standard-normal draws ``e (..., 3)``."""
    a1, a2, a3, a4 = alphas
    wrap = lambda t: (t + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    trans = np.hypot(u[..., 0], u[..., 1])
    rot1 = np.where(trans > 1e-4, np.arctan2(u[..., 1], u[..., 0]), 0.0)
    rot2 = wrap(u[..., 2] - rot1)
    r1 = rot1 + (a1 * np.abs(rot1) + a2 * trans) * e[..., 0]
    tr = trans + (a3 * trans + a4 * (np.abs(rot1) + np.abs(rot2))) * e[..., 1]
    r2 = rot2 + (a1 * np.abs(rot2) + a2 * trans) * e[..., 2]
    return np.stack([tr * np.cos(r1), tr * np.sin(r1), wrap(r1 + r2)], -1)


def test_odometry_model_matches_numpy_and_batches(rng):
    from floorjax.core import odometry

    u = np.c_[rng.uniform(-0.5, 0.5, 9), rng.uniform(-0.5, 0.5, 9), rng.uniform(-1, 1, 9)]
    u[3] = [0.0, 0.0, 0.4]  # pure rotation: rot1 = 0
    alphas = (0.1, 0.05, 0.2, 0.03)
    key = jax.random.key(4)
    got = jax.jit(odometry.sample_motion, static_argnums=3)(key, jnp.asarray(u, jnp.float32), jnp.asarray(alphas), (5,))
    e = np.asarray(jax.random.normal(key, (5, 9, 3), jnp.float32), np.float64)  # the draws the model consumes
    ref = _np_sample_motion(u[None], alphas, e)
    d = np.asarray(got) - ref
    d[..., 2] = (d[..., 2] + np.pi) % (2 * np.pi) - np.pi
    assert got.shape == (5, 9, 3) and np.abs(d).max() < 1e-5
    # vmap over keys == one call per key
    keys = jax.random.split(key, 3)
    u0, al = jnp.asarray(u[0], jnp.float32), jnp.asarray(alphas)
    vm = jax.vmap(lambda k: odometry.sample_motion(k, u0, al))(keys)
    for i in range(3):
        assert_close(vm[i], odometry.sample_motion(keys[i], u0, al), atol=1e-6)
    # increments / dead reckoning invert each other; increments are Pose2.between of consecutive poses
    poses = Pose2(jnp.asarray(np.c_[np.cumsum(u[:, :2], 0), np.cumsum(u[:, 2])], jnp.float32))
    inc = odometry.increments(poses)
    assert_close(inc.xyt[0], [0.0, 0.0, 0.0], atol=0)
    assert_close(inc.xyt[4], Pose2(poses.xyt[3]).between(Pose2(poses.xyt[4])).xyt, atol=1e-6)
    back = odometry.dead_reckon(Pose2(poses.xyt[0]), inc)
    dd = np.array(back.xyt - poses.xyt)
    dd[:, 2] = (dd[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dd).max() < 1e-5


def test_chunked_map_equals_vmap_on_a_ragged_size(rng):
    from floorjax.core.chunks import chunked_map

    xs = jnp.asarray(rng.normal(size=(23, 4)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(4, 3)), jnp.float32)
    fn = jax.vmap(lambda x: (jnp.tanh(x @ w), jnp.sum(x)))  # a pytree output
    want = fn(xs)
    got = jax.jit(lambda x: chunked_map(fn, x, 5))(xs)  # 23 = 4 x 5 + 3: the last chunk is padded
    assert got[0].shape == (23, 3) and got[1].shape == (23,)
    assert_close(got[0], want[0], atol=1e-6)
    assert_close(got[1], want[1], atol=1e-6)
    assert_close(chunked_map(fn, xs, 64)[0], want[0], atol=0)  # one chunk: fn itself
    # under vmap (a batch of item sets)
    xb = jnp.stack([xs, 2 * xs])
    vb = jax.vmap(lambda x: chunked_map(fn, x, 7)[0])(xb)
    assert_close(vb[1], fn(2 * xs)[0], atol=1e-6)
    with pytest.raises(ValueError, match="chunk"):
        chunked_map(fn, xs, 0)
