"""Multi-plane segmentation, floor / ceiling / wall classification, gravity from the plane set, floor masks.

Seed 001 section 2.2: the planes of the (voxelized) cloud are extracted one after the other by RANSAC, each
plane's inliers removed before the next (``lax.scan``), then classified. The paper assumes a level camera (floor
normal ~ -y); here the camera may pitch or roll (the PCL tiff frames look down ~45 degrees), so "up" is either
given (a gravity vector or a pitch) or estimated from the planes themselves:

  the floor is a large plane (>= ``min_floor_fraction`` of the points) whose camera-facing normal is within
  ``max_tilt_deg`` of the image's up (-y: the camera is upright, not upside down), that *supports* the scene
  (almost no points more than ``below_margin`` beneath it: a far wall or a table fails when the camera looks
  down at it; walls behind which nothing is visible fail the tilt test), and among those the lowest, i.e. the
  largest camera height ``d``. Up is then the floor's normal.

With up known, a plane is horizontal when its normal is within ``horizontal_tol_deg`` of up: below the camera
(normal towards the camera points up) it is floor (only the chosen one; other horizontal surfaces below the
camera, e.g. tables, are "other"), above it a ceiling when large; vertical (within ``vertical_tol_deg`` of
perpendicular) planes are walls; everything else is "other".

Frames (:func:`detect_planes`) and clouds (:func:`detect_cloud_planes`, the ``floorjax planes`` pipeline: voxel
grid, RANSAC planes, classification, each plane refined on the full-resolution points) are the two entry points.
Pixels on a plane use the package's one tolerance, :func:`floorjax.depth.noise.on_plane`.

Status (``status`` fields, bit flags of :data:`STATUS`): ``NO_FLOOR`` no plane passed the floor tests;
``UP_ASSUMED`` no floor and no prior, so up is assumed to be the image's up (-y); ``PRIOR_INVALID`` the given up
prior is zero or not finite (e.g. :func:`up_from_gravity` of a zero vector), so no floor is chosen.

Camera frame (x right, y down, z forward, metres). Every plane's unit normal points towards the camera (d >= 0).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_range
from floorjax.core.camera import Intrinsics, RGBDFrame, depth_to_points
from floorjax.core.geometry import Plane, PointCloud
from floorjax.core.status import OK, StatusFlags
from floorjax.depth import noise
from floorjax.depth import voxel as V
from floorjax.depth.ransac import OK as RANSAC_OK
from floorjax.depth.ransac import RansacConfig, fit_plane, refine_plane, usable_points
from floorjax.depth.ransac import validate as validate_ransac

FLOOR, CEILING, WALL, OTHER, NONE = 0, 1, 2, 3, -1
LABEL_NAMES = {FLOOR: "floor", CEILING: "ceiling", WALL: "wall", OTHER: "other", NONE: "none"}

STATUS = StatusFlags("planes", NO_FLOOR="no plane passed the floor tests",
                     UP_ASSUMED="no floor and no prior: up assumed to be the image's up (-y)",
                     PRIOR_INVALID="the up prior is zero or not finite: no floor chosen against it")
NO_FLOOR, UP_ASSUMED, PRIOR_INVALID = STATUS.NO_FLOOR, STATUS.UP_ASSUMED, STATUS.PRIOR_INVALID

# Classification.up_source: how "up" was obtained (an enumeration, not a status)
UP_FROM_FLOOR, UP_FROM_PRIOR, UP_FROM_IMAGE = 0, 1, 2
UP_SOURCE_NAMES = {UP_FROM_FLOOR: "estimated from the floor", UP_FROM_PRIOR: "given",
                   UP_FROM_IMAGE: "image up (no floor found)"}
#: JSON spellings of the up sources (``floorjax planes --json`` ``up_source``)
UP_SOURCE_KEYS = {UP_FROM_FLOOR: "floor", UP_FROM_PRIOR: "prior", UP_FROM_IMAGE: "image"}
IMAGE_UP = (0.0, -1.0, 0.0)


def _f32(v):
    return jnp.asarray(v, jnp.float32)


class SegmentConfig(eqx.Module):
    """Multi-plane segmentation settings.

    Fields:
      ransac: :class:`~floorjax.depth.ransac.RansacConfig` used for every plane.
      max_planes: planes extracted at most (static: the scan length).
      min_inliers: a plane needs at least this many inliers (int32 array leaf); extraction stops at the first
        plane below it.
    """

    ransac: RansacConfig = RansacConfig()
    max_planes: int = eqx.field(static=True, default=6)
    min_inliers: Int[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.int32), default=100)


class ClassifyConfig(eqx.Module):
    """Classification settings (angles in degrees, distances in metres, all array leaves)."""

    horizontal_tol_deg: Float[Array, ""] = eqx.field(converter=_f32, default=15.0)
    vertical_tol_deg: Float[Array, ""] = eqx.field(converter=_f32, default=15.0)
    max_tilt_deg: Float[Array, ""] = eqx.field(converter=_f32, default=60.0)
    min_floor_fraction: Float[Array, ""] = eqx.field(converter=_f32, default=0.02)
    below_margin: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    max_below_fraction: Float[Array, ""] = eqx.field(converter=_f32, default=0.01)


def validate(seg: SegmentConfig | None = None, cls: ClassifyConfig | None = None):
    """Boundary checks for the configs (ValueError naming the field)."""
    if seg is not None:
        validate_ransac(seg.ransac)
        if not isinstance(seg.max_planes, int) or seg.max_planes < 1:
            raise ValueError(f"max_planes: expected a positive int, got {seg.max_planes!r}")
        check_range("min_inliers", seg.min_inliers, 3, None)
    if cls is not None:
        for name in ("horizontal_tol_deg", "vertical_tol_deg", "max_tilt_deg"):
            check_range(name, getattr(cls, name), 0.0, 90.0)
        check_range("min_floor_fraction", cls.min_floor_fraction, 0.0, 1.0)
        check_range("below_margin", cls.below_margin, 0.0, None)
        check_range("max_below_fraction", cls.max_below_fraction, 0.0, 1.0)


class PlaneSet(NamedTuple):
    """Planes of one cloud, largest first.

    Fields:
      planes: :class:`Plane` with ``normal (m, 3)``, ``offset (m,)`` (normals towards the camera); zeros where
        ``valid`` is False.
      num_inliers: ``(m,)`` int32. rms: ``(m,)`` float32 inlier RMS distance (metres).
      valid: ``(m,)`` bool, planes found (they come first).
      labels: ``(n,)`` int32 index of each point's plane, -1 for none.
      num_points: int32 usable points of the cloud.
    """

    planes: Plane
    num_inliers: Int[Array, " m"]
    rms: Float[Array, " m"]
    valid: Bool[Array, " m"]
    labels: Int[Array, " n"]
    num_points: Int[Array, ""]


def segment_planes(key, cloud: PointCloud, cfg: SegmentConfig, *, mask: Bool[Array, " n"] | None = None) -> PlaneSet:
    """Extract up to ``cfg.max_planes`` planes, removing each plane's inliers before the next (``lax.scan``).

    Args:
      key: PRNG key (split into one key per plane).
      cloud: ``(n,)``-capacity cloud (metres, camera frame).
      cfg: :class:`SegmentConfig`.
      mask: optional ``(n,)`` restriction of the points considered.

    Returns:
      :class:`PlaneSet` sorted by inlier count (largest first), labels renumbered accordingly.
    """
    usable = usable_points(cloud, mask)
    m = cfg.max_planes
    keys = jax.random.split(key, m)

    def step(carry, k):
        remaining, done = carry
        fit = fit_plane(k, cloud, cfg.ransac, mask=remaining)
        accept = (~done) & (fit.status == RANSAC_OK) & (fit.num_inliers >= cfg.min_inliers)
        taken = fit.inliers & accept
        out = (fit.plane.normal, fit.plane.offset, jnp.where(accept, fit.num_inliers, 0), fit.rms, accept, taken)
        return (remaining & ~taken, done | ~accept), out

    _, (normals, offsets, counts, rms, accepted, taken) = jax.lax.scan(step, (usable, jnp.zeros((), bool)), keys)
    order = jnp.argsort(-jnp.where(accepted, counts, -1), stable=True).astype(jnp.int32)  # largest first
    rank = jnp.zeros((m,), jnp.int32).at[order].set(jnp.arange(m, dtype=jnp.int32))
    any_taken = jnp.any(taken, axis=0)
    first = jnp.argmax(taken, axis=0).astype(jnp.int32)  # extraction index of the plane that took the point
    labels = jnp.where(any_taken, rank[first], -1)
    valid = accepted[order]
    planes = Plane(jnp.where(valid[:, None], normals[order], 0.0), jnp.where(valid, offsets[order], 0.0))
    return PlaneSet(planes, counts[order].astype(jnp.int32), jnp.where(valid, rms[order], 0.0), valid, labels,
                    jnp.sum(usable.astype(jnp.int32)))


# ---------------------------------------------------------------------------------------------- gravity priors
def up_from_gravity(gravity) -> Float[Array, "3"]:
    """Unit "up" (camera frame) from a gravity direction (pointing down, any length). A zero or non-finite
    gravity gives the zero vector (no NaN), which :func:`classify_planes` flags ``PRIOR_INVALID`` instead of
    silently using some other up."""
    g = jnp.asarray(gravity, jnp.float32)
    norm = jnp.linalg.norm(g)
    ok = (norm > 0) & jnp.all(jnp.isfinite(g))
    return jnp.where(ok, -g / jnp.where(ok, norm, 1.0), 0.0)


def up_from_pitch(pitch_deg) -> Float[Array, "3"]:
    """Unit "up" for a camera pitched down by ``pitch_deg`` degrees (no roll): ``(0, -cos p, -sin p)``."""
    p = jnp.deg2rad(jnp.asarray(pitch_deg, jnp.float32))
    return jnp.stack([jnp.zeros_like(p), -jnp.cos(p), -jnp.sin(p)])


class Classification(NamedTuple):
    """Result of :func:`classify_planes`.

    Fields:
      labels: ``(m,)`` int32 FLOOR / CEILING / WALL / OTHER, NONE (-1) for invalid planes.
      up: ``(3,)`` unit up direction used (camera frame).
      floor_index: int32 index of the floor plane in the set, -1 when there is none.
      floor: the floor :class:`Plane` (zeros when none).
      up_source: int32 UP_FROM_FLOOR (estimated), UP_FROM_PRIOR (given) or UP_FROM_IMAGE (no floor found and no
        prior: the image's up, -y, the paper's level-camera assumption); :data:`UP_SOURCE_NAMES` describes them.
      below_fraction: ``(m,)`` float32 share of the points more than ``below_margin`` under each plane.
      status: int32 bit flags of :data:`STATUS` (``NO_FLOOR``, ``UP_ASSUMED``, ``PRIOR_INVALID``).
    """

    labels: Int[Array, " m"]
    up: Float[Array, "3"]
    floor_index: Int[Array, ""]
    floor: Plane
    up_source: Int[Array, ""]
    below_fraction: Float[Array, " m"]
    status: Int[Array, ""]


def _below_fraction(planes: Plane, cloud: PointCloud, usable, margin):
    xyz = jnp.where(usable[:, None], cloud.xyz.astype(jnp.float32), 0.0)

    def one(n, d):
        s = xyz[:, 0] * n[0] + xyz[:, 1] * n[1] + xyz[:, 2] * n[2] + d
        return jnp.sum((usable & (s < -margin)).astype(jnp.int32))

    below = jax.vmap(one)(planes.normal, planes.offset)
    return below.astype(jnp.float32) / jnp.maximum(jnp.sum(usable.astype(jnp.int32)), 1).astype(jnp.float32)


def classify_planes(cloud: PointCloud, ps: PlaneSet, cfg: ClassifyConfig, *, up=None,
                    mask: Bool[Array, " n"] | None = None) -> Classification:
    """Label the planes floor / ceiling / wall / other and pick the floor (module docstring).

    Args:
      cloud: the cloud the planes were found in (used for the "nothing below the floor" test).
      ps: :class:`PlaneSet` from :func:`segment_planes`.
      cfg: :class:`ClassifyConfig`.
      up: optional ``(3,)`` up direction prior (camera frame; see :func:`up_from_gravity`, :func:`up_from_pitch`).
        Without it up is estimated from the planes.
      mask: the mask used for segmentation, if any.
    """
    usable = usable_points(cloud, mask)
    n, d = ps.planes.normal, ps.planes.offset
    below = _below_fraction(ps.planes, cloud, usable, cfg.below_margin)
    big = ps.valid & (ps.num_inliers.astype(jnp.float32) >= cfg.min_floor_fraction * ps.num_points.astype(jnp.float32))
    supports = below <= cfg.max_below_fraction
    cos_h = jnp.cos(jnp.deg2rad(cfg.horizontal_tol_deg))
    image_up = jnp.asarray(IMAGE_UP, jnp.float32)
    if up is None:
        cand = big & supports & (n @ image_up >= jnp.cos(jnp.deg2rad(cfg.max_tilt_deg)))
        has = jnp.any(cand)
        fi = jnp.argmax(jnp.where(cand, d, -jnp.inf)).astype(jnp.int32)
        up_vec = jnp.where(has, n[fi], image_up)
        up_source = jnp.where(has, UP_FROM_FLOOR, UP_FROM_IMAGE).astype(jnp.int32)
        # re-check the chosen floor against the resulting up (it is horizontal by construction)
    else:
        up_vec = jnp.asarray(up, jnp.float32)
        norm = jnp.linalg.norm(up_vec)
        prior_ok = jnp.isfinite(norm) & (norm > 1e-12)  # a zero / NaN prior: no floor, flagged PRIOR_INVALID
        up_vec = jnp.where(prior_ok, up_vec / jnp.where(prior_ok, norm, 1.0), 0.0)
        cand = big & supports & (n @ up_vec >= cos_h) & prior_ok
        has = jnp.any(cand)
        fi = jnp.argmax(jnp.where(cand, d, -jnp.inf)).astype(jnp.int32)
        up_source = jnp.asarray(UP_FROM_PRIOR, jnp.int32)
    floor_index = jnp.where(has, fi, -1).astype(jnp.int32)
    c = n @ up_vec
    horizontal = jnp.abs(c) >= cos_h
    vertical = jnp.abs(c) <= jnp.sin(jnp.deg2rad(cfg.vertical_tol_deg))
    idx = jnp.arange(n.shape[0])
    labels = jnp.full(n.shape[:1], OTHER, jnp.int32)
    labels = jnp.where(vertical, WALL, labels)
    labels = jnp.where(horizontal & (c < 0) & big, CEILING, labels)
    labels = jnp.where(idx == floor_index, FLOOR, labels)
    labels = jnp.where(ps.valid, labels, NONE)
    floor = Plane(jnp.where(has, n[jnp.maximum(fi, 0)], 0.0), jnp.where(has, d[jnp.maximum(fi, 0)], 0.0))
    status = jnp.where(has, OK, NO_FLOOR) | jnp.where(up_source == UP_FROM_IMAGE, UP_ASSUMED, OK)
    if up is not None:
        status = status | jnp.where(prior_ok, OK, PRIOR_INVALID)
    return Classification(labels, up_vec, floor_index, floor, up_source, below, status.astype(jnp.int32))


class FloorResult(NamedTuple):
    """Result of :func:`find_floor`: the segmented planes and their classification."""

    planes: PlaneSet
    classes: Classification


def find_floor(key, cloud: PointCloud, seg: SegmentConfig, cls: ClassifyConfig, *, up=None,
               mask: Bool[Array, " n"] | None = None) -> FloorResult:
    """Segment the planes of ``cloud`` and classify them; ``result.classes.floor`` is the floor plane.

    The floor exists when ``result.classes.floor_index >= 0``. Pure; wrap in ``jax.jit``.
    """
    ps = segment_planes(key, cloud, seg, mask=mask)
    return FloorResult(ps, classify_planes(cloud, ps, cls, up=up, mask=mask))


# ------------------------------------------------------------------------------------- refinement, clouds
def refine_planes(planes: Plane, valid: Bool[Array, " m"], cloud: PointCloud, cfg: RansacConfig, *,
                  iterations: int = 10) -> Plane:
    """Each valid plane of a set refined by :func:`floorjax.depth.ransac.refine_plane` on ``cloud`` (e.g. the
    full-resolution points of a voxelized cloud), ``iterations`` (static) TLS rounds on the points within its
    threshold; invalid planes are returned unchanged. ``planes``: ``normal (m, 3)``, ``offset (m,)``."""
    def one(n, d):
        out = refine_plane(Plane(n, d), cloud, cfg, iterations=iterations)
        return out.normal, out.offset

    nn, dd = jax.vmap(one)(planes.normal, planes.offset)
    return Plane(jnp.where(valid[:, None], nn, planes.normal), jnp.where(valid, dd, planes.offset))


class CloudPlanes(NamedTuple):
    """Result of :func:`detect_cloud_planes` (host side).

    Fields:
      num_points: usable points of the input cloud (int).
      num_voxels: occupied voxels (int; ``num_points`` without a voxel grid).
      result: :class:`FloorResult`, the planes refined on the full-resolution cloud when voxelized;
        ``result.classes.floor`` is the floor plane, ``result.classes.floor_index >= 0`` when there is one.
      up: ``(3,)`` float numpy, the up direction used (camera frame).
      up_source: int, ``UP_FROM_FLOOR`` / ``UP_FROM_PRIOR`` / ``UP_FROM_IMAGE`` (:data:`UP_SOURCE_NAMES`).
      status: int bit flags of :data:`STATUS`.
    """

    num_points: int
    num_voxels: int
    result: FloorResult
    up: np.ndarray
    up_source: int
    status: int


def cloud_segment_config(*, distance=0.02, num_hypotheses=1000, max_planes=6, min_inliers=100,
                         range_aware=True) -> SegmentConfig:
    """The :class:`SegmentConfig` of ``floorjax planes`` (range-aware RANSAC threshold by default)."""
    rcfg = RansacConfig(distance=distance, num_hypotheses=num_hypotheses, range_aware=range_aware)
    return SegmentConfig(rcfg, max_planes=max_planes, min_inliers=min_inliers)


_voxel_jit = jax.jit(V.voxel_down_sample)
_find_floor_jit = jax.jit(find_floor)
_refine_jit = jax.jit(refine_planes, static_argnames="iterations")


def detect_cloud_planes(key, cloud: PointCloud, seg: SegmentConfig | None = None, cls: ClassifyConfig | None = None,
                        *, voxel: float = 0.03, up=None, refine_iterations: int = 10,
                        capacity: int | None = None) -> CloudPlanes:
    """The planes of a cloud the way ``floorjax planes`` finds them (seed 001 sections 2.1-2.2): voxel grid
    (``voxel`` metres, 0 = off; Open3D's grid), up to ``seg.max_planes`` RANSAC planes and their classification
    (:func:`find_floor`, relative to the prior ``up`` when given), then, with a voxel grid, each plane refined by
    ``refine_iterations`` TLS rounds on its full-resolution points (:func:`refine_planes`: a fixed point; the
    voxel centroids weight the far, noisy floor more than the pixels do).

    Host-side driver (the voxel count sets the working capacity); its stages are jitted once per shape.

    Args:
      key: PRNG key of the RANSAC samples.
      cloud: ``(n,)``-capacity cloud (metres, camera frame).
      seg: default :func:`cloud_segment_config` (range-aware RANSAC). cls: default :class:`ClassifyConfig`.
      voxel: leaf size in metres (>= 0).
      up: optional ``(3,)`` up prior (:func:`up_from_gravity`, :func:`up_from_pitch`).
      refine_iterations: static TLS rounds per plane.
      capacity: the voxel cloud is cut to this many rows (default ``num_voxels`` rounded up to a multiple of
        4096, :func:`floorjax.depth.voxel.round_capacity`); a fixed value lets several inputs share one
        compilation. ValueError when the voxels do not fit.

    Returns:
      :class:`CloudPlanes`.
    """
    seg = cloud_segment_config() if seg is None else seg
    cls = ClassifyConfig() if cls is None else cls
    check_cloud(cloud)
    validate(seg, cls)
    if not (np.isfinite(voxel) and voxel >= 0):
        raise ValueError(f"voxel: expected a finite number of metres >= 0, got {voxel}")
    n_valid = int(np.asarray(usable_points(cloud)).sum())
    work = cloud
    if voxel > 0:
        grid = _voxel_jit(cloud, V.VoxelConfig(voxel))
        n_vox = int(grid.num_voxels)
        cap = capacity if capacity is not None else V.round_capacity(n_vox)
        if n_vox > cap:
            raise ValueError(f"capacity: {n_vox} voxels do not fit in {cap}")
        work = V.shrink(grid.cloud, min(cap, grid.cloud.capacity))
    else:
        n_vox = n_valid
    ps, cl = _find_floor_jit(key, work, seg, cls, up=up)
    if voxel > 0:  # refine each plane on its full-resolution points
        planes = _refine_jit(ps.planes, ps.valid, cloud, seg.ransac, iterations=refine_iterations)
        ps = ps._replace(planes=planes)
        fi = jnp.maximum(cl.floor_index, 0)
        has = cl.floor_index >= 0
        cl = cl._replace(floor=Plane(jnp.where(has, planes.normal[fi], 0.0), jnp.where(has, planes.offset[fi], 0.0)))
    return CloudPlanes(n_valid, n_vox, FloorResult(ps, cl), np.asarray(cl.up, np.float64), int(cl.up_source),
                       int(cl.status))


# ------------------------------------------------------------------------------------------------- frames
class Walls(NamedTuple):
    """Wall planes of a frame (e.g. for the colour ROI): planes ``normal (m, 3)``, ``offset (m,)`` and
    ``valid (m,)``; m may be 0."""

    planes: Plane
    valid: Bool[Array, " m"]

    @classmethod
    def none(cls) -> "Walls":
        return cls(Plane(jnp.zeros((0, 3), jnp.float32), jnp.zeros((0,), jnp.float32)), jnp.zeros((0,), bool))

    @classmethod
    def from_coefficients(cls, abcd, valid=None) -> "Walls":
        abcd = jnp.asarray(abcd, jnp.float32).reshape(-1, 4)
        v = jnp.ones((abcd.shape[0],), bool) if valid is None else jnp.asarray(valid, bool)
        return cls(Plane.from_coefficients(abcd), v)


class FramePlanes(NamedTuple):
    """Result of :func:`detect_planes`: floor plane (camera frame); floor_ok ``()`` bool; walls :class:`Walls`
    (the vertical planes found); status ``()`` int32 bit flags of :data:`STATUS`."""

    floor: Plane
    floor_ok: Bool[Array, ""]
    walls: Walls
    status: Int[Array, ""]


FRAME_REFINE = RansacConfig(distance=0.03, noise_sigmas=3.0, range_aware=True)
"""Refinement of a frame's floor on every pixel (:func:`detect_planes`): 3 cm + 3 sigma of the depth noise."""


def detect_planes(key, frame: RGBDFrame, *, stride: int = 4, max_planes: int = 10, min_inliers: int = 150,
                  refine: bool = True) -> FramePlanes:
    """Floor and wall planes of an RGB-D frame: RANSAC + classification (:func:`find_floor`) on every
    ``stride``-th pixel's point (static), then the floor refined by 3 TLS rounds on every pixel within
    :data:`FRAME_REFINE`'s tolerance (:func:`floorjax.depth.ransac.refine_plane`; RANSAC on a subsampled cloud
    can sit a few centimetres off a small floor). Pure; wrap in ``jax.jit``."""
    xyz, valid = depth_to_points(frame.depth, frame.intrinsics)
    cloud = PointCloud(xyz[::stride, ::stride].reshape(-1, 3), valid[::stride, ::stride].reshape(-1))
    res = find_floor(key, cloud, SegmentConfig(max_planes=max_planes, min_inliers=min_inliers), ClassifyConfig())
    floor = res.classes.floor
    ok = res.classes.floor_index >= 0
    if refine:
        floor = refine_plane(floor, PointCloud(xyz.reshape(-1, 3), valid.reshape(-1)), FRAME_REFINE, iterations=3)
    walls = Walls(res.planes.planes, res.planes.valid & (res.classes.labels == WALL))
    ok = ok & floor.is_valid()
    status = (res.classes.status | jnp.where(ok, OK, NO_FLOOR)).astype(jnp.int32)
    return FramePlanes(floor, ok, walls, status)


# -------------------------------------------------------------------------------------------------- floor mask
def floor_mask(depth: Float[Array, "h w"], intr: Intrinsics, plane: Plane, *, distance=0.02,
               num_sigmas=3.0) -> Bool[Array, "h w"]:
    """Pixels of a depth image whose 3-D point lies on ``plane``: :func:`floorjax.depth.noise.on_plane` with base
    ``distance`` (metres) and ``num_sigmas`` (default 3) of the Kinect distance noise ``1.425e-3 z |n . p|``,
    so far floor is not lost to noise. Pixels without depth and an invalid plane give False.

    This is the depth-labelled floor of the paper's protocol; where a method trains on the same rule, an
    independent truth is preferable (see :mod:`floorjax.depth.noise`).

    Args:
      depth: ``(h, w)`` metres, NaN / <= 0 = no reading. intr: the camera. plane: camera-frame plane.
      distance: base tolerance (metres). num_sigmas: sigmas of the depth noise added (0 = a constant band).
    """
    xyz, valid = depth_to_points(depth, intr)
    return noise.on_plane(xyz, valid, plane, distance, num_sigmas)


def plane_angle_offset(a: Plane, b: Plane, point=None):
    """``(angle_deg, offset_m)`` between two planes, orientation ignored; offset = difference of their signed
    distances to ``point`` (default the camera origin) after orienting ``a`` like ``b``."""
    s = jnp.where(jnp.sum(a.normal * b.normal, axis=-1) < 0, -1.0, 1.0)
    ang = jnp.rad2deg(a.angle_to(b))
    p = jnp.zeros((3,), jnp.float32) if point is None else jnp.asarray(point, jnp.float32)
    off = jnp.abs(s * a.signed_distance(p) - b.signed_distance(p))
    return ang, off


def check_cloud(cloud, name: str = "cloud"):
    """Boundary check of a cloud argument (ValueError naming it)."""
    if not isinstance(cloud, PointCloud):
        raise ValueError(f"{name}: expected a PointCloud, got {type(cloud).__name__}")
    check_array(f"{name}.xyz", cloud.xyz, ndim=2, dtype_kind="f")
    return cloud


def describe(ps: PlaneSet, cl: Classification) -> list[dict]:
    """Host-side summary (paper 001's Table 1): ``[{"label", "coefficients" [a, b, c, d], "inliers"}]`` of the
    valid planes, largest first."""
    out = []
    coeffs = np.asarray(ps.planes.coefficients())
    for i in range(coeffs.shape[0]):
        if not bool(ps.valid[i]):
            continue
        out.append({
            "label": LABEL_NAMES[int(cl.labels[i])],
            "coefficients": [float(v) for v in coeffs[i]],
            "inliers": int(ps.num_inliers[i]),
        })
    return out
