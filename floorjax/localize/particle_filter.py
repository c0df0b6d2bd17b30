"""Vectorised particle filter for ground-edge localization (paper 002, section 3), from 300 to 100,000 particles.

State: ``p`` SE(2) particles ``(x, y, theta)`` (metres, radians, map frame) with normalised log-weights.
``step(key, state, odom, edges, field, cfg)``:

1. **predict** -- the odometry motion model of :mod:`floorjax.core.odometry` (Thrun et al., *Probabilistic
   Robotics*, ``sample_motion_model_odometry``, alphas read as *standard deviations*; the same model simulates
   the odometry of synthetic sequences and of the CARMEN benchmark), one draw per particle, plus fixed zero-mean
   Gaussian noise ``predict_noise = (sx, sy, stheta)`` in the robot frame (the paper's "adds zero mean Gaussian
   noise"). ``odom`` is the relative pose ``(dx, dy, dtheta)`` of the new robot pose in the previous robot frame.
2. **update** -- the cost of eq. 2, ``C_j = sum_i D(P_i^{pose_j})`` (L1 sum of the distance-field values of the
   edge points seen from particle ``j``), turned into a log-likelihood by ``cfg.weight``:

   * ``"inverse"``: ``w ~ 1 / (C + eps)`` (the paper);
   * ``"likelihood"``: ``w ~ exp(-C / (n sigma))`` (likelihood field on the mean distance, ``n`` valid points);
   * ``"robust"``: ``log w = gain / n * sum_i max(log(1 - eps_out) - d_i / sigma, log eps_out)``: a per-point
     mixture of a Laplace hit term and a constant outlier term, evaluated as a max-mixture (Olson & Agarwal,
     RSS 2012), i.e. the L1 cost of eq. 2 with each distance truncated at ``sigma * log((1 - eps_out) / eps_out)``,
     so points on people / unmapped objects cost at most ``-log eps_out`` each (no transcendental per point).

   Weights are accumulated and normalised in log space (``logsumexp``). An observation without valid points
   skips the update. If every weight is non-finite (collapse) the weights fall back to uniform (status flag).
3. **resample** -- systematic resampling (blackjax signature ``(key, weights, num_samples)``) under ``lax.cond``
   when the effective sample size ``1 / sum w^2`` drops below ``ess_frac * p``.

The estimate is the weighted mean (circular mean for theta) of the updated particles, with its covariance
(theta residuals wrapped) and the weighted RMS position spread. Costs are computed over particles in chunks of
``cfg.chunk`` (:func:`floorjax.core.chunks.chunked_map`), so memory is ``O(chunk * e)`` for the lookups plus
``O(p)`` for the state; the chunks are balanced (:func:`balanced_chunk`: 10,000 particles are two chunks of 5,000,
not two of 8,192 with 6,384 padding rows).

Speed (``experiments/bench_localize.py``, real-odometry csail steps, issue 12/14): the eq.-2 lookups dominate
(~75 % of a step before, ~60 % after the flat-index gathers of :func:`floorjax.localize.distance_field.lookup`).
With the robust weight the masked distances are materialised once behind an optimization barrier and read by
both sums (the cost and the truncated sum): XLA otherwise re-ran the bilinear arithmetic in each reduction and
materialised the four gathers; with the two row-pair gathers of the field (``DistanceField.pairs``) the
likelihoods cost 1.4x less CPU than before, values unchanged. A 100,000-particle step is then ~60 % lookups,
~25 % predict (threefry normals, ~1/3 of it, and the motion model's sin/cos), ~6 % estimate, ~2 % resampling.
``cfg.interpolation = "nearest"`` reads one cell per point instead of two pairs.

Issue 14 (the same draws and the same values bit for bit, hence the same resampling indices; checked against the
previous formulas in ``tests/test_particle_filter.py`` and ``tests/test_distance_field.py``):

* each gathered row pair is interpolated by one complex product (:func:`floorjax.localize.distance_field.lookup`),
  so XLA fuses the two gathers into the transform + bilinear loop instead of materialising each in a loop of its
  own (~15 % cheaper likelihoods);
* predict composes the motion draws onto the particles column by column
  (:meth:`floorjax.core.pose.Pose2.compose_columns`) instead of through a ``(p, 3)`` stack, which XLA:CPU compiled
  into a scalar loop over the ``3 p`` elements re-running the heading's cos / sin per element.

Measured and not applied: rebuilding the motion model's stacked draws column by column as well (vectorised loops
instead of the stack's scalar loop that re-runs the inverse-erf normals per column) cut a scanned 100,000-particle
step by a further ~12 %, but XLA:CPU contracts multiply-adds into FMAs according to what a fusion sees, and the
vectorised heading column came out one ulp off in ~0.7 % of the particles on some increments; that moves
resampling indices and then whole trajectories (the synthetic-room convergence test's paper filter ended 0.31 m off
instead of under 0.3 m), so it needs the motion model's own output restructured first
(:func:`floorjax.core.odometry.sample_motion`).

Status (:data:`STATUS`, :class:`floorjax.core.status.StatusFlags`): ``PFInfo.status`` ORs ``STATUS_NO_EDGES``,
``STATUS_BAD_ODOMETRY`` and ``STATUS_COLLAPSED``.

Nothing is jitted here: wrap ``step`` / ``run`` in ``jax.jit`` (``cfg`` is a pytree, its static fields set shapes
and branches).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, Key

from floorjax.core._checks import check_array, check_range
from floorjax.core.chunks import chunked_map
from floorjax.core.occupancy import FREE, OccupancyMap
from floorjax.core.odometry import sample_motion
from floorjax.core.pose import Pose2, sincos, wrap_angle
from floorjax.core.status import OK, StatusFlags
from floorjax.localize.distance_field import DistanceField, point_distances
from floorjax.localize.edges import EdgePoints

#: status bit flags of ``PFInfo.status``
STATUS = StatusFlags(
    "particle_filter",
    NO_EDGES="the observation had no valid point: update skipped",
    BAD_ODOMETRY="non-finite odometry: treated as zero motion (noise still applied)",
    COLLAPSED="every weight was non-finite: weights reset to uniform",
)
STATUS_OK = OK
STATUS_NO_EDGES = STATUS.NO_EDGES
STATUS_BAD_ODOMETRY = STATUS.BAD_ODOMETRY
STATUS_COLLAPSED = STATUS.COLLAPSED

WEIGHTS = ("inverse", "likelihood", "robust")


def _f32(v):
    return jnp.asarray(v, jnp.float32)


class PFConfig(eqx.Module):
    """Particle-filter configuration. Static fields recompile; the rest are traced leaves (sweepable).

    Static:
      weight: ``"inverse" | "likelihood" | "robust"`` (see the module docstring).
      chunk: particles per chunk of the cost computation (bounded memory); ``p <= chunk`` is one chunk.
      motion_noise: ``"book"`` (the motion model's noise terms as written) or ``"amcl"`` (backing up is not a
        half-turn, a turn in place is not scattered by an undefined direction of travel;
        :func:`floorjax.core.odometry.noise_angles`), both the Thrun model, or ``"frame"`` (the robot-frame
        model, ``(dx, dy, dtheta)`` perturbed with heading noise decoupled from the direction of travel,
        ``odometry.sample_motion(model="frame")``); ``carmen.filter_config`` picks one for real wheel odometry.
      interpolation: ``"bilinear"`` (the default, :func:`floorjax.localize.distance_field.lookup`) or
        ``"nearest"`` (one cell per point, :func:`floorjax.localize.distance_field.lookup_nearest`: about 3x
        cheaper lookups, distances off by at most one cell's change of the field, ``<= resolution * sqrt(2)``).
    Traced:
      alphas: ``(4,)`` odometry-model noise ``(a1, a2, a3, a4)``, standard-deviation coefficients
        (:mod:`floorjax.core.odometry`).
      predict_noise: ``(3,)`` fixed Gaussian noise ``(sx m, sy m, stheta rad)`` added every predict, robot frame.
      sigma: metres, scale of the likelihood / robust weights.
      outlier_prob: ``eps_out`` of the robust mixture, in (0, 1).
      gain: multiplier of the robust log-likelihood (the effective number of independent points).
      inverse_eps: metres, ``eps`` of the inverse weight ``1 / (C + eps)``.
      ess_frac: resample when ``ESS < ess_frac * p`` (1.0: nearly every update, as the paper).
    """

    weight: str = eqx.field(static=True, default="robust")
    chunk: int = eqx.field(static=True, default=8192)
    motion_noise: str = eqx.field(static=True, default="book")
    interpolation: str = eqx.field(static=True, default="bilinear")
    alphas: Float[Array, "4"] = eqx.field(converter=_f32, default=(0.05, 0.05, 0.05, 0.05))
    predict_noise: Float[Array, "3"] = eqx.field(converter=_f32, default=(0.03, 0.03, np.deg2rad(1.0)))
    sigma: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    outlier_prob: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    gain: Float[Array, ""] = eqx.field(converter=_f32, default=8.0)
    inverse_eps: Float[Array, ""] = eqx.field(converter=_f32, default=1e-3)
    ess_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)

    @classmethod
    def paper(cls, **kw) -> "PFConfig":
        """The paper's filter: ``1/cost`` weights, resampling every update, 0.1 m / 5 degree predict noise."""
        base = dict(weight="inverse", ess_frac=1.0, predict_noise=(0.1, 0.1, np.deg2rad(5.0)))
        return cls(**{**base, **kw})

    @classmethod
    def for_weight(cls, weight: str) -> "PFConfig":
        """The preset the CLI, the demo and the experiments use for each weight: ``"inverse"`` is the paper's
        filter (:meth:`paper`), ``"likelihood"`` and ``"robust"`` the defaults with that weight."""
        if weight == "inverse":
            return cls.paper()
        if weight not in WEIGHTS:
            raise ValueError(f"weight: expected one of {WEIGHTS}, got {weight!r}")
        return cls(weight=weight)


def validate(cfg: PFConfig) -> PFConfig:
    """Boundary checks of a concrete config (ValueError naming the field)."""
    if cfg.weight not in WEIGHTS:
        raise ValueError(f"cfg.weight: expected one of {WEIGHTS}, got {cfg.weight!r}")
    if cfg.motion_noise not in ("book", "amcl", "frame"):
        raise ValueError(f"cfg.motion_noise: expected 'book', 'amcl' or 'frame', got {cfg.motion_noise!r}")
    if cfg.interpolation not in ("bilinear", "nearest"):
        raise ValueError(f"cfg.interpolation: expected 'bilinear' or 'nearest', got {cfg.interpolation!r}")
    if not isinstance(cfg.chunk, int) or cfg.chunk < 1:
        raise ValueError(f"cfg.chunk: expected a positive int, got {cfg.chunk!r}")
    check_array("cfg.alphas", cfg.alphas, shape=(4,))
    check_array("cfg.predict_noise", cfg.predict_noise, shape=(3,))
    check_range("cfg.alphas", cfg.alphas, 0.0)
    check_range("cfg.predict_noise", cfg.predict_noise, 0.0)
    check_range("cfg.sigma", cfg.sigma, 0.0, lo_open=True)
    check_range("cfg.outlier_prob", cfg.outlier_prob, 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("cfg.gain", cfg.gain, 0.0, lo_open=True)
    check_range("cfg.inverse_eps", cfg.inverse_eps, 0.0, lo_open=True)
    check_range("cfg.ess_frac", cfg.ess_frac, 0.0, 1.0)
    return cfg


class PFState(NamedTuple):
    """Filter state (only what the next step needs).

    Fields:
      poses: ``(p, 3)`` float32 particles ``(x, y, theta)``, metres / radians, map frame, theta in [-pi, pi).
      log_w: ``(p,)`` float32 normalised log-weights (``logsumexp(log_w) == 0``).
    """

    poses: Float[Array, "p 3"]
    log_w: Float[Array, " p"]


class PFInfo(NamedTuple):
    """Per-step diagnostics (stacked over time by :func:`run`).

    Fields:
      estimate: ``(3,)`` weighted mean pose (circular mean for theta) after the update, before resampling.
      covariance: ``(3, 3)`` weighted covariance of ``(x, y, theta)`` (theta residuals wrapped).
      spread: weighted RMS distance (metres) of the particle positions from the estimate.
      ess: effective sample size after the update, ``1 / sum w^2`` in ``[1, p]``.
      resampled: bool, whether this step resampled.
      num_edges: int32 number of valid edge points used.
      best_cost: smallest eq.-2 cost over the particles (metres; 0 when no edge point).
      status: int32 bit flags of :data:`STATUS` (``STATUS_*``).
    """

    estimate: Float[Array, "3"]
    covariance: Float[Array, "3 3"]
    spread: Float[Array, ""]
    ess: Float[Array, ""]
    resampled: Bool[Array, ""]
    num_edges: Int[Array, ""]
    best_cost: Float[Array, ""]
    status: Int[Array, ""]


# ----------------------------------------------------------------------------------------------- initialisation
def _uniform_state(poses) -> PFState:
    p = poses.shape[0]
    poses = poses.at[:, 2].set(wrap_angle(poses[:, 2]))
    return PFState(poses.astype(jnp.float32), jnp.full((p,), -jnp.log(p), jnp.float32))


def init_uniform(key: Key, num_particles: int, center, half_size, half_angle) -> PFState:
    """Particles uniform in the world-axis-aligned box ``center[:2] +- half_size`` and ``center[2] +- half_angle``.

    Args:
      key: PRNG key.
      num_particles: ``p`` (static).
      center: ``(3,)`` pose ``(x, y, theta)``.
      half_size: ``(2,)`` or scalar metres (the paper's 4 x 4 m square is ``half_size = 2``).
      half_angle: radians (the paper's +-10 degrees is ``deg2rad(10)``).
    """
    _check_count(num_particles)
    center = _f32(center)
    check_array("center", center, shape=(3,))
    hs = jnp.broadcast_to(_f32(half_size), (2,))
    lo = jnp.concatenate([center[:2] - hs, center[2:] - half_angle])
    hi = jnp.concatenate([center[:2] + hs, center[2:] + half_angle])
    return _uniform_state(jax.random.uniform(key, (num_particles, 3), jnp.float32, lo, hi))


def init_gaussian(key: Key, num_particles: int, mean, std) -> PFState:
    """Particles ``mean + std * N(0, I)``; ``mean (3,)`` pose, ``std (3,)`` (metres, metres, radians)."""
    _check_count(num_particles)
    mean = _f32(mean)
    check_array("mean", mean, shape=(3,))
    std = jnp.broadcast_to(_f32(std), (3,))
    return _uniform_state(mean + std * jax.random.normal(key, (num_particles, 3), jnp.float32))


def init_global(key: Key, num_particles: int, omap: OccupancyMap) -> PFState:
    """Particles uniform over the map's free cells (every cell if none is free), theta uniform in [-pi, pi)."""
    _check_count(num_particles)
    k_cell, k_jit, k_th = jax.random.split(key, 3)
    h, w = omap.grid.shape
    free = (omap.grid == FREE).reshape(-1)
    free = jnp.where(jnp.any(free), free, jnp.ones_like(free))
    cell = jax.random.choice(k_cell, h * w, (num_particles,), p=free / jnp.sum(free))
    ixy = jnp.stack([cell % w, cell // w], -1).astype(jnp.float32)
    xy = (ixy + jax.random.uniform(k_jit, (num_particles, 2))) * omap.resolution + omap.origin[:2]
    th = jax.random.uniform(k_th, (num_particles, 1), minval=-jnp.pi, maxval=jnp.pi)
    return _uniform_state(jnp.concatenate([xy, th], -1))


def _check_count(num_particles):
    if not isinstance(num_particles, (int, np.integer)) or num_particles < 1:
        raise ValueError(f"num_particles: expected a positive int, got {num_particles!r}")


# ------------------------------------------------------------------------------------------------------ predict
def predict(key: Key, poses: Float[Array, "p 3"], odom: Float[Array, "3"], cfg: PFConfig):
    """Move every particle by a draw of the odometry motion model (:func:`floorjax.core.odometry.sample_motion`
    with ``cfg.alphas``) plus ``cfg.predict_noise * N(0, I)`` in the robot frame, composed onto its pose.

    Args:
      key: PRNG key; poses: ``(p, 3)`` particles (map frame); odom: ``(3,)`` ``(dx, dy, dtheta)`` in the previous
        robot frame.

    Returns ``(poses (p, 3), odom_ok)``; non-finite ``odom`` is replaced by zero motion (``odom_ok`` False)."""
    odom_ok = jnp.all(jnp.isfinite(odom))
    odom = jnp.where(odom_ok, odom, 0.0)
    k_model, k_fixed = jax.random.split(key)
    p = poses.shape[0]
    local = sample_motion(k_model, odom, cfg.alphas, (p,), amcl=cfg.motion_noise == "amcl",
                          model="frame" if cfg.motion_noise == "frame" else "thrun")
    local = local + cfg.predict_noise * jax.random.normal(k_fixed, (p, 3), jnp.float32)
    return Pose2(poses).compose_columns(local[:, 0], local[:, 1], local[:, 2]), odom_ok


# ------------------------------------------------------------------------------------------------------- update
def _loglik_from_distances(d, valid, cfg: PFConfig):
    """``(..., e)`` distances -> ``(loglik, cost)`` per pose.

    The robust weight reads the distances twice (the cost and the truncated sum): an optimization barrier makes
    XLA materialise the masked distances once (one fused transform + gather + bilinear loop) instead of
    re-running the bilinear arithmetic in both reductions and materialising the four gathers (same values,
    about 20 % cheaper likelihoods on XLA:CPU, ``experiments/bench_localize.py``)."""
    n = jnp.maximum(jnp.sum(valid), 1).astype(jnp.float32)
    d = jnp.where(valid, d, 0.0)
    if cfg.weight == "robust":
        d = jax.lax.optimization_barrier(d)
    cost = jnp.sum(d, axis=-1)
    if cfg.weight == "inverse":
        ll = -jnp.log(cost + cfg.inverse_eps)
    elif cfg.weight == "likelihood":
        ll = -cost / (n * cfg.sigma)
    else:  # robust
        eps = cfg.outlier_prob
        clip = cfg.sigma * (jnp.log1p(-eps) - jnp.log(eps))  # metres; max-mixture of hit and outlier terms
        # masked points hold d = 0 and add min(0, clip) (0 unless outlier_prob >= 0.5): taken back out here, so
        # the reduction reads the materialised d alone
        n_masked = (valid.shape[-1] - jnp.sum(valid)).astype(jnp.float32)
        hits = jnp.sum(jnp.minimum(d, clip), axis=-1) - n_masked * jnp.minimum(clip, 0.0)
        ll = -cfg.gain / (n * cfg.sigma) * hits
    return ll, cost


def log_likelihood(field: DistanceField, poses: Float[Array, "p 3"], edges: EdgePoints, cfg: PFConfig):
    """``(loglik (p,), cost (p,))`` of every particle for one observation (eq. 2 cost, metres).

    Chunked over particles (:func:`floorjax.core.chunks.chunked_map`) when ``p > cfg.chunk`` (memory
    ``O(chunk * e)``)."""
    def batch(pose):
        d = point_distances(field, pose, edges.xy, interpolation=cfg.interpolation)
        return _loglik_from_distances(d, edges.valid, cfg)

    return chunked_map(batch, poses, balanced_chunk(poses.shape[0], cfg.chunk))


def balanced_chunk(num: int, chunk: int) -> int:
    """The chunk size that splits ``num`` items into ``ceil(num / chunk)`` nearly equal chunks (``<= chunk``, so
    the memory bound holds): ``chunked_map`` pads to a multiple of the chunk, and 10,000 particles in chunks of
    8,192 would score 16,384 (64 % padding); balanced chunks of 5,000 pad nothing. Per-particle results are
    unchanged (every particle is scored independently)."""
    n_chunks = -(-num // chunk)
    return -(-num // n_chunks)


def effective_sample_size(log_w: Float[Array, " p"]) -> Float[Array, ""]:
    """``1 / sum w^2`` of normalised log-weights."""
    return jnp.exp(-jax.scipy.special.logsumexp(2.0 * log_w))


def systematic_resampling(key: Key, weights: Float[Array, " p"], num_samples: int) -> Int[Array, " n"]:
    """Systematic resampling (blackjax signature): ``num_samples`` ancestor indices in ``[0, p)``.

    ``weights`` need not be normalised (non-negative, positive sum). One uniform offset, ``n`` evenly spaced
    points ``(u + k) / n`` against the weights' cumulative sum (as ``searchsorted(cdf, (u + k) / n, "right")``);
    indices are sorted."""
    p = weights.shape[0]
    cdf = jnp.cumsum(weights)
    cdf = cdf / cdf[-1]
    u0 = jax.random.uniform(key, (), jnp.float32)
    # sample k takes the first i with cdf_i > (u0 + k) / n, i.e. #{i : N_i <= k} with N_i = ceil(n cdf_i - u0):
    # a histogram of N_i (scatter-add) and its cumulative sum, O(p + n) instead of a search per sample
    first_after = jnp.clip(jnp.ceil(cdf * num_samples - u0), 0, num_samples).astype(jnp.int32)
    hist = jnp.zeros(num_samples + 1, jnp.int32).at[first_after].add(1)
    idx = jnp.cumsum(hist)[:num_samples]
    return jnp.clip(idx, 0, p - 1).astype(jnp.int32)


def estimate(state: PFState):
    """``(mean (3,), covariance (3, 3), spread ())`` of the weighted particles (circular mean for theta)."""
    w = jnp.exp(state.log_w)
    w = w / jnp.sum(w)
    xy = jnp.sum(w[:, None] * state.poses[:, :2], axis=0)
    sin, cos = sincos(state.poses[:, 2])
    th = jnp.arctan2(jnp.sum(w * sin), jnp.sum(w * cos))
    mean = jnp.concatenate([xy, th[None]])
    r = state.poses - mean
    r = r.at[:, 2].set(wrap_angle(r[:, 2]))
    cov = (w[:, None] * r).T @ r
    spread = jnp.sqrt(jnp.maximum(cov[0, 0] + cov[1, 1], 0.0))
    return mean, cov, spread


def update(field: DistanceField, poses: Float[Array, "p 3"], log_w: Float[Array, " p"], edges: EdgePoints, cfg: PFConfig):
    """Weight update in log space. Returns ``(log_w (p,), best_cost, status)``."""
    ll, cost = log_likelihood(field, poses, edges, cfg)
    has_edges = jnp.any(edges.valid)
    ll = jnp.where(jnp.isfinite(ll), ll, -jnp.inf)
    un = log_w + jnp.where(has_edges, ll, 0.0)
    lse = jax.scipy.special.logsumexp(un)
    collapsed = ~jnp.isfinite(lse)
    p = poses.shape[0]
    new = jnp.where(collapsed, -jnp.log(jnp.float32(p)), un - jnp.where(collapsed, 0.0, lse))
    best = jnp.where(has_edges, jnp.min(cost), 0.0)
    status = jnp.where(has_edges, 0, STATUS_NO_EDGES) | jnp.where(collapsed, STATUS_COLLAPSED, 0)
    return new.astype(jnp.float32), best, status.astype(jnp.int32)


def _maybe_resample(key, state: PFState, ess, cfg: PFConfig):
    p = state.poses.shape[0]
    do = ess < cfg.ess_frac * p

    def res(s):
        idx = systematic_resampling(key, jnp.exp(s.log_w), p)
        return PFState(s.poses[idx], jnp.full((p,), -jnp.log(jnp.float32(p)), jnp.float32))

    return jax.lax.cond(do, res, lambda s: s, state), do


# ------------------------------------------------------------------------------------------------ step and run
def step(key: Key, state: PFState, odom: Float[Array, "3"], edges: EdgePoints, field: DistanceField, cfg: PFConfig):
    """One filter step: predict with ``odom``, update with ``edges`` (skipped when empty), resample if ESS drops.

    Args:
      key: PRNG key (split here into predict / resample keys).
      state: :class:`PFState` with ``p`` particles.
      odom: ``(3,)`` relative motion ``(dx, dy, dtheta)`` in the previous robot frame (zeros for none).
      edges: :class:`EdgePoints` with ``xy (e, 2)``, ``valid (e,)`` in the robot frame.
      field: the map's :class:`DistanceField`.
      cfg: :class:`PFConfig`.

    Returns:
      ``(PFState, PFInfo)``.
    """
    _check_step_shapes(state, odom, edges)
    k_pred, k_res = jax.random.split(key)
    poses, odom_ok = predict(k_pred, state.poses, odom, cfg)
    log_w, best, status = update(field, poses, state.log_w, edges, cfg)
    updated = PFState(poses, log_w)
    mean, cov, spread = estimate(updated)
    ess = effective_sample_size(log_w)
    new_state, did = _maybe_resample(k_res, updated, ess, cfg)
    status = status | jnp.where(odom_ok, 0, STATUS_BAD_ODOMETRY).astype(jnp.int32)
    info = PFInfo(mean, cov, spread, ess, did, jnp.sum(edges.valid).astype(jnp.int32), best, status)
    return new_state, info


def run(
    key: Key,
    state: PFState,
    odoms: Float[Array, "t 3"],
    edges: EdgePoints,
    field: DistanceField,
    cfg: PFConfig,
    *,
    transform: Callable[[PFState, PFInfo], object] | None = None,
):
    """``lax.scan`` of :func:`step` over ``t`` steps with keys pre-split from ``key``.

    Args:
      odoms: ``(t, 3)`` relative motions (``odoms[k]`` is applied before observation ``k``).
      edges: :class:`EdgePoints` with ``xy (t, e, 2)``, ``valid (t, e)``.
      transform: optional ``(state, info) -> pytree`` stored per step instead of ``info`` (to thin the history).

    Returns:
      ``(final PFState, stacked PFInfo or transform outputs)``.
    """
    check_array("odoms", odoms, ndim=2)
    if odoms.shape[1] != 3:
        raise ValueError(f"odoms: expected shape (t, 3), got {tuple(odoms.shape)}")
    if edges.xy.ndim != 3 or edges.xy.shape[0] != odoms.shape[0]:
        raise ValueError(f"edges.xy: expected shape ({odoms.shape[0]}, e, 2), got {tuple(edges.xy.shape)}")
    keys = jax.random.split(key, odoms.shape[0])

    def body(s, inp):
        k, u, xy, valid = inp
        s2, info = step(k, s, u, EdgePoints(xy, valid), field, cfg)
        return s2, (info if transform is None else transform(s2, info))

    return jax.lax.scan(body, state, (keys, odoms, edges.xy, edges.valid))


def _check_step_shapes(state: PFState, odom, edges: EdgePoints):
    check_array("state.poses", state.poses, ndim=2)
    if state.poses.shape[1] != 3:
        raise ValueError(f"state.poses: expected shape (p, 3), got {tuple(state.poses.shape)}")
    check_array("state.log_w", state.log_w, shape=(state.poses.shape[0],))
    check_array("odom", odom, shape=(3,))
    check_array("edges.xy", edges.xy, ndim=2)
    if edges.xy.shape[1] != 2:
        raise ValueError(f"edges.xy: expected shape (e, 2), got {tuple(edges.xy.shape)}")
    check_array("edges.valid", edges.valid, shape=(edges.xy.shape[0],))
