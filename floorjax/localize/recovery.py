"""Recovery and self-assessment around the particle filter (:mod:`floorjax.localize.particle_filter`).

:func:`step` runs one filter step (:func:`filter_step`: the steps of :func:`floorjax.localize.particle_filter.step`,
with a **reversal hypothesis** in the predict) and then

0. **reversal hypothesis** (the Freiburg robot logs backing up as forward motion: on freiburg-079's corrected poses,
   132 of its 249 backward increments are logged with the translation's sign flipped and the rotation right, the
   residual after flipping the same as on forward steps, 0.028 m / 0.012 rad median; issue 12's report): a share
   ``reverse_frac`` of the particles, drawn afresh every step, moves by the reversed translation with the same
   rotation, ``(-dx, -dy, dtheta)``; the measurement update keeps the branch that fits. Exactly: a flipped
   particle ``x`` is predicted as ``(x (+) H) (+) u~ (+) H^-1`` with ``H`` the half turn and ``u~`` the usual
   noisy motion, i.e. ``x (+) (-u~x, -u~y, u~theta)`` (the translation noise is symmetric, so this is the motion
   model around the reversed increment). The branch is kept only on evidence: after the update, the Bayes factor of
   the reversed branch against the forward one, ``(M_r / m_r) / (M_f / m_f)`` with ``m`` / ``M`` the branches'
   weight before / after the update, must reach ``reverse_min_bf``, else the reversed particles are dropped
   (weight 0) and the step is the plain filter's. Without that gate the reversed branch survives wherever the
   observation cannot tell the directions apart (a corridor) and splits the filter (issue 12: csail, aces and
   infinite-corridor lost). Two more priors restrict it: only on steps that see at least ``min_points`` edge points
   (few points fit somewhere by chance) and whose logged translation is at most ``reverse_max_trans`` metres
   (backing up is slow: on infinite-corridor the filter jumped 4 m back along a corridor on a 2 m step);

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
   becomes unsure instead of inventing a pose);
4. **a cue beyond local fit: geometric constraint** (:func:`constraint_at`): a fit says the seen points lie on
   walls, not that they pin the pose down -- points on one straight wall (a corridor side, a long wall ahead)
   fit equally well anywhere along it, which is how a filter drifts along a corridor or onto an aliased pose
   while claiming a good fit. ``constraint`` is the smallest eigenvalue of ``sum_i g_i g_i^T`` over the inlier
   points, ``g_i`` the map-frame gradient of the distance field at point ``i`` (a wall's unit normal): the number
   of points that constrain the worst-constrained direction of translation (0 for one straight wall, ``n / 2``
   for walls all round). ``constraint_ema`` averages it like ``fit_ema`` (decaying on unseen steps) and the
   verdict also asks ``constraint_ema >= loc_constraint`` (0: off);
5. **odometry scale** (issue 12, csail): wheel odometry has a systematic translation scale error (measured against
   the corrected poses of the even-odd localization sequences, odometry / true distance: csail 0.975, intel 1.015,
   freiburg-079 0.968, fhw 0.987, aces 1.001, infinite-corridor 0.997). Where the observation cannot constrain the
   along-track position (a corridor seen through the camera's 3.5 m window) a filter whose motion model is centred
   on the logged translation falls behind (or ahead) by that error every step: csail's 0.16 m ATE was such lags,
   up to 0.84 m along track with a perfect cross-track fit, while its median error (0.065 m) equals intel's. Each
   particle therefore carries its own translation scale ``s`` (:attr:`MCLState.scale`, ``(p,)``): its predicted
   displacement is ``s`` times the motion model's (:func:`filter_step`), ``s`` starts at ``1 + scale_std * N(0, 1)``
   (:func:`init` with a key), does a random walk ``scale_walk * N(0, 1)`` per step (clipped to
   ``[1 - SCALE_LIMIT, 1 + SCALE_LIMIT]``) and is resampled with its particle, so the filter learns the scale
   wherever walls pin the pose down and carries it through the corridors. ``MCLInfo.odom_scale`` is its weighted
   mean. Switched on by the static ``RecoveryConfig.odom_scale`` (off by default: the step is then exactly the
   plain one). Measured (issue 12's report): no lower tracking error on csail or intel -- their along-track errors
   are per-step odometry noise (0.2 m on a 2 m step, both signs) in stretches the observation cannot constrain,
   not a steady scale;
6. **a heavy-tailed motion model** (issue 12, csail): csail's wheel odometry errs by 0.2 m along track and 5-13
   degrees on many 2 m steps (its ODOM lines come only every 0.15-0.2 m), 2-3 standard deviations of the motion
   model fitted on the pooled logs; the cloud then lies behind the truth, the next observation finds nothing
   there and the estimate lags 0.3-0.8 m until injection catches up. A share ``wide_frac`` of the particles,
   drawn afresh every step, is predicted with the alphas times ``wide_mult`` (a two-component mixture motion model,
   the usual remedy for odometry outliers), so the proposal covers the large errors and the measurement picks
   them. Switched on by the static ``RecoveryConfig.wide_motion`` (off by default). Measured (issue 12's report,
   ``results/localize_carmen_wide.json``, tracking, 3 seeds, leave-one-log-out alphas): the leave-one-log-out
   choice between off and ``wide_frac 0.1`` keeps it off for five of six logs and picks it for aces, where it is
   worse (0.56 m against 0.19 m); it fattens the cloud on blind steps and lets aliased poses in;
7. **the dead-reckoning anchor** (issue 12, infinite-corridor): a filter that goes wrong on a turn (after a 61 degree
   turn the cloud fitted a 45-degree-wrong pose at fit 0.87 and never came back) has no particle near the right
   answer, and injection around its own estimate (item 2) searches the wrong place. The filter therefore keeps an
   **anchor**: the last pose it trusted, dead-reckoned with the logged odometry since. A step's estimate is trusted
   once it is *confirmed*, i.e. that step and the next are both declared localized (item 3; a single localized step
   right after a turn is not enough: that was the 45-degree-wrong pose); the anchor is then the confirmed estimate
   composed with the next step's odometry, and on every other step the old anchor composed with the step's odometry
   (unknown motion: no move, ``anchor_gap_m`` metres counted); it expires after ``anchor_max_m`` metres (an old
   anchor is wider than a local search and lands on aliases). A share ``anchor_frac`` of the non-global injected
   particles is drawn around the anchor (robot frame) with standard deviations ``anchor_std + anchor_growth * d``,
   ``d`` the metres travelled since the anchor was set (heading capped at pi), so a filter that went wrong gets
   particles at the odometry's answer, spread as wide as dead reckoning has drifted. It only acts when injection
   fires (the fit dropped, item 2) and while an anchor is set (never before the first confirmed pose: box and global
   starts search as before). ``MCLInfo.anchor_injected`` is the fraction of the particles injected around it each
   step, ``MCLInfo.anchor_dist`` its distance. ``anchor_frac`` 0 (off) leaves the step the same program's values as
   without it. Default 0.5 (chosen leave-one-log-out on dev seeds, ``RecoveryConfig``); measured in issue 12's report
   (``results/localize_carmen.json``; the ablation ``--anchor-frac 0`` is the previous default).
8. **odometry-noise adaptation** (issue 12, infinite-corridor / csail): the motion model's alphas are fitted once
   on pooled logs, but robots differ by 10-20x in odometry error (heading error per step, against the corrected
   poses of the even-odd sequences: csail 9.4 degrees, intel 4.5, infinite-corridor a few tenths), and the pooled
   fit is far too wide for a good robot: on infinite-corridor the filter's heading noise is about 25x the logged
   odometry's real error, so the cloud fans out along every blind corridor stretch and picks aliased poses. The
   filter therefore measures its own odometry's error online: on every *confirmed* step (this one and the
   previous declared localized, item 3 -- never the truth) the residual of its estimate's increment against the
   odometry, divided by the fitted model's standard deviations, is averaged (``noise_ema``: rotation parts and
   translation part, rate ``adapt_rate``, each residual clipped at ``adapt_clip`` standard deviations), and the
   next steps predict with the rotation alphas ``(a1, a2)`` and the translation alphas ``(a3, a4)`` times
   ``sqrt(noise_ema)`` (clipped to ``[adapt_min, adapt_max]``; :func:`noise_factor`). Before the first confirmed
   step the factors are 1 (the fitted model). The residual is the *estimate's* (never the truth's), so it also
   carries the estimate's own error; on the confirmed steps of seed-0 runs its heading scale was close to the one
   the truth gives (RMS of the normalised heading residual, estimate vs truth: intel 0.58 vs 0.59, csail 0.73 vs
   0.92, aces 0.28 vs 0.22, infinite-corridor 0.07 vs 0.04; issue 12's report). Switched on by the static
   ``RecoveryConfig.adapt_noise`` (default on: chosen leave-one-log-out against off on dev seeds 3-5, tracking ATE
   median off -> on: intel 0.098 -> 0.100, csail 0.163 -> 0.163, aces 0.215 -> 0.098, freiburg-079 0.057 ->
   0.062, infinite-corridor 0.155 -> 0.087, none lost, fhw lost either way; every held-out log chose on);
   ``MCLInfo.noise_factor`` is the ``(rotation, translation)`` multiplier each step predicted with.

Vectorised over particles (no Python loop), pure, PRNG keys from the caller; ``run`` is a ``lax.scan``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Key

from floorjax.core import odometry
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
    ``min_points`` (edge points for a step to count as seen), ``fit_rate``, ``reverse_frac`` (share of the
    particles moved by the reversed translation each step; 0 disables the reversal hypothesis), ``reverse_min_bf``
    (the Bayes factor the reversed branch needs to be kept), ``reverse_max_trans`` (metres: no reversal on faster
    steps), ``loc_spread_m`` (metres), ``loc_ess_frac``, ``loc_fit``, ``loc_constraint`` (points,
    :func:`constraint_at`; 0: not used), ``scale_std`` / ``scale_walk`` (the odometry translation scale's initial
    spread and per-step random walk, module docstring item 5; used when the static ``odom_scale`` is True),
    ``wide_frac`` / ``wide_mult`` (share of the particles predicted with ``wide_mult`` times the alphas, item 6;
    used when the static ``wide_motion`` is True), ``anchor_frac`` (share of the injected particles drawn around
    the dead-reckoning anchor, item 7; 0: none), ``anchor_std (3,)`` (metres, metres, radians) and
    ``anchor_growth (3,)`` (the same per metre travelled since the anchor), ``anchor_gap_m`` (metres counted for a
    step of unknown motion), ``anchor_max_m`` (metres: the anchor expires beyond). With both switches off and
    ``anchor_frac`` 0 the step is the same program as without these options.
    """

    odom_scale: bool = eqx.field(static=True, default=False)
    wide_motion: bool = eqx.field(static=True, default=False)
    # on by default (module docstring, item 8): chosen leave-one-log-out against off on dev seeds 3-5 (not the
    # headline seeds 0-2), fewest lost runs then the geometric-mean tracking ATE over the other logs (fhw excluded);
    # every held-out log chose it (issue 12's report). That choice was made with the Thrun motion model; after the
    # robot-frame model became the default it was re-chosen for that model on the same dev seeds and rule (lost runs,
    # then box starts converged, then geometric-mean ATE): every held-out log chose on again (box 86-90 vs 83-90 of
    # 96 per fold, geometric-mean ATE 0.084-0.111 vs 0.118-0.161 m)
    adapt_noise: bool = eqx.field(static=True, default=True)

    alpha_slow: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    alpha_fast: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)
    max_inject: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    global_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    local_std: Float[Array, "3"] = eqx.field(converter=_f32, default=(0.5, 0.5, 0.3))
    inlier_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    min_points: Float[Array, ""] = eqx.field(converter=_f32, default=8.0)
    fit_rate: Float[Array, ""] = eqx.field(converter=_f32, default=0.3)
    # a prior, fixed before measuring (not fitted on any log): a robot may log reversals as forward motion, and the
    # hypothesis costs at most this share of the particles per step (issue 12: ablation 0 vs 0.05 on every log,
    # results/localize_carmen_no_reversal.json)
    reverse_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    # a prior too: Jeffreys' "strong evidence" (Bayes factor 10) before the reversed branch is kept
    reverse_min_bf: Float[Array, ""] = eqx.field(converter=_f32, default=10.0)
    # metres per step of the localization sequence (the even-odd split composes two scans): slow motion only
    reverse_max_trans: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)
    # self-assessment thresholds: the choose_thresholds rule (experiments/localize_carmen.py: the largest mean
    # declared-localized fraction with false confidence <= 0.01 on every tracking run and <= 0.05 on the pooled
    # kidnapped runs) applied to all six CARMEN logs with real odometry, 3 seeds each, reversal hypothesis on
    # (results/localize_carmen.json self_assessment.all_logs; in-sample for all six: the experiment's headline
    # uses the leave-one-log-out choice instead). The constraint cue (loc_constraint) was offered to the rule and
    # not chosen (0: off). With the anchor on (issue 12, later run) the same rule on all six picks spread 0.15; kept
    # at 0.2: the anchor confirms poses with these thresholds and results/localize_carmen.json was run with 0.2
    loc_spread_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.2)
    loc_ess_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    loc_fit: Float[Array, ""] = eqx.field(converter=_f32, default=0.8)
    loc_constraint: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    # priors of the scale (module docstring, item 5; only with odom_scale): wheel-odometry scale errors of a few
    # per cent (3 % at the start) that change slowly (0.2 % per step); not tuned on any log
    scale_std: Float[Array, ""] = eqx.field(converter=_f32, default=0.03)
    scale_walk: Float[Array, ""] = eqx.field(converter=_f32, default=0.002)
    # the prior of the wide model (module docstring, item 6; only with wide_motion): a tenth of the particles
    # from a motion model three times as wide (experiments/localize_carmen.py --wide-frac 0.1)
    wide_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    wide_mult: Float[Array, ""] = eqx.field(converter=_f32, default=3.0)
    # the dead-reckoning anchor (module docstring, item 7): priors fixed before measuring, not tuned on any log --
    # half the injected particles around the anchor, its spread the local injection's plus 10 % of the distance
    # travelled in position and 0.05 rad per metre in heading (a few times the fitted odometry noise: the anchor
    # must cover the drift, not track it), a gap (unknown motion) counted as 1 m. On by default: chosen
    # leave-one-log-out against 0 (off) on dev seeds 3-9 (not the headline seeds 0-2), fewest lost runs then the
    # geometric-mean tracking ATE over the other logs (fhw excluded); every held-out log chose 0.5 (issue 12's report)
    anchor_frac: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)
    anchor_std: Float[Array, "3"] = eqx.field(converter=_f32, default=(0.5, 0.5, 0.3))  # noqa: UP037 (jaxtyping)
    anchor_growth: Float[Array, "3"] = eqx.field(converter=_f32, default=(0.1, 0.1, 0.05))  # noqa: UP037 (jaxtyping)
    anchor_gap_m: Float[Array, ""] = eqx.field(converter=_f32, default=1.0)
    # the anchor expires after this many metres (set after a dev-seed run on aces, seed 8, not the headline seeds:
    # a 66 m old anchor spread its particles 7 m wide and pulled the filter 8 m off; beyond ~10 m the dead
    # reckoning's spread, 1.5 m, is no better than a local search)
    anchor_max_m: Float[Array, ""] = eqx.field(converter=_f32, default=10.0)
    # the odometry-noise adaptation (module docstring, item 8; only with adapt_noise): priors fixed before measuring
    # -- a memory of about 20 confirmed steps, the model between a tenth of and three times the fitted one, each
    # step's normalised residual clipped at 3 standard deviations (slips and reversals are recovery's business)
    adapt_rate: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    adapt_min: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    adapt_max: Float[Array, ""] = eqx.field(converter=_f32, default=3.0)
    adapt_clip: Float[Array, ""] = eqx.field(converter=_f32, default=3.0)


