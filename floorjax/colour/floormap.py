"""Top-down floor map from labelled pixels (seed 001, section 2.7, eqs. 6-8, generalised to any floor plane),
mapped **backwards**: every map cell looks up its label in the image.

A pixel labelled floor is assumed to lie on the floor plane, so its 3-D point is where its viewing ray meets the
plane (:func:`floorjax.colour.roi.intersect_plane`); with the paper's plane ``b y + d = 0`` this is exactly eqs. 6-8
(``Y = -d/b``, ``Z = fy Y / (v - cy)``, ``X = (u - cx) Z / fx``). The map inverts that mapping: each cell of the
grid is a patch of the floor plane, its ``samples x samples`` sub-cell points are carried into the camera frame
(:meth:`floorjax.core.mount.GroundFrame.ground_to_cam`), projected into the image and the labels are read there
(bilinear, or nearest pixel). Forward splatting (each pixel adds itself to the cell its ray hits) leaves rows of
empty cells beyond a few metres, where one image row spans several cells; sampling backwards fills every cell the
camera sees, at any range.

Support. A cell is sampled only where its floor point is

* in front of the camera and inside the image,
* at least ``horizon_margin_deg`` below the floor's horizon (the ray from the camera centre to the point dips
  below the plane's horizontal by ``asin(h / range) >= margin``, ``h`` the camera height). Pixels just below the
  horizon span metres of floor each (a pixel row at range ``R`` covers about ``R^2 / (f h)`` metres), and the wall
  and furniture pixels that colour labels confuse with floor sit there: without the margin one such pixel claims
  floor tens of metres out.

``seen`` is the fraction of a cell's samples that read a pixel of the considered region (e.g. the ROI), ``floor``
the fraction that read a floor-labelled pixel of it; ``pixels`` the image area (pixels^2) of the cell's footprint
(``resolution^2 fx fy h / Z^3``, ``Z`` the cell centre's depth: the Jacobian of the plane-to-image homography), so a
user sees where one pixel spans many cells. The reach :attr:`FloorMap.max_floor_range` is the farthest cell
centre with support (``seen >= min_support``) that the map calls free -- not the farthest labelled pixel.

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
from jax.scipy.ndimage import map_coordinates
from jaxtyping import Array, Bool, Float

from floorjax.colour.roi import intersect_plane
from floorjax.core.camera import Intrinsics, pixel_grid, pixel_rays
from floorjax.core.geometry import Plane
from floorjax.core.mount import ground_frame
from floorjax.core.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
INTERPOLATIONS = ("bilinear", "nearest")


class FloorMapConfig(eqx.Module):
    """Grid of ``rows`` (along ``y``, left) x ``cols`` (along ``x``, forward) cells (static), ``resolution``
    m/cell, corner ``(x_min, y_min)`` metres in the ground frame (default: 0-20 m forward, +-7.5 m sideways).

    ``samples`` (static): sub-cell sample points per cell side (``samples^2`` per cell, on a regular grid);
    ``interpolation`` (static): ``"bilinear"`` or ``"nearest"`` label lookup; ``horizon_margin_deg``: cells whose
    floor point is seen less than this far below the horizon are not sampled (module docstring);
    ``min_support``: the fraction of a cell's samples in the region for the cell to count towards the reach;
    ``min_fraction``: the floor fraction (of ``seen``) for a cell to be free in the reach (and the default of
    :meth:`FloorMap.occupancy`)."""

    rows: int = eqx.field(static=True, default=300)
    cols: int = eqx.field(static=True, default=400)
    resolution: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    x_min: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    y_min: Float[Array, ""] = eqx.field(converter=_f32, default=-7.5)
    samples: int = eqx.field(static=True, default=2)
    interpolation: str = eqx.field(static=True, default="bilinear")
    horizon_margin_deg: Float[Array, ""] = eqx.field(converter=_f32, default=3.0)
    min_support: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)
    min_fraction: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)

    def __check_init__(self):
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"rows, cols: expected >= 1, got {self.rows}, {self.cols}")
        if self.samples < 1:
            raise ValueError(f"samples: expected >= 1, got {self.samples}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation: expected one of {INTERPOLATIONS}, got {self.interpolation!r}")


class FloorMap(NamedTuple):
    """floor ``(rows, cols)`` float32 in [0, 1]: fraction of the cell's samples that read a floor-labelled pixel
    of the region (``[iy, ix]``, ground frame); seen ``(rows, cols)`` in [0, 1]: fraction that read a pixel of the
    region (0: the camera does not see the cell, or only within the horizon margin); resolution ``()``; corner
    ``(2,)`` (x_min, y_min) metres; max_floor_range ``()`` metres: the farthest free cell centre with support (0 if
    none); pixels ``(rows, cols)``: image area of the cell's footprint in pixels^2 (0 where not sampled)."""

    floor: Float[Array, "r c"]
    seen: Float[Array, "r c"]
    resolution: Float[Array, ""]
    corner: Float[Array, "2"]
    max_floor_range: Float[Array, ""]
    pixels: Float[Array, "r c"]

    def occupancy(self, min_fraction: float = 0.5) -> OccupancyMap:
        """Host side: free where at least ``min_fraction`` of the seen samples are floor, occupied where seen but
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
    foot, to compare with the map's reach. 0 for an empty mask."""
    xy, hit, _ = pixels_to_plane(intr, floor)
    return jnp.max(jnp.where(mask & hit, jnp.linalg.norm(xy, axis=-1), 0.0))


