"""Differentiable calibration costs: residual vectors (for least squares) and their scalar costs.

(a) **Plane fit**: signed distances (m) of floor points (or chessboard corners) in the camera frame to the floor
plane implied by the extrinsics, ``r_i = n(pitch, roll) . p_i + height`` (see :mod:`floorjax.calibrate.params`).
Observes height, pitch and roll only.

(b) **Map alignment**: for a sequence of ``t`` frames with known robot poses, camera-frame points that lie on
mapped structure (ground edges, the feet and faces of walls and obstacles) are mapped through the extrinsics and
the pose into the world, ``p_w = T_world_robot(pose) T_robot_cam(extr) p_cam``, and their ``(x, y)`` is looked up
in the map's distance field (bilinear, :func:`floorjax.localize.distance_field.lookup`, eq. 2 of paper 002): the residual
is that distance (m), summed over frames. Observes yaw and the x/y offset (and, weakly, the others).

Robust losses act through the residuals so that least squares minimises ``sum rho(r_i)``: the robust residual is
``r_i * sqrt(2 rho(r_i) / r_i^2)`` (Huber: ``rho = r^2/2`` for ``|r| <= c``, ``c (|r| - c/2)`` beyond; Cauchy:
``rho = c^2/2 log(1 + (r/c)^2)``), with the ratio's removable singularity at ``r = 0`` replaced by its limit 1
before dividing (safe value, then ``where``), so values and gradients are finite everywhere, including at
``r = 0``, for empty masks and for points off the map. Residuals of invalid points are 0, and every residual is
divided by ``sqrt(max(num_valid, 1))`` so the scalar cost ``0.5 |r|^2`` is the *mean* robust loss (m^2).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from floorjax.calibrate.params import CalibParams, camera_to_robot, floor_plane
from floorjax.core.occupancy import FREE, OCCUPIED, OccupancyMap
from floorjax.core.pose import Pose2
from floorjax.localize.distance_field import DistanceField, lookup

LOSSES = ("linear", "huber", "cauchy", "support")
SUPPORT_BELOW_WEIGHT = 3.0  #: "support" loss: weight of a point below the floor relative to one above it
SUPPORT_BELOW_SCALE = 0.02  #: "support" loss: Huber scale (m) below the floor


def robust_residual(r: Float[Array, "*n"], loss: str, scale) -> Float[Array, "*n"]:
    """``r * sqrt(2 rho(r) / r^2)``: a residual whose square is ``2 rho(r)`` (``loss`` static, ``scale`` m).

    ``"support"`` is one-sided, for fitting a floor to *unlabelled* points: above the plane (``r >= 0``:
    obstacles, walls) Cauchy at ``scale``; below it (``r < 0``: physically impossible for a floor, only noise)
    ``SUPPORT_BELOW_WEIGHT`` times a Huber residual at ``SUPPORT_BELOW_SCALE``, so a plane through a wall, with
    the floor beneath it, costs much more than the floor itself."""
    if loss == "linear":
        return r
    if loss == "support":
        up = robust_residual(r, "cauchy", scale)
        down = SUPPORT_BELOW_WEIGHT * robust_residual(r, "huber", SUPPORT_BELOW_SCALE)
        return jnp.where(r >= 0, up, down)
    c = jnp.asarray(scale, r.dtype)
    if loss == "huber":
        a = jnp.abs(r)
        big = a > c
        a_safe = jnp.where(big, a, 1.0)  # never divide by a small |r|
        ratio = jnp.where(big, (2.0 * c * a_safe - c * c) / (a_safe * a_safe), 1.0)
        return r * jnp.sqrt(ratio)
    if loss == "cauchy":
        u2 = (r / c) ** 2
        small = u2 < 1e-6
        u2_safe = jnp.where(small, 1.0, u2)
        ratio = jnp.where(small, 1.0 - 0.5 * u2, jnp.log1p(u2_safe) / u2_safe)
        return r * jnp.sqrt(ratio)
    raise ValueError(f"loss: expected one of {LOSSES}, got {loss!r}")


def robust_loss(r: Float[Array, "*n"], loss: str, scale) -> Float[Array, "*n"]:
    """``rho(r)`` itself (m^2): ``0.5 * robust_residual(r)^2``."""
    return 0.5 * robust_residual(r, loss, scale) ** 2


def _normalise(r, valid):
    n = jnp.maximum(jnp.sum(valid), 1).astype(r.dtype)
    return jnp.where(valid, r, 0.0) / jnp.sqrt(n)


def point_plane_distances(params: CalibParams, points: Float[Array, "*n 3"]) -> Float[Array, "*n"]:
    """Signed distance (m) of camera-frame points to the floor implied by ``params`` (> 0 above the floor)."""
    plane = floor_plane(params)
    return points @ plane.normal + plane.offset


def plane_residuals(params: CalibParams, points: Float[Array, "n 3"], valid: Bool[Array, " n"], *,
                    loss: str = "linear", scale=0.02) -> Float[Array, " n"]:
    """Cost (a) as a residual vector ``(n,)``: robust point-to-floor distances, 0 for invalid points.

    Args:
      params: the extrinsics (only height, pitch, roll matter).
      points: ``(n, 3)`` camera-frame points (m) believed to lie on the floor (depth pixels, chessboard corners);
        invalid rows may hold anything finite.
      valid: ``(n,)`` bool.
      loss: ``"linear" | "huber" | "cauchy"`` (static); scale: the robust loss's ``c`` (m, leaf).
    """
    d = point_plane_distances(params, jnp.where(valid[..., None], points, 0.0))
    return _normalise(robust_residual(d, loss, scale), valid)


class MapObservations(NamedTuple):
    """A sequence for the map-alignment cost.

    Fields:
      points: ``(t, n, 3)`` camera-frame points (m) on mapped structure (walls, obstacle faces, ground edges);
        invalid rows 0.
      valid: ``(t, n)`` bool.
      poses: ``(t, 3)`` robot poses ``(x, y, theta)`` in the map (m, rad).
    """

    points: Float[Array, "t n 3"]
    valid: Bool[Array, "t n"]
    poses: Float[Array, "t 3"]


def points_to_world(params: CalibParams, pose_xyt: Float[Array, "3"], points: Float[Array, "n 3"]) -> Float[Array, "n 3"]:
    """Camera-frame points of one frame -> world ``(n, 3)`` through the extrinsics and the robot pose."""
    t_rc = camera_to_robot(params)
    p_r = points.astype(t_rc.dtype) @ t_rc[:3, :3].T + t_rc[:3, 3]  # robot frame
    xy = Pose2(pose_xyt.astype(t_rc.dtype)).apply_many(p_r[:, :2])  # the particle filter's planar transform
    return jnp.concatenate([xy, p_r[:, 2:]], axis=-1)


def signed_distance_field(omap: OccupancyMap, *, max_distance: float = 1.0) -> DistanceField:
    """Host side: a *signed* distance to the occupied cells' boundary (m), for the map-alignment cost.

    Built from two :meth:`~floorjax.localize.distance_field.DistanceField.from_map` transforms (the map, and its
    complement):
    a free cell centre holds ``D_occ - res/2`` (>= 0), an occupied one ``-(D_free - res/2)`` (<= 0), so the
    bilinear lookup is 0 on the boundary between free and occupied cells and the residual pulls a point onto the
    surface from either side (an unsigned field is flat inside obstacles and puts its zeros on occupied cell
    *centres*, half a cell behind the surface: a bias of up to ``res/2`` towards the walls). Values are clipped
    to ``[-max_distance, max_distance]``; points off the map get ``max_distance``. A map without occupied (or
    without free) cells gives a constant field.
    """
    grid = np.asarray(omap.grid)
    occ = grid == OCCUPIED
    res = float(omap.resolution)
    out = DistanceField.from_map(omap, max_distance=max_distance + res)
    inv = OccupancyMap(np.where(occ, FREE, OCCUPIED).astype(np.int8), omap.resolution, omap.origin)
    inside = DistanceField.from_map(inv, max_distance=max_distance + res)
    d_out = np.asarray(out.distance) - 0.5 * res
    d_in = np.asarray(inside.distance) - 0.5 * res
    sdf = np.where(occ, -d_in, d_out) if occ.any() and (~occ).any() else np.full(grid.shape, max_distance)
    sdf = np.clip(sdf, -max_distance, max_distance).astype(np.float32)
    return DistanceField(jnp.asarray(sdf), out.resolution, out.origin, jnp.asarray(max_distance, jnp.float32),
                         out.has_occupied)


def map_residuals(params: CalibParams, obs: MapObservations, field: DistanceField, *, loss: str = "cauchy",
                  scale=0.1) -> Float[Array, " tn"]:
    """Cost (b) as a residual vector ``(t * n,)``: robust distance-field values (m) of the mapped points.

    ``field`` is a :class:`DistanceField`: preferably :func:`signed_distance_field` (zero on the obstacle
    surfaces); the unsigned
    :meth:`~floorjax.localize.distance_field.DistanceField.from_map` also works (zeros on occupied cell
    centres). Points off the map cost ``field.max_distance`` (constant, zero gradient); invalid points 0.
    ``loss`` is static.
    """
    world = jax.vmap(points_to_world, in_axes=(None, 0, 0))(params, obs.poses, obs.points)  # (t, n, 3)
    d = lookup(field, world[..., :2]).astype(world.dtype)
    r = robust_residual(d, loss, scale)
    return _normalise(r, obs.valid).reshape(-1)


def joint_residuals(params: CalibParams, floor_points, floor_valid, obs: MapObservations, field: DistanceField, *,
                    plane_loss: str = "huber", plane_scale=0.02, map_loss: str = "cauchy", map_scale=0.1,
                    map_weight=1.0) -> Float[Array, " m"]:
    """Both costs stacked, ``concat(plane_residuals, sqrt(map_weight) * map_residuals)``: all six parameters."""
    a = plane_residuals(params, floor_points, floor_valid, loss=plane_loss, scale=plane_scale)
    b = map_residuals(params, obs, field, loss=map_loss, scale=map_scale)
    return jnp.concatenate([a, jnp.sqrt(jnp.asarray(map_weight, b.dtype)) * b])


def half_sq(r) -> Float[Array, ""]:
    """The scalar cost of a residual vector, ``0.5 sum r^2``."""
    return 0.5 * jnp.sum(r * r)
