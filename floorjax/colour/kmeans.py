"""Weighted k-means in JAX: k-means++ initialisation from an explicit key, Lloyd iterations with early stop.

Seed 001, section 2.4: the floor pixels' colours are clustered with k-means before being reduced to Gaussians.

Variable point counts use a fixed capacity plus weights: a weight of 0 removes a point (a validity mask is
``valid.astype(float)``). ``k`` and ``max_iter`` are static (they set shapes / the loop bound); ``tol`` is an
array leaf. The stopping rule is scikit-learn's: stop when the summed squared centre shift is ``<= tol *
mean(per-feature weighted variance)``. Empty clusters keep their previous centre (scikit-learn relocates them
to far points instead); their ``counts`` are 0, so callers can tell.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, Key

from floorjax.core._checks import check_array
from floorjax.core.status import OK, StatusFlags

STATUS = StatusFlags("kmeans", SEEDS_BY_WEIGHT="fewer distinct weighted points than k: some k-means++ seeds were "
                                               "drawn by weight alone (duplicate centres, empty clusters)")
SEEDS_BY_WEIGHT = STATUS.SEEDS_BY_WEIGHT


class KMeansConfig(eqx.Module):
    """``k`` clusters (static), at most ``max_iter`` Lloyd iterations (static), relative tolerance ``tol``."""

    k: int = eqx.field(static=True, default=3)
    max_iter: int = eqx.field(static=True, default=50)
    tol: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=1e-4)


class KMeansResult(NamedTuple):
    """centers ``(k, d)``; labels ``(n,)`` int32 (nearest centre; meaningless where the weight is 0); counts
    ``(k,)`` total weight per cluster; inertia ``()`` weighted sum of squared distances; n_iter ``()`` int32;
    converged ``()`` bool; num_points ``()`` total weight; ok ``()`` bool: at least ``k`` points had weight;
    status ``()`` int32 bit flags of :data:`STATUS` (:data:`SEEDS_BY_WEIGHT`: the k-means++ seeding fell back to
    the weights; always OK from :func:`lloyd`, which does not seed)."""

    centers: Float[Array, "k d"]
    labels: Int[Array, " n"]
    counts: Float[Array, " k"]
    inertia: Float[Array, ""]
    n_iter: Int[Array, ""]
    converged: Bool[Array, ""]
    num_points: Float[Array, ""]
    ok: Bool[Array, ""]
    status: Int[Array, ""]


def _sq_dists(x: Float[Array, "n d"], c: Float[Array, "k d"]) -> Float[Array, "n k"]:
    # direct differences (not the |x|^2 - 2x.c + |c|^2 expansion): exact and non-negative in float32
    return jnp.sum((x[:, None, :] - c[None, :, :]) ** 2, axis=-1)


def kmeans_plusplus(key: Key, points: Float[Array, "n d"], weights: Float[Array, " n"], k: int) -> Float[Array, "k d"]:
    """k-means++ seeding (Arthur & Vassilvitskii): first centre drawn with probability ∝ weight, each next one
    ∝ weight · D², D = distance to the nearest centre so far. ``k`` is static.

    Degenerate inputs are defined: with no weighted point every centre is the origin; when all weighted points
    coincide (D = 0 everywhere) the next centres are drawn ∝ weight again (duplicates). :func:`seed_plusplus` also says
    whether that fallback was taken.
    """
    return seed_plusplus(key, points, weights, k)[0]


def seed_plusplus(key: Key, points: Float[Array, "n d"], weights: Float[Array, " n"], k: int
         ) -> tuple[Float[Array, "k d"], Int[Array, ""]]:
    """:func:`kmeans_plusplus` and its status: ``(centers (k, d), status ()`` int32, :data:`SEEDS_BY_WEIGHT` when
    some centre after the first was drawn by weight because every weighted point already sat on a centre)."""
    _, d = points.shape
    w = jnp.maximum(jnp.asarray(weights, jnp.float32), 0.0)
    keys = jax.random.split(key, k)
    logw = jnp.where(w > 0, jnp.log(jnp.where(w > 0, w, 1.0)), -jnp.inf)
    any_w = jnp.any(w > 0)

    def draw(kk, logits):
        safe = jnp.where(jnp.any(jnp.isfinite(logits)), logits, jnp.zeros_like(logits))
        return jax.random.categorical(kk, safe)

    first = jnp.where(any_w, points[draw(keys[0], logw)], jnp.zeros((d,), points.dtype))
    centers = jnp.zeros((k, d), points.dtype).at[0].set(first)
    d2 = jnp.sum((points - first) ** 2, axis=-1)

    def body(i, carry):
        centers, d2, fell_back = carry
        score = w * d2
        pos = score > 0
        logits = jnp.where(pos, jnp.log(jnp.where(pos, score, 1.0)), -jnp.inf)
        logits = jnp.where(jnp.any(pos), logits, logw)  # all points coincide: fall back to weights (flagged)
        c = jnp.where(any_w, points[draw(keys[i], logits)], jnp.zeros((d,), points.dtype))
        centers = centers.at[i].set(c)
        return centers, jnp.minimum(d2, jnp.sum((points - c) ** 2, axis=-1)), fell_back | ~jnp.any(pos)

    centers, _, fell_back = jax.lax.fori_loop(1, k, body, (centers, d2, jnp.asarray(False)))
    return centers, jnp.where(fell_back & any_w, SEEDS_BY_WEIGHT, OK).astype(jnp.int32)


def lloyd(points: Float[Array, "n d"], weights: Float[Array, " n"], init: Float[Array, "k d"], cfg: KMeansConfig) -> KMeansResult:
    """Weighted Lloyd iterations from ``init`` until the shift is below tolerance or ``cfg.max_iter``.

    Runs in a ``lax.while_loop`` (early stop); under ``vmap`` every member runs until the slowest stops, which
    does not change results (converged members are at a fixed point).
    """
    x = jnp.asarray(points, jnp.float32)
    w = jnp.maximum(jnp.asarray(weights, jnp.float32), 0.0)
    k = init.shape[0]
    sw = jnp.sum(w)
    mean = jnp.sum(x * w[:, None], axis=0) / jnp.maximum(sw, 1e-12)
    var = jnp.sum(w[:, None] * (x - mean) ** 2, axis=0) / jnp.maximum(sw, 1e-12)
    tol = cfg.tol * jnp.mean(var)

    def update(c):
        lab = jnp.argmin(_sq_dists(x, c), axis=1)
        onehot = jax.nn.one_hot(lab, k, dtype=jnp.float32) * w[:, None]
        cnt = jnp.sum(onehot, axis=0)
        sums = onehot.T @ x
        new = jnp.where(cnt[:, None] > 0, sums / jnp.maximum(cnt, 1e-12)[:, None], c)
        return new

    def cond(carry):
        _, i, shift = carry
        return (i < cfg.max_iter) & (shift > tol)

    def body(carry):
        c, i, _ = carry
        new = update(c)
        return new, i + 1, jnp.sum((new - c) ** 2)

    c0 = jnp.asarray(init, jnp.float32)
    centers, n_iter, shift = jax.lax.while_loop(cond, body, (c0, jnp.int32(0), jnp.asarray(jnp.inf, jnp.float32)))
    d2 = _sq_dists(x, centers)
    labels = jnp.argmin(d2, axis=1).astype(jnp.int32)
    onehot = jax.nn.one_hot(labels, k, dtype=jnp.float32) * w[:, None]
    counts = jnp.sum(onehot, axis=0)
    inertia = jnp.sum(w * jnp.min(d2, axis=1))
    ok = jnp.sum(w > 0) >= k
    return KMeansResult(centers, labels, counts, inertia, n_iter, shift <= tol, sw, ok, jnp.int32(OK))


def cluster(key: Key, points: Float[Array, "n d"], weights: Float[Array, " n"], cfg: KMeansConfig) -> KMeansResult:
    """k-means++ seeding from ``key`` then :func:`lloyd`.

    Args:
      key: PRNG key for the seeding.
      points: ``(n, d)`` float features (fixed capacity).
      weights: ``(n,)`` non-negative weights; 0 = not a point (mask).
      cfg: :class:`KMeansConfig` (``k``, ``max_iter`` static).

    Returns:
      :class:`KMeansResult`. With fewer than ``k`` weighted points ``ok`` is False and some clusters are empty
      (``counts`` 0) or duplicated; all outputs stay finite. ``status`` has :data:`SEEDS_BY_WEIGHT` when the
      seeding fell back to the weights (fewer distinct weighted points than ``k``).
    """
    check_array("points", points, ndim=2, dtype_kind="fui")
    check_array("weights", weights, shape=(points.shape[0],), dtype_kind="fuib")
    x = jnp.asarray(points, jnp.float32)
    w = jnp.asarray(weights, jnp.float32)
    init, status = seed_plusplus(key, x, w, cfg.k)
    return lloyd(x, w, init, cfg)._replace(status=status)
