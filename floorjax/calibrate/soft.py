"""Soft, differentiable versions of the thresholded floor decisions, a soft F-score, and threshold tuning by
gradient.

Hard rules (PCAM eq. 3 of paper 000: floor where ``t > p``; Mahalanobis labels of paper 001: floor where
``d < t``) have zero gradient in ``t`` almost everywhere. Their soft versions replace the step by a sigmoid,
``P(floor) = sigmoid((t - v) / tau)`` with a temperature ``tau`` (same unit as the values: PCAM percent,
Mahalanobis units), and the confusion counts by their expectations (``tp = sum m y P``, ``fp = sum m (1-y) P``,
``fn = sum m y (1-P)``), so the F-score ``2 tp / (2 tp + fp + fn)`` (:func:`floorjax.core.metrics.from_counts`)
becomes smooth in ``t`` (and ``tau``). As ``tau -> 0`` the soft scores tend to the hard ones.

Values may be ``+inf`` (a pixel outside the ROI, never floor): they are replaced by a large finite value before
the sigmoid (safe value, then ``where``), so probabilities are exactly 0 there and gradients stay finite.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from floorjax.core import metrics

_BIG = 1e30


def soft_below(values: Float[Array, "*s"], threshold, tau) -> Float[Array, "*s"]:
    """``sigmoid((threshold - values) / tau)``: soft ``values < threshold`` (``+inf`` values -> exactly 0)."""
    v = jnp.asarray(values)
    fin = jnp.isfinite(v)
    v_safe = jnp.where(fin, v, 0.0)
    p = jax.nn.sigmoid((threshold - v_safe) / tau)
    return jnp.where(fin, p, jnp.where(v < 0, 1.0, 0.0))


def soft_pcam_floor(pcam: Float[Array, "*s"], threshold, tau) -> Float[Array, "*s"]:
    """Soft PCAM filtered matrix (eq. 3, paper 000): ``P(floor) = sigmoid((t - p) / tau)`` for PCAM values ``p``
    (percent, e.g. :attr:`floorjax.pcam.detector.Detection.pcam`; without the hard ``connect`` flood fill)."""
    return soft_below(pcam, threshold, tau)


def soft_labels(distance: Float[Array, "*s"], threshold, tau) -> Float[Array, "*s"]:
    """Soft Mahalanobis labels (section 2.6, paper 001): ``P(floor) = sigmoid((t - d) / tau)`` for minimum
    Mahalanobis distances ``d`` (e.g. :func:`floorjax.colour.gaussians.min_mahalanobis`; ``+inf`` outside the ROI)."""
    return soft_below(distance, threshold, tau)


def soft_scores(prob: Float[Array, "*s"], truth: Bool[Array, "*s"], mask: Bool[Array, "*s"] | None = None) -> metrics.Scores:
    """Expected confusion counts of a soft prediction and the scores built from them (:class:`metrics.Scores`)."""
    y = jnp.asarray(truth, prob.dtype)
    m = jnp.ones_like(prob) if mask is None else jnp.asarray(mask, prob.dtype)
    tp = jnp.sum(m * y * prob)
    fp = jnp.sum(m * (1 - y) * prob)
    fn = jnp.sum(m * y * (1 - prob))
    tn = jnp.sum(m * (1 - y) * (1 - prob))
    return metrics.from_counts(tp, fp, fn, tn)


def soft_f(values, truth, mask, threshold, tau) -> Float[Array, ""]:
    """Soft F-score of ``values < threshold`` (differentiable in ``threshold`` and ``tau``)."""
    return soft_scores(soft_below(values, threshold, tau), truth, mask).f


def hard_f(values, truth, mask, threshold) -> Float[Array, ""]:
    """The hard F-score of ``values < threshold`` (:func:`floorjax.core.metrics.scores`)."""
    m = jnp.ones(jnp.shape(values), bool) if mask is None else jnp.asarray(mask)
    return metrics.scores(jnp.asarray(values) < threshold, jnp.asarray(truth), m).f


class SweepBest(NamedTuple):
    """Best threshold of a hard sweep: ``threshold``, its ``f``, and ``f_all`` ``(k,)`` over the sweep."""

    threshold: Float[Array, ""]
    f: Float[Array, ""]
    f_all: Float[Array, " k"]


def hard_sweep(values, truth, mask, thresholds: Float[Array, " k"]) -> SweepBest:
    """Hard F-score at every threshold (:func:`floorjax.core.metrics.scores_by_threshold`) and the best one."""
    m = jnp.ones(jnp.shape(values), bool) if mask is None else jnp.asarray(mask)
    f = metrics.scores_by_threshold(values, thresholds, truth, m).f
    i = jnp.argmax(f)
    return SweepBest(jnp.asarray(thresholds)[i], f[i], f)


class TuneResult(NamedTuple):
    """Outcome of :func:`tune_threshold`: ``threshold``, ``soft_f`` and ``hard_f`` there, ``iterations``,
    ``converged`` (optimistix ``successful``), ``result`` (int32 optimistix code)."""

    threshold: Float[Array, ""]
    soft_f: Float[Array, ""]
    hard_f: Float[Array, ""]
    iterations: Int[Array, ""]
    converged: Bool[Array, ""]
    result: Int[Array, ""]


def _neg_soft_f(log_t, args):
    values, truth, mask, tau = args
    return -soft_f(values, truth, mask, jnp.exp(log_t), tau)


def tune_threshold(values: Float[Array, "*s"], truth: Bool[Array, "*s"], mask: Bool[Array, "*s"] | None, threshold0,
                   tau, *, max_steps: int = 100, rtol: float = 1e-6, atol: float = 1e-8) -> TuneResult:
    """Maximise the soft F-score over a positive threshold by BFGS (``optimistix.minimise`` on ``log t``).

    Args:
      values: PCAM values / Mahalanobis distances (``+inf`` = never floor); truth: bool reference; mask: the
        evaluated entries (or None).
      threshold0: starting threshold (> 0); tau: temperature (value units; a few percent of the value spread).

    Returns:
      :class:`TuneResult`; the soft optimum is a local one (start inside the sensible range) and, for small
      ``tau``, close to the best threshold of a hard sweep (:func:`hard_sweep`).
    """
    v = jnp.asarray(values, jnp.result_type(float))
    m = jnp.ones(v.shape, bool) if mask is None else jnp.asarray(mask)
    y0 = jnp.log(jnp.asarray(threshold0, v.dtype))
    args = (v, jnp.asarray(truth), m, jnp.asarray(tau, v.dtype))
    sol = optx.minimise(_neg_soft_f, optx.BFGS(rtol=rtol, atol=atol), y0, args, max_steps=max_steps, throw=False)
    t = jnp.exp(sol.value)
    return TuneResult(t, -_neg_soft_f(sol.value, args), hard_f(v, truth, m, t),
                      jnp.asarray(sol.stats["num_steps"], jnp.int32), sol.result == optx.RESULTS.successful,
                      jnp.asarray(sol.result._value, jnp.int32))