#: the odometry translation scale stays within ``1 +- SCALE_LIMIT`` (module docstring, item 5)
SCALE_LIMIT = 0.25
#: metres: the shortest step whose residual the noise adaptation reads (item 8; ``fit_odometry_alphas``' min_trans)
ADAPT_MIN_TRANS_M = 0.05


def validate(rc: RecoveryConfig) -> RecoveryConfig:
    """Boundary checks of a concrete config (ValueError naming the field)."""
    check_range("rc.alpha_slow", rc.alpha_slow, 0.0, 1.0, lo_open=True)
    check_range("rc.alpha_fast", rc.alpha_fast, float(rc.alpha_slow), 1.0)
    check_range("rc.max_inject", rc.max_inject, 0.0, 1.0)
    check_range("rc.global_frac", rc.global_frac, 0.0, 1.0)
    check_range("rc.local_std", rc.local_std, 0.0)
    check_range("rc.inlier_m", rc.inlier_m, 0.0, lo_open=True)
    check_range("rc.fit_rate", rc.fit_rate, 0.0, 1.0, lo_open=True)
    check_range("rc.reverse_frac", rc.reverse_frac, 0.0, 1.0)
    check_range("rc.reverse_min_bf", rc.reverse_min_bf, 0.0)
    check_range("rc.reverse_max_trans", rc.reverse_max_trans, 0.0)
    check_range("rc.scale_std", rc.scale_std, 0.0, 0.2)
    check_range("rc.scale_walk", rc.scale_walk, 0.0, 0.05)
    check_range("rc.wide_frac", rc.wide_frac, 0.0, 1.0)
    check_range("rc.wide_mult", rc.wide_mult, 1.0)
    check_range("rc.anchor_frac", rc.anchor_frac, 0.0, 1.0)
    check_range("rc.anchor_std", rc.anchor_std, 0.0)
    check_range("rc.anchor_growth", rc.anchor_growth, 0.0)
    check_range("rc.anchor_gap_m", rc.anchor_gap_m, 0.0)
    check_range("rc.anchor_max_m", rc.anchor_max_m, 0.0)
    check_range("rc.adapt_rate", rc.adapt_rate, 0.0, 1.0)
    check_range("rc.adapt_min", rc.adapt_min, 0.0, lo_open=True)
    check_range("rc.adapt_max", rc.adapt_max, float(rc.adapt_min))
    check_range("rc.adapt_clip", rc.adapt_clip, 0.0, lo_open=True)
    return rc


