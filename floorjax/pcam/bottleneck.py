"""PCAM's floor mask for every threshold at once: the minimax (bottleneck) map of one frame's region fill.

:func:`floorjax.pcam.detector.detect_means` calls a cell floor when the fill from the sample group reaches it at
threshold ``t``: a cell is *entered* from a 4-neighbour when the local link to that neighbour holds
(``local_threshold``, independent of ``t``) and :func:`floorjax.pcam.detector.link_test` does (``t > p``, its
combined PCAM, or with ``link_gate`` its grey PCAM under ``link_gate * t`` and the rest under ``t``), or when
``t > p`` and it is a *core* cell (``t * core_fraction > q``, with ``q`` the grey PCAM and the chroma test when
``core_chroma``, else ``q = p``); seeds are the sample group's cells with ``t > p``. Every one of these tests is monotone in ``t`` (true from some
float32 value up), so each has an exact float32 *entry threshold* ``e``: the test holds if and only if
``t >= e`` (:func:`strictly_above` for ``t > p``, :func:`product_entry` for ``t * c > q``; both found by
bisection with the test itself, so float32 rounding and subnormal flushing are taken into account). A cell is
reached at ``t`` exactly when some path from a seed has every entry threshold ``<= t``, i.e. when ``t >=`` the
cell's *bottleneck*: the smallest, over paths, of the largest entry threshold along the path
(:func:`bottleneck_map`); with sub-columns, the vote turns the sub-cells' values into the output cell's
(:func:`_vote_entry`). So one map per frame (and per value of the config leaves other than
the threshold ones) gives the floor mask of **every** ``t`` as one comparison, bit-identical to the fill
(``tests/test_pcam_bottleneck.py``: against ``detect_means``, ``_grow_region`` and a numpy BFS).

The map is computed by min-max relaxation along whole columns and then whole rows per ``lax.while_loop``
iteration (like :func:`floorjax.pcam.detector._grow_region`): along a line the relaxation is a recurrence of
maps ``x -> min(b, max(x, a))``, which compose associatively, so each pass is a ``log2``-depth scan of
``(K, N)`` elementwise min / max (:func:`_line_pass`); the loop runs about as often as the optimal paths turn.

Who uses it: the PCAM sweep stage (:func:`floorjax.sweep.stages.pcam_stage`) computes :func:`fill_scores` once
per frame and group of configs that differ only in threshold leaves, then :func:`detect_at` per config. The
single-config pipeline (``detect_means`` / ``step_means``) keeps the direct fill, which is cheaper for one
threshold (measured: 0.13 ms per frame on the 37 x 5 cells, about 4x one direct detect_means). All functions are pure
(nothing is jitted here); call :func:`fill_scores` unbatched (``lax.map`` / ``scan``: under ``vmap`` its
conditional becomes a select and XLA:CPU may fuse the PCAM into the bisections: slower, still exact). Thresholds
are finite, non-negative float32 (the detector's are positive).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from floorjax.pcam import detector as pcam

_INF = np.float32(np.inf)


def least_passing(test, shape) -> Float[Array, "*s"]:
    """The smallest non-negative float32 ``e`` (array of ``shape``) with ``test(e)`` True, where ``test`` maps a
    float32 array of ``shape`` to bools and is monotone (False up to some value, True from there on); ``inf``
    where no finite value passes. A bisection over the ordered bit patterns of ``[0, inf]`` (31 elementwise steps),
    so ``test`` is evaluated with the device's own arithmetic (XLA:CPU flushes subnormals to zero, for example) and
    the answer is exact: ``test(t) == (t >= e)`` for every float32 ``t >= 0`` (up to ``+0 / -0``)."""
    lo = jnp.zeros(shape, jnp.int32)
    hi = jnp.full(shape, 0x7F800000, jnp.int32)  # the bits of +inf
    for _ in range(31):
        mid = lo + (hi - lo) // 2
        ok = test(jax.lax.bitcast_convert_type(mid, jnp.float32))
        hi = jnp.where(ok, mid, hi)
        lo = jnp.where(ok, lo, mid + 1)
    return jax.lax.bitcast_convert_type(hi, jnp.float32)


def strictly_above(p: Float[Array, "*s"]) -> Float[Array, "*s"]:
    """The smallest non-negative float32 ``e`` with ``t > p  <=>  t >= e`` for every float32 ``t >= 0`` (``inf``
    for NaN, which no ``t`` exceeds)."""
    p = jnp.asarray(p, jnp.float32)
    return least_passing(lambda t: t > p, p.shape)


def product_entry(q: Float[Array, "*s"], scale) -> Float[Array, "*s"]:
    """The smallest non-negative float32 ``e`` with ``float32(t * scale) > q  <=>  t >= e`` for every float32
    ``t >= 0`` (``scale >= 0`` broadcast with ``q``; ``inf`` when no finite ``t`` passes, e.g. ``scale == 0``).
    ``t -> float32(t * scale)`` is monotone for ``scale >= 0``, so :func:`least_passing` applies; the product is
    the one :func:`floorjax.pcam.detector.detect_means` computes (``threshold * core_fraction``)."""
    q = jnp.asarray(q, jnp.float32)
    scale = jnp.asarray(scale, jnp.float32)
    shape = jnp.broadcast_shapes(q.shape, scale.shape)
    return least_passing(lambda t: t * scale > q, shape)


def _line_pass(m: Float[Array, "K N"], enter: Float[Array, "K N"], *, reverse: bool) -> Float[Array, "K N"]:
    """One directed min-max pass along ``K`` lines of ``N`` cells: ``x[i] = min(m[i], max(x[i - 1], enter[i]))``
    (``enter[i]``: the threshold of entering ``i`` from ``i - 1``; from ``i + 1`` when ``reverse``), i.e. the best
    value of the straight paths reaching each cell from that side.

    Each step is the map ``x -> min(b, max(x, a))``; such maps compose into one of the same form (first
    ``(a1, b1)``, then ``(a2, b2)``: ``(max(a1, a2), min(b2, max(b1, a2)))``), so the recurrence is an associative
    scan: ``ceil(log2 N)`` doubling steps of ``(K, N)`` elementwise min/max (exact, no rounding)."""
    n = m.shape[-1]
    a, b = enter, m
    s = 1
    while s < n:
        if reverse:
            a_prev = jnp.pad(a[:, s:], ((0, 0), (0, s)), constant_values=-_INF)
            b_prev = jnp.pad(b[:, s:], ((0, 0), (0, s)), constant_values=_INF)
        else:
            a_prev = jnp.pad(a[:, : n - s], ((0, 0), (s, 0)), constant_values=-_INF)
            b_prev = jnp.pad(b[:, : n - s], ((0, 0), (s, 0)), constant_values=_INF)
        b = jnp.minimum(b, jnp.maximum(b_prev, a))
        a = jnp.maximum(a_prev, a)
        s *= 2
    return b


def bottleneck_map(seed: Float[Array, "R C"], enter) -> Float[Array, "R C"]:
    """Minimax path values on an ``(R, C)`` grid of 4-neighbour moves.

    Args:
      seed: ``(R, C)`` float32 entry threshold of each cell as a seed (``inf``: never a seed).
      enter: four ``(R, C)`` float32 entry thresholds, in the order of
        :func:`floorjax.pcam.detector._grow_region`'s masks: entering a cell from below ``(+1, 0)``, above
        ``(-1, 0)``, the right ``(0, +1)``, the left ``(0, -1)``.

    Returns:
      ``(R, C)`` float32: the smallest, over paths from a seed, of the largest threshold along the path (the
      seed's included); ``_grow_region(seed <= t, [e <= t for e in enter])`` is exactly ``map <= t``.
    """
    seed = jnp.asarray(seed, jnp.float32)
    enter = [jnp.asarray(e, jnp.float32) for e in enter]
    # a frame without any seed needs no fill (the map is all inf)
    return jax.lax.cond(jnp.any(seed < _INF), _solve, lambda s, e: s, seed, enter)


def _both_ways(m: Float[Array, "K N"], fwd: Float[Array, "K N"], back: Float[Array, "K N"]) -> Float[Array, "K N"]:
    """The straight paths from both sides along ``K`` lines in one scan: the reversed lines are stacked under the
    lines (one :func:`_line_pass` over ``2 K`` lines: half the kernels of two passes)."""
    k = m.shape[0]
    r = _line_pass(jnp.concatenate([m, m[:, ::-1]]), jnp.concatenate([fwd, back[:, ::-1]]), reverse=False)
    return jnp.minimum(r[:k], r[k:, ::-1])


def _solve(seed, enter):
    up, down = enter[0].T, enter[1].T  # columns as lines (C, R): entering from below / from above
    left, right = enter[2], enter[3]  # rows as lines (R, C): entering from the right / from the left

    def sweep(m):
        m = _both_ways(m.T, down, up).T  # along whole columns
        return _both_ways(m, right, left)  # along whole rows

    return pcam._fixpoint(sweep, seed)  # the detector's fixed-point loop (one owner)


class FillScores(NamedTuple):
    """One frame's PCAM for every threshold (:func:`fill_scores`). ``bottleneck`` ``(R, C)`` on ``cfg.grid``: the
    output cell is floor at threshold ``t`` iff ``t >= bottleneck`` (after the sub-column vote; ``inf`` everywhere
    without a sample); ``outside`` ``()``: the smallest threshold at which a cell outside the sample group is floor
    (``NO_FLOOR_BUT_SAMPLE`` below it); ``sample_ok``, ``sample_mean`` ``()``; ``means``, ``pcam`` on the cells
    compared, as in :class:`floorjax.pcam.detector.Detection`."""

    bottleneck: Float[Array, "R C"]
    outside: Float[Array, ""]
    sample_ok: Bool[Array, ""]
    sample_mean: Float[Array, ""]
    means: Float[Array, "R Cs"]
    pcam: Float[Array, "R Cs"]


def _vote_entry(b: Float[Array, "R Cs"], cfg: pcam.PcamConfig) -> Float[Array, "R C"]:
    """Entry thresholds of the output cells under the sub-column vote: with ``s_1 <= ... <= s_k`` an output cell's
    sub-cell thresholds, ``c`` of them are floor at ``t`` when ``t >= s_c``, and the cell is floor when the mean of
    its ``k`` 0/1 sub-cells (computed as the detector computes it) reaches ``cfg.vote``: from the ``m``-th
    smallest on, ``m`` the least count that passes (``-inf`` if 0 does, ``inf`` if none)."""
    rows, cols = cfg.grid
    k = cfg.subcols
    srt = jnp.sort(b.reshape(rows, cols, k), axis=-1)
    counts = np.arange(k + 1)
    ones = (np.arange(k)[None, :] < counts[:, None]).astype(np.float32)  # (k + 1, k): c ones
    frac = jnp.mean(jnp.asarray(ones), axis=-1)
    passes = frac >= cfg.vote  # monotone in the count
    m = jnp.argmax(passes)  # the least passing count (0 when none passes: handled below)
    picked = jnp.take(jnp.concatenate([jnp.full((rows, cols, 1), -_INF), srt], axis=-1), m, axis=-1)
    return jnp.where(jnp.any(passes), picked, _INF)


def _connected(p, q, chroma_ok, links, bars, block, chosen, core_fraction, pg, po, link_gate, *, seed_mode="group"):
    """The fill's bottleneck map from the PCAM ``p``, the core test's ``q`` (and ``chroma_ok``), the four link
    masks, the seed block and the link gate's terms (``pg`` / ``po``: the grey / other parts of ``p``): a seed needs
    ``t > p``; a cell is entered through a link when :func:`floorjax.pcam.detector.link_test` holds, as a core cell
    when ``t > p`` and ``t * core_fraction > q``. The link test contains ``t > p``, so its entry threshold is at most
    ``floor_e`` (equal with ``link_gate = 1``). ``bars``: :func:`floorjax.pcam.detector.edge_barriers` (no entry
    where False, at any threshold) or None. ``chosen`` / ``seed_mode`` (static): the seeds of
    :func:`floorjax.pcam.detector.fill_seeds` (``"component"``: a group cell seeds from the threshold at which it is
    connected to the chosen cell through floor cells, a bottleneck map of its own)."""
    floor_e = strictly_above(p)
    link_e = least_passing(lambda t: pcam.link_test(t, p, pg, po, link_gate), p.shape)
    core_e = jnp.maximum(floor_e, jnp.where(chroma_ok, product_entry(q, core_fraction), _INF))
    enter = [jnp.where(ok, link_e, core_e) for ok in links]
    if bars is not None:
        enter = [jnp.where(b, e, _INF) for e, b in zip(enter, bars)]
    if seed_mode == "best":
        start = jnp.where(chosen, floor_e, _INF)
    elif seed_mode == "component":
        comp = bottleneck_map(jnp.where(chosen, floor_e, _INF), [floor_e] * 4)
        start = jnp.where(block, jnp.maximum(floor_e, comp), _INF)
    else:
        start = jnp.where(block, floor_e, _INF)
    return bottleneck_map(start, enter)


def fill_scores(colour_means: Float[Array, "R Cs K"], cfg: pcam.PcamConfig) -> FillScores:
    """:func:`floorjax.pcam.detector.detect_means` with the threshold left open: the same sample, PCAM, links,
    core tests and sub-column vote (computed by the detector's own functions), turned into entry thresholds and
    the fill's :func:`bottleneck_map`. ``colour_means`` as ``detect_means`` takes them (``(R, C * subcols, 3)``, or
    the 5-channel features when ``cfg.texture``). Reads every config field except ``threshold`` and the
    threshold-update leaves (``floorjax.sweep.stages.PCAM_CHEAP_KEYS``)."""
    if tuple(colour_means.shape[:2]) != cfg.cell_grid():
        raise ValueError(f"colour_means: expected cell means on cfg.cell_grid() {cfg.cell_grid()}, got shape "
                         f"{tuple(colour_means.shape)}")
    fi = pcam.fill_inputs(colour_means, cfg)  # the detector's own sample, PCAM and core terms
    p, block, sample_ok = fi.pcam, fi.block, fi.sample_ok
    if cfg.connect:
        links = pcam.neighbour_links(fi.gray, fi.chroma, cfg, fi.tex)
        bars = pcam.edge_barriers(fi.tex, cfg)
        # the entry thresholds and the map behind a conditional (skipped without a sample): its operands are
        # materialised there, so XLA:CPU cannot fuse the PCAM's producers into the bisections and the line scans,
        # where they would be recomputed at every step (measured ~10x slower). Under vmap the conditional becomes
        # a select: call fill_scores unbatched (lax.map / scan), as the sweep stage does
        connected = functools.partial(_connected, seed_mode=cfg.seed_mode)  # static: not an operand
        b = jax.lax.cond(sample_ok & jnp.any(block), connected, lambda *a: jnp.full(p.shape, _INF),
                         p, fi.core_change, fi.core_ok, links, bars, block, fi.chosen, cfg.core_fraction,
                         fi.gray_change, fi.other_change, cfg.link_gate)
    else:
        b = strictly_above(p)  # floor = t > p
    b = jnp.where(sample_ok, b, _INF)
    outside = jnp.min(jnp.where(block, _INF, b))
    out = _vote_entry(b, cfg) if cfg.subcols > 1 else b
    return FillScores(out, outside, sample_ok, fi.s_gray, fi.gray, p)


def detect_at(scores: FillScores, threshold, cfg: pcam.PcamConfig) -> pcam.Detection:
    """The :class:`floorjax.pcam.detector.Detection` of ``detect_means(colour_means, threshold, cfg)`` from the
    frame's :func:`fill_scores` (bit-identical): one comparison per cell and the status bits."""
    t = jnp.asarray(threshold, jnp.float32)
    floor = t >= scores.bottleneck
    filtered = (~floor).astype(jnp.int8)
    status = (
        jnp.where(scores.sample_mean < cfg.min_sample, pcam.DARK_SAMPLE, 0)
        | jnp.where(scores.sample_ok, 0, pcam.NO_SAMPLE)
        | jnp.where(jnp.all(floor), pcam.ALL_FLOOR, 0)
        | jnp.where(t >= scores.outside, 0, pcam.NO_FLOOR_BUT_SAMPLE)
    ).astype(jnp.int32)
    return pcam.Detection(scores.means, scores.sample_mean, scores.pcam, filtered, status)


__all__ = ["FillScores", "bottleneck_map", "detect_at", "fill_scores", "product_entry", "strictly_above"]
