"""The robot-frame odometry noise model (issue 12): ``floorjax.core.odometry`` ``model="frame"``, its fit in
``floorjax.localize.carmen`` and its use in the particle filter's predict step (``PFConfig.motion_noise="frame"``).

References are independent numpy transcriptions of the module docstring's formulas (float64)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core import odometry
from floorjax.core.pose import Pose2
from floorjax.localize import carmen
from floorjax.localize import particle_filter as pf

ALPHAS = (0.2, 0.03, 0.04, 0.1)


def _wrap(t):
    return (t + np.pi) % (2 * np.pi) - np.pi


def _np_frame_std(u, alphas):
    """std(dx) = std(dy) = a3 trans + a4 |dtheta|, std(dtheta) = a1 |dtheta| + a2 trans (numpy float64)."""
    a1, a2, a3, a4 = alphas
    trans = np.hypot(u[..., 0], u[..., 1])
    dth = np.abs(_wrap(u[..., 2]))
    sxy = a3 * trans + a4 * dth
    return np.stack([sxy, sxy, a1 * dth + a2 * trans], -1)


_sample_jit = jax.jit(odometry.sample_motion, static_argnums=3, static_argnames=("amcl", "model"))


def test_frame_model_matches_numpy_for_the_same_draws():
    rng = np.random.default_rng(3)
    u = np.c_[rng.uniform(-2, 2, 7), rng.uniform(-0.3, 0.3, 7), rng.uniform(-3, 3, 7)]
    u[2] = [0.0, 0.0, 1.2]  # a turn in place: position noise from the rotation only
    u[4] = [1.5, 0.0, 3.1]  # near a half turn: the noisy heading wraps
    key = jax.random.key(5)
    got = np.asarray(_sample_jit(key, jnp.asarray(u, jnp.float32), jnp.asarray(ALPHAS), (4,), model="frame"))
    e = np.asarray(jax.random.normal(key, (4, 7, 3), jnp.float32), np.float64)  # the draws the model consumes
    ref = u[None] + _np_frame_std(u, ALPHAS)[None] * e
    ref[..., 2] = _wrap(ref[..., 2])
    d = got - ref
    d[..., 2] = _wrap(d[..., 2])
    assert got.shape == (4, 7, 3) and np.abs(d).max() < 1e-5
    assert np.all(np.abs(got[..., 2]) <= np.pi + 1e-6)
    assert_std = np.asarray(odometry.motion_std(jnp.asarray(u, jnp.float32), ALPHAS, model="frame"))
    np.testing.assert_allclose(assert_std, _np_frame_std(u, ALPHAS), rtol=1e-5, atol=1e-7)
    # zero alphas: the motion itself; vmap over keys == one call per key
    np.testing.assert_allclose(np.asarray(odometry.sample_motion(key, jnp.asarray(u[0], jnp.float32), (0, 0, 0, 0),
                                                                 model="frame")), u[0], atol=1e-6)
    keys = jax.random.split(key, 3)
    u0 = jnp.asarray(u[1], jnp.float32)
    vm = jax.vmap(lambda k: odometry.sample_motion(k, u0, ALPHAS, model="frame"))(keys)
    for i in range(3):
        np.testing.assert_allclose(vm[i], odometry.sample_motion(keys[i], u0, ALPHAS, model="frame"), atol=1e-6)


def test_frame_model_covariance_and_decoupled_heading():
    """Empirical covariance of many draws = the analytic diagonal one; on a straight step the heading variance is
    ``(a2 trans)^2`` (Thrun's model with the same alphas: ``2 (a2 trans)^2``, rot1 and rot2 drawn independently)."""
    u = jnp.asarray([2.0, 0.0, 0.0], jnp.float32)
    n = 40000
    key = jax.random.key(9)
    x = np.asarray(_sample_jit(key, u, jnp.asarray(ALPHAS), (n,), model="frame"), np.float64) - np.asarray(u)
    cov = np.cov(x.T)
    var = _np_frame_std(np.asarray(u, np.float64), ALPHAS) ** 2
    se = var * np.sqrt(2.0 / n)  # standard error of a Gaussian sample variance
    assert np.all(np.abs(np.diag(cov) - var) < 5 * se), (np.diag(cov), var)
    off = cov[~np.eye(3, dtype=bool)]
    assert np.all(np.abs(off) < 5 * np.sqrt(np.outer(var, var))[~np.eye(3, dtype=bool)] / np.sqrt(n))
    th = np.asarray(_sample_jit(key, u, jnp.asarray(ALPHAS), (n,)), np.float64)[:, 2]
    assert abs(np.var(th) / (2 * (ALPHAS[1] * 2.0) ** 2) - 1) < 0.05
    assert abs(np.var(x[:, 2]) / (ALPHAS[1] * 2.0) ** 2 - 1) < 0.05
    with pytest.raises(ValueError, match="model"):
        odometry.sample_motion(key, u, ALPHAS, model="gaussian")
    with pytest.raises(ValueError, match="model"):
        odometry.motion_std(u, ALPHAS, model="book")


def test_fit_frame_alphas_recovers_the_model():
    rng = np.random.default_rng(1)
    n = 3000
    trans, rot1, dth = rng.uniform(0.0, 2.0, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-1.0, 1.0, n)
    meas = np.stack([trans * np.cos(rot1), trans * np.sin(rot1), dth], -1).astype(np.float32)
    alphas = np.array([0.15, 0.02, 0.05, 0.1])
    true = np.asarray(odometry.sample_motion(jax.random.key(2), jnp.asarray(meas), alphas, model="frame"))
    fit, kept = carmen.fit_odometry_alphas(meas, true, model="frame")
    assert kept > 0.99
    np.testing.assert_allclose(fit, alphas, rtol=0.15)
    # an unknown model name is refused at the boundary
    with pytest.raises(ValueError, match="model"):
        carmen.fit_odometry_alphas(meas, true, model="xyt")


_predict_jit = jax.jit(pf.predict)


def test_predict_uses_the_frame_model():
    cfg = pf.validate(pf.PFConfig(motion_noise="frame", alphas=ALPHAS))
    poses = jnp.asarray(np.random.default_rng(0).uniform(-3, 3, (500, 3)), jnp.float32)
    odom = jnp.asarray([0.8, 0.1, 0.3], jnp.float32)
    key = jax.random.key(4)
    out, ok = _predict_jit(key, poses, odom, cfg)
    k_model, k_fixed = jax.random.split(key)
    local = odometry.sample_motion(k_model, odom, cfg.alphas, (500,), model="frame")
    local = local + cfg.predict_noise * jax.random.normal(k_fixed, (500, 3), jnp.float32)
    ref = Pose2(poses).compose(Pose2(local)).xyt
    assert bool(ok)
    d = np.asarray(out) - np.asarray(ref)
    d[:, 2] = _wrap(d[:, 2])
    assert np.abs(d).max() < 1e-5
    with pytest.raises(ValueError, match="motion_noise"):
        pf.validate(pf.PFConfig(motion_noise="robot"))


def test_filter_config_frame_model():
    cfg = carmen.filter_config("robust", "log", "frame")
    assert cfg.motion_noise == "frame"
    np.testing.assert_allclose(np.asarray(cfg.alphas),
                               np.multiply(carmen.LOG_FRAME_ALPHAS, carmen.LOG_FRAME_ALPHA_SCALE), rtol=1e-6)
    assert float(cfg.gain) == carmen.LOG_FRAME_FILTER_GAIN
    np.testing.assert_allclose(carmen.filter_alphas([0.4, 0.2, 0.1, 0.3], "frame"),
                               np.array([0.4, 0.2, 0.1, 0.3]) * np.array(carmen.LOG_FRAME_ALPHA_SCALE))
    with pytest.raises(ValueError, match="model"):
        carmen.filter_config("robust", "log", "wide")
