"""Gaussian colour models of the floor: clusters -> Gaussians, Mahalanobis labelling, model learning.

Seed 001 sections 2.4 and 2.6: k-means clusters of floor colours become Gaussians (mean, eq. 3; covariance,
eq. 4 (the population, 1/n, form) plus a small regulariser ``reg * I``; mass = number of points, Table 2). A pixel
is floor when its minimum Mahalanobis distance (eq. 5) over the mixture is below a threshold.

Mahalanobis distances use the Cholesky factor ``L`` of each covariance: ``y = L^-1 (x - mu)``, ``M = |y|``. The
triangular inverse ``W = L^-1`` (a whitening map, :func:`whitening`) is solved once per mixture, so each pixel
costs six multiply-adds per Gaussian and no division; the covariance itself is never inverted. A Gaussian whose factor is
not finite (a covariance that is not positive definite even after the regulariser) is marked invalid and
ignored; a pixel with no valid Gaussian has distance ``+inf`` and is never floor (labels are never NaN).

Mixtures have a fixed capacity ``k`` with a ``valid`` mask. The learned model ("creating and updating Gaussian
models", section 1/abstract) is an init/step/run estimator: each frame's Gaussians are merged by mass into the
closest learned Gaussian when close enough, or replace the lightest one otherwise; masses decay every step.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg
from jaxtyping import Array, Bool, Float, Int, Key

from floorjax.colour.kmeans import KMeansConfig, KMeansResult, cluster
from floorjax.core._checks import check_array


class Gaussians(NamedTuple):
    """A fixed-capacity Gaussian mixture in a colour space.

    mean ``(k, d)``; cov ``(k, d, d)`` (regularised, symmetric); mass ``(k,)`` number of points (or decayed
    weight); valid ``(k,)`` bool. Invalid entries hold mean 0, cov identity, mass 0 (finite, never NaN).
    """

    mean: Float[Array, "k d"]
    cov: Float[Array, "k d d"]
    mass: Float[Array, " k"]
    valid: Bool[Array, " k"]

    @property
    def capacity(self) -> int:
        return self.mean.shape[-2]


def empty(k: int, d: int = 3) -> Gaussians:
    """A mixture of ``k`` invalid slots (static ``k``, ``d``)."""
    return Gaussians(
        jnp.zeros((k, d), jnp.float32),
        jnp.broadcast_to(jnp.eye(d, dtype=jnp.float32), (k, d, d)),
        jnp.zeros((k,), jnp.float32),
        jnp.zeros((k,), bool),
    )


def _clean(g: Gaussians) -> Gaussians:
    """Invalid slots -> mean 0, cov I, mass 0 (so nothing non-finite survives in a masked slot)."""
    d = g.mean.shape[-1]
    v = g.valid
    eye = jnp.eye(d, dtype=jnp.float32)
    return Gaussians(
        jnp.where(v[:, None], g.mean, 0.0),
        jnp.where(v[:, None, None], g.cov, eye),
        jnp.where(v, g.mass, 0.0),
        v,
    )


def from_clusters(
    points: Float[Array, "n d"], weights: Float[Array, " n"], labels: Int[Array, " n"], k: int, *,
    reg: float | Float[Array, ""] = 1.0, min_points: float | Float[Array, ""] = 4.0,
) -> Gaussians:
    """Reduce labelled points to ``k`` Gaussians (eqs. 3-4; mass = total weight of the cluster).

    Args:
      points: ``(n, d)`` features; weights ``(n,)`` (0 = not a point); labels ``(n,)`` cluster of each point.
      k: static number of clusters.
      reg: added to the covariance diagonal (feature units squared; 1.0 = one 8-bit level), so a cluster of
        identical colours still gives an invertible covariance.
      min_points: clusters with less weight are invalid.
    """
    x = jnp.asarray(points, jnp.float32)
    w = jnp.maximum(jnp.asarray(weights, jnp.float32), 0.0)
    d = x.shape[-1]
    oh = jax.nn.one_hot(labels, k, dtype=jnp.float32) * w[:, None]  # (n, k)
    mass = jnp.sum(oh, axis=0)
    msafe = jnp.maximum(mass, 1e-12)
    mean = (oh.T @ x) / msafe[:, None]
    # centred second moments per cluster: sum_i w_ik (x_i - mu_k)(x_i - mu_k)^T
    xc = x[None, :, :] - mean[:, None, :]  # (k, n, d)
    cov = jnp.einsum("nk,kni,knj->kij", oh, xc, xc) / msafe[:, None, None]
    cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2)) + jnp.asarray(reg, jnp.float32) * jnp.eye(d, dtype=jnp.float32)
    valid = (mass >= min_points) & jnp.all(jnp.isfinite(cov), axis=(-1, -2))
    return _clean(Gaussians(mean, cov, mass, valid))


class FitResult(NamedTuple):
    """gaussians; kmeans (the clustering); ok: enough points for ``k`` clusters and at least one valid Gaussian."""

    gaussians: Gaussians
    kmeans: KMeansResult
    ok: Bool[Array, ""]


def fit(key: Key, points: Float[Array, "n d"], weights: Float[Array, " n"], cfg: KMeansConfig, *,
        reg: float | Float[Array, ""] = 1.0, min_points: float | Float[Array, ""] = 4.0) -> FitResult:
    """k-means (k-means++ from ``key``) then :func:`from_clusters`: the floor colour model of one frame."""
    km = cluster(key, points, weights, cfg)
    g = from_clusters(points, weights, km.labels, cfg.k, reg=reg, min_points=min_points)
    return FitResult(g, km, km.ok & jnp.any(g.valid))


def sample_points(key: Key, weights: Float[Array, " n"], m: int) -> tuple[Int[Array, " m"], Bool[Array, " m"]]:
    """``m`` (static) indices drawn uniformly without replacement among the points with weight > 0, and their
    validity (False where fewer than ``m`` points have weight): the top ``m`` of uniform random keys, with -1
    for unweighted points (``jax.lax.top_k``, fixed shape)."""
    u = jax.random.uniform(key, weights.shape, jnp.float32)
    vals, idx = jax.lax.top_k(jnp.where(weights > 0, u, -1.0), m)
    return idx.astype(jnp.int32), vals >= 0.0


def fit_sampled(key: Key, points: Float[Array, "n d"], weights: Float[Array, " n"], cfg: KMeansConfig, *,
                samples: int, reg: float | Float[Array, ""] = 1.0,
                min_points: float | Float[Array, ""] = 4.0) -> FitResult:
    """:func:`fit` with k-means (k-means++ and Lloyd) on ``samples`` (static) points drawn uniformly among the
    weighted ones (:func:`sample_points`), then every weighted point assigned once to the nearest final centre
    for the Gaussians: means, covariances and masses (total weight per cluster) come from all points, as in
    :func:`fit`; only the centres are estimated from the sample. The returned ``kmeans`` is the sample's
    clustering (its labels/counts refer to the sample). With ``samples >= n`` this is :func:`fit` (unit weights
    are not assumed: sampled points keep their weights in k-means)."""
    n = points.shape[0]
    if samples <= 0 or samples >= n:
        return fit(key, points, weights, cfg, reg=reg, min_points=min_points)
    x = jnp.asarray(points, jnp.float32)
    w = jnp.maximum(jnp.asarray(weights, jnp.float32), 0.0)
    k_sample, k_seed = jax.random.split(key)
    idx, ok = sample_points(k_sample, w, samples)
    km = cluster(k_seed, x[idx], jnp.where(ok, w[idx], 0.0), cfg)
    labels = jnp.argmin(jnp.sum((x[:, None, :] - km.centers[None]) ** 2, axis=-1), axis=1).astype(jnp.int32)
    g = from_clusters(x, w, labels, cfg.k, reg=reg, min_points=min_points)
    return FitResult(g, km, km.ok & jnp.any(g.valid))


def cholesky(g: Gaussians) -> tuple[Float[Array, "k d d"], Bool[Array, " k"]]:
    """Lower Cholesky factors of the covariances and a per-slot ``ok`` (valid and finite factor).

    Non-positive-definite covariances give a non-finite factor in LAPACK; those slots get ``L = I`` and
    ``ok = False``.
    """
    d = g.mean.shape[-1]
    L = jnp.linalg.cholesky(g.cov)
    fin = jnp.all(jnp.isfinite(L), axis=(-1, -2)) & jnp.all(jnp.diagonal(L, axis1=-2, axis2=-1) > 0, axis=-1)
    ok = g.valid & fin
    return jnp.where(ok[:, None, None], L, jnp.eye(d, dtype=L.dtype)), ok


def _forward_solve_sq(L: Float[Array, "k d d"], r: Float[Array, "*p k d"]) -> Float[Array, "*p k"]:
    """``|L^-1 r|^2`` by forward substitution (static unrolled loop over the d <= 4 rows), batched."""
    d = L.shape[-1]
    ys = []
    acc = jnp.zeros(r.shape[:-1], r.dtype)
    for i in range(d):
        s = r[..., i]
        for j in range(i):
            s = s - L[:, i, j] * ys[j]
        yi = s / L[:, i, i]
        ys.append(yi)
        acc = acc + yi * yi
    return acc


def whitening(g: Gaussians) -> tuple[Float[Array, "k d d"], Float[Array, "k d"], Bool[Array, " k"]]:
    """Per Gaussian the whitening map ``y = W x + c`` with ``W = L^-1`` (lower triangular, from the Cholesky
    factor ``L`` of the covariance, :func:`cholesky`) and ``c = -W mu``, so ``|y|^2`` is the squared Mahalanobis
    distance; and ``ok`` (the factor is usable). Computed once per mixture (``k`` 3x3 triangular solves) so the
    per-pixel work is ``d (d + 1) / 2`` multiply-adds per Gaussian, no division."""
    L, ok = cholesky(g)
    d = g.mean.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(d, dtype=jnp.float32), L.shape)
    W = jax.scipy.linalg.solve_triangular(L.astype(jnp.float32), eye, lower=True)
    W = jnp.tril(W)
    c = -jnp.einsum("kij,kj->ki", W, g.mean.astype(jnp.float32))
    return W, c, ok


def _whitened_sq_one(W: Float[Array, "d d"], c: Float[Array, " d"], xs) -> Float[Array, "*p"]:
    """``|W x + c|^2`` for one Gaussian, ``xs`` the ``d`` feature channels (``(...)`` each): the lower-triangular
    products unrolled element-wise (XLA fuses them)."""
    acc = None
    for i in range(W.shape[-1]):
        y = c[i]
        for j in range(i + 1):
            y = y + W[i, j] * xs[j]
        acc = y * y if acc is None else acc + y * y
    return acc


def _whitened_sq(W: Float[Array, "k d d"], c: Float[Array, "k d"], x: Float[Array, "*p d"]) -> Float[Array, "*p k"]:
    """``|W x + c|^2`` per Gaussian (:func:`_whitened_sq_one` for each, stacked on a last axis)."""
    xs = [x[..., j] for j in range(W.shape[-1])]
    return jnp.stack([_whitened_sq_one(W[k], c[k], xs) for k in range(W.shape[0])], axis=-1)


def mahalanobis_sq(x: Float[Array, "*p d"], g: Gaussians) -> Float[Array, "*p k"]:
    """Squared Mahalanobis distance (eq. 5 squared) of every ``x`` to every Gaussian; ``+inf`` for invalid ones.

    Computed with each Gaussian's whitening map (:func:`whitening`, ``W = L^-1`` precomputed once per mixture).

    Args:
      x: ``(..., d)`` features (e.g. an ``(h, w, 3)`` image); g: a mixture of ``k``.

    Returns:
      ``(..., k)`` float32.
    """
    W, c, ok = whitening(g)
    m2 = _whitened_sq(W, c, jnp.asarray(x, jnp.float32))
    return jnp.where(ok, m2, jnp.inf)


class MinDistance(NamedTuple):
    """Result of :func:`min_mahalanobis`, per point:

    distance ``(...)`` minimum Mahalanobis distance over the usable Gaussians (``+inf`` if none); index ``(...)``
    int32 its argmin (0 where none); neg_log_likelihood ``(...)`` the minimum over the usable Gaussians of
    ``d^2 + log det(cov)``, i.e. ``-2 log N(x)`` up to a constant (``+inf`` if none): the score of the most likely
    Gaussian, used to compare two mixtures; mixture_nll ``(...)`` ``-2 log sum_k pi_k N_k(x)`` over the usable
    Gaussians, ``pi_k`` their mass fractions (up to the same constant; ``+inf`` if none): the whole mixture's
    likelihood, each Gaussian weighted by how much of the training set it holds. Under ``jit`` the fields a caller
    does not use are not computed."""

    distance: Float[Array, "*p"]
    index: Int[Array, "*p"]
    neg_log_likelihood: Float[Array, "*p"]
    mixture_nll: Float[Array, "*p"]


def usable(g: Gaussians, min_mass_fraction: float | Float[Array, ""] = 0.0) -> Bool[Array, " k"]:
    """Valid Gaussians holding at least ``min_mass_fraction`` of the mixture's valid mass.

    A small cluster (typically a specular highlight or a bright patch on the floor, the paper's first failure
    mode) can be excluded from labelling by raising the fraction."""
    m = jnp.where(g.valid, g.mass, 0.0)
    tot = jnp.maximum(jnp.sum(m), 1e-12)
    return g.valid & (m >= jnp.asarray(min_mass_fraction, jnp.float32) * tot)


def log_det(g: Gaussians) -> Float[Array, " k"]:
    """``log det(cov)`` of every slot from its Cholesky factor (0 for slots whose factor failed)."""
    L, _ = cholesky(g)
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), axis=-1)


def min_mahalanobis(x: Float[Array, "*p d"], g: Gaussians, *, min_mass_fraction=0.0) -> MinDistance:
    """Minimum over the usable Gaussians (:func:`usable` with ``min_mass_fraction``) of the Mahalanobis distance
    (eq. 5), and the most likely Gaussian's ``d^2 + log det(cov)`` (:class:`MinDistance`). Thresholds do not
    change it, so compute it once and compare it with every threshold of a sweep.

    Args:
      x: ``(..., d)`` features (e.g. an ``(h, w, 3)`` image); g: a mixture of ``k``.
    """
    use = usable(g, min_mass_fraction)
    g = g._replace(valid=use)
    W, c, ok = whitening(g)
    ok = ok & use
    ld = log_det(g)
    x = jnp.asarray(x, jnp.float32)
    xs = [x[..., j] for j in range(W.shape[-1])]
    m = jnp.where(use, g.mass, 0.0)
    log_pi = jnp.log(jnp.maximum(m, 1e-30) / jnp.maximum(jnp.sum(m), 1e-12))
    # one (...) array per Gaussian and a running minimum: the (..., k) array and its reductions over the size-k
    # minor axis cost 4-6x as much on XLA:CPU (the labelling hot path); the first minimum wins, as jnp.argmin
    best = idx = nll = None
    terms = []  # -2 log(pi_k N_k) per Gaussian (up to a constant), for the mixture likelihood
    for k in range(W.shape[0]):
        acc = jnp.where(ok[k], _whitened_sq_one(W[k], c[k], xs), jnp.inf)
        terms.append(acc + (ld[k] - 2.0 * log_pi[k]))
        if best is None:
            best, idx, nll = acc, jnp.zeros(acc.shape, jnp.int32), acc + ld[k]
        else:
            idx = jnp.where(acc < best, jnp.int32(k), idx)
            best = jnp.minimum(best, acc)
            nll = jnp.minimum(nll, acc + ld[k])
    # +inf where no Gaussian is usable or the features are NaN (NaN < inf is False); ``best`` read once, so XLA
    # does not recompute the whole per-pixel chain in a second consumer of it
    dist = jnp.sqrt(jnp.where(best < jnp.inf, best, jnp.inf))
    # log-sum-exp about the smallest term (finite where any Gaussian is): never NaN, +inf where none is usable
    lo = terms[0]
    for t in terms[1:]:
        lo = jnp.minimum(lo, t)
    lo_f = jnp.where(lo < jnp.inf, lo, 0.0)
    ssum = sum(jnp.exp(-0.5 * (t - lo_f)) for t in terms)
    mix = jnp.where(lo < jnp.inf, lo_f - 2.0 * jnp.log(ssum), jnp.inf)
    return MinDistance(dist, idx, nll, mix)


def inflate_along(g: Gaussians, axis: Float[Array, " d"], factor: float | Float[Array, ""]) -> Gaussians:
    """Every covariance with its variance along the unit direction ``axis`` multiplied by ``factor`` (>= 1):
    ``cov + (factor - 1) (u^T cov u) u u^T``, ``u = axis / |axis|``. The variance across ``axis`` (every direction
    orthogonal to it, for the ``u``-orthogonal part of ``cov``) is kept; ``factor = 1`` returns the mixture
    unchanged. Used to make a floor model tolerant of shading (``axis`` = the luminance direction of the colour
    space, :func:`floorjax.colour.spaces.luminance_axis`): the same floor under less or more light moves mostly
    along luminance. Positive-definite in, positive-definite out (a rank-one PSD addition)."""
    u = jnp.asarray(axis, jnp.float32)
    u = u / jnp.linalg.norm(u)
    var_u = jnp.einsum("i,kij,j->k", u, g.cov, u)
    f = jnp.asarray(factor, jnp.float32)
    cov = g.cov + ((f - 1.0) * var_u)[:, None, None] * jnp.outer(u, u)[None]
    return g._replace(cov=jnp.where(g.valid[:, None, None], cov, g.cov))


def marginal(g: Gaussians, d: int) -> Gaussians:
    """The mixture's marginal on its first ``d`` (static) dimensions: means and covariances cut to them (the
    marginal of a Gaussian), masses and validity kept."""
    if not 1 <= d <= g.mean.shape[-1]:
        raise ValueError(f"d: expected 1..{g.mean.shape[-1]}, got {d}")
    return Gaussians(g.mean[..., :d], g.cov[..., :d, :d], g.mass, g.valid)


def label(x: Float[Array, "*p d"], g: Gaussians, threshold, *, min_mass_fraction=0.0) -> Bool[Array, "*p"]:
    """Floor where the minimum Mahalanobis distance is below ``threshold`` (section 2.6). Never NaN."""
    return min_mahalanobis(x, g, min_mass_fraction=min_mass_fraction).distance < threshold


# ---------------------------------------------------------------------------------------------------------
# Model learning over a sequence: init / step / run


class ModelConfig(eqx.Module):
    """Learned-model update.

    capacity: static number of learned Gaussians.
    merge_distance: a new Gaussian merges into a learned one when the Mahalanobis distance between their means
      (the smaller of the two directions) is below this.
    decay: every step multiplies learned masses by this (forgetting).
    min_mass: learned Gaussians lighter than this are dropped.
    """

    capacity: int = eqx.field(static=True, default=8)
    merge_distance: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=2.0)
    decay: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.9)
    min_mass: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=1.0)


class ModelState(NamedTuple):
    """The learned mixture (capacity from :class:`ModelConfig`)."""

    gaussians: Gaussians


class ModelInfo(NamedTuple):
    """Per step: merged ``(k,)`` bool (new Gaussian i merged), replaced ``(k,)`` bool (it took a slot),
    num_valid ``()`` learned Gaussians after the step."""

    merged: Bool[Array, " k"]
    replaced: Bool[Array, " k"]
    num_valid: Int[Array, ""]


def model_init(cfg: ModelConfig, d: int = 3) -> ModelState:
    """An empty learned model."""
    return ModelState(empty(cfg.capacity, d))


def merge(m1, mu1, c1, m2, mu2, c2):
    """Moment-matched merge of two weighted Gaussians (masses add, mean and covariance of the union)."""
    m = m1 + m2
    ms = jnp.maximum(m, 1e-12)
    mu = (m1 * mu1 + m2 * mu2) / ms
    d1 = (mu1 - mu)[:, None]
    d2 = (mu2 - mu)[:, None]
    c = (m1 * (c1 + d1 @ d1.T) + m2 * (c2 + d2 @ d2.T)) / ms
    return m, mu, 0.5 * (c + c.T)


def _mean_distance(g: Gaussians, mu: Float[Array, " d"], cov: Float[Array, "d d"]) -> Float[Array, " k"]:
    """min(M_learned(mu_new), M_new(mu_learned)) for every learned slot (+inf for invalid slots)."""
    one = Gaussians(mu[None], cov[None], jnp.ones((1,), jnp.float32), jnp.ones((1,), bool))
    a = mahalanobis_sq(mu, g)  # (k,)
    b = mahalanobis_sq(g.mean, one)[:, 0]  # (k,)
    return jnp.where(g.valid, jnp.sqrt(jnp.minimum(a, jnp.where(jnp.isfinite(b), b, jnp.inf))), jnp.inf)


def model_step(state: ModelState, new: Gaussians, cfg: ModelConfig) -> tuple[ModelState, ModelInfo]:
    """Decay the learned masses, then fold in each valid new Gaussian: merge by mass into the closest learned
    Gaussian if within ``merge_distance``, else replace the lightest learned slot (empty slots are lightest).
    Learned Gaussians lighter than ``min_mass`` are dropped. Invalid new Gaussians are ignored."""
    g = state.gaussians
    mass = jnp.where(g.valid, g.mass * cfg.decay, 0.0)
    valid = g.valid & (mass >= cfg.min_mass)
    g = _clean(Gaussians(g.mean, g.cov, mass, valid))

    def fold(g: Gaussians, item):
        mu, cov, m, v = item
        dist = _mean_distance(g, mu, cov)
        j = jnp.argmin(dist)
        close = v & (dist[j] < cfg.merge_distance)
        mm, mmu, mc = merge(g.mass[j], g.mean[j], g.cov[j], m, mu, cov)
        light = jnp.argmin(jnp.where(g.valid, g.mass, -1.0))
        replace = v & ~close
        slot = jnp.where(close, j, light)
        new_mass = jnp.where(close, mm, m)
        new_mu = jnp.where(close, mmu, mu)
        new_cov = jnp.where(close, mc, cov)
        write = close | replace
        g = Gaussians(
            g.mean.at[slot].set(jnp.where(write, new_mu, g.mean[slot])),
            g.cov.at[slot].set(jnp.where(write, new_cov, g.cov[slot])),
            g.mass.at[slot].set(jnp.where(write, new_mass, g.mass[slot])),
            g.valid.at[slot].set(g.valid[slot] | write),
        )
        return g, (close, replace)

    # heaviest new Gaussians first, so a light one never evicts a heavy one of the same frame
    order = jnp.argsort(-jnp.where(new.valid, new.mass, -1.0))
    items = (new.mean[order], new.cov[order], new.mass[order], new.valid[order])
    g, (merged_o, replaced_o) = jax.lax.scan(fold, g, items)
    inv = jnp.argsort(order)
    info = ModelInfo(merged_o[inv], replaced_o[inv], jnp.sum(g.valid).astype(jnp.int32))
    return ModelState(_clean(g)), info


def model_run(state: ModelState, news: Gaussians, cfg: ModelConfig) -> tuple[ModelState, ModelInfo]:
    """:func:`model_step` over a sequence of per-frame mixtures (leading axis t) with ``lax.scan``."""
    return jax.lax.scan(lambda s, n: model_step(s, n, cfg), state, news)


def check_gaussians(name: str, g: Gaussians) -> Gaussians:
    """Boundary shape check of a mixture."""
    check_array(f"{name}.mean", g.mean, ndim=2, dtype_kind="f")
    k, d = g.mean.shape
    check_array(f"{name}.cov", g.cov, shape=(k, d, d), dtype_kind="f")
    check_array(f"{name}.mass", g.mass, shape=(k,), dtype_kind="f")
    check_array(f"{name}.valid", g.valid, shape=(k,), dtypes=("bool",))
    return g
