"""PCAM monocular floor detection over frame stacks (paper 000: "Real-Time Obstacle Avoidance Based on Floor
Detection for Mobile Robots").

Pipeline for one frame (all of it linear up to the cell means, so it is fused into two small matrices):

1. grayscale ``Y = 0.299 R + 0.587 G + 0.114 B`` (OpenCV's ``COLOR_BGR2GRAY`` / ``RGB2GRAY`` weights);
2. area resize to ``cfg.size`` (default 300 x 535, the paper's), with the weights of ``cv2.resize(...,
   interpolation=cv2.INTER_AREA)`` (fractional pixel weights when the scale is not an integer; OpenCV's
   2-tap "area" interpolation when either axis is upscaled);
3. keep the bottom half of the resized rows (rows ``size[0] // 2`` .. ``size[0] - 1``);
4. cut it into ``cfg.grid`` cells (default 37 rows x 5 columns); cell ``i`` covers resized rows
   ``[floor(i * n / R), floor((i + 1) * n / R))`` of the ``n`` kept rows (the same for columns), so sizes that do
   not divide evenly give cells whose sizes differ by one pixel and every pixel belongs to exactly one cell;
5. per-cell arithmetic mean (eq. 1);
6. PCAM ``p = |A - s(A)| / s(A) * 100`` against the sample segment ``s`` (eq. 2), filtered matrix
   ``FM = 0 (floor) where t > p else 1`` (eq. 3, the paper's convention: 0 = floor, 1 = not floor);
7. the threshold ``t`` is carried from frame to frame (``init / step / run``, ``lax.scan``).

Conventions: frames are ``(H, W, 3)`` or stacks ``(T, H, W, 3)`` in **RGB** order (floorjax's convention; OpenCV
files are BGR and must be converted by the caller, as ``floorjax pcam`` does), ``uint8`` or float on the same
0..255 scale. Cell means are float32 grey levels (0..255). Steps 1-5 are computed in float32 *without* the two
intermediate uint8 roundings OpenCV does (after ``cvtColor`` and after ``resize``); the cell means differ from an
OpenCV pipeline by a fraction of a grey level (tested to < 0.5).

Choices where the paper is vague (each is tested):

* **Black sample cell** (``s(A) = 0``): the denominator is ``max(s(A), cfg.min_sample)``,
  so a black floor still matches black cells and nothing divides by zero (1 grey level in :meth:`PcamConfig.paper`,
  25 by default); ``Info.status`` has ``DARK_SAMPLE``.
* **All-floor / all-obstacle frames**: ``var(FM) = 0``; both adaptive rules treat this as "low spread" and raise
  ``t`` (the paper's direction), and ``t`` is clipped to ``[cfg.t_min, cfg.t_max]``. The sample cell itself is
  always floor (``p = 0 < t``), so a frame whose sample cell is an obstacle cannot be recognised by the method;
  ``status`` flags ``ALL_FLOOR`` and ``NO_FLOOR_BUT_SAMPLE`` for the caller.
* **Contradictory rule text**: Algorithm 1 multiplies ``t`` by 1.1 when ``var(FM) <= v``; the text says "if the
  standard deviation of FM is low, t is increased by one unit, otherwise decreased by one unit" (and a later
  sentence says the reverse). ``rule="algorithm"`` is Algorithm 1, ``rule="text"`` the first sentence
  (``std(FM) <= sqrt(v)``: ``t + step``, else ``t - step``), ``rule="fixed"`` keeps ``t``.

Options beyond the paper (off in :meth:`PcamConfig.paper`, the plain transcription):

* ``chroma_weight``: a cell's PCAM becomes ``max(p_gray, chroma_weight * r * p_chroma)`` where ``p_chroma`` is the
  PCAM of the cell's mean chromaticity ``(R, G) / (R + G + B)`` (larger of the two); 0 = the paper. ``r`` is the
  chroma's reliability, ``clip(min(g, g_ref) / chroma_dark, 0, 1)`` of the two grey levels compared: chromaticity
  is a ratio of small noisy numbers in dark cells (the red chromaticity of home's dark carpet goes from 0.5 to 0.77
  along the floor), so the term fades out there (``chroma_dark = 0``: full weight everywhere). Used for the
  sample, the cells and the region-growing links alike (:func:`combined_change`).
* ``sample``: a block of cells ``(row0, row1, col0, col1)`` (half-open, negative rows count from the bottom)
  whose per-channel median (``sample_reduce="median"``) or mean is the sample value; default the paper's single
  bottom-middle cell.
* ``sample_mode="consensus"`` (the default): the sample segment is not assumed to be floor. The candidate cells
  are the bottom ``sample_rows`` rows (all columns; the very bottom rows of a registered or undistorted image are
  often a border, and the floor need not be under the middle column); each candidate counts the candidates that
  match it (combined grey/chroma PCAM below ``agree_threshold``); the one with the most support, less
  ``centre_penalty`` per column away from the middle (ties: nearest the bottom middle), and the candidates matching it form the sample group, whose mean colour is the sample value
  and whose cells seed the region growing. With fewer than ``min_support`` cells in the group the detector refuses:
  nothing is floor and ``status`` has ``NO_SAMPLE``.
* ``connect``: floor cells must be 4-connected to the sample block through floor cells (removes walls seen
  above obstacles, which look like the floor in grey level); with ``local_threshold`` a cell is entered only from
  a neighbour it matches within that PCAM (region growing), which follows lighting gradients along the floor.
* ``subcols``: every output cell column is split into ``subcols`` sub-columns, and the whole detector (sample,
  PCAM, region growing) runs on those narrower cells (:meth:`PcamConfig.cell_grid`, ``(R, C * subcols)``;
  :func:`colour_grid_means` returns their means); an output cell is floor when at least ``vote`` of its sub-columns
  are. The paper's 37 x 5 cells of a 640-pixel frame are 128 pixels wide: one cell mixes the floor with a leg, a
  chair leg or the foot of a wall, and its mean matches neither, so the cell flips with the threshold. The output
  (FM, avoidance, scoring) stays on ``cfg.grid``; ``Detection.means`` / ``pcam`` are on the sub-column cells.
  ``centre_penalty`` and ``min_support`` keep their units of output cells (the penalty is per output column, the
  support counts ``min_support * subcols`` sub-cells).
* ``texture`` (on by default, for the link guard only: the texture cell test, ``texture_weight`` /
  ``spread_weight``, is off because measured it did not help held out; ``experiments/pcam_accuracy.py`` →
  ``texture_ablation``): the cell inputs are :func:`cell_features` (colour means plus per-cell mean grey gradient
  magnitude and grey spread, computed in the same fused pass); ``texture_weight`` / ``spread_weight`` add the
  relative change of the gradient energy / grey std against the sample to the cell test (:func:`texture_term`),
  ``texture_link`` blocks a region-growing link where the gradient energy jumps between the two cells.
* the link knobs (issue 13: home's carpet is lit unevenly, 15 grey levels in front of the camera and 50-75 a few
  metres on, so the far carpet is 100-300 % off a dark sample, and its noisy dark sub-cells differ from their
  neighbours by more than 10 % of a small grey level): ``link_gate`` (on by default, 4) lets a cell entered
  through a region-growing link (not a seed, not a core cell) differ from the sample in grey by up to
  ``link_gate * t`` (its chroma / texture terms still under ``t``: lighting changes the grey level, not the
  chromaticity; :func:`link_floor`); ``link_min`` (on by default, 60) floors the grey denominator of the link test
  (a link between dark cells is judged on grey-level differences, 6 levels at 10 %, not on a percentage of 15);
  ``link_smooth`` (off by default) blends each value a link compares with its 3-cell segment across the move.
* the edge-orientation cue (issue 13, home frames 3-5: a dark sideboard and chair of the dark carpet's grey and
  colour, where the chroma term has faded out; all off by default, ``experiments/pcam_accuracy.py`` ->
  ``edge_ablation``: it lifts home in-sample, 0.72 -> 0.78, but lowers the held-out mean): ``edge_stride`` adds two
  stride-``s`` edge energies to :func:`cell_features` (the same fused pass), :func:`cell_orientation` their
  anisotropy (furniture fronts, legs and shadowed sides have vertical edges, a carpet's texture is isotropic);
  ``edge_weight`` / ``edge_dark`` / ``edge_smooth`` the cell test against the sample group's median anisotropy,
  faded out in bright cells, blended with its vertical 3-cell segment (:func:`edge_term`); ``edge_link`` a barrier
  the fill does not cross, core cells included (:func:`edge_barriers`); ``seed_mode`` seeds the fill from the
  chosen candidate alone or from the group cells connected to it through floor cells (:func:`fill_seeds`).

Everything here is a pure function of one frame (or one sequence); stacks use :func:`detect_stack` (a ``vmap``),
independent sequences ``jax.vmap(run, in_axes=(0, 0, None))``; nothing is jitted inside.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_finite, check_range
from floorjax.core.status import OK as OK
from floorjax.core.status import StatusFlags

GRAY_WEIGHTS = (0.299, 0.587, 0.114)  # R, G, B (OpenCV's RGB2GRAY / BGR2GRAY coefficients)

#: bit flags of ``Detection.status`` / ``Info.status`` (``OK`` = 0: none set)
STATUS = StatusFlags(
    "pcam",
    DARK_SAMPLE="the sample cell was darker than min_sample: the PCAM denominator was clamped",
    ALL_FLOOR="every cell is floor",
    NO_FLOOR_BUT_SAMPLE="only the sample block is floor",
    CLIPPED="the threshold update hit t_min or t_max",
    NO_SAMPLE="consensus sample: fewer than min_support bottom cells agree, nothing was called floor",
)
DARK_SAMPLE, ALL_FLOOR, NO_FLOOR_BUT_SAMPLE, CLIPPED, NO_SAMPLE = (
    STATUS.DARK_SAMPLE, STATUS.ALL_FLOOR, STATUS.NO_FLOOR_BUT_SAMPLE, STATUS.CLIPPED, STATUS.NO_SAMPLE)
SAMPLE_MODES = ("fixed", "consensus")
SEED_MODES = ("group", "best", "component")

RULES = ("fixed", "algorithm", "text")


def _leaf(v):
    return jnp.asarray(v, jnp.float32)


class PcamConfig(eqx.Module):
    """PCAM configuration.

    The defaults are what ``experiments/pcam_accuracy.py``'s rule (fixed before the held-out scores were seen:
    the best mean among the candidates at least as good as the paper's method on every dataset) chooses on the six
    real datasets: each of the paper's 5 output columns split into 5 sub-columns (37 x 25 cells compared, an
    output cell floor when at least half of its sub-columns are); a consensus sample over the bottom 8 cell rows
    (the sample segment is not assumed floor; ``NO_SAMPLE`` when fewer than 4 x 5 cells agree within 10 %); grey
    PCAM combined with 2 x the chromaticity PCAM faded in cells darker than grey level 120; region growing from the
    sample group with a 10 % neighbour threshold (its grey denominator at least 60 grey levels, ``link_min``) and a
    link guard (``texture_link`` 0.2: no growing across a jump in gradient energy, fixed beforehand on the demo's
    synthetic box, whose blurred edge the fill climbs without it); a cell entered through a link may differ from
    the sample in grey by up to 4 t (``link_gate``: in effect only the chroma / texture terms bound a linked cell
    brighter than the sample, a darker one is under 100 % anyway; home's far carpet, 3-5 x the near carpet's grey
    in its dark frames, is reached); cells whose grey is within 0.5 t of the sample and whose chroma term is within
    the neighbour threshold always join; no centre penalty; initial ``t = 60``, Algorithm 1's update. Cell
    accuracy over the six real datasets 0.933 held out (leave-one-dataset-out, the same rule per fold; home 0.722,
    still the weak one: dark furniture of the dark carpet's grey and colour, which the fill reaches from carpet
    seeds; the other five datasets cannot tell ``link_gate`` 2 from 4, so home's fold keeps 2), 0.938 in-sample
    (home 0.754); paper 0.67. :meth:`link_gated` is the previous default (``link_gate`` 2: 0.920 held out, 0.933
    in-sample), :meth:`texture_guarded` the one before (0.886 held out, 0.919 in-sample), :meth:`paper_cells`
    the one before that (the paper's
    37 x 5 cells: 0.77 held out), :meth:`subcolumns` :meth:`texture_guarded` without the link guard,
    :meth:`paper` the plain transcription, :meth:`fixed_sample` an earlier default (tuned on the PCL frames).

    Static fields set shapes or Python branches (changing them recompiles); numeric knobs
    are float32 array leaves (sweepable with ``vmap``).

    Fields:
      size: ``(rows, cols)`` of the area-resized image (static), the paper's 300 x 535.
      grid: ``(rows, cols)`` cells over the bottom half (static), the paper's 37 x 5.
      sample: ``(row0, row1, col0, col1)`` cell block of the sample segment (static, half-open, negative rows from
        the bottom) or ``None`` for the paper's bottom row, middle column.
      sample_reduce: ``"mean"`` or ``"median"`` over the sample block's cells (static; ``"fixed"`` mode).
      sample_mode: ``"fixed"`` (the block ``sample``; the paper) or ``"consensus"`` (module docstring; static).
      sample_rows: bottom cell rows holding the consensus candidates (static; all rows of a smaller grid).
      rule: threshold update ``"fixed" | "algorithm" | "text"`` (static).
      connect: keep only floor cells 4-connected to the sample block (static).
      threshold: initial threshold ``t`` (percent); 40 in :meth:`paper` (the paper's value), 60 in the default
        configuration, where ``p`` also holds the weighted chroma term (chosen on the real frames, see above).
      ref_variance: ``v`` of Algorithm 1 (variance of the 0/1 FM; the text rule compares ``std`` with ``sqrt(v)``).
      growth: Algorithm 1's factor (``t <- t * (1 + growth)``), 0.1.
      step_size: the text rule's unit (percent points), 1.
      t_min, t_max: clip range of ``t`` after every update.
      min_sample: floor of the PCAM denominator (grey levels), see the module docstring (1 in :meth:`paper`; 25 by
        default, so a few grey levels of noise on a dark carpet is not a large percentage change).
      chroma_weight: weight of the chromaticity PCAM (0 = the paper's grey-only method).
      chroma_dark: grey level (0..255) under which the chroma term fades linearly to 0 (the darker of the two
        cells compared sets it: chromaticity is noise in dark cells); 0 = the chroma term at full weight.
      local_threshold: with ``connect``, the largest PCAM (percent) between a cell and the neighbour it is reached
        from (region growing); 1e9 means plain connectivity.
      core_fraction: with ``connect``, cells whose PCAM is below ``core_fraction * t`` join from any floor
        neighbour whatever the local change (a textured floor never cuts the growth); 0 = off.
      core_chroma: the core test on the grey PCAM alone, and a core cell's weighted chroma term against the sample
        must also be under ``local_threshold`` (static; off in :meth:`fixed_sample`): grout lines and texture change
        the grey level, not the chromaticity, while a grey box on a tinted floor differs in chromaticity only, so it
        cannot slip in as a core cell.
      agree_threshold: consensus sample: the PCAM (percent, grey/chroma combined) under which two candidate
        cells match.
      min_support: consensus sample: the fewest cells the sample group must hold, else ``NO_SAMPLE``.
      centre_penalty: consensus sample: support (cells) a candidate loses per column away from the middle (the
        robot looks where it drives: the floor is most likely in front of it).
      subcols: sub-columns per output cell column the detector works on (static; 1 = the paper's cells; module
        docstring); ``vote``: the fraction of an output cell's sub-columns that must be floor for it to be floor.
      texture: take :func:`cell_features` (colour + texture) as cell inputs (static; on by default for the link
        guard ``texture_link``).
      texture_weight, spread_weight: weights of the gradient-energy / grey-std relative change (percent) against
        the sample in the cell test (:func:`texture_term`; 0 = off); ``texture_down``: 1 counts less texture than
        the sample as a change too, 0 only more; ``texture_min``: floor of their denominators (grey levels).
      texture_link: weight of the gradient-energy jump (percent of the larger of the two cells) a region-growing
        link must keep under ``local_threshold`` (0 = off).
      link_gate: with ``connect``, a cell entered through a link needs its grey PCAM under ``link_gate * t`` (and
        its chroma / texture terms under ``t``) instead of its combined PCAM under ``t`` (1 = off; >= 1).
      link_min: floor of the grey denominator of the link test (grey levels; ``max(min_sample, link_min)``).
      link_smooth: ``w`` in ``[0, 1]``: each value a link compares is ``(1 - w) x + w * mean3(x)`` over the cell's
        3-cell segment across the move (0 = the cells themselves).
      edge_stride: with ``texture``, the pixel stride ``s`` of the edge-orientation channels of
        :func:`cell_features` (static; 0 = off, the features keep their 5 channels): per cell the mean
        ``|Y(u + s, v) - Y(u, v)|`` (vertical edges) and ``|Y(u, v + s) - Y(u, v)|`` (horizontal edges), in the same
        fused pass; :func:`cell_orientation` turns them into the cell's edge anisotropy ``a`` in ``[-1, 1]``.
      seed_mode: the region growing's seeds (static; :func:`fill_seeds`): ``"group"`` the sample block / consensus
        group (the default), ``"best"`` the chosen candidate cell alone, ``"component"`` the group cells connected
        to it through floor cells. The sample value is the whole group's either way.
      edge_weight: weight of the orientation term (:func:`edge_term`): ``edge_weight * max(a - a_sample, 0) *
        100`` percent, so a cell whose edges are more vertical than the sample's (furniture fronts, legs, wood grain;
        a carpet's fine texture is isotropic) is not floor at ``t`` below it (0 = off; needs ``edge_stride > 0``).
      edge_dark: grey level (0..255) above which the orientation term fades linearly to 0 (the darker of the two
        cells compared sets it: the complement of ``chroma_dark``, the structure cue where the colour cue is noise);
        0 = the term at full weight everywhere.
      edge_link: weight of the anisotropy jump a region-growing link must keep under ``local_threshold``:
        ``edge_link * max(a - a_from, 0) * 100`` (a cell much more vertical than its neighbour, the edge of a
        sideboard or a leg, is not entered from it; a floor whose seams turn vertical slowly still is; 0 = off).
      edge_smooth: ``w`` in ``[0, 1]``: each cell's anisotropy is ``(1 - w) a + w * mean3(a)`` over the cell and the
        cells above and below it (a vertical edge runs through a column of cells; noise does not), 0 = the cell's.
    """

    size: tuple[int, int] = eqx.field(static=True, default=(300, 535))
    grid: tuple[int, int] = eqx.field(static=True, default=(37, 5))
    sample: tuple[int, int, int, int] | None = eqx.field(static=True, default=None)
    sample_reduce: str = eqx.field(static=True, default="mean")
    sample_mode: str = eqx.field(static=True, default="consensus")
    sample_rows: int = eqx.field(static=True, default=8)
    rule: str = eqx.field(static=True, default="algorithm")
    connect: bool = eqx.field(static=True, default=True)
    core_chroma: bool = eqx.field(static=True, default=True)
    threshold: Float[Array, ""] = eqx.field(converter=_leaf, default=60.0)
    ref_variance: Float[Array, ""] = eqx.field(converter=_leaf, default=0.05)
    growth: Float[Array, ""] = eqx.field(converter=_leaf, default=0.1)
    step_size: Float[Array, ""] = eqx.field(converter=_leaf, default=1.0)
    t_min: Float[Array, ""] = eqx.field(converter=_leaf, default=5.0)
    t_max: Float[Array, ""] = eqx.field(converter=_leaf, default=150.0)
    min_sample: Float[Array, ""] = eqx.field(converter=_leaf, default=25.0)
    chroma_weight: Float[Array, ""] = eqx.field(converter=_leaf, default=2.0)
    chroma_dark: Float[Array, ""] = eqx.field(converter=_leaf, default=120.0)
    local_threshold: Float[Array, ""] = eqx.field(converter=_leaf, default=10.0)
    core_fraction: Float[Array, ""] = eqx.field(converter=_leaf, default=0.5)
    agree_threshold: Float[Array, ""] = eqx.field(converter=_leaf, default=10.0)
    min_support: Float[Array, ""] = eqx.field(converter=_leaf, default=4.0)
    centre_penalty: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    subcols: int = eqx.field(static=True, default=5)
    texture: bool = eqx.field(static=True, default=True)
    texture_weight: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    spread_weight: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    texture_min: Float[Array, ""] = eqx.field(converter=_leaf, default=4.0)
    texture_down: Float[Array, ""] = eqx.field(converter=_leaf, default=1.0)
    texture_link: Float[Array, ""] = eqx.field(converter=_leaf, default=0.2)
    vote: Float[Array, ""] = eqx.field(converter=_leaf, default=0.5)
    link_gate: Float[Array, ""] = eqx.field(converter=_leaf, default=4.0)
    link_min: Float[Array, ""] = eqx.field(converter=_leaf, default=60.0)
    link_smooth: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    edge_stride: int = eqx.field(static=True, default=0)
    seed_mode: str = eqx.field(static=True, default="group")
    edge_weight: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    edge_smooth: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    edge_link: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)
    edge_dark: Float[Array, ""] = eqx.field(converter=_leaf, default=0.0)

    @classmethod
    def paper(cls, **kw) -> PcamConfig:
        """The plain transcription of paper 000: grey only, single bottom-middle sample cell, no connectivity,
        Algorithm 1's update. Keyword arguments override fields."""
        base = {"sample": None, "sample_reduce": "mean", "sample_mode": "fixed", "connect": False, "chroma_weight": 0.0,
                "min_sample": 1.0, "chroma_dark": 0.0, "rule": "algorithm", "threshold": 40.0, "local_threshold": 1e9,
                "core_fraction": 0.0, "subcols": 1, "texture": False, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
        base.update(kw)
        return cls(**base)

    @classmethod
    def link_gated(cls, **kw) -> PcamConfig:
        """The previous default: the link gate at 2 t (``link_gate`` 2), everything else as the default; 0.920 held
        out, 0.933 in-sample (home 0.722). Keyword arguments override fields."""
        base = {"link_gate": 2.0}
        base.update(kw)
        return cls(**base)

    @classmethod
    def texture_guarded(cls, **kw) -> PcamConfig:
        """The default before the link knobs (before :meth:`link_gated`): chroma faded under grey 60, centre
        penalty 1, no link gate (``link_gate`` 1) and the link's grey denominator at ``min_sample`` (``link_min`` 0);
        0.886 held out, 0.919 in-sample (home 0.695). Keyword arguments override fields."""
        base = {"chroma_dark": 60.0, "centre_penalty": 1.0, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
        base.update(kw)
        return cls(**base)

    @classmethod
    def subcolumns(cls, **kw) -> PcamConfig:
        """:meth:`texture_guarded` without its link guard (``texture`` off, ``texture_link`` 0): the rule's choice
        over the same grid without the guard (0.874 held out, 0.918 in-sample); it climbs a blurred box edge on the
        demo's synthetic approach. Keyword arguments override fields."""
        base = {"texture": False, "texture_link": 0.0, "chroma_dark": 60.0, "centre_penalty": 1.0, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
        base.update(kw)
        return cls(**base)

    @classmethod
    def paper_cells(cls, **kw) -> PcamConfig:
        """The previous default, at the paper's 37 x 5 cells: consensus sample (4 cells within 20 %), chroma faded
        under grey 120, core cells within 0.3 t, ``t = 80`` (0.850 in-sample, 0.759 held out as that landing chose
        it). Keyword arguments override fields."""
        base = {"subcols": 1, "texture": False, "texture_link": 0.0, "threshold": 80.0, "chroma_dark": 120.0,
                "agree_threshold": 20.0, "core_fraction": 0.3, "centre_penalty": 1.0, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
        base.update(kw)
        return cls(**base)

    @classmethod
    def consensus(cls, **kw) -> PcamConfig:
        """A grey-only consensus-sample variant (an earlier all-six-datasets choice by mean accuracy: t = 60,
        10 % agreement and neighbour thresholds, no chroma term, no centre penalty). Kept for comparison: without
        the chroma term it cannot see a grey box on a grey-ish floor. Keyword arguments override fields."""
        base = {"sample_mode": "consensus", "sample_rows": 8, "threshold": 60.0, "local_threshold": 10.0,
                "chroma_weight": 0.0, "chroma_dark": 0.0, "core_fraction": 0.3, "min_sample": 25.0,
                "agree_threshold": 10.0, "centre_penalty": 0.0, "min_support": 4.0, "core_chroma": False,
                "subcols": 1, "texture": False, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
        base.update(kw)
        return cls(**base)

    @classmethod
    def fixed_sample(cls, **kw) -> PcamConfig:
        """The earlier default (chosen on the five PCL frames): the paper's fixed bottom-middle sample cell, grey +
        6 x chroma PCAM at full weight, region growing with a 20 % neighbour threshold, cells below 0.5 t always
        join, ``t = 60``. Keyword arguments override fields."""
        base = {"sample_mode": "fixed", "threshold": 60.0, "min_sample": 1.0, "chroma_weight": 6.0, "chroma_dark": 0.0,
                "local_threshold": 20.0, "core_fraction": 0.5, "core_chroma": False, "subcols": 1, "texture": False,
                "centre_penalty": 1.0, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
        base.update(kw)
        return cls(**base)

    def cell_grid(self) -> tuple[int, int]:
        """``(rows, cols * subcols)``: the cells the detector compares (each output column split into ``subcols``
        sub-columns; the paper's grid when ``subcols = 1``)."""
        return self.grid[0], self.grid[1] * self.subcols

    def sample_block(self) -> tuple[int, int, int, int]:
        """The sample block as non-negative half-open ranges ``(row0, row1, col0, col1)`` of :meth:`cell_grid`
        cells (``sample`` is given in output cells; its columns are multiplied by ``subcols``)."""
        rows, cols = self.grid
        k = self.subcols
        if self.sample is None:
            return rows - 1, rows, (cols // 2) * k, (cols // 2 + 1) * k
        r0, r1, c0, c1 = self.sample
        r0 = r0 + rows if r0 < 0 else r0
        r1 = r1 + rows if r1 <= 0 else r1
        return r0, r1, c0 * k, c1 * k


def output_cells(cfg: PcamConfig) -> PcamConfig:
    """``cfg`` with ``subcols = 1``: :func:`grid_means` / :func:`colour_grid_means` of it are on the output cells
    ``cfg.grid`` (the FM's cells; e.g. to average a truth mask per output cell), not on the sub-column cells."""
    return dataclasses.replace(cfg, subcols=1)


def validate(cfg: PcamConfig) -> PcamConfig:
    """Boundary checks of a configuration (static fields always; leaves when concrete). Returns ``cfg``."""
    for name, pair in (("size", cfg.size), ("grid", cfg.grid)):
        if len(pair) != 2 or any((not isinstance(v, (int, np.integer))) or v <= 0 for v in pair):
            raise ValueError(f"cfg.{name}: expected two positive ints (rows, cols), got {pair!r}")
    kept = cfg.size[0] - cfg.size[0] // 2
    if not (isinstance(cfg.subcols, (int, np.integer)) and cfg.subcols >= 1):
        raise ValueError(f"cfg.subcols: expected an int >= 1, got {cfg.subcols!r}")
    if cfg.grid[0] > kept or cfg.cell_grid()[1] > cfg.size[1]:
        raise ValueError(
            f"cfg.grid: expected at most {kept} x {cfg.size[1]} cells (bottom half of a {cfg.size[0]} x "
            f"{cfg.size[1]} image), got {cfg.grid[0]} x {cfg.grid[1]} (x {cfg.subcols} sub-columns)"
        )
    r0, r1, c0, c1 = cfg.sample_block()
    if not (0 <= r0 < r1 <= cfg.grid[0] and 0 <= c0 < c1 <= cfg.cell_grid()[1]):
        raise ValueError(f"cfg.sample: expected a non-empty cell block inside the {cfg.grid} grid, got {cfg.sample!r}")
    if cfg.rule not in RULES:
        raise ValueError(f"cfg.rule: expected one of {RULES}, got {cfg.rule!r}")
    if cfg.sample_mode not in SAMPLE_MODES:
        raise ValueError(f"cfg.sample_mode: expected one of {SAMPLE_MODES}, got {cfg.sample_mode!r}")
    if not (isinstance(cfg.sample_rows, (int, np.integer)) and cfg.sample_rows >= 1):
        raise ValueError(f"cfg.sample_rows: expected an int >= 1, got {cfg.sample_rows!r}")
    if cfg.seed_mode not in SEED_MODES:
        raise ValueError(f"cfg.seed_mode: expected one of {SEED_MODES}, got {cfg.seed_mode!r}")
    if cfg.sample_reduce not in ("mean", "median"):
        raise ValueError(f"cfg.sample_reduce: expected 'mean' or 'median', got {cfg.sample_reduce!r}")
    check_range("cfg.threshold", cfg.threshold, 0.0, lo_open=True)
    check_range("cfg.t_min", cfg.t_min, 0.0, lo_open=True)
    check_range("cfg.t_max", cfg.t_max, 0.0, lo_open=True)
    check_range("cfg.min_sample", cfg.min_sample, 0.0, lo_open=True)
    check_range("cfg.chroma_weight", cfg.chroma_weight, 0.0)
    check_range("cfg.chroma_dark", cfg.chroma_dark, 0.0)
    check_range("cfg.ref_variance", cfg.ref_variance, 0.0)
    check_range("cfg.link_gate", cfg.link_gate, 1.0)
    check_range("cfg.link_min", cfg.link_min, 0.0)
    check_range("cfg.link_smooth", cfg.link_smooth, 0.0, 1.0)
    if not (isinstance(cfg.edge_stride, (int, np.integer)) and cfg.edge_stride >= 0):
        raise ValueError(f"cfg.edge_stride: expected an int >= 0 (0 = off), got {cfg.edge_stride!r}")
    if cfg.edge_stride and not cfg.texture:
        raise ValueError(f"cfg.edge_stride: expected 0 when cfg.texture is False (the edge channels are texture "
                         f"features), got {cfg.edge_stride}")
    check_range("cfg.edge_weight", cfg.edge_weight, 0.0)
    check_range("cfg.edge_smooth", cfg.edge_smooth, 0.0, 1.0)
    check_range("cfg.edge_link", cfg.edge_link, 0.0)
    check_range("cfg.edge_dark", cfg.edge_dark, 0.0)
    return cfg


# ----------------------------------------------------------------------------------------------------------------
# resize + grid weights (numpy, built once per (input shape, config) at trace time)


def area_resize_weights(n_in: int, n_out: int) -> np.ndarray:
    """``(n_out, n_in)`` weights of OpenCV's INTER_AREA along one axis when downscaling (``n_in >= n_out``).

    Output pixel ``d`` averages the input interval ``[d * s, (d + 1) * s)`` with ``s = n_in / n_out``; input pixel
    ``i`` covers ``[i, i + 1)`` and gets the length of the overlap divided by ``s`` (fractional at both ends when
    ``s`` is not an integer). Rows sum to 1.
    """
    s = n_in / n_out
    lo = np.arange(n_out, dtype=np.float64)[:, None] * s
    hi = lo + s
    i = np.arange(n_in, dtype=np.float64)[None, :]
    overlap = np.clip(np.minimum(hi, i + 1) - np.maximum(lo, i), 0.0, None)
    return overlap / s


def area_upscale_weights(n_in: int, n_out: int) -> np.ndarray:
    """``(n_out, n_in)`` weights OpenCV's INTER_AREA uses along one axis when *either* axis is upscaled: a 2-tap
    interpolation (``sx = floor(d * s)``, ``f = (d + 1) - (sx + 1) / s`` taken modulo 1, 0 when negative)."""
    scale = n_in / n_out
    inv = n_out / n_in
    w = np.zeros((n_out, n_in))
    for d in range(n_out):
        sx = int(np.floor(d * scale))
        fx = (d + 1) - (sx + 1) * inv
        fx = 0.0 if fx <= 0 else fx - np.floor(fx)
        if sx >= n_in - 1:
            w[d, n_in - 1] = 1.0
        else:
            w[d, sx] += 1.0 - fx
            w[d, sx + 1] += fx
    return w


def resize_weights(in_hw: tuple[int, int], out_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Row and column weight matrices ``(Wy (h_out, h_in), Wx (w_out, w_in))`` with
    ``cv2.resize(img, (w_out, h_out), interpolation=INTER_AREA) ~= Wy @ img @ Wx.T``."""
    (hi, wi), (ho, wo) = in_hw, out_hw
    if hi >= ho and wi >= wo:
        return area_resize_weights(hi, ho), area_resize_weights(wi, wo)
    return area_upscale_weights(hi, ho), area_upscale_weights(wi, wo)


def cell_edges(n: int, cells: int) -> np.ndarray:
    """``cells + 1`` integer boundaries ``floor(i * n / cells)`` (cell ``i`` is ``[e[i], e[i+1])``)."""
    return (np.arange(cells + 1) * n) // cells


def cell_average_matrix(n: int, cells: int) -> np.ndarray:
    """``(cells, n)`` matrix averaging each cell's pixels (rows sum to 1)."""
    e = cell_edges(n, cells)
    m = np.zeros((cells, n))
    for i in range(cells):
        m[i, e[i] : e[i + 1]] = 1.0 / (e[i + 1] - e[i])
    return m


@functools.lru_cache(maxsize=64)
def fused_weights(in_hw: tuple[int, int], size: tuple[int, int], grid: tuple[int, int]):
    """Per-axis maps from input pixels straight to cells: resize, keep bottom half, cell average.

    Returns ``(My (R, h1 - h0), Mx (C, W), h0, h1)`` (float64 numpy): cell means of an ``(H, W)`` channel are
    ``My @ x[h0:h1] @ Mx.T``; input rows outside ``[h0, h1)`` do not contribute (they only feed the top half).
    """
    wy, wx = resize_weights(in_hw, size)
    top = size[0] // 2
    my = cell_average_matrix(size[0] - top, grid[0]) @ wy[top:]
    mx = cell_average_matrix(size[1], grid[1]) @ wx
    nz = np.nonzero(np.abs(my).sum(0) > 0)[0]
    h0, h1 = int(nz[0]), int(nz[-1]) + 1
    return my[:, h0:h1], mx, h0, h1


# ----------------------------------------------------------------------------------------------------------------
# grid means


def _check_frames(frames, cfg: PcamConfig, name: str = "frames"):
    check_array(name, frames, ndim=(3, 4))
    if frames.shape[-1] != 3:
        raise ValueError(f"{name}: expected 3 colour channels (RGB) in the last axis, got shape {tuple(frames.shape)}")
    kind = np.dtype(frames.dtype).kind
    if not (str(frames.dtype) == "uint8" or kind == "f"):
        raise ValueError(f"{name}: expected dtype uint8 (or float on the 0..255 scale), got {frames.dtype}")
    if frames.ndim == 4 and frames.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty stack, got shape {tuple(frames.shape)}")
    if frames.shape[-3] == 0 or frames.shape[-2] == 0:
        raise ValueError(f"{name}: expected a non-empty image, got shape {tuple(frames.shape)}")
    if kind == "f":
        check_finite(name, frames)
    validate(cfg)
    h, w = frames.shape[-3], frames.shape[-2]
    if h - h // 2 < cfg.grid[0] or w < cfg.cell_grid()[1]:
        raise ValueError(
            f"{name}: expected an image whose bottom half has at least {cfg.grid[0]} x {cfg.cell_grid()[1]} pixels "
            f"(one per cell of cfg.cell_grid()), got {h} x {w}"
        )
    return frames


def colour_grid_means(frames, cfg: PcamConfig, *, order: str = "rgb") -> Float[Array, "*t R C 3"]:
    """Per-cell mean R, G, B (0..255 float32) of the bottom half of the area-resized frame(s).

    Args:
      frames: ``(H, W, 3)`` or ``(T, H, W, 3)``, uint8 or float (0..255), RGB order.
      cfg: uses ``size`` and ``grid`` (static).
      order: ``"rgb"`` (floorjax's convention) or ``"bgr"`` for frames straight from OpenCV; the channel swap is
        folded into the output (no copy of the frames). The result is RGB means either way.

    Returns:
      ``(R, C, 3)`` or ``(T, R, C, 3)`` float32. One fused linear map per axis (resize weights composed with the
      cell averaging): the row map as weighted adds of input rows (it is banded), the column map as one matmul,
      over the whole stack. uint8 frames area-downscaled by a rational factor (480 -> 300 rows: 8 / 5) sum their
      rows exactly in integers first (:func:`_int_row_bands`); the means equal the float map's to float rounding
      (tested to 1e-4 grey levels).
    """
    _check_frames(frames, cfg)
    if order not in ("rgb", "bgr"):
        raise ValueError(f"order: expected 'rgb' or 'bgr', got {order!r}")
    out = _colour_grid_means(frames, cfg.size, cfg.cell_grid())
    return out[..., ::-1] if order == "bgr" else out


@functools.lru_cache(maxsize=64)
def _row_bands(in_hw: tuple[int, int], size: tuple[int, int], grid: tuple[int, int]):
    """Per cell row: ``((input_row, weight), ...)`` with the non-zero weights of the fused row map."""
    my, _, h0, _ = fused_weights(in_hw, size, grid)
    return tuple(tuple((h0 + int(h), float(my[r, h])) for h in np.nonzero(my[r])[0]) for r in range(my.shape[0]))


@functools.lru_cache(maxsize=64)
def _int_row_bands(in_hw: tuple[int, int], size: tuple[int, int], grid: tuple[int, int]):
    """The fused row map as small integers, or ``None``: ``(bands, scales, dtype)`` with, per cell row ``r``,
    ``bands[r] = ((input_row, k), ...)`` and ``my[r, h] = k / scales[r]`` exactly.

    When the rows are area-downscaled by a rational factor ``s = h_in / h_out = p / q`` (reduced), a resized row
    covers input pixels in multiples of ``1 / q``, so the weight of input row ``h`` in cell row ``r`` (``n_r`` resized
    rows) is ``k / (s * n_r * q)`` with an integer ``k`` in ``0 .. q`` (``q`` for rows inside the cell, less at its two
    ends). The uint8 rows then sum exactly in integers (``dtype`` uint16: ``255 * sum(k) < 2**16``; the float32
    conversion of the sum is exact too) and one float scale per cell row follows. ``None`` when the map is not of
    that form (upscaling) or the sums would not fit uint16 (a large ``q`` or tall cells: int32 sums, measured, are
    slower on XLA:CPU than the float rows)."""
    from fractions import Fraction

    (hi, wi), (ho, wo) = in_hw, size
    if not (hi >= ho and wi >= wo):  # the 2-tap upscale weights are not area sums
        return None
    q = Fraction(hi, ho).denominator
    n = np.diff(cell_edges(size[0] - size[0] // 2, grid[0]))
    bands, scales, total = [], [], 0
    for r, band in enumerate(_row_bands(in_hw, size, grid)):
        scale = hi / ho * int(n[r]) * q
        ks = [(row, round(w * scale)) for row, w in band]
        if any(abs(k - w * scale) > 1e-6 * scale for (_, w), (_, k) in zip(band, ks)):
            return None
        ks = [(row, k) for row, k in ks if k > 0]  # weights of ~1e-16 (rounding in the composed map) are no pixel
        bands.append(tuple(ks))
        scales.append(scale)
        total = max(total, sum(k for _, k in ks))
    if 255 * total >= 2**16:  # int32 sums are exact too, but measured slower than the float rows on XLA:CPU
        return None
    return tuple(bands), np.asarray(scales, np.float64), jnp.uint16


def _int_band_sums(flat, bands, dtype):
    """``(..., R, K)`` integer weighted row sums ``sum_h k_h * flat[..., h, :]`` of uint8 ``(..., H, K)`` rows, one per
    cell row of ``bands`` (:func:`_int_row_bands`): the run of rows with the band's largest ``k`` (the rows inside
    the cell) as one integer sum times ``k``, the end rows as ``k * row``."""
    parts = []
    for band in bands:
        kmax = max(k for _, k in band)
        inner = [row for row, k in band if k == kmax]
        if inner == list(range(inner[0], inner[-1] + 1)):
            acc = jnp.sum(flat[..., inner[0]:inner[-1] + 1, :], axis=-2, dtype=dtype)
            acc = acc if kmax == 1 else acc * dtype(kmax)
            rest = [(row, k) for row, k in band if k != kmax]
        else:
            acc, rest = None, band
        for row, k in rest:
            term = flat[..., row, :].astype(dtype)
            term = term if k == 1 else term * dtype(k)
            acc = term if acc is None else acc + term
        parts.append(acc)
    return jnp.stack(parts, axis=-2)


def _colour_grid_means(frames, size, grid):
    frames = jnp.asarray(frames)
    h, w = frames.shape[-3], frames.shape[-2]
    _, mx, _, _ = fused_weights((h, w), tuple(size), tuple(grid))
    rows, cols = grid
    lead = frames.shape[:-3]
    flat = frames.reshape(*lead, h, w * 3)
    # columns: one small GEMM; kron with the 3x3 identity keeps the channels apart
    kx = np.kron(mx.T, np.eye(3))  # (W*3, C*3)
    n_pad = -(-kx.shape[1] // 16) * 16  # zero columns up to a multiple of 16: ~2x faster XLA:CPU GEMM (15 -> 16)
    kx = jnp.asarray(np.pad(kx, ((0, 0), (0, n_pad - kx.shape[1]))), jnp.float32)
    ib = _int_row_bands((h, w), tuple(size), tuple(grid)) if frames.dtype == jnp.uint8 else None
    if ib is not None:
        # uint8 frames, rational area downscale: each cell row's input rows summed exactly in integers (uint16: half
        # the bytes of float32, no per-row float multiply), one float conversion, the column GEMM, then the cell row's
        # scale on the small (R, C * 3) result; ~2x faster than the float rows below, equal to float rounding
        bands, scales, dtype = ib
        z = _int_band_sums(flat, bands, dtype).astype(jnp.float32)  # (*lead, R, W*3)
        y = jnp.matmul(z, kx, precision=jax.lax.Precision.HIGHEST)[..., : cols * 3]
        y = y * jnp.asarray(1.0 / scales, jnp.float32)[:, None]
        return y.reshape(*lead, rows, cols, 3)
    # rows: each cell row is a weighted sum of a few input rows (the fused map is banded); written as explicit
    # adds of whole rows, XLA fuses the uint8 -> float32 conversion into one pass over the bottom half
    # (a dense (R x H) matmul is several times slower on CPU for these skinny shapes)
    parts = []
    for band in _row_bands((h, w), tuple(size), tuple(grid)):
        acc = None
        for row, wt in band:
            term = flat[..., row, :].astype(jnp.float32) * np.float32(wt)
            acc = term if acc is None else acc + term
        parts.append(acc)
    z = jnp.stack(parts, axis=-2)  # (*lead, R, W*3)
    y = jnp.matmul(z, kx, precision=jax.lax.Precision.HIGHEST)[..., : cols * 3]
    return y.reshape(*lead, rows, cols, 3)


def to_gray(rgb_means: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Grey level of RGB values (OpenCV weights); exact for cell means since the whole map is linear."""
    wts = jnp.asarray(GRAY_WEIGHTS, jnp.float32)
    return jnp.sum(rgb_means * wts, axis=-1)


def grid_means(frames, cfg: PcamConfig) -> Float[Array, "*t R C"]:
    """Per-cell mean grey level (eq. 1) of the bottom half of the area-resized frame(s): ``(R, C)`` or
    ``(T, R, C)`` float32 in 0..255. See :func:`colour_grid_means` for the arguments."""
    return to_gray(colour_grid_means(frames, cfg))


#: channels of :func:`cell_features`: mean R, G, B, mean grey squared, mean grey gradient magnitude (and, with
#: ``cfg.edge_stride``, ``N_EDGE_FEATURES``: the two stride-``s`` edge energies)
N_FEATURES = 5
N_EDGE_FEATURES = 7


def n_features(cfg: PcamConfig) -> int:
    """Channels of :func:`cell_inputs` for ``cfg``: 3 (colour), 5 (``texture``) or 7 (``texture`` with
    ``edge_stride``)."""
    if not cfg.texture:
        return 3
    return N_EDGE_FEATURES if cfg.edge_stride else N_FEATURES


def _stride_diff(y, s: int, axis: int):
    """``|y(i + s) - y(i)|`` along ``axis`` (the last ``s`` positions take the backward difference ``|y(i) -
    y(i - s)|``, so every position has a value and the shape is kept; needs ``s < y.shape[axis]``)."""
    n = y.shape[axis]
    d = jnp.abs(jax.lax.slice_in_dim(y, s, n, axis=axis) - jax.lax.slice_in_dim(y, 0, n - s, axis=axis))
    return jnp.concatenate([d, jax.lax.slice_in_dim(d, n - 2 * s, n - s, axis=axis)], axis=axis)


def cell_features(frames, cfg: PcamConfig, *, order: str = "rgb") -> Float[Array, "*t R C 5"]:
    """Per-cell colour and texture statistics of the bottom half of the frame(s), in one pass.

    Channels (last axis): mean R, G, B (exactly :func:`colour_grid_means`), mean of the squared grey level
    (``cell std = sqrt(E[Y^2] - E[Y]^2)``, grey levels) and mean grey gradient magnitude ``|dY/dx| + |dY/dy|``
    (forward differences at the input resolution, grey levels per input pixel; the last column / row has no forward
    neighbour and contributes 0 there). With ``cfg.edge_stride = s > 0`` two more channels: the mean vertical-edge
    energy ``|Y(u + s, v) - Y(u, v)|`` and horizontal-edge energy ``|Y(u, v + s) - Y(u, v)|`` (grey levels, ``u`` the
    column; the last ``s`` columns / image rows take the backward difference). All are area means with the same
    fused resize + cell weights as the colour means, in one pass over the band. ``frames`` ``(H, W, 3)`` /
    ``(T, H, W, 3)`` as for :func:`colour_grid_means`; returns ``(..., R, C, n_features(cfg))`` float32."""
    _check_frames(frames, cfg)
    if order not in ("rgb", "bgr"):
        raise ValueError(f"order: expected 'rgb' or 'bgr', got {order!r}")
    colour = _colour_grid_means(frames, cfg.size, cfg.cell_grid())
    colour = colour[..., ::-1] if order == "bgr" else colour
    frames = jnp.asarray(frames)
    h, w = frames.shape[-3], frames.shape[-2]
    my, mx, h0, h1 = fused_weights((h, w), tuple(cfg.size), cfg.cell_grid())
    es = cfg.edge_stride
    if es and (es >= w or es >= h - h0):
        raise ValueError(f"cfg.edge_stride: expected fewer than the image's {w} columns and the {h - h0} rows of its "
                         f"cell band, got {es}")
    e1 = min(h1 + max(1, es), h)  # rows below the band for the vertical differences
    x = frames[..., h0:e1, :, :].astype(jnp.float32)
    wts = np.asarray(GRAY_WEIGHTS[::-1] if order == "bgr" else GRAY_WEIGHTS, np.float32)
    # (..., e1 - h0, W); unrolled over the 3 channels: a reduction over a size-3 minor axis is ~15x slower on XLA:CPU
    y = x[..., 0] * wts[0] + x[..., 1] * wts[1] + x[..., 2] * wts[2]
    gx = jnp.abs(jnp.diff(y, axis=-1))
    gx = jnp.concatenate([gx, jnp.zeros_like(gx[..., :1])], axis=-1)
    gy = jnp.abs(jnp.diff(y, axis=-2))
    if e1 == h1:  # the band reaches the last image row: no forward neighbour there
        gy = jnp.concatenate([gy, jnp.zeros_like(gy[..., :1, :])], axis=-2)
    chans = [y[..., : h1 - h0, :] ** 2, gx[..., : h1 - h0, :] + gy[..., : h1 - h0, :]]
    if es:  # the stride-s edge energies (vertical edges: differences along a row; horizontal: along a column)
        if e1 - h0 <= es:
            raise ValueError(f"cfg.edge_stride: expected fewer than the {e1 - h0} rows of the cell band, got {es}")
        chans += [_stride_diff(y[..., : h1 - h0, :], es, -1), _stride_diff(y, es, -2)[..., : h1 - h0, :]]
    nc = len(chans)
    # channel-major rows (..., n, nc * W): stacking on a minor axis of size nc (interleaving the channels) makes the
    # elementwise pass over the band ~1.3x slower on XLA:CPU
    stats = jnp.stack(chans, axis=-2)  # (..., n, nc, W)
    stats = stats.reshape(*stats.shape[:-2], nc * w)
    # rows as explicit weighted adds of the few input rows of each cell row, columns as one small GEMM (as in
    # _colour_grid_means: a dense (R x n) matmul over the band is ~10x slower on XLA:CPU for these shapes)
    parts = []
    for band in _row_bands((h, w), tuple(cfg.size), cfg.cell_grid()):
        acc = None
        for row, wt in band:
            term = stats[..., row - h0, :] * np.float32(wt)
            acc = term if acc is None else acc + term
        parts.append(acc)
    z = jnp.stack(parts, axis=-2)  # (..., R, nc * W)
    rows, cols = cfg.cell_grid()
    kx = np.kron(np.eye(nc), mx.T)  # (nc * W, nc * C): block diagonal, the channels kept apart
    n_pad = -(-kx.shape[1] // 16) * 16
    kx = jnp.asarray(np.pad(kx, ((0, 0), (0, n_pad - kx.shape[1]))), jnp.float32)
    cells = jnp.matmul(z, kx, precision=jax.lax.Precision.HIGHEST)[..., : nc * cols]
    cells = jnp.swapaxes(cells.reshape(*cells.shape[:-1], nc, cols), -1, -2)  # (..., R, C, nc)
    return jnp.concatenate([colour, cells], axis=-1)


def cell_inputs(frames, cfg: PcamConfig, *, order: str = "rgb"):
    """What :func:`detect_means` / :func:`run_means` take for ``cfg``: :func:`cell_features` ``(..., R, C, 5)``
    when ``cfg.texture``, else :func:`colour_grid_means` ``(..., R, C, 3)``."""
    return cell_features(frames, cfg, order=order) if cfg.texture else colour_grid_means(frames, cfg, order=order)


def cell_texture(features: Float[Array, "... K"]) -> Float[Array, "... 2"]:
    """``(..., 2)`` texture of :func:`cell_features` rows: (mean gradient magnitude, grey std), grey levels; with
    the 7-channel features (``edge_stride``) ``(..., 3)``: and the edge anisotropy :func:`cell_orientation`."""
    gray = to_gray(features[..., :3])
    std = jnp.sqrt(jnp.maximum(features[..., 3] - gray * gray, 0.0))
    parts = [features[..., 4], std]
    if features.shape[-1] == N_EDGE_FEATURES:
        parts.append(cell_orientation(features))
    return jnp.stack(parts, axis=-1)


def cell_orientation(features: Float[Array, "*batch 7"]) -> Float[Array, "*batch"]:
    """Edge anisotropy of 7-channel :func:`cell_features` rows, ``a = (E_v - E_h) / max(E_v + E_h, 1)`` in
    ``[-1, 1]`` (``E_v`` the vertical-edge energy, ``E_h`` the horizontal; the denominator floored at 1 grey level
    so a flat cell is 0): about 0 for isotropic texture and noise, towards 1 for vertical structure."""
    ev, eh = features[..., 5], features[..., 6]
    return (ev - eh) / jnp.maximum(ev + eh, 1.0)


# ----------------------------------------------------------------------------------------------------------------
# PCAM and filtered matrix (one frame's cell means)


class Detection(NamedTuple):
    """Result of PCAM on one frame (shapes for the default 37 x 5 grid).

    Fields:
      means: ``(R, C * subcols)`` grey cell means (0..255) of the cells compared (:meth:`PcamConfig.cell_grid`).
      sample_mean: ``()`` grey sample value ``s(A)``.
      pcam: ``(R, C * subcols)`` percentage change (eq. 2; with ``chroma_weight > 0`` the combined value).
      filtered: ``(R, C)`` int8 FM on ``cfg.grid``, 0 = floor, 1 = not floor (eq. 3, after ``connect`` when
        enabled and the sub-column vote).
      status: ``()`` int32 bit set (``OK``, ``DARK_SAMPLE``, ``ALL_FLOOR``, ``NO_FLOOR_BUT_SAMPLE``).
    """

    means: Float[Array, "R C"]
    sample_mean: Float[Array, ""]
    pcam: Float[Array, "R C"]
    filtered: Int[Array, "R C"]
    status: Int[Array, ""]


def _sample_value(x: Float[Array, "R C K"], cfg: PcamConfig) -> Float[Array, " K"]:
    r0, r1, c0, c1 = cfg.sample_block()
    block = x[r0:r1, c0:c1].reshape(-1, x.shape[-1])
    if cfg.sample_reduce == "median":
        return jnp.median(block, axis=0)
    return jnp.mean(block, axis=0)


def _relative_change(a, s, floor):
    den = jnp.maximum(s, floor)  # safe value (never 0) before the division
    return jnp.abs(a - s) / den * 100.0


def _shift(x, dr: int, dc: int, fill):
    """``out[i, j] = x[i + dr, j + dc]`` (``fill`` outside the grid); works on ``(R, C, ...)`` arrays."""
    rows, cols = x.shape[:2]
    pad = [(max(-dr, 0), max(dr, 0)), (max(-dc, 0), max(dc, 0))] + [(0, 0)] * (x.ndim - 2)
    xp = jnp.pad(x, pad, constant_values=fill)
    r0, c0 = max(dr, 0), max(dc, 0)
    return xp[r0 : r0 + rows, c0 : c0 + cols]


_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def chroma_term(gray, chroma, ref_gray, ref_chroma, cfg: PcamConfig):
    """The weighted chroma part of :func:`combined_change`: ``chroma_weight * r * p_chroma`` (percent)."""
    # the larger of the two channels written out: a max over a size-2 minor axis is ~10x slower on XLA:CPU, and the
    # consensus sample evaluates this on every pair of candidate cells
    ref_chroma = jnp.asarray(ref_chroma)
    pc = jnp.maximum(_relative_change(chroma[..., 0], ref_chroma[..., 0], 1e-3),
                     _relative_change(chroma[..., 1], ref_chroma[..., 1], 1e-3))
    dark = jnp.maximum(cfg.chroma_dark, 1e-3)
    rel = jnp.where(cfg.chroma_dark > 0, jnp.clip(jnp.minimum(gray, ref_gray) / dark, 0.0, 1.0), 1.0)
    return cfg.chroma_weight * rel * pc


def texture_term(tex, ref_tex, cfg: PcamConfig):
    """The weighted texture part of :func:`combined_change` (percent): ``max(texture_weight * q_grad,
    spread_weight * q_std)`` with ``q = max(d, texture_down * (-d)) / max(ref, texture_min) * 100``, ``d = tex -
    ref`` (``texture_down = 1``: symmetric; 0: only more texture than the reference counts); with the 3-channel
    texture (``cfg.edge_stride``) only its first two channels are read (:func:`edge_term` is the third's)."""
    d = tex[..., :2] - ref_tex[..., :2]
    q = jnp.maximum(d, cfg.texture_down * -d) / jnp.maximum(ref_tex[..., :2], cfg.texture_min) * 100.0
    return jnp.maximum(cfg.texture_weight * q[..., 0], cfg.spread_weight * q[..., 1])


def edge_term(gray, tex, ref_gray, ref_tex, cfg: PcamConfig):
    """The edge-orientation part of :func:`combined_change` (percent, broadcast): ``edge_weight * max(a - a_ref, 0)
    * 100 * f`` with ``a`` :func:`cell_orientation` (``tex[..., 2]``; one-sided: only more vertical structure than
    the reference counts) and ``f = 1 - clip(min(gray, ref_gray) / edge_dark, 0, 1)`` (``edge_dark`` 0: ``f = 1``):
    the cue takes over where the chroma term fades out, in dark cells."""
    dark = jnp.maximum(cfg.edge_dark, 1e-3)
    f = jnp.where(cfg.edge_dark > 0, 1.0 - jnp.clip(jnp.minimum(gray, ref_gray) / dark, 0.0, 1.0), 1.0)
    return cfg.edge_weight * jnp.maximum(tex[..., 2] - ref_tex[..., 2], 0.0) * 100.0 * f


def combined_change(gray, chroma, ref_gray, ref_chroma, cfg: PcamConfig, tex=None, ref_tex=None):
    """The combined PCAM (percent) of cells ``(gray (...), chroma (..., 2))`` against references (broadcast):
    ``max(p_gray, chroma_weight * r * p_chroma)``; ``p_chroma`` is the larger channel's relative change of the
    chromaticity, ``r = clip(min(gray, ref_gray) / chroma_dark, 0, 1)`` its reliability (chromaticity is a ratio
    of small, noisy numbers in dark cells; ``r = 1`` when ``chroma_dark`` is 0). ``chroma_weight = 0``: grey only
    (the paper)."""
    p = _relative_change(gray, ref_gray, cfg.min_sample)
    p = jnp.where(cfg.chroma_weight > 0, jnp.maximum(p, chroma_term(gray, chroma, ref_gray, ref_chroma, cfg)), p)
    if tex is not None:
        p = jnp.maximum(p, texture_term(tex, ref_tex, cfg))
        if tex.shape[-1] == 3:
            p = jnp.maximum(p, edge_term(gray, tex, ref_gray, ref_tex, cfg))
    return p


def _local_change(gray, chroma, dr, dc, cfg: PcamConfig):
    """PCAM of each cell against its neighbour at ``(+dr, +dc)`` (the neighbour's value is the reference; the grey
    denominator floored at ``max(cfg.min_sample, cfg.link_min)``)."""
    cfg = dataclasses.replace(cfg, min_sample=jnp.maximum(cfg.min_sample, cfg.link_min))
    return combined_change(gray, chroma, _shift(gray, dr, dc, 1.0), _shift(chroma, dr, dc, 1.0 / 3.0), cfg)


def _texture_jump(tex, dr, dc, cfg: PcamConfig):
    """Relative change (percent) of the mean gradient magnitude between each cell and its ``(+dr, +dc)``
    neighbour, symmetric, over the larger of the two (floored at ``texture_min``)."""
    g, gn = tex[..., 0], _shift(tex[..., 0], dr, dc, 0.0)
    return jnp.abs(g - gn) / jnp.maximum(jnp.maximum(g, gn), cfg.texture_min) * 100.0


def consensus_sample(gray: Float[Array, "R C"], chroma: Float[Array, "R C 2"], cfg: PcamConfig, tex=None, *,
                     return_chosen: bool = False):
    """The consensus sample group (module docstring): ``(group (R, C) bool, sample_gray (), sample_chroma (2,),
    ok ())``, then ``sample_texture`` when ``tex`` is given (its mean over the group; the anisotropy channel its
    median) and the chosen candidate ``(R, C)`` bool one-hot with ``return_chosen``. ``ok`` is False when the group
    has fewer than ``cfg.min_support`` cells."""
    rows, cols = gray.shape
    k = min(cfg.sample_rows, rows)  # a grid with fewer rows: all of them
    g = gray[rows - k:].reshape(-1)
    ch = chroma[rows - k:].reshape(-1, 2)
    tx = None if tex is None else tex[rows - k:].reshape(-1, tex.shape[-1])
    # p[i, j]: candidate j against reference i (the same combined PCAM the detector uses)
    p = combined_change(g[None, :], ch[None, :, :], g[:, None], ch[:, None, :], cfg)
    agree = p < cfg.agree_threshold
    rr, cc = np.meshgrid(np.arange(rows - k, rows), np.arange(cols), indexing="ij")
    off = np.abs(cc - (cols - 1) / 2.0).reshape(-1) / cfg.subcols  # in output cell columns
    tie = (off + (rows - 1 - rr).reshape(-1)) * 1e-3  # breaks exact ties: nearest the bottom middle
    score = (jnp.sum(agree, axis=1).astype(jnp.float32) - cfg.centre_penalty * jnp.asarray(off, jnp.float32)
             - jnp.asarray(tie, jnp.float32))
    best = jnp.argmax(score)
    sel = agree[best]
    n = jnp.sum(sel)
    w = sel.astype(jnp.float32) / jnp.maximum(n, 1).astype(jnp.float32)
    group = jnp.zeros((rows, cols), bool).at[rows - k:].set(sel.reshape(k, cols))
    chosen = jnp.zeros((rows, cols), bool).at[rows - k:].set((jnp.arange(k * cols) == best).reshape(k, cols))
    ok = n.astype(jnp.float32) >= cfg.min_support * cfg.subcols  # min_support counts output cells
    out = (group, jnp.sum(w * g), jnp.sum(w[:, None] * ch, axis=0), ok)
    if tx is not None:
        s_tex = jnp.sum(w[:, None] * tx, axis=0)
        if tx.shape[-1] == 3:  # the anisotropy reference: the group's median (a border row cannot pull it)
            s_tex = s_tex.at[2].set(_masked_median(tx[:, 2], sel))
        out = out + (s_tex,)
    return out + (chosen,) if return_chosen else out


def _masked_median(x: Float[Array, " N"], sel: Bool[Array, " N"]) -> Float[Array, ""]:
    """The (lower) median of ``x[sel]`` (0 when nothing is selected), by one sort."""
    n = jnp.sum(sel)
    xs = jnp.sort(jnp.where(sel, x, jnp.inf))
    return jnp.where(n > 0, xs[jnp.maximum(n - 1, 0) // 2], 0.0)


def _blocked_before(enter: Bool[Array, "N K"]) -> Int[Array, "K N+1"]:
    """``out[k, j]``: how many of the first ``j`` cells of line ``k`` (axis 0 of ``enter``) cannot be entered."""
    return jnp.pad(jnp.cumsum((~enter).astype(jnp.int32), axis=0).T, ((0, 0), (1, 0)))


def _spread_lines(m: Bool[Array, "N K"], back: Int[Array, "K N+1"], fwd: Int[Array, "K N+1"]) -> Bool[Array, "N K"]:
    """``m`` grown along whole lines (axis 0, ``K`` independent lines of ``N`` cells): cell ``i`` joins when some cell
    ``g`` of ``m`` on its line reaches it by straight moves. ``back`` / ``fwd`` are :func:`_blocked_before` of the
    "enterable from ``i + 1``" / "from ``i - 1``" masks: a move from ``g`` to a lower index ``i < g`` needs every cell
    of ``[i, g - 1]`` enterable (``back[g] == back[i]``), to a higher index ``i > g`` every cell of ``[g + 1, i]``
    (``fwd[i + 1] == fwd[g + 1]``). One ``(K, N, N)`` boolean reduction (exact integer compares)."""
    n = m.shape[0]
    i = np.arange(n)[:, None]
    g = np.arange(n)[None, :]
    reach = ((i <= g) & (back[:, None, :n] == back[:, :n, None])) | ((i >= g) & (fwd[:, 1:, None] == fwd[:, None, 1:]))
    return jnp.any(reach & m.T[:, None, :], axis=-1).T  # reach[k, i, g]: g reaches i on line k


def _fixpoint(sweep, seed):
    """``sweep`` applied from ``seed`` until nothing changes: the one fixed-point loop of the region fills (the boolean
    fill :func:`_grow_region` and the min-max map of :func:`floorjax.pcam.bottleneck.bottleneck_map`). ``sweep``
    maps an array of ``seed``'s shape and dtype to one (monotone: it only adds / lowers); a ``lax.while_loop`` runs
    it once, then again while the result changes, at most ``seed.size`` further times (a path turns fewer times
    than it has cells). Returns the last result."""

    def cond(c):
        m, prev, i = c
        return jnp.any(m != prev) & (i < seed.size)

    def body(c):
        m, _, i = c
        return sweep(m), m, i + 1

    m, _, _ = jax.lax.while_loop(cond, body, (sweep(seed), seed, jnp.int32(0)))
    return m


def _grow_region(seed: Bool[Array, "R C"], enter) -> Bool[Array, "R C"]:
    """The cells reachable from ``seed`` ``(R, C)`` bool by 4-neighbour moves, where ``enter`` (four ``(R, C)`` bool
    masks in the order of ``_NEIGHBOURS``: from below ``(+1, 0)``, above ``(-1, 0)``, the right ``(0, +1)``, the left
    ``(0, -1)``) says which cells may be entered from that neighbour: the fixpoint of one-cell growth steps, so
    exactly the cells a step-by-step flood fill reaches (``seed`` cells are always kept).

    The prefix counts of blocked cells along every column and row are computed once (loop-invariant); each
    ``lax.while_loop`` iteration then spreads the region along whole columns and then whole rows
    (:func:`_spread_lines`), so the loop iterates about as often as the longest path turns (1-4 times on the real
    corridor frames), not as often as it has cells (the former one-step fill: 30 times on average, up to 66)."""
    up, down = _blocked_before(enter[0]), _blocked_before(enter[1])
    left, right = _blocked_before(enter[2].T), _blocked_before(enter[3].T)

    def sweep(m):
        m = _spread_lines(m, up, down)  # along whole columns
        return _spread_lines(m.T, left, right).T  # along whole rows

    return _fixpoint(sweep, seed)


def _mean3(x, axis: int):
    """Mean of each cell and its two neighbours along ``axis`` (0 rows, 1 columns; edge cells repeat themselves)."""
    n = x.shape[axis]
    pad = [(0, 0)] * x.ndim
    pad[axis] = (1, 1)
    xp = jnp.pad(x, pad, mode="edge")
    parts = [jax.lax.slice_in_dim(xp, a, a + n, axis=axis) for a in range(3)]
    return (parts[0] + parts[1] + parts[2]) / 3.0


def _across(gray, chroma, dr: int, cfg: PcamConfig):
    """The cell values a link compares: with ``cfg.link_smooth = w > 0`` each blended ``(1 - w) x + w * mean3(x)``
    across the move (a vertical link compares row segments of 3 cells, a horizontal one column segments), so a
    noisy textured floor does not cut the growth at every other cell; ``w = 0``: the cells themselves."""
    axis = 1 if dr else 0
    w = cfg.link_smooth
    g = jnp.where(w > 0, (1.0 - w) * gray + w * _mean3(gray, axis), gray)
    c = jnp.where(w > 0, (1.0 - w) * chroma + w * _mean3(chroma, axis), chroma)
    return g, c


def neighbour_links(gray: Float[Array, "R C"], chroma: Float[Array, "R C 2"], cfg: PcamConfig,
                    tex: Float[Array, "R C 2"] | None = None) -> list[Bool[Array, "R C"]]:
    """The region-growing links: four ``(R, C)`` masks in the order of ``_NEIGHBOURS``, True where a cell may be
    entered from that neighbour (its grey / chroma within ``cfg.local_threshold`` percent of the neighbour's and,
    with the texture cue, no jump in gradient energy between the two). The one owner of the link rule: the fill
    (:func:`connect_to_sample`) and the all-thresholds fill (:mod:`floorjax.pcam.bottleneck`) both call it."""
    links = [_local_change(*_across(gray, chroma, dr, cfg), dr, dc, cfg) < cfg.local_threshold
             for dr, dc in _NEIGHBOURS]
    if tex is not None:  # and the texture does not jump between the two cells
        links = [ok & (cfg.texture_link * _texture_jump(tex, dr, dc, cfg) < cfg.local_threshold)
                 for ok, (dr, dc) in zip(links, _NEIGHBOURS)]
    return links


def edge_barriers(tex: Float[Array, "R C 3"] | None, cfg: PcamConfig) -> list[Bool[Array, "R C"]] | None:
    """The edge barriers of the fill: four ``(R, C)`` masks in the order of ``_NEIGHBOURS``, False where a cell is
    much more vertical than the neighbour it would be entered from (``cfg.edge_link * max(a - a_from, 0) * 100 >=
    cfg.local_threshold``, ``a`` the anisotropy :func:`cell_orientation`): no entry there, not even for a core cell
    (the shadowed side of a sideboard of the carpet's grey; the core test passes every dark cell of a dark room).
    ``None`` without the 3-channel texture (``cfg.edge_stride`` 0). The one owner: the fill and
    :mod:`floorjax.pcam.bottleneck` call it."""
    if tex is None or tex.shape[-1] != 3:
        return None
    a = tex[..., 2]
    return [cfg.edge_link * jnp.maximum(a - _shift(a, dr, dc, 1.0), 0.0) * 100.0 < cfg.local_threshold
            for dr, dc in _NEIGHBOURS]


def connect_to_sample(floor: Bool[Array, "R C"], cfg: PcamConfig, gray=None, chroma=None, core=None,
                      seed_cells=None, tex=None) -> Bool[Array, "R C"]:
    """Floor cells 4-connected to the sample block through floor cells (region growing, :func:`_grow_region`).

    The fill starts from the sample block's floor cells and spreads only into floor cells; with a finite
    ``cfg.local_threshold`` (and ``gray`` ``(R, C)`` / ``chroma`` ``(R, C, 2)`` given) a cell is only entered from
    a neighbour whose value it matches within ``local_threshold`` percent (region growing: follows slow lighting
    gradients along the floor, stops at the jump to an obstacle). ``seed_cells`` ``(R, C)`` bool replaces the
    sample block as the seed (the consensus sample group)."""
    r0, r1, c0, c1 = cfg.sample_block()
    block = jnp.zeros(floor.shape, bool).at[r0:r1, c0:c1].set(True)
    seed = (block if seed_cells is None else seed_cells) & floor
    if gray is not None:
        links = neighbour_links(gray, chroma, cfg, tex)
        if core is not None:  # "core" cells (close to the sample) enter from any floor neighbour
            links = [ok | core for ok in links]
        bars = edge_barriers(tex, cfg)
        if bars is not None:  # no entry across an edge barrier (core cells included)
            links = [ok & b for ok, b in zip(links, bars)]
    else:
        links = [jnp.ones(floor.shape, bool)] * 4
    return _grow_region(seed, [floor & ok for ok in links])


class FillInputs(NamedTuple):
    """Everything :func:`detect_means` computes from one frame's cells before the threshold enters (shapes on
    :meth:`PcamConfig.cell_grid`, ``(R, C * subcols)``). At threshold ``t`` a cell is floor when ``t > pcam``; with
    ``cfg.connect`` the fill starts from the floor cells of ``block`` and enters a cell through a
    :func:`neighbour_links` link, or anywhere when it is a core cell (``t * core_fraction > core_change`` and
    ``core_ok``).

    Fields:
      gray: ``(R, C)`` grey cell means (0..255). chroma: ``(R, C, 2)`` (r, g) chromaticity.
      tex: ``(R, C, 2)`` :func:`cell_texture` when ``cfg.texture``, else None.
      block: ``(R, C)`` bool seed cells (the sample block, or the consensus group).
      s_gray: ``()`` grey sample value. sample_ok: ``()`` bool, False when no consensus sample (``NO_SAMPLE``).
      pcam: ``(R, C)`` percentage change (eq. 2, combined with chroma / texture as configured).
      core_change: ``(R, C)`` the core test's change (grey only with ``cfg.core_chroma``, else ``pcam``).
      core_ok: ``(R, C)`` bool, the core test's chroma part (all True without ``cfg.core_chroma``).
      gray_change: ``(R, C)`` the grey part of ``pcam`` (eq. 2 on the grey level alone).
      other_change: ``(R, C)`` the rest of ``pcam`` (weighted chroma / texture terms, 0 without them), so
        ``pcam = max(gray_change, other_change)``; a cell entered through a link at threshold ``t`` needs
        ``t > pcam``, or ``t * cfg.link_gate > gray_change`` and ``t > other_change`` (:func:`link_floor`).
      chosen: ``(R, C)`` bool, the chosen consensus candidate (one cell; the sample block in ``"fixed"`` mode): the
        seed of ``cfg.seed_mode`` ``"best"`` / ``"component"`` (:func:`fill_seeds`).
    """

    gray: Float[Array, "R C"]
    chroma: Float[Array, "R C 2"]
    tex: Float[Array, "R C 2"] | None
    block: Bool[Array, "R C"]
    s_gray: Float[Array, ""]
    sample_ok: Bool[Array, ""]
    pcam: Float[Array, "R C"]
    core_change: Float[Array, "R C"]
    core_ok: Bool[Array, "R C"]
    gray_change: Float[Array, "R C"]
    other_change: Float[Array, "R C"]
    chosen: Bool[Array, "R C"]


def fill_inputs(colour_means: Float[Array, "R C K"], cfg: PcamConfig) -> FillInputs:
    """The threshold-free part of :func:`detect_means` (the same ``colour_means``; shapes are checked there): the
    sample, PCAM and the core test's terms. :mod:`floorjax.pcam.bottleneck` builds its all-thresholds fill on it."""
    tex = cell_texture(colour_means) if cfg.texture else None
    if tex is not None and tex.shape[-1] == 3:  # the anisotropy blended with its 3-cell vertical segment
        a, w = tex[..., 2], cfg.edge_smooth
        tex = jnp.concatenate([tex[..., :2], ((1.0 - w) * a + w * _mean3(a, 0))[..., None]], axis=-1)
    colour_means = colour_means[..., :3]
    gray = to_gray(colour_means)
    # chromaticity of the cell means; (R+G+B) clamped before dividing (a black cell has chroma 1/3, 1/3)
    tot = jnp.sum(colour_means, axis=-1, keepdims=True)
    safe = jnp.maximum(tot, 1e-3)
    chroma = jnp.where(tot > 1e-3, colour_means[..., :2] / safe, 1.0 / 3.0)
    r0, r1, c0, c1 = cfg.sample_block()
    block = jnp.zeros(gray.shape, bool).at[r0:r1, c0:c1].set(True)
    s_tex = None
    chosen = block
    if cfg.sample_mode == "consensus":
        if tex is None:
            block, s_gray, s_chroma, sample_ok, chosen = consensus_sample(gray, chroma, cfg, return_chosen=True)
        else:
            block, s_gray, s_chroma, sample_ok, s_tex, chosen = consensus_sample(gray, chroma, cfg, tex,
                                                                                 return_chosen=True)
    else:
        s_gray = _sample_value(gray[..., None], cfg)[0]
        s_chroma = _sample_value(chroma, cfg)
        s_tex = None if tex is None else _sample_value(tex, cfg)
        sample_ok = jnp.bool_(True)
    p = combined_change(gray, chroma, s_gray, s_chroma, cfg, tex, s_tex)
    p_gray = _relative_change(gray, s_gray, cfg.min_sample)  # the grey part of p
    p_other = jnp.where(cfg.chroma_weight > 0, chroma_term(gray, chroma, s_gray, s_chroma, cfg), 0.0)
    if tex is not None:
        p_other = jnp.maximum(p_other, texture_term(tex, s_tex, cfg))
        if tex.shape[-1] == 3:
            p_other = jnp.maximum(p_other, edge_term(gray, tex, s_gray, s_tex, cfg))
    if cfg.core_chroma:  # core: grey near the sample and chroma within the neighbour threshold of it
        core_ok = jnp.where(cfg.chroma_weight > 0,
                            chroma_term(gray, chroma, s_gray, s_chroma, cfg) < cfg.local_threshold, True)
        core_change = _relative_change(gray, s_gray, cfg.min_sample)
    else:
        core_ok, core_change = jnp.ones(p.shape, bool), p
    return FillInputs(gray, chroma, tex, block, s_gray, sample_ok, p, core_change, core_ok, p_gray, p_other, chosen)


def fill_seeds(fi: FillInputs, floor: Bool[Array, "R C"], cfg: PcamConfig) -> Bool[Array, "R C"]:
    """The region growing's seeds among the ``floor`` cells (``t > pcam``): ``cfg.seed_mode`` ``"group"`` the sample
    block / group, ``"best"`` the chosen candidate alone, ``"component"`` the group cells 4-connected to the chosen
    candidate through floor cells (plain connectivity, no link test): a part of the group cut off by cells that are
    not floor (the edge band of a sideboard of the carpet's grey) does not seed the fill."""
    if cfg.seed_mode == "best":
        return fi.chosen & floor
    seeds = fi.block & floor
    if cfg.seed_mode == "component":
        seeds = seeds & _grow_region(fi.chosen & floor, [floor] * 4)
    return seeds


def link_floor(fi: FillInputs, threshold, cfg: PcamConfig) -> Bool[Array, "R C"]:
    """``(R, C)`` bool: the cells a region-growing link may enter at ``threshold`` (percent): ``t > pcam`` or, with
    ``cfg.link_gate > 1``, grey within ``link_gate * t`` of the sample and the chroma / texture terms within ``t``
    (the grey level of a floor changes along it with the lighting; its chromaticity much less). Seeds and core
    cells still need ``t > pcam``. Monotone in ``t``; ``link_gate = 1``: exactly ``t > pcam``."""
    return link_test(threshold, fi.pcam, fi.gray_change, fi.other_change, cfg.link_gate)


def link_test(threshold, pcam, gray_change, other_change, link_gate):
    """:func:`link_floor`'s test on its arrays (broadcast; the one owner, :mod:`floorjax.pcam.bottleneck` bisects
    it): ``t > pcam  |  (t * link_gate > gray_change  &  t > other_change)``."""
    t = jnp.asarray(threshold, jnp.float32)
    return (t > pcam) | ((t * link_gate > gray_change) & (t > other_change))


def detect_means(colour_means: Float[Array, "R C K"], threshold, cfg: PcamConfig) -> Detection:
    """PCAM (eq. 2) and FM (eq. 3) from one frame's cell means and a threshold (percent): ``(R, C, 3)`` colour
    means (:func:`colour_grid_means`) or ``(R, C, 5)`` :func:`cell_features` (needed when ``cfg.texture``; the two
    texture channels are ignored otherwise)."""
    if tuple(colour_means.shape[:2]) != cfg.cell_grid():
        raise ValueError(f"colour_means: expected cell means on cfg.cell_grid() {cfg.cell_grid()} (R, C * subcols, "
                         f"channels), got shape {tuple(colour_means.shape)}")
    if cfg.texture and colour_means.shape[-1] != n_features(cfg):
        raise ValueError(f"colour_means: cfg.texture needs the {n_features(cfg)}-channel cell_features (R, C, "
                         f"{n_features(cfg)}), got shape {tuple(colour_means.shape)}")
    fi = fill_inputs(colour_means, cfg)
    t = jnp.asarray(threshold, jnp.float32)
    floor = t > fi.pcam
    if cfg.connect:  # core cells (close to the sample) enter from any floor neighbour
        core = (t * cfg.core_fraction > fi.core_change) & fi.core_ok & floor
        extra = {} if fi.tex is None else {"tex": fi.tex}  # texture links only when the cue is on
        # a link enters the wider link_floor (the grey gate widened by link_gate), seeds and core cells need floor;
        # link_floor contains floor, so with link_gate 1 this is the plain fill of the floor cells
        floor = connect_to_sample(link_floor(fi, t, cfg), cfg, fi.gray, fi.chroma, core,
                                  seed_cells=fill_seeds(fi, floor, cfg), **extra)
    block, sample_ok, s_gray, gray, p = fi.block, fi.sample_ok, fi.s_gray, fi.gray, fi.pcam
    floor = floor & sample_ok
    only_sample = ~jnp.any(floor & ~block)
    if cfg.subcols > 1:  # an output cell is floor when at least ``vote`` of its sub-columns are
        rows, cols = cfg.grid
        frac = jnp.mean(floor.reshape(rows, cols, cfg.subcols).astype(jnp.float32), axis=-1)
        floor = frac >= cfg.vote
    filtered = (~floor).astype(jnp.int8)
    status = (
        jnp.where(s_gray < cfg.min_sample, DARK_SAMPLE, 0)
        | jnp.where(sample_ok, 0, NO_SAMPLE)
        | jnp.where(jnp.all(floor), ALL_FLOOR, 0)
        | jnp.where(only_sample, NO_FLOOR_BUT_SAMPLE, 0)
    ).astype(jnp.int32)
    return Detection(gray, s_gray, p, filtered, status)


def detect(image, threshold, cfg: PcamConfig) -> Detection:
    """PCAM floor detection of one RGB frame ``(H, W, 3)`` at threshold ``t`` (percent, scalar).

    Pure; wrap in ``jax.jit`` (``cfg`` static fields recompile, leaves do not)."""
    check_array("image", image, ndim=3)
    return detect_means(cell_inputs(image, cfg), threshold, cfg)


def detect_stack(frames, threshold, cfg: PcamConfig) -> Detection:
    """:func:`detect` over a stack ``(T, H, W, 3)`` at one fixed threshold: the means are computed for the whole
    stack in one fused map, then ``vmap(detect_means)``. Returns a :class:`Detection` with a leading ``T`` axis."""
    check_array("frames", frames, ndim=4)
    cm = cell_inputs(frames, cfg)
    return jax.vmap(detect_means, in_axes=(0, None, None))(cm, threshold, cfg)


# ----------------------------------------------------------------------------------------------------------------
# adaptive threshold: init / step / run


class ThresholdState(NamedTuple):
    """What the next frame needs: the current threshold ``t`` (percent, float32 scalar)."""

    threshold: Float[Array, ""]


class Info(NamedTuple):
    """Per-frame output of :func:`step` (stacked by :func:`run`).

    Fields: ``threshold`` (the ``t`` used for this frame), ``next_threshold`` (after the update), ``filtered``
    ``(R, C)`` int8 FM, ``means`` ``(R, C * subcols)``, ``pcam`` ``(R, C * subcols)``, ``sample_mean`` ``()``,
    ``fm_variance`` ``()`` (variance of the 0/1 FM), ``status`` ``()`` int32 bits (``Detection`` bits plus
    ``CLIPPED``)."""

    threshold: Float[Array, ""]
    next_threshold: Float[Array, ""]
    filtered: Int[Array, "R C"]
    means: Float[Array, "R C"]
    pcam: Float[Array, "R C"]
    sample_mean: Float[Array, ""]
    fm_variance: Float[Array, ""]
    status: Int[Array, ""]


def init(cfg: PcamConfig, threshold=None) -> ThresholdState:
    """Initial state: ``threshold`` (default ``cfg.threshold``: 60 by default, 40 in :meth:`PcamConfig.paper`)."""
    t = cfg.threshold if threshold is None else threshold
    return ThresholdState(jnp.asarray(t, jnp.float32))


def update_threshold(t, filtered, cfg: PcamConfig):
    """The threshold update after one frame; returns ``(new_t, fm_variance, clipped)``."""
    fm = filtered.astype(jnp.float32)
    var = jnp.var(fm)
    if cfg.rule == "algorithm":  # Algorithm 1: t <- t + 0.1 t when var(FM) <= v
        new = jnp.where(var <= cfg.ref_variance, t * (1.0 + cfg.growth), t)
    elif cfg.rule == "text":  # text: low std -> t + 1, otherwise t - 1
        std = jnp.sqrt(var)
        new = jnp.where(std <= jnp.sqrt(cfg.ref_variance), t + cfg.step_size, t - cfg.step_size)
    else:
        new = t
    clipped = jnp.clip(new, cfg.t_min, cfg.t_max)
    return clipped, var, clipped != new


def step_means(state: ThresholdState, colour_means: Float[Array, "R C 3"], cfg: PcamConfig):
    """:func:`step` from precomputed colour cell means."""
    det = detect_means(colour_means, state.threshold, cfg)
    new_t, var, clipped = update_threshold(state.threshold, det.filtered, cfg)
    status = det.status | jnp.where(clipped, CLIPPED, 0).astype(jnp.int32)
    info = Info(state.threshold, new_t, det.filtered, det.means, det.pcam, det.sample_mean, var, status)
    return ThresholdState(new_t), info


def step(state: ThresholdState, image, cfg: PcamConfig) -> tuple[ThresholdState, Info]:
    """One frame ``(H, W, 3)``: detect with the current threshold, then update it (Algorithm 1 order)."""
    check_array("image", image, ndim=3)
    return step_means(state, cell_inputs(image, cfg), cfg)


def run_means(state: ThresholdState, colour_means: Float[Array, "T R C 3"], cfg: PcamConfig):
    """:func:`run` from precomputed colour cell means ``(T, R, C, 3)`` (``lax.scan``)."""
    return jax.lax.scan(lambda s, m: step_means(s, m, cfg), state, colour_means)


def run(state: ThresholdState, frames, cfg: PcamConfig) -> tuple[ThresholdState, Info]:
    """A sequence ``(T, H, W, 3)``: the cell means of all frames in one fused map, then the threshold carried
    through a ``lax.scan``. Returns the final state and the stacked :class:`Info` (leading ``T``). For long
    sequences call it on chunks, passing the returned state on (the result is identical)."""
    check_array("frames", frames, ndim=4)
    return run_means(state, cell_inputs(frames, cfg), cfg)


def run_chunked(state: ThresholdState, frames, cfg: PcamConfig, *, chunk: int = 64, order: str = "rgb"):
    """:func:`run` with bounded memory: an outer ``lax.scan`` over chunks of ``chunk`` frames computes each chunk's
    cell means (the float32 intermediates exist for one chunk at a time) and carries the threshold through the
    inner scan. ``T`` need not divide by ``chunk`` (the remainder is one more, shorter chunk). Same result as
    :func:`run`. ``chunk`` is static; ``order="bgr"`` takes OpenCV frames without copying them."""
    check_array("frames", frames, ndim=4)
    _check_frames(frames, cfg)
    if chunk <= 0:
        raise ValueError(f"chunk: expected a positive number of frames, got {chunk}")
    t = frames.shape[0]
    n_full = t // chunk
    frames = jnp.asarray(frames)

    def means(x):
        if cfg.texture:
            return cell_features(x, cfg, order=order)
        out = _colour_grid_means(x, cfg.size, cfg.cell_grid())
        return out[..., ::-1] if order == "bgr" else out

    infos = []
    if n_full:
        body_frames = frames[: n_full * chunk].reshape(n_full, chunk, *frames.shape[1:])

        def outer(s, x):
            return run_means(s, means(x), cfg)

        state, info = jax.lax.scan(outer, state, body_frames)
        infos.append(jax.tree_util.tree_map(lambda a: a.reshape(n_full * chunk, *a.shape[2:]), info))
    if t % chunk:
        state, info = run_means(state, means(frames[n_full * chunk :]), cfg)
        infos.append(info)
    info = infos[0] if len(infos) == 1 else jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *infos)
    return state, info


def sweep_thresholds(frames, thresholds, cfg: PcamConfig) -> Info:
    """Run the sequence once per initial threshold (e.g. 20, 30, 40, 50 as in Fig. 6) in one vmapped call.

    Args:
      frames: ``(T, H, W, 3)`` RGB (a single frame: pass ``frames[None]``).
      thresholds: ``(K,)`` initial thresholds (percent).
      cfg: static fields are shared by the sweep (a grid sweep is one call per grid: the grid sets shapes).

    Returns:
      :class:`Info` with leading axes ``(K, T)``.
    """
    check_array("frames", frames, ndim=4)
    thresholds = check_array("thresholds", jnp.asarray(thresholds, jnp.float32), ndim=1)
    check_range("thresholds", thresholds, 0.0, lo_open=True)
    cm = cell_inputs(frames, cfg)
    return jax.vmap(lambda t: run_means(ThresholdState(t), cm, cfg)[1])(thresholds)


# ----------------------------------------------------------------------------------------------------------------
# the paper's baselines (Fig. 3 b, c): cells compared by their pixel variance / standard deviation


def cell_moments(image, cfg: PcamConfig) -> tuple[Float[Array, "R C"], Float[Array, "R C"]]:
    """Per-cell mean and (population) variance of the grey pixels of the resized bottom half of one frame (on
    ``cfg.grid``: the paper's cells, whatever ``cfg.subcols``)."""
    cfg = output_cells(cfg)
    _check_frames(image, cfg, "image")
    check_array("image", image, ndim=3)
    x = jnp.asarray(image).astype(jnp.float32)
    h, w = x.shape[:2]
    wy, wx = resize_weights((h, w), cfg.size)
    top = cfg.size[0] // 2
    gray = to_gray(x)
    hp = jax.lax.Precision.HIGHEST
    resized = jnp.matmul(jnp.matmul(jnp.asarray(wy[top:], jnp.float32), gray, precision=hp),
                         jnp.asarray(wx.T, jnp.float32), precision=hp)
    cy = jnp.asarray(cell_average_matrix(resized.shape[0], cfg.grid[0]), jnp.float32)
    cx = jnp.asarray(cell_average_matrix(resized.shape[1], cfg.grid[1]), jnp.float32)
    mean = cy @ resized @ cx.T
    mean_sq = cy @ (resized * resized) @ cx.T
    return mean, jnp.maximum(mean_sq - mean * mean, 0.0)


def baseline_filter(image, threshold, cfg: PcamConfig, *, statistic: str = "variance") -> Int[Array, "R C"]:
    """The paper's comparison methods (Fig. 3 b, c): the eq. 2-3 rule applied to each cell's pixel variance
    (``statistic="variance"``) or standard deviation (``"std"``) instead of its mean. The paper does not spell the
    rule out; this is the same relative-change test with the sample cell's statistic (denominator clamped to
    ``1e-3``). Returns the ``(R, C)`` int8 FM (0 floor, 1 not floor)."""
    if statistic not in ("variance", "std"):
        raise ValueError(f"statistic: expected 'variance' or 'std', got {statistic!r}")
    cfg = output_cells(cfg)
    _, var = cell_moments(image, cfg)
    stat = var if statistic == "variance" else jnp.sqrt(var)
    s = _sample_value(stat[..., None], cfg)[0]
    p = _relative_change(stat, s, 1e-3)
    return (~(jnp.asarray(threshold, jnp.float32) > p)).astype(jnp.int8)


def with_threshold(cfg: PcamConfig, t) -> PcamConfig:
    """``cfg`` with a different initial threshold leaf (for sweeps: ``vmap(lambda t: f(with_threshold(cfg, t)))``)."""
    return dataclasses.replace(cfg, threshold=t)