def cell_centres(cfg: FloorMapConfig) -> Float[Array, "r c 2"]:
    """Ground-frame ``(x, y)`` metres of every cell centre, ``[iy, ix]``."""
    x = cfg.x_min + (jnp.arange(cfg.cols, dtype=jnp.float32) + 0.5) * cfg.resolution
    y = cfg.y_min + (jnp.arange(cfg.rows, dtype=jnp.float32) + 0.5) * cfg.resolution
    return jnp.stack(jnp.broadcast_arrays(x[None, :], y[:, None]), axis=-1)


def project_cells(intr: Intrinsics, floor: Plane, cfg: FloorMapConfig):
    """Image positions of every cell's sub-cell sample points.

    Returns ``(uv, valid, pixels)``: uv ``(rows, cols, samples^2, 2)`` pixel coordinates (u right, v down, pixel
    centres at integers); valid ``(rows, cols, samples^2)``: in front of the camera, inside the image (within half
    a pixel of a pixel centre) and at least ``cfg.horizon_margin_deg`` below the horizon, on a valid plane;
    pixels ``(rows, cols)``: the cell's footprint in pixels^2 at its centre (0 where the centre is not valid)."""
    gf = ground_frame(floor)
    s = cfg.samples
    off = (jnp.arange(s, dtype=jnp.float32) + 0.5) / s  # sub-cell offsets in cell units
    x = cfg.x_min + (jnp.arange(cfg.cols, dtype=jnp.float32)[:, None] + off[None, :]) * cfg.resolution  # (c, s)
    y = cfg.y_min + (jnp.arange(cfg.rows, dtype=jnp.float32)[:, None] + off[None, :]) * cfg.resolution  # (r, s)
    xs = jnp.broadcast_to(x[None, :, None, :], (cfg.rows, cfg.cols, s, s)).reshape(cfg.rows, cfg.cols, s * s)
    ys = jnp.broadcast_to(y[:, None, :, None], (cfg.rows, cfg.cols, s, s)).reshape(cfg.rows, cfg.cols, s * s)
    pts = jnp.stack([xs, ys, jnp.zeros_like(xs)], axis=-1)
    pc = gf.ground_to_cam(pts)
    h = gf.height
    z = pc[..., 2]
    front = z > 1e-6
    zs = jnp.where(front, z, 1.0)
    u = intr.fx * pc[..., 0] / zs + intr.cx
    v = intr.fy * pc[..., 1] / zs + intr.cy
    inside = (u >= -0.5) & (u < intr.width - 0.5) & (v >= -0.5) & (v < intr.height - 0.5)
    rng = jnp.linalg.norm(pc, axis=-1)
    below = h >= jnp.sin(jnp.deg2rad(cfg.horizon_margin_deg)) * rng
    ok = gf.ok & floor.is_valid() & (h > 0)
    valid = front & inside & below & ok
    centre = gf.ground_to_cam(jnp.concatenate([cell_centres(cfg), jnp.zeros((cfg.rows, cfg.cols, 1))], -1))
    zc = centre[..., 2]
    zc_s = jnp.where(zc > 1e-6, zc, 1.0)
    pixels = cfg.resolution ** 2 * intr.fx * intr.fy * h / zc_s ** 3
    pixels = jnp.where(jnp.any(valid, axis=-1) & (zc > 1e-6), pixels, 0.0)
    return jnp.stack([u, v], axis=-1), valid, pixels


def _sample(img: Float[Array, "h w"], uv, order: int):
    h, w = img.shape
    u = jnp.clip(uv[..., 0], 0.0, w - 1.0)
    v = jnp.clip(uv[..., 1], 0.0, h - 1.0)
    if order == 0:
        u, v = jnp.floor(u + 0.5), jnp.floor(v + 0.5)
    return map_coordinates(img, [v, u], order=1, mode="nearest")


def floor_map(labels: Bool[Array, "h w"], region: Bool[Array, "h w"], intr: Intrinsics, floor: Plane,
              cfg: FloorMapConfig) -> FloorMap:
    """Top-down floor map by sampling the image from every map cell (module docstring).

    Args:
      labels: ``(h, w)`` floor labels; region: ``(h, w)`` pixels considered (e.g. the ROI); labels outside it
        are ignored (a cell whose samples fall outside the region is unknown).
      intr: camera; floor: the floor plane (camera frame); cfg: :class:`FloorMapConfig` (sizes static).

    Returns:
      :class:`FloorMap` (never NaN; an invalid plane gives an all-unknown map with reach 0).
    """
    if labels.shape != (intr.height, intr.width):
        raise ValueError(f"labels: expected shape {(intr.height, intr.width)}, got {labels.shape}")
    if region.shape != labels.shape:
        raise ValueError(f"region: expected shape {labels.shape}, got {region.shape}")
    uv, valid, pixels = project_cells(intr, floor, cfg)
    order = 1 if cfg.interpolation == "bilinear" else 0
    reg = region.astype(jnp.float32)
    fl = (labels & region).astype(jnp.float32)
    seen = jnp.mean(jnp.where(valid, _sample(reg, uv, order), 0.0), axis=-1)
    flo = jnp.mean(jnp.where(valid, _sample(fl, uv, order), 0.0), axis=-1)
    free = (seen >= cfg.min_support) & (flo >= cfg.min_fraction * seen)
    rng = jnp.linalg.norm(cell_centres(cfg), axis=-1)
    max_rng = jnp.max(jnp.where(free, rng, 0.0))
    return FloorMap(flo, seen, cfg.resolution, jnp.stack([cfg.x_min, cfg.y_min]), max_rng, pixels)