_NAN3 = np.full(3, np.nan, np.float32)


class MCLState(NamedTuple):
    """:class:`~floorjax.localize.particle_filter.PFState` plus the averages of the fit and of the geometric
    constraint (scalars, float32), each particle's odometry translation scale ``scale (p,)`` (module docstring,
    item 5; None: no scale, the plain motion model) and the dead-reckoning anchor (item 7): ``anchor (3,)`` (map
    frame; NaN: unset), ``anchor_dist`` (metres travelled since it was set) and ``prev_est (3,)`` (the previous
    step's estimate when that step was declared localized, else NaN)."""

    pf: pf.PFState
    w_slow: Float[Array, ""]
    w_fast: Float[Array, ""]
    fit_ema: Float[Array, ""]
    constraint_ema: Float[Array, ""] = np.float32(0.0)
    scale: Float[Array, " p"] | None = None
    anchor: Float[Array, "3"] = _NAN3  # noqa: UP037 (jaxtyping)
    anchor_dist: Float[Array, ""] = np.float32(0.0)
    prev_est: Float[Array, "3"] = _NAN3  # noqa: UP037 (jaxtyping)
    noise_ema: Float[Array, "2"] = np.ones(2, np.float32)  # noqa: UP037 (jaxtyping)


class MCLInfo(NamedTuple):
    """Per-step output: the filter's :class:`PFInfo` plus ``fit`` (inlier fraction at the estimate, 0 when the
    step saw fewer than ``min_points`` points), ``seen`` (bool, it did), ``fit_ema``, ``injected`` (fraction of
    particles replaced this step), ``localized`` (bool, the filter's own verdict), ``constraint`` (points,
    :func:`constraint_at`, 0 when unseen), ``constraint_ema``, ``reversed_kept`` (bool: the reversal
    hypothesis won this step, module docstring item 0), ``odom_scale`` (the particles' weighted mean odometry
    translation scale after the step, item 5; 1 without scale), ``anchor_injected`` (fraction of the particles
    injected around the dead-reckoning anchor this step, item 7), ``anchor_dist`` (metres travelled since the
    anchor was set; NaN while unset) and ``noise_factor (2,)`` (the multipliers of the rotation and translation
    alphas the step predicted with, item 8; ones without ``adapt_noise``)."""

    pf: pf.PFInfo
    fit: Float[Array, ""]
    seen: Bool[Array, ""]
    fit_ema: Float[Array, ""]
    injected: Float[Array, ""]
    localized: Bool[Array, ""]
    constraint: Float[Array, ""]
    constraint_ema: Float[Array, ""]
    reversed_kept: Bool[Array, ""]
    odom_scale: Float[Array, ""] = np.float32(1.0)
    anchor_injected: Float[Array, ""] = np.float32(0.0)
    anchor_dist: Float[Array, ""] = np.float32(np.nan)
    noise_factor: Float[Array, "2"] = np.ones(2, np.float32)  # noqa: UP037 (jaxtyping)


