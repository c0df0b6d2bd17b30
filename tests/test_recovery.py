"""The reversal hypothesis of :mod:`floorjax.localize.recovery` (issue 12): a share of the particles moves by the
reversed translation, checked against an independent numpy composition and against the plain filter step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core.occupancy import OccupancyMap
from floorjax.localize import particle_filter as pf
from floorjax.localize import recovery as rec
from floorjax.localize.distance_field import DistanceField
from floorjax.localize.edges import EdgePoints


def _box_field():
    g = np.zeros((40, 200), np.int8)  # 10 m x 2 m, walls on the border (end walls at x = 0.025 and 9.975)
    g[0, :] = g[-1, :] = 1
    g[:, 0] = g[:, -1] = 1
    return DistanceField.from_map(OccupancyMap(jnp.asarray(g), 0.05, np.zeros(3)))


_filter_step = jax.jit(rec.filter_step)
_pf_step = jax.jit(pf.step)
_rec_step = jax.jit(rec.step)
_constraint = jax.jit(rec.constraint_at)


def _compose_np(x, u):
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    th = (x[:, 2] + u[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.stack([x[:, 0] + c * u[:, 0] - s * u[:, 1], x[:, 1] + s * u[:, 0] + c * u[:, 1], th], -1)


def test_filter_step_is_pf_step_without_reversal_and_reverses_exactly():
    field = _box_field()
    st = pf.init_gaussian(jax.random.key(0), 64, jnp.asarray([5.0, 1.0, 0.3]), jnp.asarray([0.2, 0.2, 0.5]))
    edges = EdgePoints(jnp.stack([jnp.full(8, 0.9), jnp.linspace(-0.3, 0.3, 8)], -1), jnp.ones(8, bool))
    u = jnp.asarray([0.2, 0.03, 0.1])
    cfg = pf.PFConfig()
    a, ia = _pf_step(jax.random.key(1), st, u, edges, field, cfg)
    b, ib, kept = _filter_step(jax.random.key(1), st, u, edges, field, cfg, jnp.zeros(64, bool))
    assert not bool(kept)
    for x, y in zip(jax.tree.leaves((a, ia)), jax.tree.leaves((b, ib))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # noiseless motion, every other particle reversed: x (+) (-dx, -dy, dtheta) (numpy reference), weights as usual
    quiet = pf.PFConfig(alphas=(0.0, 0.0, 0.0, 0.0), predict_noise=(0.0, 0.0, 0.0), ess_frac=0.0)
    rev = jnp.arange(64) % 2 == 0
    c, _, kept = _filter_step(jax.random.key(2), st, u, edges, field, quiet, rev)  # min_bf 0: always kept
    assert bool(kept)
    x0, un = np.asarray(st.poses, np.float64), np.asarray(u, np.float64)
    want = np.where(np.asarray(rev)[:, None], _compose_np(x0, np.tile(un * [-1, -1, 1], (64, 1))),
                    _compose_np(x0, np.tile(un, (64, 1))))
    got = np.asarray(c.poses, np.float64)
    np.testing.assert_allclose(got[:, :2], want[:, :2], atol=2e-5)
    np.testing.assert_allclose(np.abs((got[:, 2] - want[:, 2] + np.pi) % (2 * np.pi) - np.pi), 0.0, atol=2e-5)


def test_reversed_branch_is_dropped_without_evidence():
    # a side wall only (a corridor): forward and reversed motion fit alike, the Bayes factor is ~1 < 10
    field = _box_field()
    st = pf.init_gaussian(jax.random.key(4), 400, jnp.asarray([5.0, 1.0, 0.0]), jnp.asarray([0.02, 0.02, 0.01]))
    side = EdgePoints(jnp.stack([jnp.linspace(-0.5, 0.5, 16), jnp.full(16, 0.955)], -1), jnp.ones(16, bool))
    rev = jnp.arange(400) % 10 == 0
    s, info, kept = _filter_step(jax.random.key(5), st, jnp.asarray([0.2, 0.0, 0.0]), side, field,
                                 pf.PFConfig(ess_frac=0.0), rev, 10.0)
    assert not bool(kept)
    w = np.exp(np.asarray(s.log_w))
    assert w[np.asarray(rev)].max() == 0.0 and abs(w.sum() - 1.0) < 1e-5
    # the estimate moved forward (the plain filter's answer), not half-way
    assert abs(float(info.estimate[0]) - 5.2) < 0.05


@pytest.mark.parametrize("frac, tracked", [(0.0, False), (0.1, True)])
def test_backing_up_logged_as_forward_is_tracked_with_the_reversal_hypothesis(frac, tracked):
    # the robot backs away from the end wall (x = 9.975) 0.15 m per step while the odometry says forward
    field = _box_field()
    cfg = pf.PFConfig(alphas=(0.05, 0.05, 0.05, 0.05))
    rc = rec.RecoveryConfig(reverse_frac=frac, max_inject=0.0)
    truth = np.array([8.6, 1.0, 0.0])
    st = rec.init(pf.init_gaussian(jax.random.key(3), 2000, jnp.asarray(truth), jnp.asarray([0.02, 0.02, 0.01])))
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    ys = np.linspace(-0.4, 0.4, 16)
    for k in range(6):
        truth = truth - [0.15, 0.0, 0.0]
        wall = np.stack([9.975 - truth[0] + 0 * ys, ys], -1)  # the end wall ahead, robot frame
        st, info = _rec_step(jax.random.key(10 + k), st, jnp.asarray([0.15, 0.0, 0.0]),
                             EdgePoints(jnp.asarray(wall, jnp.float32), jnp.ones(16, bool)), field, cfg, rc, free)
    err = float(np.hypot(*(np.asarray(info.pf.estimate)[:2] - truth[:2])))
    assert (err < 0.1) == tracked, err


def test_constraint_is_zero_on_one_wall_and_counts_points_at_a_corner():
    # analytic reference: unit wall normals, so sum g g^T = diag(#points on the end wall, #points on the side wall)
    field = _box_field()
    valid = jnp.ones(16, bool)
    side = jnp.stack([jnp.linspace(-0.5, 0.5, 16), jnp.full(16, 0.955)], -1)  # 0.02 m before the wall y = 1.975
    straight = float(_constraint(field, jnp.asarray([5.0, 1.0, 0.0]), EdgePoints(side, valid), 0.1))
    corner_pts = jnp.concatenate([jnp.stack([jnp.full(8, 0.955), jnp.linspace(-0.3, 0.3, 8)], -1),  # end wall
                                  jnp.stack([jnp.linspace(-0.5, 0.5, 8), jnp.full(8, 0.455)], -1)])  # side wall
    corner = float(_constraint(field, jnp.asarray([9.0, 1.5, 0.0]), EdgePoints(corner_pts, valid), 0.1))
    assert straight < 0.3 and abs(corner - 8.0) < 1.5, (straight, corner)
    # points off every wall (outside inlier_m) constrain nothing
    far = float(_constraint(field, jnp.asarray([5.0, 1.0, 0.0]), EdgePoints(side - jnp.asarray([0.0, 0.5]), valid),
                            0.1))
    assert far == 0.0
