"""Learned colour floor segmentation end to end (seed 001), per frame, over sequences, and as sweeps.

Pipeline of one frame (:func:`segment_frame`), with the paper's protocol: depth teaches the model, the plane and
the ROI but never labels a pixel itself.

1. Floor pixels from depth (section 2.3): points on the floor plane (:func:`floorjax.depth.noise.on_plane`:
   within ``floor_tolerance`` plus ``noise_sigmas`` sigma of the depth noise) are projected into the image with
   eq. 2 (:func:`floor_pixels`). The floor plane and walls come from :func:`floorjax.depth.planes.detect_planes`.
2. Colour model (section 2.4): k-means (k-means++ from a key) on the floor pixels' colour features in
   ``cfg.space`` (every ``stride``-th pixel; k-means on ``fit_samples`` of them), clusters -> Gaussians with masses.
   floorjax's additions: the features averaged over a small window (``smooth``, :func:`frame_features`) and the
   training pixels weighted so every band of image rows counts alike (``row_bands``, :func:`row_balance_weights`).
3. ROI (section 2.5, :mod:`floorjax.colour.roi`): below the floor's horizon and between the wall planes that bound
   the depth floor (:func:`floorjax.colour.roi.bounding_walls`).
4. Labelling (section 2.6): floor where the minimum Mahalanobis distance is below ``threshold``, inside the ROI,
   and (``cfg.connected``, floorjax's addition) joined to the depth floor by a path of such pixels
   (:func:`connected_distance`). floorjax's additions: an obstacle colour model (a pixel is floor only where the
   floor model explains it better, over a small window: ``ratio_smooth``), luminance-tolerant Gaussians (``luminance_scale``) and, off by default, a
   depth veto (``veto_height``, :func:`depth_veto`).
5. Map (section 2.7, :mod:`floorjax.colour.floormap`).

Sweeps run through :mod:`floorjax.sweep` (``floorjax.sweep.stages.colour_stage``): this module gives them a frame's
:class:`SweepInputs` (:func:`sweep_inputs`) and the paper's threshold grids (:data:`PAPER_THRESHOLDS`,
:func:`distance_scale`); :func:`floor_distance` is computed once per (frame, space) and compared with every threshold.

Status (``status`` fields, int32 bit flags of :data:`STATUS`): :data:`NO_FLOOR` the floor plane is
missing/invalid; :data:`FEW_POINTS` fewer floor pixels than ``k * min_points``; :data:`NO_MODEL` no usable
Gaussian (labels are all False); :data:`ROI_FALLBACK` the ROI fell back to the lower image; :data:`KMEANS_SEEDS_BY_WEIGHT`
the training colours had fewer distinct values than ``k`` and k-means++ seeded by weight
(:data:`floorjax.colour.kmeans.SEEDS_BY_WEIGHT`: duplicate centres, fewer effective Gaussians). Labels are never NaN
and always defined.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, Key

from floorjax.colour import gaussians as G
from floorjax.colour import spaces as colour
from floorjax.colour.floormap import FloorMap, FloorMapConfig, floor_map
from floorjax.colour.kmeans import SEEDS_BY_WEIGHT, KMeansConfig
from floorjax.colour.roi import (
    ROI_NO_FLOOR,
    ROI_OK,
    Roi,
    RoiConfig,
    bounding_walls,
    region_of_interest,
)
from floorjax.core import metrics
from floorjax.core.camera import Intrinsics, RGBDFrame, depth_to_points, project
from floorjax.core.geometry import Plane
from floorjax.core.status import OK, StatusFlags
from floorjax.depth import noise
from floorjax.depth.planes import Walls

STATUS = StatusFlags("segment", NO_FLOOR="the floor plane is missing or invalid",
                     FEW_POINTS="fewer floor pixels than k * min_points",
                     NO_MODEL="no usable Gaussian: nothing is labelled floor",
                     ROI_FALLBACK="no floor plane for the ROI: the lower image is used",
                     KMEANS_SEEDS_BY_WEIGHT="fewer distinct training colours than k: k-means++ seeded by weight "
                                            "(duplicate centres)")
NO_FLOOR, FEW_POINTS, NO_MODEL, ROI_FALLBACK = STATUS.NO_FLOOR, STATUS.FEW_POINTS, STATUS.NO_MODEL, STATUS.ROI_FALLBACK
KMEANS_SEEDS_BY_WEIGHT = STATUS.KMEANS_SEEDS_BY_WEIGHT


class SegmentConfig(eqx.Module):
    """Configuration of :func:`segment_frame`.

    Static (changing them recompiles): ``space``; ``k`` floor clusters; ``max_iter`` k-means iterations;
    ``stride`` (the model is taught by every stride-th pixel); ``fit_samples`` (k-means runs on this many
    training pixels drawn uniformly from those, the Gaussians then take every training pixel; 0 = all); ``erode`` (pixels: floor pixels this close to something
    standing off the floor do not teach the model: contact zones of feet, boxes and wall skirting lie within the
    floor tolerance but have the object's colour); ``use_roi``; ``obstacle_k`` (clusters of an obstacle colour
    model taught by the depth pixels standing ``obstacle_height`` off the floor inside the ROI, 0 = off: a pixel
    is floor only when the floor model explains its colour better); ``compare`` (``"likelihood"``: the most
    likely Gaussian's d^2 + log det(cov); ``"mixture"``: the whole mixture's likelihood, Gaussians weighted by
    their masses, :attr:`floorjax.colour.gaussians.MinDistance.mixture_nll`, tried and not shipped:
    ``experiments/colour_spaces.py`` variant ``mixture_compare``; or ``"mahalanobis"``: the smaller distance);
    ``ratio_smooth`` (pixels, 0 = off: the floor/obstacle decision is the sign of the log-likelihood ratio,
    ``-2 log`` units clipped to +-:data:`RATIO_CLIP` (:func:`ratio_margin`), averaged over the pixel's
    ``(2 ratio_smooth + 1)^2`` window, so a speck of obstacle-like colour inside the carpet or of floor-like colour
    on a chair does not flip alone; 2 chosen with the other knobs and the threshold on the six real datasets and
    scored leave-one-dataset-out, ``selection.no_veto``); ``edge_barrier`` (feature units per pixel, ``inf`` =
    off: no connectivity path crosses a pixel whose colour edge, :func:`edge_strength`, is stronger; tried and not
    shipped: it cut true far floor as often as floor-coloured furniture, variant ``edge_barrier_8``);
    ``connected``: floor is the
    colour-floor region connected (8-neighbours) to the depth floor that taught the model (:func:`connected_distance`:
    floor-coloured furniture, desks and walls that no floor-coloured path joins to the floor are not floor);
    ``obstacle_erode`` (pixels: obstacle pixels this close to a depth floor pixel do not teach the obstacle model:
    the object's foot, its depth edge smeared onto the floor in the colour image and its shadow have the floor's
    colour, and an obstacle model that learns them takes the floor next to every object); ``seed_erode`` (pixels: only training pixels whose ``(2 seed_erode + 1)^2`` window is all training pixels seed
    the region, so a stray training pixel on a desk does not); ``obstacle_below`` (points *under* the floor plane,
    mirror images in shiny floors and multipath, also teach the obstacle model; False: only points above it do,
    :func:`clearly_above_floor`); ``bridge_radius`` (pixels, 0 = off: the region grows from the seeds through
    the morphological opening of the floor-coloured pixels, so a floor-coloured bridge thinner than
    ``2 bridge_radius + 1`` pixels, a chair leg's shadow or a sideboard's plinth, does not join what lies beyond it;
    the labels are then grown back by the radius; the core is floor-coloured pixels whose window is mostly
    floor-coloured, :func:`median_window`, so a thin separator is never filled in); ``smooth`` (pixels, 0 = off: the
    colour features are averaged over a ``(2 smooth + 1)^2`` window before any model sees them,
    :func:`frame_features`: the sensor's colour noise, large on dark and far floor, otherwise widens the floor
    Gaussians onto dark furniture and scatters obstacle-coloured specks over the floor that cut it apart);
    ``row_bands`` (0 = off: the floor model's training pixels are weighted so each of ``row_bands`` horizontal
    image bands holds the same weight, :func:`row_balance_weights`: the far floor, few rows and a thin depth band,
    gets Gaussians of its own instead of the near floor taking all ``k``; the obstacle model is never balanced);
    the map size in ``map``. ``smooth`` 1 and ``row_bands`` 8 were chosen with ``luminance_scale`` and the
    threshold on the six real datasets and scored leave-one-dataset-out (``experiments/colour_spaces.py``
    ``selection.no_veto``; with ``ratio_smooth`` 2 in the grid the in-sample best has ``smooth`` 0 by 0.0001 F, a
    tie, and ``smooth`` stays 1); :meth:`unsmoothed` is the previous default.

    Array leaves (sweepable): ``threshold`` (Mahalanobis units), ``reg`` (covariance regulariser, feature units
    squared), ``floor_tolerance`` (metres) and ``noise_sigmas`` (sigmas of the Kinect depth noise added to it,
    :func:`floorjax.depth.noise.plane_tolerance`; default a constant 1 cm band, no noise term: the trainer takes
    only floor it is sure of, a rule of another form than a depth-noise band such as the frozen truth's
    1.5 cm + 3 sigma and stricter everywhere, so colour must find the rest, far noisy floor included; chosen as a
    protocol decision, not by score: any F on depth-made truth rewards a trainer whose rule is the truth's;
    ``experiments/colour_spaces.py``), ``min_points`` per Gaussian, ``min_mass_fraction`` (Gaussians lighter than this
    fraction of the model do not label: the paper's bright-patch failure), ``tol`` (k-means),
    ``obstacle_height`` (metres) and ``obstacle_sigmas`` (sigmas of depth noise added to it, so only points clearly
    off the floor teach the obstacle model; default 0 with ``obstacle_below``: the plain 5 cm band, which scored
    better held out than 3 sigma above the plane only, ``experiments/colour_spaces.py`` variant
    ``obstacles_clear``); ``luminance_scale`` (>= 1: the floor *and* obstacle Gaussians' variance along the
    luminance direction of the space, :func:`floorjax.colour.spaces.luminance_axis`, multiplied by it,
    :func:`floorjax.colour.gaussians.inflate_along`, so the same floor in shade or in brighter light stays close
    to its model while chroma still separates; both models alike, so the likelihood comparison does not tilt
    towards the obstacles; 1 = the paper's plain Gaussians; chosen with the threshold on the six real datasets
    and scored leave-one-dataset-out, ``experiments/colour_spaces.py`` ``selection.no_veto``);
    ``veto_height`` (metres, default ``inf`` = off: :func:`depth_veto`, a pixel whose own depth point stands
    more than this above the plane is never floor and breaks the connectivity paths through it; depth's word on
    the pixel, not colour's, so a figure with it on is reported apart, ``selection.veto``); ``obstacle_bias``
    (``-2 log`` likelihood units, default 0: the floor wins where ``nll_floor + obstacle_bias <= nll_obstacle``;
    positive favours the obstacle model).

    Texture (issue 13, off by default, tried and not shipped: ``experiments/colour_spaces.py`` family ``texture``):
    ``texture`` (static: ``"none"``, the colour features alone; ``"std"``: a fourth feature, the local standard
    deviation of CIE L over the ``(2 texture_radius + 1)^2`` window of the *unsmoothed* image, L units;
    ``"logstd"``: :data:`LOGSTD_UNITS` ``* ln(1 + std)``, the same with its heavy tail compressed; ``"grain"``: the
    fine-grain share of that contrast, :data:`GRAIN_UNITS`; :func:`texture_feature`) is a dimension of both
    Gaussian models like the colour channels (same k-means, Gaussians, Mahalanobis distance and likelihood ratio);
    ``texture_scale`` (>= 1, array leaf) multiplies both models' variance along it
    (:func:`floorjax.colour.gaussians.inflate_along`), a weight that lowers its say against colour (1 = a plain
    dimension); ``texture_distance`` (static; False: the labelling distance compared
    with ``threshold`` is the colour marginal's, :func:`floorjax.colour.gaussians.marginal`, and texture only
    enters the floor/obstacle likelihood comparison). Measured (LAB, six real datasets, frozen truth, held out):
    the feature barely separates the pixels colour confuses (AUC of false-floor vs untrained floor pixels 0.54-0.58
    on home, 0.53 on pcl_seq, 0.92-0.96 on tum_fr2_desk, whose false floor is object outlines), and chosen
    leave-one-dataset-out with the colour knobs (32 settings, ``selection.no_veto_texture``) the held-out mean F
    is 0.919 all / 0.795 untrained against 0.924 / 0.804 without it (``selection.no_veto``), so it stays off.
    """

    space: str = eqx.field(static=True, default="lab")
    k: int = eqx.field(static=True, default=3)
    max_iter: int = eqx.field(static=True, default=30)
    stride: int = eqx.field(static=True, default=2)
    fit_samples: int = eqx.field(static=True, default=4096)
    erode: int = eqx.field(static=True, default=6)
    use_roi: bool = eqx.field(static=True, default=True)
    obstacle_k: int = eqx.field(static=True, default=3)
    compare: str = eqx.field(static=True, default="likelihood")
    connected: bool = eqx.field(static=True, default=True)
    obstacle_erode: int = eqx.field(static=True, default=6)
    seed_erode: int = eqx.field(static=True, default=2)
    obstacle_below: bool = eqx.field(static=True, default=True)
    bridge_radius: int = eqx.field(static=True, default=2)
    edge_barrier: float = eqx.field(static=True, default=float("inf"))
    ratio_smooth: int = eqx.field(static=True, default=2)
    row_bands: int = eqx.field(static=True, default=8)
    smooth: int = eqx.field(static=True, default=1)
    texture: str = eqx.field(static=True, default="none")
    texture_radius: int = eqx.field(static=True, default=2)
    texture_distance: bool = eqx.field(static=True, default=True)
    threshold: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=8.0)
    reg: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=1.0)
    floor_tolerance: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.010)
    min_points: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=8.0)
    min_mass_fraction: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.1)
    tol: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=1e-4)
    obstacle_height: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.05)
    noise_sigmas: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.0)
    obstacle_sigmas: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.0)
    luminance_scale: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=4.0)
    veto_height: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=float("inf"))
    obstacle_bias: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.0)
    texture_scale: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=1.0)
    roi: RoiConfig = RoiConfig()
    map: FloorMapConfig = FloorMapConfig()

    def kmeans_config(self) -> KMeansConfig:
        return KMeansConfig(k=self.k, max_iter=self.max_iter, tol=self.tol)

    @classmethod
    def unsmoothed(cls, space: str = "lab", **kw) -> SegmentConfig:
        """The previous default: raw (unsmoothed) colour features and unbalanced training pixels (``smooth`` 0,
        ``row_bands`` 0), ``luminance_scale`` 3, at its own thresholds (:data:`UNSMOOTHED_THRESHOLDS`); LAB F
        0.913 all / 0.786 untrained held out. Keyword arguments override fields."""
        colour._check_space(space)
        base = {"smooth": 0, "row_bands": 0, "luminance_scale": 3.0, "threshold": UNSMOOTHED_THRESHOLDS[space]}
        base.update(kw)
        return cls(space=space, **base)


def validate(cfg: SegmentConfig) -> SegmentConfig:
    """Boundary value checks of a concrete config (ValueError naming the field)."""
    colour._check_space(cfg.space)
    if cfg.compare not in ("mahalanobis", "likelihood", "mixture"):
        raise ValueError(f"compare: expected 'mahalanobis', 'likelihood' or 'mixture', got {cfg.compare!r}")
    if cfg.obstacle_k < 0:
        raise ValueError(f"obstacle_k: expected >= 0, got {cfg.obstacle_k}")
    if cfg.k < 1:
        raise ValueError(f"k: expected >= 1, got {cfg.k}")
    if cfg.fit_samples < 0:
        raise ValueError(f"fit_samples: expected >= 0, got {cfg.fit_samples}")
    if cfg.obstacle_erode < 0:
        raise ValueError(f"obstacle_erode: expected >= 0, got {cfg.obstacle_erode}")
    if cfg.seed_erode < 0:
        raise ValueError(f"seed_erode: expected >= 0, got {cfg.seed_erode}")
    if cfg.stride < 1:
        raise ValueError(f"stride: expected >= 1, got {cfg.stride}")
    from floorjax.core._checks import check_range

    check_range("threshold", cfg.threshold, 0.0, lo_open=True)
    check_range("reg", cfg.reg, 0.0, lo_open=True)
    check_range("floor_tolerance", cfg.floor_tolerance, 0.0, lo_open=True)
    check_range("noise_sigmas", cfg.noise_sigmas, 0.0)
    check_range("obstacle_sigmas", cfg.obstacle_sigmas, 0.0)
    check_range("luminance_scale", cfg.luminance_scale, 1.0)
    check_range("veto_height", cfg.veto_height, 0.0, lo_open=True)
    if not cfg.edge_barrier > 0:
        raise ValueError(f"edge_barrier: expected > 0 (inf = off), got {cfg.edge_barrier}")
    if not np.all(np.isfinite(np.asarray(cfg.obstacle_bias))):
        raise ValueError(f"obstacle_bias: expected a finite number, got {cfg.obstacle_bias}")
    if cfg.ratio_smooth < 0:
        raise ValueError(f"ratio_smooth: expected >= 0, got {cfg.ratio_smooth}")
    if cfg.smooth < 0:
        raise ValueError(f"smooth: expected >= 0, got {cfg.smooth}")
    if cfg.row_bands < 0:
        raise ValueError(f"row_bands: expected >= 0, got {cfg.row_bands}")
    if cfg.bridge_radius < 0:
        raise ValueError(f"bridge_radius: expected >= 0, got {cfg.bridge_radius}")
    if cfg.texture not in TEXTURES:
        raise ValueError(f"texture: expected one of {TEXTURES}, got {cfg.texture!r}")
    if cfg.texture_radius < 1:
        raise ValueError(f"texture_radius: expected >= 1, got {cfg.texture_radius}")
    check_range("texture_scale", cfg.texture_scale, 1.0)
    return cfg


# ------------------------------------------------------------------------------------------- training pixels
def floor_pixels(depth: Float[Array, "h w"], intr: Intrinsics, floor: Plane, tolerance,
                 num_sigmas=3.0) -> Bool[Array, "h w"]:
    """Pixels whose depth point lies on the floor plane (section 2.3): :func:`floorjax.depth.noise.on_plane`,
    within ``tolerance`` metres plus ``num_sigmas`` sigma of the Kinect depth noise projected on the normal.

    The floor points are projected back into the image with eq. 2 (:func:`floorjax.core.camera.project`) and
    scattered into a mask, as the paper does for a point cloud; NaN depth never counts. An invalid plane gives
    an empty mask."""
    h, w = depth.shape
    xyz, valid = depth_to_points(depth, intr)
    on = noise.on_plane(xyz, valid, floor, tolerance, num_sigmas)
    uv, front = project(xyz.reshape(-1, 3), intr)
    iu = jnp.clip(jnp.floor(uv[:, 0] + 0.5).astype(jnp.int32), 0, w - 1)
    iv = jnp.clip(jnp.floor(uv[:, 1] + 0.5).astype(jnp.int32), 0, h - 1)
    keep = on.reshape(-1) & front
    idx = jnp.where(keep, iv * w + iu, 0)
    mask = jnp.zeros((h * w,), bool).at[idx].max(keep)
    return mask.reshape(h, w)


def dilate_mask(mask: Bool[Array, "h w"], radius: int) -> Bool[Array, "h w"]:
    """Binary dilation with a ``(2 radius + 1)^2`` square (static radius)."""
    if radius <= 0:
        return mask
    win = 2 * radius + 1
    m = jax.lax.reduce_window(mask.astype(jnp.int32), 0, jax.lax.max, (win, win), (1, 1),
                              ((radius, radius), (radius, radius)))
    return m.astype(bool)


def above_floor(depth, intr: Intrinsics, floor: Plane, height) -> Bool[Array, "h w"]:
    """Pixels with depth whose point is more than ``height`` metres off the floor plane (either side)."""
    xyz, valid = depth_to_points(depth, intr)
    return valid & (jnp.abs(xyz @ floor.normal + floor.offset) > height) & floor.is_valid()


def training_pixels(depth, intr: Intrinsics, floor: Plane, cfg: SegmentConfig, floor_ok) -> Bool[Array, "h w"]:
    """Depth floor pixels that teach the colour model: :func:`floor_pixels` minus a ``cfg.erode``-pixel band
    around anything standing ``cfg.obstacle_height`` off the floor (feet, box and wall bottoms lie within the
    floor tolerance but have their object's colour). Holes without depth do not erode the mask."""
    on = floor_pixels(depth, intr, floor, cfg.floor_tolerance, cfg.noise_sigmas) & floor_ok
    return on & ~dilate_mask(above_floor(depth, intr, floor, cfg.obstacle_height), cfg.erode)


def clearly_above_floor(depth, intr: Intrinsics, floor: Plane, height, num_sigmas, *,
                        below: bool = False) -> Bool[Array, "h w"]:
    """Pixels with depth whose point stands clearly *above* the floor plane: signed distance (up, towards the
    camera) more than ``height`` metres plus ``num_sigmas`` sigma of the Kinect depth noise on the normal
    (:func:`floorjax.depth.noise.plane_tolerance` with base ``height``). Points under the plane (mirror images in
    shiny floors, multipath) are not obstacles unless ``below`` (static; then the distance is unsigned), and far
    floor whose noise exceeds a fixed height is not one either. ``num_sigmas = 0, below = True`` is
    :func:`above_floor`."""
    xyz, valid = depth_to_points(depth, intr)
    n = floor.normal
    up = jnp.where(floor.offset >= 0, 1.0, -1.0)  # orient the normal towards the camera (origin above the floor)
    dist = up * (xyz @ n + floor.offset)
    dist = jnp.abs(dist) if below else dist
    tol = noise.plane_tolerance(xyz, n, height, num_sigmas)
    return valid & (dist > tol) & floor.is_valid()


def obstacle_pixels(depth, intr: Intrinsics, floor: Plane, roi_mask, cfg: SegmentConfig) -> Bool[Array, "h w"]:
    """Pixels inside the ROI whose depth point stands clearly above the floor (:func:`clearly_above_floor`: more
    than ``cfg.obstacle_height`` plus ``cfg.obstacle_sigmas`` sigma of depth noise): they teach the obstacle colour
    model, except within ``cfg.obstacle_erode`` pixels of a depth floor pixel (:func:`floor_pixels`). Never used
    as labels themselves."""
    near_floor = dilate_mask(floor_pixels(depth, intr, floor, cfg.floor_tolerance, cfg.noise_sigmas), cfg.obstacle_erode)
    keep = ~near_floor if cfg.obstacle_erode > 0 else True
    return clearly_above_floor(depth, intr, floor, cfg.obstacle_height, cfg.obstacle_sigmas,
                               below=cfg.obstacle_below) & roi_mask & keep


TEXTURES = ("none", "std", "logstd", "grain")
"""The texture features of :attr:`SegmentConfig.texture` (:func:`texture_feature`)."""

LOGSTD_UNITS = 10.0
"""``"logstd"`` texture = ``LOGSTD_UNITS * ln(1 + std_L)``: a flat face (std 0.5) 4, carpet (std 2-3) 11-14, an
edge (std 20) 30, so its spread is of the order of the LAB channels' and k-means (Euclidean) weighs it alike."""

GRAIN_UNITS = 20.0
"""``"grain"`` texture = ``GRAIN_UNITS * rms(L - mean3x3(L)) / (std_L + 0.5)`` over the window: the share of the
window's contrast at the finest scale, 0..~1 (carpet's grain ~0.4, an edge or a smooth shading ~0.2), x 20."""


def num_features(cfg: SegmentConfig) -> int:
    """The feature dimension the models of ``cfg`` see: 3 colour channels, plus 1 with a texture feature."""
    return 3 if cfg.texture == "none" else 4


def texture_feature(rgb, cfg: SegmentConfig) -> Float[Array, "h w"]:
    """The per-pixel texture feature of ``cfg.texture`` from the image only: the standard deviation of CIE L
    (0..100, :func:`floorjax.colour.spaces.features` ``"lab"`` channel 0, of the raw, unsmoothed image) over the
    ``(2 texture_radius + 1)^2`` window clipped to the image (:func:`box_mean` of L and L^2), in L units
    (``"std"``) or ``LOGSTD_UNITS * ln(1 + std)`` (``"logstd"``), or the fine-grain share of it (``"grain"``,
    :data:`GRAIN_UNITS`: the rms of L minus its 3x3 mean over the window, divided by ``std + 0.5``). Carpet's
    fine grain gives a std of 2-3 L units, a flat painted face or shaded box side under 1, an object's outline 10
    and more. Never NaN (the variance is
    clipped at 0; float32 rounding of ``E[L^2] - E[L]^2`` leaves at most ~0.05 L units on a flat patch)."""
    lum = colour.features(rgb, "lab")[..., :1] - 50.0  # centred: less float32 cancellation in m2 - m^2
    r = cfg.texture_radius
    m = box_mean(lum, r)[..., 0]
    m2 = box_mean(lum * lum, r)[..., 0]
    std = jnp.sqrt(jnp.maximum(m2 - m * m, 0.0))
    if cfg.texture == "grain":
        hp = lum - box_mean(lum, 1)
        return GRAIN_UNITS * jnp.sqrt(box_mean(hp * hp, r)[..., 0]) / (std + 0.5)
    return LOGSTD_UNITS * jnp.log1p(std) if cfg.texture == "logstd" else std


def frame_features(rgb, cfg: SegmentConfig) -> Float[Array, "h w d"]:
    """The features every model of the frame sees: :func:`floorjax.colour.spaces.features` in ``cfg.space``,
    averaged over a ``(2 smooth + 1)^2`` window when ``cfg.smooth > 0`` (static; :func:`box_mean`: the sensor's
    colour noise, large in dark and far floor, averaged out before the Gaussians see it), and with
    ``cfg.texture`` a fourth channel, :func:`texture_feature` (of the unsmoothed image), so ``d`` is
    :func:`num_features`."""
    feats = colour.features(rgb, cfg.space)
    feats = box_mean(feats, cfg.smooth) if cfg.smooth > 0 else feats
    if cfg.texture == "none":
        return feats
    return jnp.concatenate([feats, texture_feature(rgb, cfg)[..., None]], axis=-1)


def box_mean(x: Float[Array, "h w c"], r: int) -> Float[Array, "h w c"]:
    """Mean of every channel over the ``(2 r + 1)^2`` window of each pixel, the window clipped to the image
    (static ``r``; separable sums, so the cost does not grow with ``r`` squared)."""
    x = jnp.asarray(x, jnp.float32)
    n = 2 * r + 1
    pad = ((r, r), (r, r), (0, 0))
    s = jax.lax.reduce_window(x, 0.0, jax.lax.add, (n, 1, 1), (1, 1, 1), (pad[0], (0, 0), (0, 0)))
    s = jax.lax.reduce_window(s, 0.0, jax.lax.add, (1, n, 1), (1, 1, 1), ((0, 0), pad[1], (0, 0)))
    h, w = x.shape[:2]

    def counts(m):  # window sizes along one axis (static numpy: no constant folding in XLA)
        i = np.arange(m)
        return (np.minimum(i + r, m - 1) - np.maximum(i - r, 0) + 1).astype(np.float32)

    inv = (1.0 / np.outer(counts(h), counts(w))).astype(np.float32)
    return s * jnp.asarray(inv)[..., None]


def fit_features(rgb, feats: Float[Array, "h w d"], cfg: SegmentConfig) -> Float[Array, "hs ws d"]:
    """The features the fit reads, at every ``cfg.stride`` pixel (``feats[::s, ::s]``, the same values bit for bit),
    to pass to :func:`fit_model` / :func:`fit_obstacles` with ``strided=True``.

    Unsmoothed (``cfg.smooth == 0``) they are converted from ``rgb[::s, ::s]`` (planar,
    :func:`floorjax.colour.spaces.feature_planes`): ``s^2`` times fewer conversions, and ``feats`` keeps only
    fused consumers (the per-pixel distance), so the full frame's interleaved features are never written out. Smoothed,
    the window needs every pixel's features: ``feats`` strided."""
    s = cfg.stride
    if cfg.smooth > 0 or cfg.texture != "none":  # a window needs every pixel: the full features, strided
        return feats[::s, ::s]
    return jnp.stack(colour.feature_planes(jnp.asarray(rgb)[::s, ::s], cfg.space), axis=-1)


def _subsample(x: Float[Array, "h w d"], m: Bool[Array, "h w"], stride: int, strided: bool = False):
    ms = m[::stride, ::stride]
    if strided and x.shape[:2] != ms.shape:
        raise ValueError(f"feats: expected the strided shape {ms.shape} (strided=True), got {tuple(x.shape[:2])}")
    xs = (x if strided else x[::stride, ::stride]).reshape(-1, x.shape[-1])
    ms = ms.reshape(-1)
    return xs, ms.astype(jnp.float32)


ROW_WEIGHT_CAP = 8.0
"""The largest weight :func:`row_balance_weights` gives a training pixel (a band with few pixels is not blown up
into a cluster of its own noise)."""


def row_balance_weights(mask: Bool[Array, "h w"], bands: int) -> Float[Array, "h w"]:
    """Per-pixel weights that give each of ``bands`` (static) equal horizontal bands of the image the same total
    weight among the ``mask`` pixels: ``N / (B' n_b)`` for a pixel of band ``b`` (``N`` mask pixels, ``n_b`` of them
    in band ``b``, ``B'`` bands holding any), capped at :data:`ROW_WEIGHT_CAP`; 0 off the mask. The floor far away
    covers few rows and few training pixels (the depth band thins out with range), so unweighted k-means spends its
    clusters on the near floor and the far floor, often darker or lit differently, gets no Gaussian of its own."""
    h = mask.shape[0]
    band = jnp.minimum(jnp.arange(h) * bands // h, bands - 1)
    m = mask.astype(jnp.float32)
    n_b = jnp.zeros((bands,), jnp.float32).at[band].add(jnp.sum(m, axis=1))
    nonempty = jnp.maximum(jnp.sum(n_b > 0), 1).astype(jnp.float32)
    w_b = jnp.minimum(jnp.sum(n_b) / (nonempty * jnp.maximum(n_b, 1.0)), ROW_WEIGHT_CAP)
    return m * w_b[band][:, None]


def fit_model(key: Key, feats: Float[Array, "h w d"], train: Bool[Array, "h w"], cfg: SegmentConfig, *,
              strided: bool = False) -> G.FitResult:
    """The frame's Gaussian colour model from the training (floor) pixels' features (every ``stride`` pixel):
    k-means on ``cfg.fit_samples`` of them drawn with ``key`` (:func:`floorjax.colour.gaussians.fit_sampled`), the
    Gaussians' means, covariances and masses from all of them; with ``cfg.row_bands`` the pixels weighted by
    :func:`row_balance_weights` (masses are then weights, summing to the pixel count unless capped).
    ``strided`` (static): ``feats`` is already ``feats[::stride, ::stride]`` (:func:`fit_features`); ``train`` is
    always full resolution."""
    pts, wts = _subsample(feats, train, cfg.stride, strided)
    if cfg.row_bands > 0:
        wts = wts * row_balance_weights(train[::cfg.stride, ::cfg.stride], cfg.row_bands).reshape(-1)
    return G.fit_sampled(key, pts, wts, cfg.kmeans_config(), samples=cfg.fit_samples, reg=cfg.reg,
                         min_points=cfg.min_points)


# ------------------------------------------------------------------------------------------------ one frame
class Segmentation(NamedTuple):
    """Result of :func:`segment_frame`.

    labels ``(h, w)`` bool (the colour model's floor, inside the ROI); distance ``(h, w)`` minimum Mahalanobis
    distance (``+inf`` outside the ROI or without a model); train ``(h, w)`` the depth floor pixels that taught
    the model; roi :class:`floorjax.colour.roi.Roi`; gaussians the model used; num_train ``()`` training pixels
    (full resolution); status ``()`` int32 bit set (module docstring); map :class:`FloorMap`.
    """

    labels: Bool[Array, "h w"]
    distance: Float[Array, "h w"]
    train: Bool[Array, "h w"]
    roi: Roi
    gaussians: G.Gaussians
    num_train: Int[Array, ""]
    status: Int[Array, ""]
    map: FloorMap


def _status(floor_ok, num_train, model_ok, roi: Roi, cfg: SegmentConfig, kmeans_status=OK):
    s = jnp.where(floor_ok, OK, NO_FLOOR)
    s = s | jnp.where((kmeans_status & SEEDS_BY_WEIGHT) != 0, KMEANS_SEEDS_BY_WEIGHT, OK)
    s = s | jnp.where(num_train >= cfg.k * cfg.min_points, OK, FEW_POINTS)
    s = s | jnp.where(model_ok, OK, NO_MODEL)
    s = s | jnp.where((roi.status & ROI_NO_FLOOR) != 0, ROI_FALLBACK, OK)
    return s.astype(jnp.int32)


def _roi(intr, floor, walls: Walls, cfg: SegmentConfig, floor_ok, depth=None, train=None):
    if cfg.use_roi:
        wv = walls.valid
        if depth is not None and train is not None:
            xyz, _ = depth_to_points(depth, intr)
            wv = bounding_walls(walls.planes, wv, xyz.reshape(-1, 3), train.reshape(-1), margin=cfg.roi.wall_margin)
        return region_of_interest(intr, floor, walls.planes, wv, cfg.roi, floor_ok=floor_ok)
    h, w = intr.height, intr.width
    return Roi(jnp.ones((h, w), bool), jnp.int32(ROI_OK), jnp.int32(0))


def _clamp_scan(lo, hi, axis: int, reverse: bool):
    """Prefix composition of the clamps ``x -> clamp(x, lo_i, hi_i)`` along ``axis`` (associative: a clamp of a
    clamp is the clamp of its end points), evaluated at ``+inf``: ``F_i = clamp(F_{i-1}, lo_i, hi_i)``."""

    def comb(a, b):  # a earlier, b later
        return jnp.clip(a[0], b[0], b[1]), jnp.clip(a[1], b[0], b[1])

    return jax.lax.associative_scan(comb, (lo, hi), axis=axis, reverse=reverse)[1]


def connected_distance(dist: Float[Array, "h w"], seeds: Bool[Array, "h w"], max_rounds: int = 64
                       ) -> Float[Array, "h w"]:
    """The minimax path distance from the seeds: ``D(p) = min over 8-connected paths seed -> p of the largest
    ``dist`` on the path`` (``+inf`` where no finite path). So ``D < th`` is exactly the union of the 8-connected
    components of ``dist < th`` that hold a seed, for every threshold at once (a sweep compares ``D`` with each).

    Computed by relaxation ``D = max(dist, min(D, D of a neighbour))`` to a fixed point: each round sweeps rows and
    columns both ways with an associative scan (``D_i = clamp(D_{i-1}, dist_i, D_i)``) and takes the 3x3 minimum
    (diagonals), so a round crosses the image along any row/column run; at most ``max_rounds`` rounds (static; a
    path with more turns than that stays at its partial value, never below the true ``D``)."""
    d = jnp.asarray(dist, jnp.float32)
    init = jnp.where(seeds, d, jnp.inf)

    def one(D):
        for axis in (1, 0):
            for rev in (False, True):
                D = _clamp_scan(d, D, axis, rev)
        m = jax.lax.reduce_window(D, jnp.inf, jax.lax.min, (3, 3), (1, 1), ((1, 1), (1, 1)))
        return jnp.maximum(d, jnp.minimum(D, m))

    def cond(c):
        i, _, changed = c
        return changed & (i < max_rounds)

    def body(c):
        i, D, _ = c
        new = one(D)
        return i + 1, new, jnp.any(new != D)

    return jax.lax.while_loop(cond, body, (jnp.int32(0), init, jnp.bool_(True)))[1]


def seed_pixels(train: Bool[Array, "h w"], erode: int) -> Bool[Array, "h w"]:
    """Training pixels whose whole ``(2 erode + 1)^2`` window is training pixels (binary erosion)."""
    return ~dilate_mask(~train, erode)


def depth_veto(depth, intr: Intrinsics, floor: Plane, cfg: SegmentConfig) -> Bool[Array, "h w"]:
    """Pixels whose own depth point stands more than ``cfg.veto_height`` metres above the floor plane
    (:func:`clearly_above_floor`, no noise term, points under the plane never): the colour label is vetoed there.
    All False at the default ``veto_height = inf`` (off). Depth's word on the pixel itself, so a score on
    depth-made truth with the veto on is not colour's alone: report it beside the score without."""
    return clearly_above_floor(depth, intr, floor, cfg.veto_height, 0.0, below=False)


def floor_distance(feats: Float[Array, "h w d"], model: G.Gaussians, roi_mask: Bool[Array, "h w"],
                   cfg: SegmentConfig, obstacles: G.Gaussians | None = None,
                   seeds: Bool[Array, "h w"] | None = None, veto: Bool[Array, "h w"] | None = None
                   ) -> Float[Array, "h w"]:
    """The labelling distance: the minimum Mahalanobis distance to the floor model (eq. 5) inside the ROI,
    ``+inf`` outside it and, with an obstacle model, ``+inf`` where an obstacle Gaussian explains the colour
    better (``cfg.compare``: smaller Mahalanobis distance, or larger Gaussian likelihood). With ``cfg.connected``
    and ``seeds`` (the training pixels) it is the minimax path distance from the (eroded, ``cfg.seed_erode``)
    seeds (:func:`connected_distance`). Thresholds do not change it: compare it with every threshold of a
    sweep."""
    lum = colour.luminance_axis(cfg.space)
    if feats.shape[-1] != 3:  # the texture channel: no luminance in it; its own variance weight
        lum = jnp.concatenate([lum, jnp.zeros((feats.shape[-1] - 3,), lum.dtype)])
        tex = jnp.zeros((feats.shape[-1],), jnp.float32).at[3].set(1.0)
        model = G.inflate_along(model, tex, cfg.texture_scale)
        obstacles = None if obstacles is None else G.inflate_along(obstacles, tex, cfg.texture_scale)
    model = G.inflate_along(model, lum, cfg.luminance_scale)
    f = G.min_mahalanobis(feats, model, min_mass_fraction=cfg.min_mass_fraction)
    d_f = f.distance
    if feats.shape[-1] != 3 and not cfg.texture_distance:  # the threshold sees colour only
        d_f = G.min_mahalanobis(feats[..., :3], G.marginal(model, 3), min_mass_fraction=cfg.min_mass_fraction).distance
    if obstacles is not None:
        obstacles = G.inflate_along(obstacles, lum, cfg.luminance_scale)
        o = G.min_mahalanobis(feats, obstacles)
        if cfg.compare == "likelihood":
            nf, no = f.neg_log_likelihood, o.neg_log_likelihood
        elif cfg.compare == "mixture":
            nf, no = f.mixture_nll, o.mixture_nll
        else:
            nf, no = d_f, o.distance
        if cfg.ratio_smooth > 0:  # the clipped log-likelihood ratio averaged over a window (spatial coherence)
            better = box_mean(ratio_margin(nf, no, cfg.obstacle_bias)[..., None], cfg.ratio_smooth)[..., 0] >= 0
        else:
            better = nf + cfg.obstacle_bias <= no
        d_f = jnp.where(better, d_f, jnp.inf)
    d_f = jnp.where(roi_mask, d_f, jnp.inf)
    if veto is not None:  # before connectivity: a vetoed pixel also breaks the paths through it
        d_f = jnp.where(veto, jnp.inf, d_f)
    if cfg.connected and seeds is not None:
        r = cfg.bridge_radius
        barrier = edge_pixels(feats, cfg.edge_barrier) if np.isfinite(cfg.edge_barrier) else None
        if r > 0:  # connect through the core: floor-coloured pixels whose window is mostly floor-coloured
            core = jnp.maximum(d_f, median_window(d_f, r))
            core = core if barrier is None else jnp.where(barrier, jnp.inf, core)
            D = connected_distance(core, seed_pixels(seeds, cfg.seed_erode) & roi_mask)
            d_f = jnp.maximum(d_f, _window(D, r, jax.lax.min, jnp.inf))
        else:
            path = d_f if barrier is None else jnp.where(barrier, jnp.inf, d_f)
            D = connected_distance(path, seed_pixels(seeds, cfg.seed_erode) & roi_mask)
            d_f = D if barrier is None else jnp.maximum(d_f, _window(D, 1, jax.lax.min, jnp.inf))
    return d_f


RATIO_CLIP = 32.0
"""The bound of :func:`ratio_margin` (``-2 log`` likelihood units): one pixel far out of both models does not
outvote its window."""


def ratio_margin(nll_floor: Float[Array, "h w"], nll_obstacle: Float[Array, "h w"], bias) -> Float[Array, "h w"]:
    """``nll_obstacle - nll_floor - bias`` clipped to ``[-RATIO_CLIP, RATIO_CLIP]`` (>= 0: the floor model explains
    the colour better; both ``+inf``, no model: ``-RATIO_CLIP``, never NaN)."""
    m = nll_obstacle - nll_floor - bias
    m = jnp.where(jnp.isnan(m), -RATIO_CLIP, m)
    return jnp.clip(m, -RATIO_CLIP, RATIO_CLIP)


def edge_strength(feats: Float[Array, "h w c"]) -> Float[Array, "h w"]:
    """Colour edge strength per pixel: the Euclidean norm over channels of the central differences along rows and
    columns, ``sqrt(sum_c (f(x+1) - f(x-1))^2 + (f(y+1) - f(y-1))^2) / 2`` (feature units per pixel; the image
    border repeats its edge pixel, so it is no edge)."""
    f = jnp.asarray(feats, jnp.float32)
    p = jnp.pad(f, ((1, 1), (1, 1), (0, 0)), mode="edge")
    gx = p[1:-1, 2:] - p[1:-1, :-2]
    gy = p[2:, 1:-1] - p[:-2, 1:-1]
    return 0.5 * jnp.sqrt(jnp.sum(gx * gx + gy * gy, axis=-1))


def edge_pixels(feats: Float[Array, "h w c"], barrier: float) -> Bool[Array, "h w"]:
    """Pixels whose :func:`edge_strength` exceeds ``barrier`` (feature units per pixel of ``cfg.space``, e.g. LAB
    units; static): the connectivity (:func:`floor_distance`) carries no path through them, so floor-coloured
    furniture that meets the floor along a visible colour edge (a plinth's shadow line, a sofa's base) is not
    joined to it; the pixels themselves are still labelled by colour when a neighbour is reached."""
    return edge_strength(feats) > barrier


def median_window(x: Float[Array, "h w"], r: int) -> Float[Array, "h w"]:
    """The median of ``x`` over the ``(2 r + 1)^2`` window of every pixel (static ``r``; outside the image counts
    as ``+inf``): ``median_window(d, r) < th`` exactly when more than half the window has ``d < th``, for every
    threshold at once (a rank filter commutes with thresholding)."""
    h, w = x.shape
    n = 2 * r + 1
    p = jnp.pad(jnp.asarray(x, jnp.float32), r, constant_values=jnp.inf)
    stack = jnp.stack([p[i:i + h, j:j + w] for i in range(n) for j in range(n)], axis=-1)
    return jnp.sort(stack, axis=-1)[..., (n * n) // 2]


def _window(x: Float[Array, "h w"], r: int, op, init) -> Float[Array, "h w"]:
    """``op`` (max or min) over the ``(2 r + 1)^2`` window of every pixel (padding ``init``)."""
    return jax.lax.reduce_window(x, init, op, (2 * r + 1, 2 * r + 1), (1, 1), ((r, r), (r, r)))


def label_frame(feats: Float[Array, "h w d"], model: G.Gaussians, roi_mask: Bool[Array, "h w"], cfg: SegmentConfig,
                obstacles: G.Gaussians | None = None, seeds: Bool[Array, "h w"] | None = None,
                veto: Bool[Array, "h w"] | None = None):
    """``(labels, distance)``: :func:`floor_distance` and ``distance < threshold`` (never NaN)."""
    dist = floor_distance(feats, model, roi_mask, cfg, obstacles, seeds, veto)
    return dist < cfg.threshold, dist


def fit_obstacles(key: Key, feats, obstacle_mask, cfg: SegmentConfig, *, strided: bool = False) -> G.Gaussians | None:
    """The obstacle colour model (``cfg.obstacle_k`` Gaussians) or None when disabled (never row-balanced: the
    obstacles are not a surface seen over a range of rows). ``strided``: as :func:`fit_model`'s."""
    if cfg.obstacle_k <= 0:
        return None
    ocfg = dataclasses.replace(cfg, k=cfg.obstacle_k, row_bands=0)
    return fit_model(key, feats, obstacle_mask, ocfg, strided=strided).gaussians


def segment_frame(key: Key, frame: RGBDFrame, floor: Plane, walls: Walls, cfg: SegmentConfig, *,
                  floor_ok: Bool[Array, ""] | None = None, model: G.Gaussians | None = None) -> Segmentation:
    """Segment the floor of one RGB-D frame with a colour model taught by depth.

    Args:
      key: PRNG key (k-means++ seeding).
      frame: the RGB-D frame (rgb uint8, depth metres NaN = none).
      floor: the floor plane (e.g. from :mod:`floorjax.depth.planes`); walls: :class:`Walls` for the ROI.
      cfg: :class:`SegmentConfig`.
      floor_ok: optional flag from the plane detector (default: the plane's validity).
      model: optional learned mixture to label with instead of this frame's own (see :func:`segment_sequence`).

    Returns:
      :class:`Segmentation`; never NaN labels (no floor -> no training pixels -> NO_MODEL, all False).
    """
    fok = floor.is_valid() if floor_ok is None else (jnp.asarray(floor_ok) & floor.is_valid())
    train = training_pixels(frame.depth, frame.intrinsics, floor, cfg, fok)
    feats = frame_features(frame.rgb, cfg)
    fit_feats = fit_features(frame.rgb, feats, cfg)
    k_floor, k_obs = jax.random.split(key)
    fit = fit_model(k_floor, fit_feats, train, cfg, strided=True)
    g = fit.gaussians if model is None else model
    roi = _roi(frame.intrinsics, floor, walls, cfg, fok, frame.depth, train)
    obs = fit_obstacles(k_obs, fit_feats, obstacle_pixels(frame.depth, frame.intrinsics, floor, roi.mask, cfg), cfg,
                        strided=True)
    veto = depth_veto(frame.depth, frame.intrinsics, floor, cfg) & fok
    labels, dist = label_frame(feats, g, roi.mask, cfg, obs, train, veto)
    model_ok = jnp.any(G.usable(g, cfg.min_mass_fraction))
    num_train = jnp.sum(train).astype(jnp.int32)
    fmap = floor_map(labels, roi.mask, frame.intrinsics, floor, cfg.map)
    status = _status(fok, num_train, model_ok, roi, cfg, fit.kmeans.status)
    return Segmentation(labels, dist, train, roi, g, num_train, status, fmap)


def evaluate(labels: Bool[Array, "h w"], truth: Bool[Array, "h w"], depth: Float[Array, "h w"]) -> metrics.Scores:
    """Scores against the depth-labelled floor on the pixels that have depth (the paper's protocol)."""
    known = jnp.isfinite(depth) & (depth > 0)
    return metrics.scores(labels, truth, known)


# ---------------------------------------------------------------------------------------- model over frames
class SequenceInfo(NamedTuple):
    """Per frame (leading axis t): the segmentation's labels, status, training pixels and the model update info."""

    labels: Bool[Array, "t h w"]
    status: Int[Array, " t"]
    num_train: Int[Array, " t"]
    update: G.ModelInfo


def segment_sequence(key: Key, frames: RGBDFrame, floors: Plane, walls: Walls, cfg: SegmentConfig,
                     model_cfg: G.ModelConfig, *, floor_ok: Bool[Array, " t"] | None = None
                     ) -> tuple[G.ModelState, SequenceInfo]:
    """Learn the floor model over a sequence (``lax.scan``) and label every frame with the learned model.

    Each step fits the frame's Gaussians, folds them into the learned mixture (:func:`floorjax.colour.gaussians.
    model_step`: merge by mass when close, replace the lightest otherwise, masses decay) and labels the frame
    with the updated mixture. ``frames``/``floors`` carry a leading time axis; ``walls`` is shared (or batched
    with the same leading axis when its ``valid`` is 2-D).
    """
    t = frames.depth.shape[0]
    keys = jax.random.split(key, t)
    fok = jnp.ones((t,), bool) if floor_ok is None else jnp.asarray(floor_ok, bool)
    batched_walls = walls.valid.ndim == 2
    state0 = G.model_init(model_cfg, num_features(cfg))

    def step(state, xs):
        k, fr, fl, ok, wl = xs
        w = wl if batched_walls else walls
        train = training_pixels(fr.depth, fr.intrinsics, fl, cfg, ok & fl.is_valid())
        feats = frame_features(fr.rgb, cfg)
        fit_feats = fit_features(fr.rgb, feats, cfg)
        k_floor, k_obs = jax.random.split(k)
        fit = fit_model(k_floor, fit_feats, train, cfg, strided=True)
        state, upd = G.model_step(state, fit.gaussians, model_cfg)
        roi = _roi(fr.intrinsics, fl, w, cfg, ok, fr.depth, train)
        obs = fit_obstacles(k_obs, fit_feats, obstacle_pixels(fr.depth, fr.intrinsics, fl, roi.mask, cfg), cfg,
                            strided=True)
        veto = depth_veto(fr.depth, fr.intrinsics, fl, cfg) & ok & fl.is_valid()
        labels, _ = label_frame(feats, state.gaussians, roi.mask, cfg, obs, train, veto)
        model_ok = jnp.any(G.usable(state.gaussians, cfg.min_mass_fraction))
        n = jnp.sum(train).astype(jnp.int32)
        status = _status(ok & fl.is_valid(), n, model_ok, roi, cfg, fit.kmeans.status)
        return state, SequenceInfo(labels, status, n, upd)

    wxs = walls if batched_walls else jnp.zeros((t,))
    return jax.lax.scan(step, state0, (keys, frames, floors, fok, wxs))


# -------------------------------------------------------------------------------------------------- sweeps
DEFAULT_THRESHOLDS = {"rgb": 4.5, "hsv": 7.75, "lab": 3.5}
"""Default thresholds per space, Mahalanobis units (HSV not x10), of :class:`SegmentConfig` with its other defaults
(features smoothed over 3x3, training rows balanced over 8 bands, connectivity through the 5x5 median,
luminance-tolerant floor and obstacle models, the obstacle model on, the floor/obstacle decision over a 5x5
window): the best mean F over the six real datasets' frozen truth (``experiments/colour_spaces.py``,
``results/colour_spaces.json`` ``variants.shipped.per_space.<space>.in_sample_threshold``, in-sample); the
held-out mean F is the figure to quote. LAB's F is nearly flat above 3.5 (the obstacle model and the
connectivity decide most pixels: in-sample 0.9288 at 3.5, 0.9285 from 4 to 12); the previous default (window
off) had rgb 4.25, hsv 6.75, lab 8.25; :data:`UNSMOOTHED_THRESHOLDS` are the default's before that."""


UNSMOOTHED_THRESHOLDS = {"rgb": 4.25, "hsv": 5.25, "lab": 4.5}
"""The thresholds of :meth:`SegmentConfig.unsmoothed` (the previous default's :data:`DEFAULT_THRESHOLDS`)."""


def default_config(space: str = "lab", **kw) -> SegmentConfig:
    """:class:`SegmentConfig` for ``space`` at its :data:`DEFAULT_THRESHOLDS` (other fields from ``kw``)."""
    colour._check_space(space)
    return SegmentConfig(space=space, threshold=kw.pop("threshold", DEFAULT_THRESHOLDS[space]), **kw)


PAPER_THRESHOLDS = {"rgb": (2.0, 5.0, 10), "lab": (2.0, 5.0, 10), "hsv": (20.0, 50.0, 10)}
"""The paper's threshold grids (seed 001, section 3.1) as ``(lo, hi, steps)`` per space (``steps`` evenly spaced
thresholds, both ends included): th 2..5 for RGB and LAB, 20..50 for HSV, whose thresholds are compared with
:data:`HSV_DISTANCE_SCALE` x the Mahalanobis distance (:func:`distance_scale`). The one definition: the CLI's
defaults, the colour sweep stage and the experiments read it."""

HSV_DISTANCE_SCALE = 10.0
"""seed 001, Fig. 11 caption: "Mahalanobis values of HSV are multiplied by 10" (so its HSV grid 20..50 is 2..5 in
Mahalanobis units)."""


def distance_scale(space: str) -> float:
    """The multiplier of ``space``'s Mahalanobis distances before they are compared with the paper's thresholds
    (:data:`PAPER_THRESHOLDS`): :data:`HSV_DISTANCE_SCALE` for HSV, 1 otherwise."""
    if space not in colour.SPACES:
        raise ValueError(f"space: expected one of {colour.SPACES}, got {space!r}")
    return HSV_DISTANCE_SCALE if space == "hsv" else 1.0


_SCORE_CHUNK = 16  # thresholds per fused reduction of :func:`threshold_scores`


def threshold_scores(distance: Float[Array, "*s"], thresholds: Float[Array, " t"], truth: Bool[Array, "*s"],
                     mask: Bool[Array, "*s"]) -> metrics.Scores:
    """:func:`floorjax.core.metrics.scores_by_threshold` (the prediction ``distance < th`` for every threshold,
    each field ``(t,)``) as one fused pass over the pixels instead of ``t`` full-image comparisons and reductions.

    Per pixel the ``2 t + 2`` indicators ``(d < th_j) & truth & mask``, ``(d < th_j) & ~truth & mask`` and the
    positives/negatives ``truth & mask``, ``~truth & mask`` are summed by one variadic ``lax.reduce`` (int32, exact):
    XLA:CPU computes the distance once per pixel and vectorises the loop, where a histogram (``jnp.bincount``, a
    serial scatter-add) or a ``(t, n)`` comparison reduced over its pixel axis (the distance recomputed per
    threshold) cost 4-30x as much. Thresholds are taken ``_SCORE_CHUNK`` at a time (one reduction each).
    Counts are exact, so the scores equal the per-threshold comparison's; NaN distances are never floor (``NaN <
    th`` is False). Thresholds need not be sorted or distinct. Works under ``vmap``.

    Args:
      distance: any shape; thresholds ``(t,)``; truth, mask: bool, distance's shape (mask: evaluated pixels).
    """
    d = jnp.reshape(jnp.asarray(distance, jnp.float32), (-1,))
    t = jnp.reshape(truth, (-1,))
    m = jnp.reshape(mask, (-1,))
    th = jnp.asarray(thresholds, jnp.float32)
    nt = th.shape[0]
    pos, neg = t & m, ~t & m
    i32 = jnp.int32

    def add(a, b):
        return tuple(x + y for x, y in zip(a, b))

    def counts(ops):
        return jax.lax.reduce(tuple(o.astype(i32) for o in ops), (i32(0),) * len(ops), add, (0,))

    tp, fp = [], []
    for lo in range(0, max(nt, 1), _SCORE_CHUNK):  # static; the first chunk also counts the positives/negatives
        ops = []
        for j in range(lo, min(nt, lo + _SCORE_CHUNK)):
            p = d < th[j]
            ops += [p & pos, p & neg]
        c = counts(ops + ([pos, neg] if lo == 0 else []))
        tp += c[0:len(ops):2]
        fp += c[1:len(ops):2]
        if lo == 0:
            npos, nneg = c[len(ops)], c[len(ops) + 1]
    f32 = jnp.float32
    tp = jnp.stack(tp).astype(f32) if tp else jnp.zeros((0,), f32)
    fp = jnp.stack(fp).astype(f32) if fp else jnp.zeros((0,), f32)
    npos, nneg = npos.astype(f32), nneg.astype(f32)
    return metrics.from_counts(tp, fp, npos - tp, nneg - fp)


class SweepInputs(NamedTuple):
    """One frame's inputs to a sweep (stack frames on a leading axis): rgb ``(h, w, 3)`` uint8; train
    ``(h, w)`` depth floor pixels that teach the model; roi ``(h, w)``; truth ``(h, w)`` depth-labelled floor;
    known ``(h, w)`` pixels with depth (evaluated); obstacle ``(h, w)`` depth pixels above the floor that teach
    the obstacle model (unused when ``obstacle_k`` is 0)."""

    rgb: Array
    train: Bool[Array, "h w"]
    roi: Bool[Array, "h w"]
    truth: Bool[Array, "h w"]
    known: Bool[Array, "h w"]
    obstacle: Bool[Array, "h w"]


def sweep_inputs(frame: RGBDFrame, floor: Plane, walls: Walls, truth, cfg: SegmentConfig, *, floor_ok=None) -> SweepInputs:
    """Build a frame's :class:`SweepInputs` (training pixels and ROI from depth/planes, as :func:`segment_frame`)."""
    fok = floor.is_valid() if floor_ok is None else (jnp.asarray(floor_ok) & floor.is_valid())
    train = training_pixels(frame.depth, frame.intrinsics, floor, cfg, fok)
    roi = _roi(frame.intrinsics, floor, walls, cfg, fok, frame.depth, train)
    known = jnp.isfinite(frame.depth) & (frame.depth > 0)
    obstacle = obstacle_pixels(frame.depth, frame.intrinsics, floor, roi.mask, cfg) & fok
    return SweepInputs(frame.rgb, train, roi.mask, jnp.asarray(truth, bool), known, obstacle)