def init(state: pf.PFState, key: Key | None = None, scale_std=0.0) -> MCLState:
    """Wrap a freshly initialised :class:`PFState` (averages start unset: the first seen step sets them).

    With ``key`` every particle gets an odometry translation scale (module docstring, item 5; used by
    :func:`step` when ``rc.odom_scale``): ``1 + scale_std * N(0, 1)`` (clipped to ``1 +- SCALE_LIMIT``); without
    a key ``scale`` is None (the plain motion model)."""
    nan = jnp.float32(jnp.nan)
    p = state.poses.shape[0]
    scale = jnp.ones((p,), jnp.float32)
    if key is not None:
        scale = jnp.clip(1.0 + _f32(scale_std) * jax.random.normal(key, (p,), jnp.float32),
                         1.0 - SCALE_LIMIT, 1.0 + SCALE_LIMIT)
    nan3 = jnp.full((3,), jnp.nan, jnp.float32)
    return MCLState(state, nan, nan, jnp.float32(0.0), jnp.float32(0.0), scale if key is not None else None, nan3,
                    jnp.float32(0.0), nan3)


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


def constraint_at(field: DistanceField, pose: Float[Array, "3"], edges: EdgePoints, inlier_m):
    """Geometric constraint of an observation seen from ``pose (3,)`` (module docstring, item 4): the smallest
    eigenvalue of ``sum_i g_i g_i^T`` over the valid points within ``inlier_m`` metres of a wall, ``g_i (2,)`` the
    map-frame gradient of the distance field at the point (metres per metre). Unit: points; 0 when none."""
    d = point_distances(field, pose, edges.xy)
    g = jax.jacfwd(lambda q: point_distances(field, q, edges.xy))(pose)[:, :2]  # (e, 2): d/d(x, y) = world gradient
    w = (edges.valid & (d < inlier_m)).astype(jnp.float32)
    a = jnp.sum(w * g[:, 0] ** 2)
    b = jnp.sum(w * g[:, 0] * g[:, 1])
    c = jnp.sum(w * g[:, 1] ** 2)
    return jnp.maximum(0.5 * (a + c) - jnp.sqrt(0.25 * (a - c) ** 2 + b**2), 0.0)


