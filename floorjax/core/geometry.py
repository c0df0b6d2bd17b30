"""Fixed-capacity point clouds and planes.

Variable-size data is a fixed capacity plus a validity mask: invalid rows of ``xyz`` are zero, never NaN, so no
NaN enters a traced graph. Capacities are static (set by loaders and the voxel filter).

Planes follow ``a x + b y + c z + d = 0`` with a unit normal ``(a, b, c)``; ``d`` (metres) is the offset, so
the signed distance of a point p is ``n . p + d``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from floorjax.core._checks import check_array


class PointCloud(eqx.Module):
    """A fixed-capacity cloud.

    Fields:
      xyz: ``(n, 3)`` float32 metres (camera frame unless said otherwise); invalid rows are 0.
      valid: ``(n,)`` bool.
      rgb: optional ``(n, 3)`` float32 colours in [0, 1] (RGB order), or None.
    """

    xyz: Float[Array, "n 3"]
    valid: Bool[Array, " n"]
    rgb: Float[Array, "n 3"] | None = None

    def __check_init__(self):
        check_array("xyz", self.xyz, dtype_kind="f")
        if self.xyz.shape[-1] != 3 or self.valid.shape != self.xyz.shape[:-1]:
            raise ValueError(f"xyz/valid: expected (n, 3) and (n,), got {self.xyz.shape} and {self.valid.shape}")
        if self.rgb is not None and self.rgb.shape != self.xyz.shape:
            raise ValueError(f"rgb: expected shape {self.xyz.shape}, got {self.rgb.shape}")

    @property
    def capacity(self) -> int:
        return self.xyz.shape[-2]

    def num_valid(self):
        return jnp.sum(self.valid, axis=-1)

    @classmethod
    def from_numpy(cls, xyz: np.ndarray, rgb: np.ndarray | None = None, capacity: int | None = None) -> "PointCloud":
        """Boundary constructor: rows with a non-finite coordinate become invalid (and zero).

        ``capacity`` pads (with invalid rows) or must be >= the number of rows.
        """
        check_array("xyz", xyz, ndim=2, dtype_kind="fiu")
        if xyz.shape[1] != 3:
            raise ValueError(f"xyz: expected shape (n, 3), got {xyz.shape}")
        xyz = np.asarray(xyz, np.float32)
        n = xyz.shape[0]
        cap = n if capacity is None else int(capacity)
        if cap < n:
            raise ValueError(f"capacity: expected >= {n} (the number of points), got {cap}")
        valid = np.isfinite(xyz).all(axis=1)
        out_xyz = np.zeros((cap, 3), np.float32)
        out_xyz[:n][valid] = xyz[valid]
        out_valid = np.zeros(cap, bool)
        out_valid[:n] = valid
        out_rgb = None
        if rgb is not None:
            rgb = np.asarray(rgb)
            if rgb.shape != xyz.shape:
                raise ValueError(f"rgb: expected shape {xyz.shape}, got {rgb.shape}")
            rgbf = rgb.astype(np.float32) / 255.0 if rgb.dtype == np.uint8 else rgb.astype(np.float32)
            out_rgb = np.zeros((cap, 3), np.float32)
            out_rgb[:n] = np.where(np.isfinite(rgbf), rgbf, 0.0)
            out_rgb = jnp.asarray(out_rgb)
        return cls(jnp.asarray(out_xyz), jnp.asarray(out_valid), out_rgb)

    def to_numpy(self) -> np.ndarray:
        """The valid points as an ``(m, 3)`` numpy array (host side; not for use under jit)."""
        return np.asarray(self.xyz)[np.asarray(self.valid)]


class Plane(eqx.Module):
    """Plane ``n . p + d = 0`` with unit normal ``n`` (3,) and offset ``d`` (metres). Leading axes batch."""

    normal: Float[Array, "*b 3"]
    offset: Float[Array, "*b"]

    @classmethod
    def from_coefficients(cls, abcd) -> "Plane":
        """From ``(..., 4)`` coefficients ``a b c d`` of any scale; normalised so ``|(a, b, c)| = 1``.

        A zero normal gives normal (0, 0, 0) and offset 0 (check :meth:`is_valid`)."""
        abcd = jnp.asarray(abcd, jnp.float32)
        norm = jnp.linalg.norm(abcd[..., :3], axis=-1)
        ok = norm > 1e-12
        scale = jnp.where(ok, 1.0 / jnp.where(ok, norm, 1.0), 0.0)
        return cls(abcd[..., :3] * scale[..., None], abcd[..., 3] * scale)

    @classmethod
    def from_point_normal(cls, point, normal) -> "Plane":
        n = jnp.asarray(normal, jnp.float32)
        n = n / jnp.linalg.norm(n, axis=-1, keepdims=True)
        return cls(n, -jnp.sum(n * jnp.asarray(point, jnp.float32), axis=-1))

    def coefficients(self) -> Float[Array, "*b 4"]:
        return jnp.concatenate([self.normal, self.offset[..., None]], axis=-1)

    def signed_distance(self, points: Float[Array, "*n 3"]) -> Float[Array, "*n"]:
        """Signed distance (metres) of points to the plane (positive on the normal's side)."""
        return points @ self.normal + self.offset

    def is_valid(self):
        return jnp.linalg.norm(self.normal, axis=-1) > 0.5

    def oriented_towards(self, point) -> "Plane":
        """The same plane with the normal flipped so that ``point`` is on its positive side."""
        s = jnp.where(self.signed_distance(jnp.asarray(point, jnp.float32)) < 0, -1.0, 1.0)
        return Plane(self.normal * s[..., None], self.offset * s)

    def angle_to(self, other: "Plane") -> Float[Array, "*b"]:
        """Angle (radians) between the planes' normals, ignoring orientation, in [0, pi/2]."""
        c = jnp.abs(jnp.sum(self.normal * other.normal, axis=-1))
        return jnp.arccos(jnp.clip(c, 0.0, 1.0))

    def project_points(self, points: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
        """Orthogonal projection of points onto the plane."""
        return points - self.signed_distance(points)[..., None] * self.normal


def fit_plane_lstsq(points: Float[Array, "n 3"], weights: Float[Array, " n"]) -> Plane:
    """Weighted total-least-squares plane (eigenvector of the smallest eigenvalue of the weighted scatter).

    Weights of 0 exclude points (use the validity mask); with fewer than 3 weighted points the plane is
    degenerate (check ``is_valid``) but finite.
    """
    w = jnp.asarray(weights, points.dtype)
    sw = jnp.maximum(jnp.sum(w), 1e-12)
    c = jnp.sum(points * w[:, None], axis=0) / sw
    q = (points - c) * jnp.sqrt(w)[:, None]
    scatter = q.T @ q
    _, vecs = jnp.linalg.eigh(scatter)
    n = vecs[:, 0]
    ok = jnp.sum(w > 0) >= 3
    n = jnp.where(ok, n, 0.0)
    return Plane(n, jnp.where(ok, -n @ c, 0.0))
