"""The observation the ground-edge particle filter consumes: a fixed-capacity set of 2-D edge points.

Frame: the **robot (ground) frame**, metres: x forward, y to the left, origin at the point the robot's pose
refers to (for a CARMEN log, the laser). Any front end fills it: the RGB-D ground-edge extractor (floor boundary
minus field-of-view edges, projected on the calibrated ground plane) or the laser-endpoint proxy in
:mod:`floorjax.localize.carmen`. Capacity ``e`` is static (changing it recompiles); invalid rows are zero, never NaN.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array


class EdgePoints(eqx.Module):
    """Ground-edge points in the robot frame with a validity mask.

    Fields:
      xy: ``(*t, e, 2)`` float32 metres, robot frame (x forward, y left); rows with ``valid == False`` are 0.
      valid: ``(*t, e)`` bool.

    Leading axes ``*t`` stack a sequence (one observation per scan) for :func:`floorjax.particle_filter.run`.
    """

    xy: Float[Array, "*t e 2"]
    valid: Bool[Array, "*t e"]

    @property
    def capacity(self) -> int:
        return int(self.valid.shape[-1])

    @property
    def num_valid(self) -> Int[Array, "*t"]:
        return jnp.sum(self.valid, axis=-1)

    @classmethod
    def create(cls, xy, valid=None) -> "EdgePoints":
        """Boundary constructor: checks shapes, sets non-finite rows invalid and zeroes invalid rows.

        Args:
          xy: ``(*t, e, 2)`` points (metres, robot frame).
          valid: ``(*t, e)`` bool mask; default: every finite row.
        """
        xy = jnp.asarray(xy, jnp.float32)
        check_array("xy", xy, dtype_kind="f")
        if xy.ndim < 2 or xy.shape[-1] != 2:
            raise ValueError(f"xy: expected shape (*t, e, 2), got {tuple(xy.shape)}")
        finite = jnp.all(jnp.isfinite(xy), axis=-1)
        if valid is None:
            valid = finite
        else:
            valid = jnp.asarray(valid)
            check_array("valid", valid, shape=xy.shape[:-1], dtype_kind="b")
            valid = valid & finite
        return cls(jnp.where(valid[..., None], xy, 0.0), valid)

    @classmethod
    def from_numpy(cls, points: np.ndarray, capacity: int) -> "EdgePoints":
        """One observation from a variable-length ``(n, 2)`` array: the first ``capacity`` finite rows, padded.

        More than ``capacity`` points are subsampled evenly (deterministic) rather than truncated."""
        pts = np.asarray(points, np.float32).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if capacity < 1:
            raise ValueError(f"capacity: expected >= 1, got {capacity}")
        if len(pts) > capacity:
            pts = pts[np.round(np.linspace(0, len(pts) - 1, capacity)).astype(int)]
        xy = np.zeros((capacity, 2), np.float32)
        valid = np.zeros(capacity, bool)
        xy[: len(pts)] = pts
        valid[: len(pts)] = True
        return cls(jnp.asarray(xy), jnp.asarray(valid))

    @classmethod
    def empty(cls, capacity: int, batch_axes: tuple[int, ...] = ()) -> "EdgePoints":
        return cls(jnp.zeros((*batch_axes, capacity, 2), jnp.float32), jnp.zeros((*batch_axes, capacity), bool))