def assess(spread, ess_frac, fit_ema, loc_spread_m, loc_ess_frac, loc_fit, constraint_ema=None, loc_constraint=0.0):
    """The self-assessment (broadcasting; jax or numpy arrays): localized when ``spread < loc_spread_m`` (metres),
    ``ess_frac >= loc_ess_frac`` (effective sample size over the particle count), ``fit_ema >= loc_fit`` and, when
    given, ``constraint_ema >= loc_constraint`` (points, :func:`constraint_at`).

    :func:`step` uses it; it feeds back into the filter only through the dead-reckoning anchor (module docstring,
    item 7: an estimate is confirmed by two localized steps under the config's own thresholds), so a run's verdict
    under other thresholds can be recomputed from its ``MCLInfo`` (the experiment chooses thresholds that way,
    leave-one-log-out) while the anchor keeps the ones the run was made with."""
    ok = (spread < loc_spread_m) & (ess_frac >= loc_ess_frac) & (fit_ema >= loc_fit)
    return ok if constraint_ema is None else ok & (constraint_ema >= loc_constraint)


def filter_step(key: Key, state: pf.PFState, odom, edges: EdgePoints, field: DistanceField, cfg: pf.PFConfig,
                reverse: Bool[Array, " p"], min_bf=0.0, scale: Float[Array, " p"] | None = None,
                wide: Bool[Array, " p"] | None = None, wide_mult=1.0):
    """:func:`floorjax.localize.particle_filter.step` (same keys, same order: predict, update, estimate, ESS,
    resampling; bit-identical when no particle is reversed and no scale differs from 1) where the particles
    ``reverse (p,)`` are moved by the reversed translation (module docstring, item 0) instead of ``odom``, and
    dropped after the update unless their branch's Bayes factor reaches ``min_bf`` (0: always kept).

    ``scale (p,)`` (module docstring, item 5): particle ``j``'s predicted displacement is ``scale[j]`` times the
    motion model's (``x_j + scale_j * (pf.predict(x)_j - x_j)`` in position; heading as predicted), and the scales
    are resampled with their particles. ``wide (p,)`` (item 6): these particles are predicted with
    ``cfg.alphas * wide_mult`` (its own key, ``fold_in(key, 8)``; skipped under ``lax.cond`` when none is wide).

    Returns ``(PFState, PFInfo, kept)``, ``kept`` a bool: some particle was reversed and its branch kept; with
    ``scale`` ``(PFState, PFInfo, kept, scale (p,))``, the scales after resampling."""
    pf._check_step_shapes(state, odom, edges)
    k_pred, k_res = jax.random.split(key)
    half = jnp.where(reverse, jnp.float32(jnp.pi), 0.0)
    turned = state.poses.at[:, 2].add(half)
    poses, odom_ok = pf.predict(k_pred, turned, odom, cfg)
    if wide is not None:
        cfg_w = eqx.tree_at(lambda c: c.alphas, cfg, cfg.alphas * wide_mult)
        poses = jax.lax.cond(jnp.any(wide), lambda: jnp.where(
            wide[:, None], pf.predict(jax.random.fold_in(key, 8), turned, odom, cfg_w)[0], poses), lambda: poses)
    poses = poses.at[:, 2].set(jnp.where(reverse, wrap_angle(poses[:, 2] - half), poses[:, 2]))
    if scale is not None:
        moved = state.poses[:, :2] + scale[:, None] * (poses[:, :2] - state.poses[:, :2])
        poses = poses.at[:, :2].set(jnp.where((scale == 1.0)[:, None], poses[:, :2], moved))
    log_w, best, status = pf.update(field, poses, state.log_w, edges, cfg)
    lse = jax.scipy.special.logsumexp
    ninf = jnp.float32(-jnp.inf)
    log_bf = (lse(jnp.where(reverse, log_w, ninf)) - lse(jnp.where(reverse, state.log_w, ninf))
              - lse(jnp.where(reverse, ninf, log_w)) + lse(jnp.where(reverse, ninf, state.log_w)))
    kept = jnp.any(reverse) & (log_bf >= jnp.log(jnp.maximum(min_bf, 1e-30)))
    drop = reverse & ~kept
    log_w = jnp.where(drop, ninf, log_w)
    log_w = jnp.where(jnp.any(drop), log_w - lse(log_w), log_w).astype(jnp.float32)
    updated = pf.PFState(poses, log_w)
    mean, cov, spread = pf.estimate(updated)
    ess = pf.effective_sample_size(log_w)
    if scale is None:
        new_state, did = pf._maybe_resample(k_res, updated, ess, cfg)
    else:  # the same systematic resampling, with the scales following their particles
        p = poses.shape[0]
        did = ess < cfg.ess_frac * p
        idx = jax.lax.cond(did, lambda: pf.systematic_resampling(k_res, jnp.exp(log_w), p),
                           lambda: jnp.arange(p, dtype=jnp.int32))
        new_state = pf.PFState(poses[idx], jnp.where(did, -jnp.log(jnp.float32(p)), log_w).astype(jnp.float32))
        scale = scale[idx]
    status = status | jnp.where(odom_ok, 0, pf.STATUS_BAD_ODOMETRY).astype(jnp.int32)
    info = pf.PFInfo(mean, cov, spread, ess, did, jnp.sum(edges.valid).astype(jnp.int32), best, status)
    return (new_state, info, kept) if scale is None else (new_state, info, kept, scale)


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
    p = state.pf.poses.shape[0]
    factor = noise_factor(state.noise_ema, rc) if rc.adapt_noise else jnp.ones(2, jnp.float32)
    cfg_m = eqx.tree_at(lambda c: c.alphas, cfg, cfg.alphas * jnp.repeat(factor, 2)) if rc.adapt_noise else cfg
    slow = jnp.hypot(odom[0], odom[1]) <= rc.reverse_max_trans  # False for NaN (unknown) motion
    enough = jnp.sum(edges.valid).astype(jnp.float32) >= rc.min_points
    reverse = (jax.random.uniform(jax.random.fold_in(k_mask, 1), (p,)) < rc.reverse_frac) & slow & enough
    # item 6 (the static switch keeps the default program the plain one)
    wide = jax.random.uniform(jax.random.fold_in(k_mask, 2), (p,)) < rc.wide_frac if rc.wide_motion else None
    if state.scale is None or not rc.odom_scale:
        s, info, reversed_kept = filter_step(k_pf, state.pf, odom, edges, field, cfg_m, reverse, rc.reverse_min_bf,
                                             wide=wide, wide_mult=rc.wide_mult)
        scale = None
    else:  # random walk of each particle's odometry scale (module docstring, item 5), then the filter step
        walk = rc.scale_walk * jax.random.normal(jax.random.fold_in(key, 7), (p,), jnp.float32)
        scale = jnp.clip(state.scale + walk, 1.0 - SCALE_LIMIT, 1.0 + SCALE_LIMIT)
        s, info, reversed_kept, scale = filter_step(k_pf, state.pf, odom, edges, field, cfg_m, reverse,
                                                    rc.reverse_min_bf, scale, wide, rc.wide_mult)
    fit, n = fit_at(field, info.estimate, edges, rc.inlier_m)
    seen = n.astype(jnp.float32) >= rc.min_points
    first = ~jnp.isfinite(state.w_slow)
    w_slow = jnp.where(first, fit, state.w_slow + rc.alpha_slow * (fit - state.w_slow))
    w_fast = jnp.where(first, fit, state.w_fast + rc.alpha_fast * (fit - state.w_fast))
    w_slow = jnp.where(seen, w_slow, state.w_slow)
    w_fast = jnp.where(seen, w_fast, state.w_fast)
    ratio = jnp.where(w_slow > 0, w_fast / jnp.where(w_slow > 0, w_slow, 1.0), 1.0)
    rate = jnp.where(seen & jnp.isfinite(ratio), jnp.clip(1.0 - ratio, 0.0, rc.max_inject), 0.0)

    # the self-assessment first (it reads the update only, never the injection)
    fit_ema = state.fit_ema + rc.fit_rate * (jnp.where(seen, fit, 0.0) - state.fit_ema)
    con = jnp.where(seen, constraint_at(field, info.estimate, edges, rc.inlier_m), 0.0)
    con_ema = state.constraint_ema + rc.fit_rate * (con - state.constraint_ema)
    localized = assess(info.spread, info.ess / p, fit_ema, rc.loc_spread_m, rc.loc_ess_frac, rc.loc_fit, con_ema,
                       rc.loc_constraint)
    noise_ema = _noise_update(state, odom, info.estimate, localized, cfg, rc) if rc.adapt_noise else \
        state.noise_ema
    anchor, anchor_dist, prev_est = _anchor_update(state, odom, info.estimate, localized, rc)

    # fresh particles: local (around the estimate, robot frame), around the dead-reckoning anchor (item 7) or
    # global (free space, any heading)
    local = Pose2(info.estimate).compose(Pose2(rc.local_std * jax.random.normal(k_loc, (p, 3), jnp.float32))).xyt
    gi = jax.random.randint(k_glob, (p,), 0, free_xy.shape[0])
    gxy = free_xy[gi] + (jax.random.uniform(k_th, (p, 2), jnp.float32) - 0.5) * field.resolution
    gth = jax.random.uniform(jax.random.fold_in(k_th, 1), (p, 1), jnp.float32, -jnp.pi, jnp.pi)
    glob = jnp.concatenate([gxy, gth], -1)
    kind = jax.random.uniform(k_kind, (p,))
    fresh = jnp.where((kind < rc.global_frac)[:, None], glob, local)
    mask = jax.random.uniform(k_mask, (p,)) < rate
    # a share anchor_frac of the non-global fresh particles is drawn around the anchor instead (while it is set)
    use_anchor = (mask & (kind >= rc.global_frac) & jnp.all(jnp.isfinite(anchor))
                  & (jax.random.uniform(jax.random.fold_in(k_kind, 1), (p,)) < rc.anchor_frac))
    a_std = rc.anchor_std + rc.anchor_growth * jnp.where(jnp.isfinite(anchor_dist), anchor_dist, 0.0)
    a_std = a_std.at[2].set(jnp.minimum(a_std[2], jnp.pi))
    around = Pose2(jnp.where(jnp.isfinite(anchor), anchor, 0.0)).compose(
        Pose2(a_std * jax.random.normal(jax.random.fold_in(k_loc, 1), (p, 3), jnp.float32))).xyt
    fresh = jnp.where(use_anchor[:, None], around, fresh)
    poses = jnp.where(mask[:, None], fresh, s.poses)
    poses = poses.at[:, 2].set(wrap_angle(poses[:, 2]))
    mean_lw = -jnp.log(jnp.float32(p))
    log_w = jnp.where(mask, mean_lw, s.log_w)
    log_w = log_w - jax.scipy.special.logsumexp(log_w)
    injected = jnp.mean(mask.astype(jnp.float32))

    new = MCLState(pf.PFState(poses.astype(jnp.float32), log_w.astype(jnp.float32)), w_slow, w_fast, fit_ema,
                   jnp.asarray(con_ema, jnp.float32), scale, anchor, anchor_dist, prev_est,
                   jnp.asarray(noise_ema, jnp.float32))
    odom_scale = jnp.float32(1.0) if scale is None else jnp.sum(jnp.exp(log_w) * scale).astype(jnp.float32)
    return new, MCLInfo(info, jnp.where(seen, fit, 0.0), seen, fit_ema, injected, localized, con, con_ema,
                        reversed_kept, odom_scale, jnp.mean(use_anchor.astype(jnp.float32)),
                        jnp.where(jnp.all(jnp.isfinite(anchor)), anchor_dist, jnp.nan).astype(jnp.float32),
                        factor.astype(jnp.float32))


