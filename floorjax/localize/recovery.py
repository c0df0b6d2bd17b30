"""Recovery and self-assessment around the particle filter (:mod:`floorjax.localize.particle_filter`).

:func:`step` runs one :func:`floorjax.localize.particle_filter.step` and then

1. **measures the fit** of the estimate: the fraction of the observation's valid edge points that lie within
   ``inlier_m`` of a mapped wall when seen from the weighted-mean pose (:func:`fit_at`); ``num_edges`` too;
2. **injects particles** as augmented MCL does (Thrun, Burgard & Fox, *Probabilistic Robotics*, table 8.3): a slow
   and a fast exponential average of that fit (``alpha_slow``, ``alpha_fast``; updated only on steps with at least
   ``min_points`` edge points), and each particle is replaced with probability
   ``min(max_inject, max(0, 1 - w_fast / w_slow))`` by a fresh one: with probability ``global_frac`` uniform over the
   map's free space (``free_xy``, heading uniform), else Gaussian around the estimate (``local_std``, robot frame),
   so a reversal logged as forward motion or a blind stretch is recovered from. Injected particles get the mean
   weight (log-weights renormalised);
3. **says whether it is localized** (never from the truth): ``spread < loc_spread_m``, ``ess >= loc_ess_frac * p``
   and a recent fit ``fit_ema >= loc_fit``, where ``fit_ema`` is an exponential average (rate ``fit_rate``) of the
   fit that decays towards 0 on steps with fewer than ``min_points`` edge points (a filter that sees nothing
   becomes unsure instead of inventing a pose).

Vectorised over particles (no Python loop), pure, PRNG keys from the caller; ``run`` is a ``lax.scan``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Key

from floorjax.core._checks import check_range
from floorjax.core.occupancy import FREE, OccupancyMap
from floorjax.core.pose import Pose2, wrap_angle
from floorjax.localize import particle_filter as pf
from floorjax.localize.distance_field import DistanceField, point_distances
from floorjax.localize.edges import EdgePoints


def _f32(v):
    return jnp.asarray(v, jnp.float32)


class RecoveryConfig(eqx.Module):
    """Recovery and self-assessment settings (all traced leaves; see the module docstring).

    Fields: ``alpha_slow``, ``alpha_fast`` (averaging rates of the fit, ``0 < slow < fast <= 1``), ``max_inject``
    (largest fraction of particles replaced per step; 0 disables recovery), ``global_frac`` (share of injected
    particles drawn over free space), ``local_std (3,)`` (metres, metres, radians), ``inlier_m`` (metres),
    ``min_points`` (edge points for a step to count as seen), ``fit_rate``, ``loc_spread_m`` (metres),
    ``loc_ess_frac``, ``loc_fit``.
    """

    alpha_slow: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    alpha_fast: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)
    max_inject: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    global_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    local_std: Float[Array, "3"] = eqx.field(converter=_f32, default=(0.5, 0.5, 0.3))
    inlier_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    min_points: Float[Array, ""] = eqx.field(converter=_f32, default=8.0)
    fit_rate: Float[Array, ""] = eqx.field(converter=_f32, default=0.3)
    # self-assessment thresholds: the choose_thresholds rule (experiments/localize_carmen.py) on tracking runs of all
    # six CARMEN logs with real odometry in which freiburg-079 was tracked (in-sample for all six). Runs where the
    # filter locks onto an aliased pose after a reversal (freiburg-079) defeat any thresholds on these three signals:
    # the experiment then chooses the strictest corner (issue 12's report)
    loc_spread_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.7)
    loc_ess_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.002)
    loc_fit: Float[Array, ""] = eqx.field(converter=_f32, default=0.8)


def validate(rc: RecoveryConfig) -> RecoveryConfig:
    """Boundary checks of a concrete config (ValueError naming the field)."""
    check_range("rc.alpha_slow", rc.alpha_slow, 0.0, 1.0, lo_open=True)
    check_range("rc.alpha_fast", rc.alpha_fast, float(rc.alpha_slow), 1.0)
    check_range("rc.max_inject", rc.max_inject, 0.0, 1.0)
    check_range("rc.global_frac", rc.global_frac, 0.0, 1.0)
    check_range("rc.local_std", rc.local_std, 0.0)
    check_range("rc.inlier_m", rc.inlier_m, 0.0, lo_open=True)
    check_range("rc.fit_rate", rc.fit_rate, 0.0, 1.0, lo_open=True)
    return rc


class MCLState(NamedTuple):
    """:class:`~floorjax.localize.particle_filter.PFState` plus the averages of the fit (scalars, float32)."""

    pf: pf.PFState
    w_slow: Float[Array, ""]
    w_fast: Float[Array, ""]
    fit_ema: Float[Array, ""]


class MCLInfo(NamedTuple):
    """Per-step output: the filter's :class:`PFInfo` plus ``fit`` (inlier fraction at the estimate, 0 when the
    step saw fewer than ``min_points`` points), ``seen`` (bool, it did), ``fit_ema``, ``injected`` (fraction of
    particles replaced this step) and ``localized`` (bool, the filter's own verdict)."""

    pf: pf.PFInfo
    fit: Float[Array, ""]
    seen: Bool[Array, ""]
    fit_ema: Float[Array, ""]
    injected: Float[Array, ""]
    localized: Bool[Array, ""]


def init(state: pf.PFState) -> MCLState:
    """Wrap a freshly initialised :class:`PFState` (averages start unset: the first seen step sets them)."""
    nan = jnp.float32(jnp.nan)
    return MCLState(state, nan, nan, jnp.float32(0.0))


def free_space_points(omap: OccupancyMap, max_points: int = 200_000, seed: int = 0) -> np.ndarray:
    """Host-side: ``(m, 2)`` float32 world centres of the map's free cells (evenly subsampled to at most
    ``max_points``; every cell centre when no cell is free), the support of global injection."""
    grid = np.asarray(omap.grid)
    iy, ix = np.nonzero(grid == FREE)
    if len(ix) == 0:
        iy, ix = np.nonzero(np.ones_like(grid, bool))
    if len(ix) > max_points:
        sel = np.random.default_rng(seed).choice(len(ix), max_points, replace=False)
        iy, ix = iy[sel], ix[sel]
    org = np.asarray(omap.origin, np.float64)[:2]
    return ((np.stack([ix, iy], -1) + 0.5) * float(omap.resolution) + org).astype(np.float32)


def fit_at(field: DistanceField, pose: Float[Array, "3"], edges: EdgePoints, inlier_m):
    """``(inlier fraction, number of valid points)`` of an observation seen from ``pose (3,)``: the share of
    valid edge points within ``inlier_m`` metres of a mapped wall (0 when there is no valid point)."""
    d = point_distances(field, pose, edges.xy)
    n = jnp.sum(edges.valid)
    inl = jnp.sum(edges.valid & (d < inlier_m))
    return inl / jnp.maximum(n, 1).astype(jnp.float32), n


def assess(spread, ess_frac, fit_ema, loc_spread_m, loc_ess_frac, loc_fit):
    """The self-assessment (broadcasting; jax or numpy arrays): localized when ``spread < loc_spread_m`` (metres),
    ``ess_frac >= loc_ess_frac`` (effective sample size over the particle count) and ``fit_ema >= loc_fit``.

    :func:`step` uses it; it never feeds back into the filter, so a run's verdict under other thresholds can be
    recomputed from its ``MCLInfo`` (the experiment chooses thresholds that way, leave-one-log-out)."""
    return (spread < loc_spread_m) & (ess_frac >= loc_ess_frac) & (fit_ema >= loc_fit)


def step(key: Key, state: MCLState, odom, edges: EdgePoints, field: DistanceField, cfg: pf.PFConfig,
         rc: RecoveryConfig, free_xy: Float[Array, "m 2"]):
    """One filter step with injection and self-assessment (module docstring).

    Args:
      key: PRNG key; state: :class:`MCLState`; odom: ``(3,)`` relative motion (NaN: unknown, see ``pf.predict``);
      edges: ``EdgePoints`` ``(e,)``; field: the map's distance field; cfg: :class:`PFConfig`;
      rc: :class:`RecoveryConfig`; free_xy: ``(m, 2)`` world points of free space (:func:`free_space_points`).

    Returns:
      ``(MCLState, MCLInfo)``.
    """
    k_pf, k_mask, k_kind, k_loc, k_glob, k_th = jax.random.split(key, 6)
    s, info = pf.step(k_pf, state.pf, odom, edges, field, cfg)
    p = s.poses.shape[0]
    fit, n = fit_at(field, info.estimate, edges, rc.inlier_m)
    seen = n.astype(jnp.float32) >= rc.min_points
    first = ~jnp.isfinite(state.w_slow)
    w_slow = jnp.where(first, fit, state.w_slow + rc.alpha_slow * (fit - state.w_slow))
    w_fast = jnp.where(first, fit, state.w_fast + rc.alpha_fast * (fit - state.w_fast))
    w_slow = jnp.where(seen, w_slow, state.w_slow)
    w_fast = jnp.where(seen, w_fast, state.w_fast)
    ratio = jnp.where(w_slow > 0, w_fast / jnp.where(w_slow > 0, w_slow, 1.0), 1.0)
    rate = jnp.where(seen & jnp.isfinite(ratio), jnp.clip(1.0 - ratio, 0.0, rc.max_inject), 0.0)

    # fresh particles: local (around the estimate, robot frame) or global (free space, any heading)
    local = Pose2(info.estimate).compose(Pose2(rc.local_std * jax.random.normal(k_loc, (p, 3), jnp.float32))).xyt
    gi = jax.random.randint(k_glob, (p,), 0, free_xy.shape[0])
    gxy = free_xy[gi] + (jax.random.uniform(k_th, (p, 2), jnp.float32) - 0.5) * field.resolution
    gth = jax.random.uniform(jax.random.fold_in(k_th, 1), (p, 1), jnp.float32, -jnp.pi, jnp.pi)
    glob = jnp.concatenate([gxy, gth], -1)
    fresh = jnp.where((jax.random.uniform(k_kind, (p,)) < rc.global_frac)[:, None], glob, local)
    mask = jax.random.uniform(k_mask, (p,)) < rate
    poses = jnp.where(mask[:, None], fresh, s.poses)
    poses = poses.at[:, 2].set(wrap_angle(poses[:, 2]))
    mean_lw = -jnp.log(jnp.float32(p))
    log_w = jnp.where(mask, mean_lw, s.log_w)
    log_w = log_w - jax.scipy.special.logsumexp(log_w)
    injected = jnp.mean(mask.astype(jnp.float32))

    fit_ema = state.fit_ema + rc.fit_rate * (jnp.where(seen, fit, 0.0) - state.fit_ema)
    localized = assess(info.spread, info.ess / p, fit_ema, rc.loc_spread_m, rc.loc_ess_frac, rc.loc_fit)
    new = MCLState(pf.PFState(poses.astype(jnp.float32), log_w.astype(jnp.float32)), w_slow, w_fast, fit_ema)
    return new, MCLInfo(info, jnp.where(seen, fit, 0.0), seen, fit_ema, injected, localized)


def run(key: Key, state: MCLState, odoms, edges: EdgePoints, field: DistanceField, cfg: pf.PFConfig,
        rc: RecoveryConfig, free_xy):
    """``lax.scan`` of :func:`step` over ``odoms (t, 3)`` / ``edges (t, e)``; returns ``(MCLState, MCLInfo (t,))``."""
    keys = jax.random.split(key, odoms.shape[0])

    def body(s, inp):
        k, u, xy, valid = inp
        return step(k, s, u, EdgePoints(xy, valid), field, cfg, rc, free_xy)

    return jax.lax.scan(body, state, (keys, odoms, edges.xy, edges.valid))
