"""Calibrating from a recorded RGB-D sequence: depth frames -> floor points and structure points -> solves.

Two stages, both pure and jit/vmap-able (one example per call):

1. **Plane stage** (height, pitch, roll): every valid depth point of every frame (subsampled by a static
   ``stride``) is used, no floor labels: :func:`~floorjax.calibrate.solve.calibrate_plane_annealed` (one-sided
   "support" loss with a decreasing scale, then Cauchy at 1 cm). A symmetric wide loss alone lets a large wall
   pull a near-level camera's floor away.
2. **Map stage** (all six, cost ``"map"``): with the stage-1 floor, points within ``floor_band`` of it are floor
   points and points ``min_height..max_height`` above it are *structure* (walls, obstacle faces: vertical surfaces
   project onto their footprints in the map); a fixed-capacity random subset of the structure points of every
   frame, mapped through the extrinsics and the known robot poses, is scored against the map's distance field
   (:func:`~floorjax.calibrate.solve.calibrate_map`, plane cost stacked with the map cost).

Frames are ``(t, h, w)`` depth images in metres (NaN = no reading), camera frame x right, y down, z forward.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from floorjax.calibrate.costs import MapObservations, point_plane_distances
from floorjax.calibrate.params import CalibParams
from floorjax.calibrate.solve import (
    CalibResult,
    calibrate_map,
    calibrate_plane_annealed,
)
from floorjax.core.camera import Intrinsics, depth_to_points
from floorjax.localize.distance_field import DistanceField

COSTS = ("plane", "map")


def depth_points(depth: Float[Array, "t h w"], intr: Intrinsics, *, stride: int = 2,
                 max_depth: float = 4.0) -> tuple[Float[Array, "t n 3"], Bool[Array, "t n"]]:
    """Camera-frame points of every ``stride``-th pixel of each frame (static ``stride``), ``(t, n, 3)`` and
    validity ``(t, n)`` (no reading, or beyond ``max_depth`` m, is invalid; invalid rows are 0)."""
    xyz, valid = jax.vmap(lambda d: depth_to_points(d, intr, max_depth=max_depth))(depth)
    xyz = xyz[:, ::stride, ::stride]
    valid = valid[:, ::stride, ::stride]
    t = depth.shape[0]
    return xyz.reshape(t, -1, 3), valid.reshape(t, -1)


def _random_subset(key, mask: Bool[Array, " n"], capacity: int):
    """Indices ``(capacity,)`` of a uniform random subset of the True entries (Gumbel top-k) and their validity
    (False where fewer than ``capacity`` entries are True)."""
    g = jax.random.gumbel(key, mask.shape)
    score = jnp.where(mask, g, -jnp.inf)
    _, idx = jax.lax.top_k(score, capacity)
    return idx, mask[idx]


class SequenceCalibration(NamedTuple):
    """Result of :func:`calibrate_depth_sequence`: ``result`` (the final :class:`CalibResult`), ``plane``
    (the plane stage's), ``num_floor`` / ``num_structure`` (points used in the map stage; 0 for cost "plane")."""

    result: CalibResult
    plane: CalibResult
    num_floor: jax.Array
    num_structure: jax.Array


def calibrate_depth_sequence(key, depth: Float[Array, "t h w"], intr: Intrinsics, init: CalibParams,
                             poses: Float[Array, "t 3"] | None = None, field: DistanceField | None = None, *,
                             cost: str = "plane", stride: int = 2, scales=(0.3, 0.1, 0.03),
                             floor_band: float = 0.03, min_height: float = 0.08, max_height: float = 1.5,
                             structure_per_frame: int = 512, floor_capacity: int = 4096,
                             max_steps: int = 100) -> SequenceCalibration:
    """Calibrate the camera mount from depth frames (and, for ``cost="map"``, robot poses and a map).

    Args:
      key: PRNG key (the map stage's random point subsets).
      depth: ``(t, h, w)`` metres, NaN = no reading.
      intr: intrinsics of the frames.
      init: initial guess (yaw, x, y are only changed by the map stage).
      poses: ``(t, 3)`` robot poses in the map (``cost="map"``).
      field: the map's :class:`DistanceField` (``cost="map"``).
      cost: ``"plane"`` (height, pitch, roll) or ``"map"`` (all six); static, like the capacities and ``stride``.

    Returns:
      :class:`SequenceCalibration`.
    """
    if cost not in COSTS:
        raise ValueError(f"cost: expected one of {COSTS}, got {cost!r}")
    pts, valid = depth_points(depth, intr, stride=stride)
    flat, fvalid = pts.reshape(-1, 3), valid.reshape(-1)
    plane = calibrate_plane_annealed(init, flat, fvalid, scales=scales, max_steps=max_steps)
    zero = jnp.zeros((), jnp.int32)
    if cost == "plane":
        return SequenceCalibration(plane, plane, zero, zero)
    if poses is None or field is None:
        raise ValueError("poses and field: both are required for cost='map'")
    k_floor, k_struct = jax.random.split(key)
    p1 = plane.params
    height = point_plane_distances(p1, flat)
    is_floor = fvalid & (jnp.abs(height) < floor_band)
    fidx, fok = _random_subset(k_floor, is_floor, floor_capacity)
    hs = point_plane_distances(p1, pts)  # (t, n)
    is_struct = valid & (hs > min_height) & (hs < max_height)
    keys = jax.random.split(k_struct, depth.shape[0])
    sidx, sok = jax.vmap(lambda k, m: _random_subset(k, m, structure_per_frame))(keys, is_struct)
    spts = jnp.take_along_axis(pts, sidx[..., None], axis=1)
    obs = MapObservations(jnp.where(sok[..., None], spts, 0.0), sok, jnp.asarray(poses, pts.dtype))
    res = calibrate_map(p1, flat[fidx], fok, obs, field, max_steps=max_steps)
    return SequenceCalibration(res, plane, jnp.sum(fok).astype(jnp.int32), jnp.sum(sok).astype(jnp.int32))


def grid_initial_guess(points: Float[Array, "n 3"], valid: Bool[Array, " n"], *, heights=None, pitches_deg=None,
                       scale: float = 0.1) -> CalibParams:
    """A starting point when none is known: the (height, pitch) of a grid (roll 0) whose floor has the lowest
    mean Cauchy loss (``scale`` m) over the points, all candidates scored at once (``vmap``).

    Default grid: heights 0.2..1.6 m every 5 cm, pitches -10..60 degrees every 2.5 degrees.
    """
    from floorjax.calibrate.costs import robust_loss

    hs = jnp.arange(0.2, 1.6001, 0.05) if heights is None else jnp.asarray(heights)
    ps = jnp.arange(-10.0, 60.001, 2.5) if pitches_deg is None else jnp.asarray(pitches_deg)
    hh, pp = jnp.meshgrid(hs, ps, indexing="ij")
    cand = CalibParams.from_degrees(hh.reshape(-1).astype(points.dtype), pp.reshape(-1).astype(points.dtype), 0.0)
    n = jnp.maximum(jnp.sum(valid), 1)

    def score(p):
        return jnp.sum(jnp.where(valid, robust_loss(point_plane_distances(p, points), "cauchy", scale), 0.0)) / n

    costs = jax.vmap(score)(cand)
    i = jnp.argmin(costs)
    return jax.tree_util.tree_map(lambda a: a[i], cand)
