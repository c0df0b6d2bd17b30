"""Top-down floor map from labelled pixels (seed 001, section 2.7, eqs. 6-8, generalised to any floor plane).

A pixel labelled floor is assumed to lie on the floor plane, so its 3-D point is where its viewing ray meets the
plane (:func:`floorjax.colour.roi.intersect_plane`); with the paper's plane ``b y + d = 0`` this is exactly eqs. 6-8
(``Y = -d/b``, ``Z = fy Y / (v - cy)``, ``X = (u - cx) Z / fx``). Colour labels reach beyond the depth sensor's
range, so the map does too.

Map frame: the ground frame of the floor plane (:class:`floorjax.core.mount.GroundFrame`, the one top-down frame
of floorjax, the frame the localizer reads): metres, origin at the camera's foot (the camera centre projected onto
the plane), ``x`` forward = the camera's z axis projected onto the plane, ``y`` left. For the paper's level camera,
map (x, y) = camera (Z, -X). Grid cell ``[iy, ix]`` covers ``x_min + [ix, ix + 1) * resolution`` (forward) by
``y_min + [iy, iy + 1) * resolution`` (left), the convention of :class:`floorjax.core.occupancy.OccupancyMap`, so
:meth:`FloorMap.occupancy` is an occupancy map in the ground frame.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from floorjax.colour.roi import intersect_plane
from floorjax.core.camera import Intrinsics, pixel_grid, pixel_rays
from floorjax.core.geometry import Plane
from floorjax.core.mount import ground_frame
from floorjax.core.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap


class FloorMapConfig(eqx.Module):
    """Grid of ``rows`` (along ``y``, left) x ``cols`` (along ``x``, forward) cells (static), ``resolution``
    m/cell, corner ``(x_min, y_min)`` metres in the ground frame (default: 0-20 m forward, +-7.5 m sideways)."""

    rows: int = eqx.field(static=True, default=300)
    cols: int = eqx.field(static=True, default=400)
    resolution: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.05)
    x_min: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.0)
    y_min: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=-7.5)


class FloorMap(NamedTuple):
    """floor ``(rows, cols)`` float32: floor-labelled pixels per cell (``[iy, ix]``, ground frame); seen
    ``(rows, cols)``: pixels of the considered region (e.g. the ROI) whose rays hit the cell; resolution ``()``;
    corner ``(2,)`` (x_min, y_min) metres; max_floor_range ``()`` metres: the farthest floor point mapped (0 if
    none)."""

    floor: Float[Array, "r c"]
    seen: Float[Array, "r c"]
    resolution: Float[Array, ""]
    corner: Float[Array, "2"]
    max_floor_range: Float[Array, ""]

    def occupancy(self, min_fraction: float = 0.5) -> OccupancyMap:
        """Host side: free where at least ``min_fraction`` of the seen pixels are floor, occupied where seen but
        not floor, unknown where nothing was seen; an :class:`OccupancyMap` whose world frame is the ground frame
        (x forward, y left, origin at the camera's foot; :mod:`floorjax.core.mount`)."""
        floor = np.asarray(self.floor)
        seen = np.asarray(self.seen)
        grid = np.full(floor.shape, UNKNOWN, np.int8)
        grid[seen > 0] = OCCUPIED
        grid[(seen > 0) & (floor >= min_fraction * seen)] = FREE
        corner = np.asarray(self.corner)
        return OccupancyMap(jnp.asarray(grid), float(self.resolution), np.array([corner[0], corner[1], 0.0]))


def pixels_to_plane(intr: Intrinsics, floor: Plane) -> tuple[Float[Array, "h w 2"], Bool[Array, "h w"], Float[Array, "h w 3"]]:
    """Ground-frame ``(x forward, y left)`` metres of every pixel's ray hit with the floor
    (:func:`floorjax.core.mount.ground_frame` of ``floor``), the hit mask, and the camera-frame 3-D points (zero
    where missed)."""
    hit = intersect_plane(pixel_rays(pixel_grid(intr.height, intr.width), intr), floor)
    xy = ground_frame(floor).cam_to_ground(hit.points)[..., :2]
    return jnp.where(hit.hit[..., None], xy, 0.0), hit.hit, hit.points


def floor_reach(intr: Intrinsics, floor: Plane, mask: Bool[Array, "h w"]) -> Float[Array, ""]:
    """Farthest pixel of ``mask`` (e.g. the depth-labelled floor), in metres on the floor plane from the camera's
    foot -- the same range the map reports, so the two can be compared. 0 for an empty mask."""
    xy, hit, _ = pixels_to_plane(intr, floor)
    return jnp.max(jnp.where(mask & hit, jnp.linalg.norm(xy, axis=-1), 0.0))


def floor_map(labels: Bool[Array, "h w"], region: Bool[Array, "h w"], intr: Intrinsics, floor: Plane,
              cfg: FloorMapConfig) -> FloorMap:
    """Accumulate floor-labelled pixels (and the region's pixels as "seen") into a top-down grid.

    Args:
      labels: ``(h, w)`` floor labels; region: ``(h, w)`` pixels considered (e.g. the ROI); labels outside it
        are ignored.
      intr: camera; floor: the floor plane; cfg: :class:`FloorMapConfig` (rows/cols static).
    """
    xy, hit, pts = pixels_to_plane(intr, floor)
    ix = jnp.floor((xy[..., 0] - cfg.x_min) / cfg.resolution).astype(jnp.int32)
    iy = jnp.floor((xy[..., 1] - cfg.y_min) / cfg.resolution).astype(jnp.int32)
    inside = hit & (ix >= 0) & (ix < cfg.cols) & (iy >= 0) & (iy < cfg.rows)
    flat = jnp.where(inside, iy * cfg.cols + ix, 0).reshape(-1)
    seen_w = (inside & region).reshape(-1).astype(jnp.float32)
    floor_w = (inside & region & labels).reshape(-1).astype(jnp.float32)
    n = cfg.rows * cfg.cols
    seen = jnp.zeros((n,), jnp.float32).at[flat].add(seen_w).reshape(cfg.rows, cfg.cols)
    fl = jnp.zeros((n,), jnp.float32).at[flat].add(floor_w).reshape(cfg.rows, cfg.cols)
    rng = jnp.linalg.norm(xy, axis=-1)
    max_rng = jnp.max(jnp.where(hit & region & labels, rng, 0.0))
    return FloorMap(fl, seen, cfg.resolution, jnp.stack([cfg.x_min, cfg.y_min]), max_rng)
