"""Region of interest for colour labelling (seed 001, section 2.5), generalised to any floor plane.

The paper projects the wall-floor intersection lines into the image and keeps the region between them. Here the
same region is computed per pixel, which needs no line drawing and handles any number of walls: a pixel is in
the ROI when its viewing ray

1. hits the floor plane in front of the camera (the image below the floor's horizon, i.e. its vanishing line),
   no farther than ``max_range`` metres, and
2. hits it on the camera's side of every valid wall plane (with a tolerance ``wall_margin``): the floor
   strip between the wall-floor lines.

Without a usable floor plane the ROI falls back to the lower part of the image (rows ``v >= lower_fraction *
h``), as the paper's camera with its z axis parallel to the floor sees the floor there. ``status`` says which
case applied (bit flags of :data:`STATUS`: ``ROI_NO_WALLS`` floor plane but no wall, ``ROI_NO_FLOOR`` the
fallback; ``ROI_OK`` 0 a floor plane and at least one wall). Camera frame: x right, y down, z forward, metres.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from floorjax.core.camera import Intrinsics, pixel_grid, pixel_rays
from floorjax.core.geometry import Plane
from floorjax.core.status import OK as ROI_OK
from floorjax.core.status import StatusFlags

STATUS = StatusFlags("roi", NO_WALLS="no wall plane: the ROI is everything below the floor's horizon",
                     NO_FLOOR="no usable floor plane: the ROI fell back to the lower image")
ROI_NO_WALLS, ROI_NO_FLOOR = STATUS.NO_WALLS, STATUS.NO_FLOOR


class RoiConfig(eqx.Module):
    """max_range: metres along the floor from the camera; wall_margin: metres a floor point may lie beyond a
    wall plane (depth noise, wall skirting); lower_fraction: fallback ROI rows start at this fraction of h."""

    max_range: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=30.0)
    wall_margin: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.05)
    lower_fraction: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.5)


class Roi(NamedTuple):
    """mask ``(h, w)`` bool; status ``()`` int32 bit flags of :data:`STATUS` (``ROI_OK`` 0, ``ROI_NO_WALLS``,
    ``ROI_NO_FLOOR``; the fallback sets only ``ROI_NO_FLOOR``); num_walls ``()`` walls used."""

    mask: Bool[Array, "h w"]
    status: Int[Array, ""]
    num_walls: Int[Array, ""]


class RayHit(NamedTuple):
    """points ``(..., 3)`` where the rays meet the plane (0 where not hit); hit ``(...)`` bool: in front of the
    camera (ray parameter > 0) and the plane is valid; depth ``(...)`` z of the hit (0 where not hit)."""

    points: Float[Array, "*p 3"]
    hit: Bool[Array, "*p"]
    depth: Float[Array, "*p"]


def intersect_plane(rays: Float[Array, "*p 3"], plane: Plane) -> RayHit:
    """Intersect rays from the camera centre with ``n . p + d = 0``: ``p = t r``, ``t = -d / (n . r)`` (eqs. 6-8
    of seed 001 are the case n = (0, b, 0)). Rays parallel to the plane or hitting it behind the camera miss."""
    nr = rays @ plane.normal
    ok_den = jnp.abs(nr) > 1e-9
    t = -plane.offset / jnp.where(ok_den, nr, 1.0)
    hit = ok_den & (t > 0) & plane.is_valid()
    t = jnp.where(hit, t, 0.0)
    pts = rays * t[..., None]
    return RayHit(pts, hit, pts[..., 2])


def region_of_interest(intr: Intrinsics, floor: Plane, walls: Plane, walls_valid: Bool[Array, " m"],
                       cfg: RoiConfig, *, floor_ok: Bool[Array, ""] | None = None) -> Roi:
    """The labelling ROI of one frame.

    Args:
      intr: camera (static size h x w).
      floor: the floor plane (camera frame).
      walls: ``m`` wall planes (``normal (m, 3)``, ``offset (m,)``), any orientation; m may be 0.
      walls_valid: ``(m,)`` which walls exist.
      cfg: :class:`RoiConfig`.
      floor_ok: optional flag that the floor plane is trustworthy (default: ``floor.is_valid()``).

    Returns:
      :class:`Roi`.
    """
    h, w = intr.height, intr.width
    fok = floor.is_valid() if floor_ok is None else (jnp.asarray(floor_ok) & floor.is_valid())
    hit = intersect_plane(pixel_rays(pixel_grid(h, w), intr), floor)
    rng = jnp.linalg.norm(hit.points, axis=-1)
    below = hit.hit & (rng <= cfg.max_range)
    m = walls.offset.shape[0]
    if m:
        # orient each wall so the camera centre (origin) is on its positive side: signed distance at origin = d
        s = jnp.where(walls.offset < 0, -1.0, 1.0)
        n = walls.normal * s[:, None]
        d = walls.offset * s
        wv = walls_valid & walls.is_valid() & (jnp.abs(walls.offset) > 1e-6)
        sd = hit.points @ n.T + d  # (h, w, m)
        inside = jnp.all(jnp.where(wv, sd > -cfg.wall_margin, True), axis=-1)
        nwall = jnp.sum(wv).astype(jnp.int32)
    else:
        inside = jnp.ones((h, w), bool)
        nwall = jnp.int32(0)
    rows = jnp.arange(h, dtype=jnp.float32)[:, None]
    lower = jnp.broadcast_to(rows >= cfg.lower_fraction * h, (h, w))
    mask = jnp.where(fok, below & inside, lower)
    status = jnp.where(fok, jnp.where(nwall > 0, ROI_OK, ROI_NO_WALLS), ROI_NO_FLOOR).astype(jnp.int32)
    return Roi(mask, status, nwall)


def bounding_walls(walls: Plane, walls_valid: Bool[Array, " m"], floor_xyz: Float[Array, "n 3"],
                   floor_valid: Bool[Array, " n"], *, margin=0.05, max_beyond=0.02) -> Bool[Array, " m"]:
    """Keep the walls that bound the floor seen by depth: at most ``max_beyond`` of the floor points lie more
    than ``margin`` metres beyond the wall (on the side away from the camera).

    A vertical plane that the floor continues behind (the backs of people, a box side, a desk front seen at an
    angle) is not a wall-floor boundary and would cut the ROI short; a real wall or a far wall passes.
    """
    m = walls.offset.shape[0]
    if m == 0:
        return walls_valid
    s = jnp.where(walls.offset < 0, -1.0, 1.0)
    sd = floor_xyz @ (walls.normal * s[:, None]).T + walls.offset * s  # (n, m), camera side positive
    nf = jnp.maximum(jnp.sum(floor_valid), 1).astype(jnp.float32)
    beyond = jnp.sum((sd < -margin) & floor_valid[:, None], axis=0).astype(jnp.float32) / nf
    return walls_valid & (beyond <= max_beyond) & (jnp.sum(floor_valid) > 0)