def noise_factor(noise_ema, rc: RecoveryConfig):
    """The multipliers ``(rotation, translation) (2,)`` of the alphas (module docstring, item 8): the square root
    of the averaged squared normalised residuals ``noise_ema (2,)``, clipped to ``[adapt_min, adapt_max]``."""
    return jnp.clip(jnp.sqrt(jnp.maximum(noise_ema, 0.0)), rc.adapt_min, rc.adapt_max).astype(jnp.float32)


def _noise_update(state: MCLState, odom, estimate, localized, cfg: pf.PFConfig, rc: RecoveryConfig):
    """``noise_ema (2,)`` after a step (module docstring, item 8): on a *confirmed* step (this one and the previous
    declared localized, motion known and at least ``ADAPT_MIN_TRANS_M`` long) the residual of the estimate's
    increment ``prev_est^-1 (+) estimate`` against the odometry ``u``, in the motion model's parts (Thrun:
    ``rot1, trans, rot2``, the rotations only where both translations exceed ``ADAPT_MIN_TRANS_M``; robot frame:
    ``dx, dy, dtheta``), divided by the *fitted* model's standard deviations
    (:func:`floorjax.core.odometry.motion_std` with ``cfg.alphas``), squared and clipped at ``adapt_clip ** 2``;
    the rotation parts' mean and the translation parts' mean are averaged in at rate ``adapt_rate``."""
    known = jnp.all(jnp.isfinite(odom))
    u = jnp.where(known, odom, 0.0).astype(jnp.float32)
    prev_ok = jnp.all(jnp.isfinite(state.prev_est))
    prev = Pose2(jnp.where(prev_ok, state.prev_est, 0.0))
    e = prev.inverse().compose(Pose2(estimate)).xyt
    frame = cfg.motion_noise == "frame"
    std = odometry.motion_std(u, cfg.alphas, amcl=cfg.motion_noise == "amcl", model="frame" if frame else "thrun")
    if frame:
        res = jnp.stack([e[0] - u[0], e[1] - u[1], wrap_angle(e[2] - u[2])])
        rot_w, tr_w = jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray([0.5, 0.5, 0.0])
        rot_ok = jnp.bool_(True)
        _, tu, _ = odometry.decompose(u)
    else:
        r1e, te, r2e = odometry.decompose(e)
        r1u, tu, r2u = odometry.decompose(u)
        res = jnp.stack([wrap_angle(r1e - r1u), te - tu, wrap_angle(r2e - r2u)])
        rot_w, tr_w = jnp.asarray([0.5, 0.0, 0.5]), jnp.asarray([0.0, 1.0, 0.0])
        rot_ok = (te > ADAPT_MIN_TRANS_M) & (tu > ADAPT_MIN_TRANS_M)
    z2 = jnp.minimum((res / jnp.maximum(std, 1e-4)) ** 2, rc.adapt_clip**2)
    z = jnp.stack([jnp.sum(rot_w * z2), jnp.sum(tr_w * z2)])
    ok = localized & prev_ok & known & (tu > ADAPT_MIN_TRANS_M)
    upd = jnp.stack([ok & rot_ok, ok])
    ema = state.noise_ema + rc.adapt_rate * (z - state.noise_ema)
    return jnp.where(upd, ema, state.noise_ema).astype(jnp.float32)


