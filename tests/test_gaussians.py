"""Gaussian colour models: moments vs numpy, Mahalanobis vs scipy, labelling, degenerate cases, model update."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from scipy.spatial.distance import mahalanobis

from floorjax.colour import gaussians as G
from floorjax.colour.kmeans import KMeansConfig

N = 300


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    means = np.array([[40.0, 120, 130], [110, 128, 126], [180, 130, 124]])
    covs = [np.diag([30.0, 4, 6]), np.array([[50.0, 10, 0], [10, 20, 3], [0, 3, 9]]), np.diag([100.0, 2, 2])]
    x = np.concatenate([rng.multivariate_normal(m, c, N // 3) for m, c in zip(means, covs)]).astype(np.float32)
    labels = np.repeat(np.arange(3), N // 3)
    return x, labels


FROM = jax.jit(G.from_clusters, static_argnums=3)


def test_from_clusters_matches_numpy_moments(data):
    x, lab = data
    w = np.ones(N, np.float32)
    w[::7] = 0.0  # masked points do not count
    g = FROM(jnp.asarray(x), jnp.asarray(w), jnp.asarray(lab), 3, reg=0.5)
    for i in range(3):
        sel = (lab == i) & (w > 0)
        xi = x[sel].astype(np.float64)
        assert float(g.mass[i]) == sel.sum()
        assert_close(g.mean[i], xi.mean(0), rtol=1e-5, atol=1e-3)
        # eq. 4: population covariance (1/n), plus the regulariser on the diagonal
        assert_close(g.cov[i], np.cov(xi.T, bias=True) + 0.5 * np.eye(3), rtol=1e-4, atol=1e-3)
    assert bool(jnp.all(g.valid))


def test_mahalanobis_matches_scipy(data, rng):
    x, lab = data
    g = FROM(jnp.asarray(x), jnp.ones(N), jnp.asarray(lab), 3)
    q = rng.normal(100, 60, (17, 3)).astype(np.float32)
    got = np.sqrt(np.asarray(jax.jit(G.mahalanobis_sq)(jnp.asarray(q), g)))
    ref = np.array([[mahalanobis(p, np.asarray(g.mean[i], np.float64), np.linalg.inv(np.asarray(g.cov[i], np.float64)))
                     for i in range(3)] for p in q])
    assert_close(got, ref, rtol=1e-4, atol=1e-3)
    md = G.min_mahalanobis(jnp.asarray(q), g)
    assert_close(md.distance, ref.min(1), rtol=1e-4, atol=1e-3)
    assert np.array_equal(np.asarray(md.index), ref.argmin(1))
    # the most likely Gaussian's -2 log N(x) up to the constant d log(2 pi), against scipy's logpdf
    from scipy.stats import multivariate_normal

    lp = np.array([[multivariate_normal(np.asarray(g.mean[i], np.float64), np.asarray(g.cov[i], np.float64)).logpdf(p)
                    for i in range(3)] for p in q])
    assert_close(md.neg_log_likelihood, (-2.0 * lp - 3 * np.log(2 * np.pi)).min(1), rtol=1e-4, atol=1e-2)
    # the whole mixture's -2 log sum_k pi_k N_k(x) (pi_k = mass fractions), same constant, against scipy
    from scipy.special import logsumexp

    g2 = g._replace(mass=jnp.asarray([10.0, 30.0, 60.0]))
    md2 = G.min_mahalanobis(jnp.asarray(q), g2)
    want = -2.0 * logsumexp(lp + np.log([0.1, 0.3, 0.6]), axis=1) - 3 * np.log(2 * np.pi)
    assert_close(md2.mixture_nll, want, rtol=1e-4, atol=1e-2)
    # an unusable (too light) Gaussian drops out of the mixture and the weights renormalise over the rest
    md3 = G.min_mahalanobis(jnp.asarray(q), g2, min_mass_fraction=0.2)
    want3 = -2.0 * logsumexp(lp[:, 1:] + np.log([1 / 3, 2 / 3]), axis=1) - 3 * np.log(2 * np.pi)
    assert_close(md3.mixture_nll, want3, rtol=1e-4, atol=1e-2)
    # properties: >= 0 and 0 at a mean
    at_mean = np.asarray(G.min_mahalanobis(g.mean, g).distance)
    assert np.all(at_mean < 1e-3) and np.all(got >= 0)


def test_labelling_threshold_and_image_batch(data):
    x, lab = data
    g = FROM(jnp.asarray(x), jnp.ones(N), jnp.asarray(lab), 3)
    img = jnp.asarray(x[:48].reshape(4, 12, 3))
    d = np.asarray(G.min_mahalanobis(img, g).distance)
    for th in (1.0, 2.5, 4.0):
        assert np.array_equal(np.asarray(G.label(img, g, th)), d < th)
    # vmap over images == loop
    imgs = jnp.stack([img, img + 5.0])
    vm = jax.vmap(lambda im: G.min_mahalanobis(im, g).distance)(imgs)
    assert_close(vm[1], G.min_mahalanobis(imgs[1], g).distance, rtol=1e-6, atol=1e-6)


def test_degenerate_clusters_are_defined():
    # identical colours: the covariance is singular without the regulariser
    x = jnp.full((N, 3), 100.0)
    lab = jnp.zeros(N, jnp.int32).at[:2].set(1)  # cluster 1 has 2 points (< min_points), cluster 2 none
    g = FROM(x, jnp.ones(N), lab, 3, reg=1.0)
    assert np.array_equal(np.asarray(g.valid), [True, False, False])
    assert np.all(np.isfinite(np.asarray(g.cov))) and np.all(np.isfinite(np.asarray(g.mean)))
    d = np.asarray(G.min_mahalanobis(jnp.array([[100.0, 100, 100], [0.0, 0, 0]]), g).distance)
    assert d[0] == 0.0 and np.isfinite(d[1])
    # a covariance that is not positive definite is flagged, never NaN
    bad = g._replace(cov=g.cov.at[0].set(-jnp.eye(3)))
    L, ok = G.cholesky(bad)
    assert not bool(ok[0]) and np.all(np.isfinite(np.asarray(L)))
    lab_bad = np.asarray(G.label(jnp.zeros((5, 3)), bad, 3.0))
    assert not lab_bad.any()
    # no Gaussian at all: distance +inf, label False
    e = G.empty(3)
    assert np.all(np.isinf(np.asarray(G.min_mahalanobis(jnp.zeros((4, 3)), e).distance)))
    assert np.all(np.isposinf(np.asarray(G.min_mahalanobis(jnp.zeros((4, 3)), e).mixture_nll)))  # never NaN
    mix = np.asarray(G.min_mahalanobis(jnp.array([[100.0, 100, 100], [0.0, 0, 0], [np.nan, 0, 0]]), g).mixture_nll)
    assert np.all(np.isfinite(mix[:2])) and np.isposinf(mix[2])
    assert not np.asarray(G.label(jnp.zeros((4, 3)), e, 1e9)).any()


def test_fit_few_points_flags(getkey):
    x = jnp.zeros((N, 3))
    w = jnp.zeros(N).at[0].set(1.0)
    r = jax.jit(G.fit)(getkey(), x, w, KMeansConfig(3))
    assert not bool(r.ok) and not bool(jnp.any(r.gaussians.valid))


def test_usable_drops_light_gaussians(data):
    x, lab = data
    lab2 = np.where(np.arange(N) < 5, 2, np.where(lab == 2, 1, lab))  # cluster 2: 5 points (a "bright patch")
    g = FROM(jnp.asarray(x), jnp.ones(N), jnp.asarray(lab2), 3)
    assert np.array_equal(np.asarray(G.usable(g, 0.0)), [True, True, True])
    assert np.array_equal(np.asarray(G.usable(g, 0.05)), [True, True, False])


def _numpy_merge(m1, mu1, c1, m2, mu2, c2):
    # union of two samples' first and second moments
    m = m1 + m2
    mu = (m1 * mu1 + m2 * mu2) / m
    s = (m1 * (c1 + np.outer(mu1, mu1)) + m2 * (c2 + np.outer(mu2, mu2))) / m
    return m, mu, s - np.outer(mu, mu)


def test_merge_matches_pooled_moments(data):
    x, lab = data
    a, b = x[lab == 1][:60].astype(np.float64), x[lab == 1][60:].astype(np.float64)
    m, mu, c = G.merge(len(a), jnp.asarray(a.mean(0)), jnp.asarray(np.cov(a.T, bias=True)),
                       len(b), jnp.asarray(b.mean(0)), jnp.asarray(np.cov(b.T, bias=True)))
    both = np.concatenate([a, b])
    assert float(m) == len(both)
    assert_close(mu, both.mean(0), rtol=1e-5, atol=1e-3)
    assert_close(c, np.cov(both.T, bias=True), rtol=1e-4, atol=1e-2)


def test_model_update_merge_replace_decay(data):
    x, lab = data
    g = FROM(jnp.asarray(x), jnp.ones(N), jnp.asarray(lab), 3)
    cfg = G.ModelConfig(capacity=4, merge_distance=2.0, decay=0.5, min_mass=1.0)
    step = jax.jit(G.model_step)
    s0 = G.model_init(cfg)
    s1, i1 = step(s0, g, cfg)
    assert np.asarray(i1.replaced).all() and int(i1.num_valid) == 3
    s2, i2 = step(s1, g, cfg)  # the same colours again: all merge, masses 0.5 m + m
    assert np.asarray(i2.merged).all() and int(i2.num_valid) == 3
    assert_close(jnp.sort(s2.gaussians.mass)[1:], jnp.sort(1.5 * g.mass), rtol=1e-5)
    # a far new colour takes the empty slot, then (model full) replaces the lightest
    far = G.Gaussians(jnp.array([[250.0, 0, 0]]), jnp.eye(3)[None], jnp.array([50.0]), jnp.array([True]))
    s3, i3 = step(s2, far, cfg)
    assert bool(i3.replaced[0]) and int(i3.num_valid) == 4
    far2 = far._replace(mean=jnp.array([[0.0, 250, 0]]))
    s4, i4 = step(s3, far2, cfg)
    assert bool(i4.replaced[0]) and int(i4.num_valid) == 4
    assert np.any(np.all(np.isclose(np.asarray(s4.gaussians.mean), [0.0, 250, 0]), axis=1))
    assert not np.any(np.all(np.isclose(np.asarray(s4.gaussians.mean), [250.0, 0, 0]), axis=1))  # 25 was lightest
    # run == loop of steps
    news = jax.tree_util.tree_map(lambda *a: jnp.stack(a), g, g, g)
    sr, _ = jax.jit(G.model_run)(s0, news, cfg)
    sl = s0
    for _ in range(3):
        sl, _ = step(sl, g, cfg)
    assert_close(sr.gaussians.mass, sl.gaussians.mass, rtol=1e-5)
    assert_close(sr.gaussians.cov, sl.gaussians.cov, rtol=1e-4, atol=1e-3)
    # invalid new Gaussians change nothing but the decay
    s5, i5 = step(s2, G.empty(3), cfg)
    assert not np.asarray(i5.merged).any() and not np.asarray(i5.replaced).any()
    assert_close(s5.gaussians.mass, 0.5 * s2.gaussians.mass, rtol=1e-6)


def test_inflate_along_scales_one_direction_only(data):
    """``inflate_along``: the variance along ``u`` times the factor, every quadratic form across ``u`` (``v . u = 0``)
    and the means unchanged, factor 1 the identity, invalid slots untouched; distances along ``u`` shrink by
    sqrt(factor) when ``u`` is an eigenvector (numpy reference)."""
    x, lab = data
    g = FROM(jnp.asarray(x), jnp.ones(N, jnp.float32), jnp.asarray(lab), 3, reg=0.5)
    g = g._replace(valid=jnp.asarray([True, True, False]))
    u = np.array([1.0, 2.0, -0.5])
    un = u / np.linalg.norm(u)
    v = np.cross(un, [0.0, 0.0, 1.0])
    v /= np.linalg.norm(v)
    out = jax.jit(G.inflate_along)(g, jnp.asarray(u, jnp.float32), 3.0)
    cov, new = np.asarray(g.cov, np.float64), np.asarray(out.cov, np.float64)
    for i in range(2):
        assert_close(un @ new[i] @ un, 3.0 * (un @ cov[i] @ un), rtol=1e-5)
        assert_close(v @ new[i] @ v, v @ cov[i] @ v, rtol=1e-5)
        assert np.all(np.linalg.eigvalsh(new[i]) > 0)
    assert_close(out.cov[2], g.cov[2], rtol=0)
    assert_close(out.mean, g.mean, rtol=0)
    assert_close(G.inflate_along(g, jnp.asarray(u, jnp.float32), 1.0).cov, g.cov, rtol=1e-6, atol=1e-5)
    # a diagonal Gaussian inflated along its first axis: a point 3 sigma along it is 3 / sqrt(4) away, across unchanged
    d = G.Gaussians(jnp.zeros((1, 3)), jnp.diag(jnp.asarray([4.0, 1.0, 9.0]))[None], jnp.ones(1), jnp.ones(1, bool))
    w = G.inflate_along(d, jnp.asarray([1.0, 0.0, 0.0]), 4.0)
    m = np.sqrt(np.asarray(G.mahalanobis_sq(jnp.asarray([[6.0, 0, 0], [0, 0, 9.0]]), w))[:, 0])
    assert_close(m, [1.5, 3.0], rtol=1e-5)


def test_marginal_is_the_sub_block_gaussian():
    """marginal(g, 3) of 4-d Gaussians: Mahalanobis distances on the first 3 dimensions equal scipy's with the
    inverse of the covariance's 3x3 block (the marginal of a Gaussian); masses and validity kept; bad d raises."""
    r = np.random.default_rng(5)
    a = r.normal(size=(2, 4, 4))
    cov = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(4)
    mean = r.normal(size=(2, 4)) * 3
    g = G.Gaussians(jnp.asarray(mean, jnp.float32), jnp.asarray(cov, jnp.float32), jnp.asarray([5.0, 7.0]),
                    jnp.asarray([True, False]))
    m = G.marginal(g, 3)
    assert m.mean.shape == (2, 3) and m.cov.shape == (2, 3, 3)
    np.testing.assert_array_equal(np.asarray(m.mass), [5.0, 7.0])
    np.testing.assert_array_equal(np.asarray(m.valid), [True, False])
    x = r.normal(size=(6, 3)) * 3
    got = np.sqrt(np.asarray(G.mahalanobis_sq(jnp.asarray(x, jnp.float32), m))[:, 0])
    vi = np.linalg.inv(cov[0, :3, :3])
    want = [mahalanobis(xi, mean[0, :3], vi) for xi in x]
    assert_close(got, want, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="d"):
        G.marginal(g, 5)
