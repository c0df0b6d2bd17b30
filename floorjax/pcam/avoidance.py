"""Obstacle-avoidance commands from a PCAM filtered matrix (paper 000, section 4: the robot moves at 0.25 m/s when
no obstacle is seen and slows down when it detects one).

Input: a filtered matrix ``FM (R, C)`` (0 = floor, 1 = not floor, the paper's convention) over the bottom half of
the image, row ``R - 1`` nearest the robot. Everything is measured in cells; nothing here knows metres except the
speed.

* ``free_distance[j]``: floor cells in column ``j`` counted from the bottom row up to (not including) the first
  non-floor cell; ``R`` when the whole column is floor.
* steering: the column with the largest free distance (ties go to the column nearest the image centre), turned
  into a heading with the camera's horizontal field of view: ``steer_rad = -atan((x_j - 0.5) * 2 tan(fov / 2))``
  with ``x_j`` the column centre as a fraction of the width. Positive = turn left (counter-clockwise yaw, ROS
  convention), so a free column on the right gives a negative command.
* speed: ``max_speed * clip((d - stop) / (slow - stop), 0, 1)`` with ``d`` the smallest free distance, as a
  fraction of ``R``, over the columns of the corridor in front of the robot (``corridor`` columns either side of
  the centre); full speed when ``d >= slow``, stop when ``d <= stop``.

Pure functions of one FM; a stack ``(T, R, C)`` goes through ``jax.vmap(command)``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from floorjax.core._checks import check_array, check_range


def _leaf(v):
    return jnp.asarray(v, jnp.float32)


class AvoidanceConfig(eqx.Module):
    """Fields: ``max_speed`` (m/s, 0.25 as in the paper), ``slow_fraction`` / ``stop_fraction`` (free distance as a
    fraction of the grid rows where slowing starts / the robot stops), ``fov_rad`` (horizontal field of view,
    default the Kinect's 2 atan(320 / 525) = 62.7 degrees), ``corridor`` (static: columns either side of the centre
    that the robot's width covers)."""

    max_speed: Float[Array, ""] = eqx.field(converter=_leaf, default=0.25)
    slow_fraction: Float[Array, ""] = eqx.field(converter=_leaf, default=0.6)
    stop_fraction: Float[Array, ""] = eqx.field(converter=_leaf, default=0.15)
    fov_rad: Float[Array, ""] = eqx.field(converter=_leaf, default=float(2 * np.arctan(320.0 / 525.0)))
    corridor: int = eqx.field(static=True, default=0)


class Command(NamedTuple):
    """``free_distance (C,)`` int32 cells, ``target_column ()`` int32, ``steer_rad ()`` (positive = left),
    ``speed_mps ()``, ``blocked ()`` bool (the corridor has no free cell)."""

    free_distance: Int[Array, " C"]
    target_column: Int[Array, ""]
    steer_rad: Float[Array, ""]
    speed_mps: Float[Array, ""]
    blocked: Array


def free_distance(filtered: Int[Array, "R C"]) -> Int[Array, " C"]:
    """Floor cells from the bottom row of each column up to the first non-floor cell (``R`` if none)."""
    obstacle = jnp.asarray(filtered) != 0
    rows = obstacle.shape[0]
    from_bottom = obstacle[::-1]  # row 0 = nearest the robot
    first = jnp.argmax(from_bottom, axis=0)
    return jnp.where(jnp.any(from_bottom, axis=0), first, rows).astype(jnp.int32)


def column_angles(cols: int, cfg: AvoidanceConfig) -> Float[Array, " C"]:
    """Heading (rad, positive = left) of each column's centre for a pinhole camera with ``cfg.fov_rad``."""
    x = (jnp.arange(cols, dtype=jnp.float32) + 0.5) / cols - 0.5
    return 0.0 - jnp.arctan(2.0 * x * jnp.tan(cfg.fov_rad / 2.0))  # 0 - (+0) = +0, not -0


def command(filtered: Int[Array, "R C"], cfg: AvoidanceConfig) -> Command:
    """Steering and speed from one FM ``(R, C)`` (0 floor / 1 not floor). See the module docstring."""
    rows, cols = filtered.shape
    free = free_distance(filtered)
    centre = (cols - 1) / 2.0
    dist_to_centre = jnp.abs(jnp.arange(cols, dtype=jnp.float32) - centre)
    # lexicographic argmax: most free cells, then nearest the centre (then the left one, argmax's first index)
    score = free.astype(jnp.float32) * (cols + 1.0) - dist_to_centre
    target = jnp.argmax(score).astype(jnp.int32)
    steer = column_angles(cols, cfg)[target]
    lo = max(int(np.floor(centre)) - cfg.corridor, 0)
    hi = min(int(np.ceil(centre)) + cfg.corridor, cols - 1)
    d = jnp.min(free[lo : hi + 1]).astype(jnp.float32) / rows
    span = jnp.maximum(cfg.slow_fraction - cfg.stop_fraction, 1e-6)  # safe before dividing
    speed = cfg.max_speed * jnp.clip((d - cfg.stop_fraction) / span, 0.0, 1.0)
    return Command(free, target, steer, speed, d <= 0.0)


def validate(filtered, cfg: AvoidanceConfig):
    """Boundary checks: ``filtered`` a rank-2 integer/bool 0/1 matrix, sane config values."""
    check_array("filtered", filtered, ndim=2, dtype_kind="biu")
    if filtered.shape[0] == 0 or filtered.shape[1] == 0:
        raise ValueError(f"filtered: expected a non-empty matrix, got shape {tuple(filtered.shape)}")
    check_range("cfg.max_speed", cfg.max_speed, 0.0)
    check_range("cfg.stop_fraction", cfg.stop_fraction, 0.0, 1.0)
    check_range("cfg.slow_fraction", cfg.slow_fraction, 0.0, 1.0)
    check_range("cfg.fov_rad", cfg.fov_rad, 0.0, float(np.pi), lo_open=True, hi_open=True)
    return filtered