def _anchor_update(state: MCLState, odom, estimate, localized, rc: RecoveryConfig):
    """The dead-reckoning anchor after a step (module docstring, item 7): ``(anchor (3,), anchor_dist, prev_est
    (3,))``. The previous step's estimate is *confirmed* when that step and this one are both declared localized;
    the anchor is then that estimate composed with this step's odometry (distance: this step's translation), else
    the old anchor composed with it (distance accumulated; unknown motion: no move, ``rc.anchor_gap_m`` metres);
    it expires (NaN) once the distance exceeds ``rc.anchor_max_m``.
    ``prev_est`` is this step's estimate when it is declared localized (NaN otherwise)."""
    known = jnp.all(jnp.isfinite(odom))
    u = jnp.where(known, odom, 0.0).astype(jnp.float32)
    step_m = jnp.where(known, jnp.hypot(u[0], u[1]), rc.anchor_gap_m)
    confirm = localized & jnp.all(jnp.isfinite(state.prev_est))
    base = jnp.where(confirm, state.prev_est, state.anchor)
    anchor = Pose2(jnp.where(jnp.isfinite(base), base, 0.0)).compose(Pose2(u)).xyt
    anchor = jnp.where(jnp.all(jnp.isfinite(base)), anchor, jnp.nan).astype(jnp.float32)
    dist = jnp.where(confirm, step_m, state.anchor_dist + step_m).astype(jnp.float32)
    anchor = jnp.where(dist <= rc.anchor_max_m, anchor, jnp.nan).astype(jnp.float32)  # expired
    prev_est = jnp.where(localized, estimate, jnp.nan).astype(jnp.float32)
    return anchor, dist, prev_est


def run(key: Key, state: MCLState, odoms, edges: EdgePoints, field: DistanceField, cfg: pf.PFConfig,
        rc: RecoveryConfig, free_xy):
    """``lax.scan`` of :func:`step` over ``odoms (t, 3)`` / ``edges (t, e)``; returns ``(MCLState, MCLInfo (t,))``."""
    keys = jax.random.split(key, odoms.shape[0])

    def body(s, inp):
        k, u, xy, valid = inp
        return step(k, s, u, EdgePoints(xy, valid), field, cfg, rc, free_xy)

    return jax.lax.scan(body, state, (keys, odoms, edges.xy, edges.valid))
