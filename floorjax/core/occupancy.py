"""2-D occupancy maps (world frame, metres).

Grid convention: ``grid[iy, ix]`` with row 0 at the map origin (the bottom of a ROS map image; the map_server
loader flips the image), so cell ``(ix, iy)`` covers ``origin + [ix, ix+1) * resolution`` in x and the same in y.
Cell values: 1 = occupied, 0 = free, -1 = unknown (int8).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int8

from floorjax.core._checks import check_array

OCCUPIED, FREE, UNKNOWN = 1, 0, -1


class OccupancyMap(eqx.Module):
    """Occupancy grid.

    Fields:
      grid: ``(h, w)`` int8, 1 occupied / 0 free / -1 unknown, ``grid[iy, ix]``.
      resolution: metres per cell (array leaf).
      origin: ``(3,)`` world pose ``(x, y, theta)`` of the corner of cell (0, 0); theta must be 0 (as map_server).
    """

    grid: Int8[Array, "h w"]
    resolution: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32))
    origin: Float[Array, "3"] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32))

    def __check_init__(self):
        check_array("grid", self.grid, ndim=2)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.grid.shape)

    def world_to_cell(self, xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
        """Continuous cell coordinates ``(ix, iy)`` of world points; cell centres are at integer + 0.5."""
        return (xy - self.origin[:2]) / self.resolution

    def cell_to_world(self, ixy) -> Float[Array, "*n 2"]:
        """World coordinates of cell centres for integer cell indices ``(ix, iy)``."""
        return (jnp.asarray(ixy, jnp.float32) + 0.5) * self.resolution + self.origin[:2]

    def occupied_mask(self):
        return self.grid == OCCUPIED

    @classmethod
    def from_points(
        cls, xy: np.ndarray, resolution: float, *, margin: float = 1.0, free_xy: np.ndarray | None = None
    ) -> "OccupancyMap":
        """Host-side builder: occupied cells where points fall (e.g. laser endpoints), the rest unknown, and
        cells under ``free_xy`` (e.g. samples along beams) free. The map spans the points plus ``margin``."""
        xy = np.asarray(xy, np.float64)
        check_array("xy", xy, ndim=2)
        if xy.shape[1] != 2 or len(xy) == 0:
            raise ValueError(f"xy: expected a non-empty (n, 2) array, got {xy.shape}")
        lo = (xy.min(axis=0) - margin).astype(np.float32)
        hi = xy.max(axis=0) + margin
        w, h = np.ceil((hi - lo) / resolution).astype(int) + 1
        grid = np.full((h, w), UNKNOWN, np.int8)
        res = np.float32(resolution)

        def cells(p):  # float32, the same operations as world_to_cell, so host and jit agree on boundaries
            return np.floor((np.asarray(p, np.float32) - lo) / res).astype(int)

        if free_xy is not None:
            f = cells(free_xy)
            ok = (f[:, 0] >= 0) & (f[:, 0] < w) & (f[:, 1] >= 0) & (f[:, 1] < h)
            grid[f[ok, 1], f[ok, 0]] = FREE
        c = cells(xy)
        grid[c[:, 1], c[:, 0]] = OCCUPIED
        return cls(jnp.asarray(grid), resolution, np.array([lo[0], lo[1], 0.0]))
