"""k-means against scikit-learn's KMeans on the same data and initialisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from sklearn.cluster import KMeans

from floorjax.colour import gaussians as G
from floorjax.colour import kmeans as K


@pytest.fixture(scope="module")
def blobs():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(m, s, (50, 3)) for m, s in [((0, 0, 0), 1.0), ((6, 2, 0), 2.0), ((10, 10, 3), 0.5)]])
    return x.astype(np.float32)


CFG = K.KMeansConfig(k=3, max_iter=100, tol=1e-4)
N = 150  # every test uses this capacity, so each jitted function compiles once
KMEANS = jax.jit(K.cluster)
LLOYD = jax.jit(K.lloyd)
PLUSPLUS = jax.jit(K.kmeans_plusplus, static_argnums=3)


def test_inertia_matches_sklearn_same_init(blobs, getkey):
    w = jnp.ones(len(blobs))
    for _ in range(3):
        init = PLUSPLUS(getkey(), jnp.asarray(blobs), w, 3)
        ours = LLOYD(jnp.asarray(blobs), w, init, CFG)
        sk = KMeans(3, init=np.asarray(init, np.float64), n_init=1, tol=1e-4, max_iter=100, algorithm="lloyd").fit(
            blobs.astype(np.float64))
        assert abs(float(ours.inertia) - sk.inertia_) <= 0.01 * sk.inertia_
        assert bool(ours.converged)
        # the same partition up to label names
        assert_close(np.sort(np.asarray(ours.centers), axis=0), np.sort(sk.cluster_centers_, axis=0), rtol=1e-3, atol=1e-3)


def test_inertia_close_to_sklearn_best_of_inits(blobs, getkey):
    res = KMEANS(getkey(), jnp.asarray(blobs), jnp.ones(len(blobs)), CFG)
    sk = KMeans(3, n_init=10, random_state=0).fit(blobs)
    assert float(res.inertia) <= 1.01 * sk.inertia_


def test_weights_equal_duplicated_points(blobs, getkey):
    # integer weights == repeating points; zero weight == absent point (the mask)
    rng = np.random.default_rng(3)
    wi = rng.integers(0, 3, len(blobs))
    init = PLUSPLUS(getkey(), jnp.asarray(blobs), jnp.ones(len(blobs)), 3)
    a = LLOYD(jnp.asarray(blobs), jnp.asarray(wi, jnp.float32), init, CFG)
    rep = np.repeat(blobs, wi, axis=0)
    b = K.lloyd(jnp.asarray(rep), jnp.ones(len(rep)), init, CFG)  # another shape: eager
    assert_close(a.centers, b.centers, rtol=1e-4, atol=1e-4)
    assert_close(a.inertia, b.inertia, rtol=1e-4)
    assert float(a.num_points) == len(rep)


def test_plusplus_picks_only_weighted_points(blobs, getkey):
    w = np.zeros(len(blobs), np.float32)
    w[:10] = 1.0
    c = np.asarray(PLUSPLUS(getkey(), jnp.asarray(blobs), jnp.asarray(w), 3))
    for row in c:
        assert np.any(np.all(np.isclose(blobs[:10], row), axis=1))


def test_jit_eager_and_vmap_loop(blobs, getkey):
    keys = jax.random.split(getkey(), 3)
    x = jnp.asarray(blobs)
    w = jnp.ones(N)
    eager = K.cluster(keys[0], x, w, CFG)  # op by op (the loops compile on their own)
    jitted = KMEANS(keys[0], x, w, CFG)
    assert_close(jitted.centers, eager.centers, rtol=1e-5, atol=1e-5)
    assert int(jitted.n_iter) == int(eager.n_iter)
    vm = jax.jit(jax.vmap(lambda k: K.cluster(k, x, w, CFG)))(keys)
    for i in range(3):
        one = KMEANS(keys[i], x, w, CFG)
        assert_close(vm.centers[i], one.centers, rtol=1e-5, atol=1e-5)
        assert int(vm.n_iter[i]) == int(one.n_iter)


def test_degenerate_inputs_are_defined(getkey):
    x = jnp.zeros((N, 3))
    # no weighted point at all
    r = KMEANS(getkey(), x, jnp.zeros(N), CFG)
    assert not bool(r.ok) and np.all(np.isfinite(r.centers)) and float(r.inertia) == 0.0
    # fewer distinct points than k (all identical)
    r = KMEANS(getkey(), x + 1.0, jnp.ones(N), CFG)
    assert bool(r.ok) and np.all(np.isfinite(r.centers)) and float(r.inertia) == 0.0
    # fewer weighted points than k
    w = jnp.zeros(N).at[3].set(1.0).at[7].set(1.0)
    r = KMEANS(getkey(), jnp.arange(3.0 * N).reshape(N, 3), w, CFG)
    assert not bool(r.ok) and np.all(np.isfinite(r.centers)) and float(jnp.sum(r.counts)) == 2.0


def test_bad_input(getkey):
    with pytest.raises(ValueError, match="points"):
        K.cluster(getkey(), jnp.zeros((5,)), jnp.ones(5), CFG)
    with pytest.raises(ValueError, match="weights"):
        K.cluster(getkey(), jnp.zeros((5, 3)), jnp.ones(4), CFG)


# ---------------------------------------------------------------------------------- sampled fit (segment's)
FIT_SAMPLED = jax.jit(lambda k, x, w: G.fit_sampled(k, x, w, CFG, samples=256, reg=1.0, min_points=4.0))
SAMPLE = jax.jit(G.sample_points, static_argnums=2)


@pytest.fixture(scope="module")
def many():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(m, s, (1000, 3)) for m, s in [((0, 0, 0), 1.0), ((8, 2, 0), 1.5), ((12, 12, 3), 0.5)]])
    w = (rng.random(len(x)) < 0.6).astype(np.float32)  # ~1800 weighted points of 3000
    return x.astype(np.float32), w


def test_sample_points_uniform_without_replacement(many, getkey):
    x, w = many
    idx, ok = SAMPLE(getkey(), jnp.asarray(w), 256)
    idx, ok = np.asarray(idx), np.asarray(ok)
    assert ok.all() and len(np.unique(idx)) == 256 and np.all(w[idx] > 0)
    # fewer weighted points than the sample: exactly those are valid, once each
    few = np.zeros_like(w)
    few[::40] = 1.0  # 75 points
    idx, ok = SAMPLE(getkey(), jnp.asarray(few), 256)
    idx, ok = np.asarray(idx), np.asarray(ok)
    assert ok.sum() == 75 and np.array_equal(np.sort(idx[ok]), np.flatnonzero(few))
    # uniform: each cluster's share of the sample is its share of the weighted points (3 sigma, 20 draws)
    lab = np.repeat(np.arange(3), 1000)
    share = np.mean([np.bincount(lab[np.asarray(SAMPLE(getkey(), jnp.asarray(w), 256)[0])], minlength=3) / 256
                     for _ in range(20)], axis=0)
    want = np.bincount(lab, weights=w) / w.sum()
    assert np.all(np.abs(share - want) < 3 * np.sqrt(want * (1 - want) / (20 * 256)))


def test_fit_sampled_gaussians_take_every_point(many, getkey):
    """k-means on 256 of ~1800 points; the Gaussians are the moments (numpy) of ALL weighted points assigned to
    the final centres, and the centres are nearly as good as scikit-learn's on all the points: centres estimated
    from n_i sampled points cost about sum_i N_i d sigma_i^2 / n_i of extra inertia (~1.2% here), allow 3%."""
    x, w = many
    res = FIT_SAMPLED(getkey(), jnp.asarray(x), jnp.asarray(w))
    c = np.asarray(res.kmeans.centers, np.float64)
    xs = x[w > 0].astype(np.float64)
    lab = np.argmin(((xs[:, None] - c[None]) ** 2).sum(-1), axis=1)
    g = res.gaussians
    assert float(jnp.sum(g.mass)) == w.sum()
    for i in range(3):
        xi = xs[lab == i]
        assert float(g.mass[i]) == len(xi)
        assert_close(g.mean[i], xi.mean(0), rtol=1e-5, atol=1e-3)
        assert_close(g.cov[i], np.cov(xi.T, bias=True) + np.eye(3), rtol=1e-4, atol=1e-3)
    sk = KMeans(3, n_init=10, random_state=0).fit(xs)
    inertia = ((xs - c[lab]) ** 2).sum()
    assert inertia <= 1.03 * sk.inertia_
    assert float(res.kmeans.num_points) == 256.0 and bool(res.ok)
