"""Soft decisions: limits of the hard rules (PCAM FM, Mahalanobis labels from floorjax.pcam.detector / floorjax.colour.gaussians),
soft scores vs floorjax.core.metrics, x64 gradients vs finite differences, finite gradients at +inf values, and the
gradient-tuned threshold vs the best threshold of a hard sweep."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from helpers import assert_close

from floorjax.calibrate import soft
from floorjax.colour import gaussians
from floorjax.core import metrics
from floorjax.pcam import detector as pcam


def _two_class(rng, n=3000):
    y = rng.random(n) < 0.45
    v = np.where(y, np.abs(rng.normal(0, 12, n)), 25 + np.abs(rng.normal(0, 25, n)))
    v[:40] = np.inf  # outside the ROI: never floor
    return jnp.asarray(v, jnp.float32), jnp.asarray(y & np.isfinite(v))


def test_soft_pcam_tends_to_the_hard_fm(rng):
    cfg = pcam.PcamConfig.paper()
    cm = jnp.asarray(rng.uniform(20, 230, (*cfg.grid, 3)), jnp.float32)
    det, prob = jax.jit(lambda c: (lambda d: (d, soft.soft_pcam_floor(d.pcam, 40.0, 1e-3)))(pcam.detect_means(c, 40.0, cfg)))(cm)
    ok = np.abs(np.asarray(det.pcam) - 40.0) > 1e-2  # away from the threshold itself
    assert np.array_equal((np.asarray(prob) > 0.5)[ok], (np.asarray(det.filtered) == 0)[ok])


def test_soft_labels_tend_to_the_hard_labels(rng):
    x = jnp.asarray(rng.normal(0, 3, (500, 3)), jnp.float32)
    g = gaussians.from_clusters(x, jnp.ones(500), jnp.asarray(rng.integers(0, 2, 500)), 3)  # slot 2 invalid
    q = jnp.asarray(rng.normal(0, 5, (40, 30, 3)), jnp.float32)
    d, hard, prob = jax.jit(lambda q, g: (lambda d: (d, gaussians.label(q, g, 2.5), soft.soft_labels(d, 2.5, 1e-4)))(
        gaussians.min_mahalanobis(q, g).distance))(q, g)
    ok = np.abs(np.asarray(d) - 2.5) > 1e-2
    assert np.array_equal((np.asarray(prob) > 0.5)[ok], np.asarray(hard)[ok])


def test_soft_scores_tend_to_metrics_scores(rng):
    v, y = _two_class(rng)
    m = jnp.asarray(rng.random(v.shape[0]) < 0.9)
    s, h = jax.jit(lambda v, y, m: (soft.soft_scores(soft.soft_below(v, 30.0, 1e-4), y, m), metrics.scores(v < 30.0, y, m)))(v, y, m)
    for a, b in zip(s, h):
        assert_close(a, b, rtol=1e-4, atol=1e-2)


def test_soft_f_gradients_x64_and_finite_at_inf(rng):
    with jax.enable_x64(True):
        v, y = _two_class(rng, 400)
        v = jnp.asarray(v, jnp.float64)

        @jax.jit
        def all_grads(tt):
            f = lambda a: soft.soft_f(v, y, None, a[0], a[1])  # noqa: E731
            eps = 1e-6
            e = eps * jnp.eye(2, dtype=tt.dtype)
            fd = (jax.vmap(f)(tt + e) - jax.vmap(f)(tt - e)) / (2 * eps)
            return jax.jacfwd(f)(tt), jax.grad(f)(tt), fd

        jf, jr, fd = all_grads(jnp.array([28.0, 2.0]))
        assert_close(jf, jr, rtol=1e-10, atol=1e-12)
        assert_close(jf, fd, rtol=1e-5, atol=1e-9)
        assert float(jnp.abs(jf[0])) > 0
    # +inf values give probability exactly 0 and finite gradients in t and tau
    g = jax.grad(lambda a: jnp.sum(soft.soft_below(jnp.array([jnp.inf, 1.0, -jnp.inf]), a[0], a[1])))(jnp.array([2.0, 0.5]))
    assert np.all(np.isfinite(np.asarray(g)))
    assert_close(soft.soft_below(jnp.array([jnp.inf, -jnp.inf]), 2.0, 0.5), [0.0, 1.0], atol=0)


def test_tuned_threshold_matches_the_sweep(rng):
    v, y = _two_class(rng)
    grid = jnp.linspace(1.0, 100.0, 397)
    best = soft.hard_sweep(v, y, None, grid)
    res = jax.jit(soft.tune_threshold)(v, y, None, 50.0, 0.5)
    assert bool(res.converged), res
    step = float(grid[1] - grid[0])
    # the soft optimum sits within a few sweep steps of the hard one and scores (hard F) within 0.01 of it
    assert abs(float(res.threshold) - float(best.threshold)) < 8 * step, (res, best.threshold)
    assert float(res.hard_f) > float(best.f) - 0.01
    assert_close(res.hard_f, soft.hard_f(v, y, None, res.threshold), atol=1e-6)
