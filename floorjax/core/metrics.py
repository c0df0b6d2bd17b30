"""Pixel metrics of a floor mask against a reference (seed 001, eqs. 9-11, plus IoU).

The paper's protocol: the reference is the floor labelled by depth, and scores are computed only where depth
exists (``mask``; pixels without depth are unknown, not "not floor"). Undefined ratios (no predicted floor for
precision, no true floor for recall, both empty for F/IoU) are 0, and the counts are returned so the cases can be
told apart. Works on one mask; vmap for stacks (frames x thresholds x spaces).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from floorjax.core._checks import check_array


class Scores(NamedTuple):
    """tp, fp, fn, tn pixel counts (float32) and precision, recall, f (eq. 11), iou; all ``()`` per mask."""

    tp: Float[Array, "*b"]
    fp: Float[Array, "*b"]
    fn: Float[Array, "*b"]
    tn: Float[Array, "*b"]
    precision: Float[Array, "*b"]
    recall: Float[Array, "*b"]
    f: Float[Array, "*b"]
    iou: Float[Array, "*b"]


def _ratio(a, b):
    ok = b > 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def from_counts(tp, fp, fn, tn) -> Scores:
    """Scores from confusion counts (any broadcastable shapes)."""
    p = _ratio(tp, tp + fp)
    r = _ratio(tp, tp + fn)
    f = _ratio(2.0 * tp, 2.0 * tp + fp + fn)  # = 2PR/(P+R), defined (0) when P + R = 0
    iou = _ratio(tp, tp + fp + fn)
    return Scores(tp, fp, fn, tn, p, r, f, iou)


def scores(pred: Bool[Array, "*s"], truth: Bool[Array, "*s"], mask: Bool[Array, "*s"] | None = None) -> Scores:
    """Precision, recall, F and IoU of ``pred`` against ``truth`` over the pixels where ``mask`` is True.

    Args:
      pred, truth: bool arrays of one shape (e.g. ``(h, w)``); mask: same shape or None (all pixels).

    Returns:
      :class:`Scores` of scalars (all axes reduced).
    """
    check_array("pred", pred, dtypes=("bool",))
    check_array("truth", truth, shape=pred.shape, dtypes=("bool",))
    m = jnp.ones(pred.shape, bool) if mask is None else check_array("mask", mask, shape=pred.shape, dtypes=("bool",))
    f32 = jnp.float32
    tp = jnp.sum(pred & truth & m, dtype=f32)
    fp = jnp.sum(pred & ~truth & m, dtype=f32)
    fn = jnp.sum(~pred & truth & m, dtype=f32)
    tn = jnp.sum(~pred & ~truth & m, dtype=f32)
    return from_counts(tp, fp, fn, tn)


def scores_by_threshold(distance: Float[Array, "*s"], thresholds: Float[Array, " t"], truth: Bool[Array, "*s"],
                        mask: Bool[Array, "*s"]) -> Scores:
    """Scores of the prediction ``distance < th`` for every threshold at once (each field ``(t,)``).

    ``distance`` should be ``+inf`` where a pixel cannot be floor (outside the ROI), so it is never predicted;
    ``mask`` selects the evaluated pixels (those with depth). Thresholds do not change the distances, so this
    compares one distance image with all thresholds."""
    d = jnp.reshape(distance, (-1,))
    t = jnp.reshape(truth, (-1,))
    m = jnp.reshape(mask, (-1,))
    pred = d[None, :] < jnp.asarray(thresholds, jnp.float32)[:, None]  # (t, n)
    f32 = jnp.float32
    tp = jnp.sum(pred & (t & m)[None], axis=1, dtype=f32)
    fp = jnp.sum(pred & (~t & m)[None], axis=1, dtype=f32)
    npos = jnp.sum(t & m, dtype=f32)
    nneg = jnp.sum(~t & m, dtype=f32)
    return from_counts(tp, fp, npos - tp, nneg - fp)
