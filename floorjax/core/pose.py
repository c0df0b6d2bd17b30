"""Planar robot poses SE(2): ``(x, y, theta)``, metres and radians, world (map) frame.

``Pose2`` holds one array ``xyt`` of shape ``(..., 3)``; leading axes batch and broadcast, so a particle set is
one ``Pose2`` with ``xyt (p, 3)``. ``a.compose(b)`` is ``a * b`` (b expressed in a's frame); ``a.between(b)`` is
the relative motion ``a^-1 * b`` (the one definition of an odometry increment; sequences of them and the odometry
noise model are in :mod:`floorjax.core.odometry`). Robot frame: x forward, y left (:mod:`floorjax.core.mount`).
``xyt`` keeps a floating dtype (float32 by default, float64 under ``jax.enable_x64`` for gradient checks).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


def wrap_angle(theta):
    """Wrap angles (radians) to [-pi, pi).

    ``theta - 2 pi floor((theta + pi) / 2 pi)``, then one step back into the interval where rounding left the
    result on its edge: multiplications and a floor, which XLA:CPU vectorises (``jnp.remainder`` costs ~9x as much
    there, and the particle filter wraps every particle's heading each step). Angles already inside come back
    unchanged (but for those within rounding of +-pi)."""
    theta = jnp.asarray(theta)
    if not jnp.issubdtype(theta.dtype, jnp.floating):
        theta = theta.astype(jnp.result_type(float))
    two_pi = 2 * jnp.pi
    w = theta - two_pi * jnp.floor((theta + jnp.pi) * (1 / two_pi))
    w = jnp.where(w >= jnp.pi, w - two_pi, w)
    return jnp.where(w < -jnp.pi, w + two_pi, w)


# pi / 2 in three float32 parts (Cody-Waite; the first has an 8-bit mantissa, so k * part is exact for the quadrant
# counts of |angle| < 1e5) and the minimax polynomials of sin / cos on [-pi/4, pi/4] (Cephes sinf / cosf)
_HALF_PI_PARTS = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_SIN_COEF = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COS_COEF = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


def sincos(theta):
    """``(sin theta, cos theta)`` of angles (radians) from one range reduction and two polynomials.

    XLA:CPU evaluates ``jnp.sin`` / ``jnp.cos`` element by element (~8 ns each per float32); this is plain
    arithmetic that vectorises (~1 ns for both), used for every heading of :class:`Pose2` (the particle filter
    turns every particle each step). float32: absolute error <= 1.1e-7 for ``|theta| <= 1e6`` (numpy's float32
    sin / cos: 7e-8), and up to 1e7 below 0.2 of the angle's own float32 spacing (tests/test_core.py); beyond
    1e7 rad (float32 spacing 1, sin barely defined) inexact. Other dtypes
    (float64 gradient checks) use ``jnp.sin`` / ``jnp.cos``. Non-finite in, NaN out; differentiable."""
    theta = jnp.asarray(theta)
    if theta.dtype != jnp.float32:
        return jnp.sin(theta), jnp.cos(theta)
    k = jnp.round(theta * jnp.float32(2 / jnp.pi))
    r = theta - k * jnp.float32(_HALF_PI_PARTS[0])
    r = r - k * jnp.float32(_HALF_PI_PARTS[1])
    r = r - k * jnp.float32(_HALF_PI_PARTS[2])
    z = r * r
    s = r + r * z * (jnp.float32(_SIN_COEF[0]) + z * (jnp.float32(_SIN_COEF[1]) + z * jnp.float32(_SIN_COEF[2])))
    c = 1.0 - 0.5 * z + z * z * (jnp.float32(_COS_COEF[0]) + z * (jnp.float32(_COS_COEF[1])
                                                                  + z * jnp.float32(_COS_COEF[2])))
    q = k - 4.0 * jnp.floor(k * 0.25)  # quadrant 0..3 (exact in float32 below 2^24): (s, c), (c, -s), (-s, -c), (-c, s)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def _floating(v):
    """Array with a floating dtype: floating inputs keep theirs, others get the default float dtype."""
    a = jnp.asarray(v)
    return a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(jnp.result_type(float))


class Pose2(eqx.Module):
    """SE(2) pose(s), ``xyt (..., 3)`` = x (m), y (m), theta (rad, counter-clockwise from +x)."""

    xyt: Float[Array, "*b 3"] = eqx.field(converter=_floating)

    @classmethod
    def identity(cls, batch_axes: tuple[int, ...] = ()) -> "Pose2":
        return cls(jnp.zeros((*batch_axes, 3), jnp.float32))

    @classmethod
    def from_xyt(cls, x, y, theta) -> "Pose2":
        x, y, theta = jnp.broadcast_arrays(_floating(x), _floating(y), _floating(theta))
        return cls(jnp.stack([x, y, theta], axis=-1))

    @property
    def x(self):
        return self.xyt[..., 0]

    @property
    def y(self):
        return self.xyt[..., 1]

    @property
    def theta(self):
        return self.xyt[..., 2]

    @property
    def translation(self) -> Float[Array, "*b 2"]:
        return self.xyt[..., :2]

    def rotation_matrix(self) -> Float[Array, "*b 2 2"]:
        s, c = sincos(self.theta)
        return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)

    def apply(self, points: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
        """Map points from this pose's local frame to the world: ``R p + t``.

        Broadcasting: a batch of poses ``(p, 3)`` with points ``(n, 2)`` -> use ``pose[:, None]`` style via
        :meth:`apply_many`."""
        s, c = (v[..., None] for v in sincos(self.theta))
        px, py = points[..., 0], points[..., 1]
        return jnp.stack([c[..., 0] * px - s[..., 0] * py + self.x, s[..., 0] * px + c[..., 0] * py + self.y], -1)

    def apply_many(self, points: Float[Array, "n 2"]) -> Float[Array, "*b n 2"]:
        """Map one set of local points ``(n, 2)`` through every pose: ``(*b, n, 2)``."""
        s, c = (v[..., None] for v in sincos(self.theta))
        px, py = points[:, 0], points[:, 1]
        return jnp.stack([c * px - s * py + self.x[..., None], s * px + c * py + self.y[..., None]], -1)

    def compose(self, other: "Pose2") -> "Pose2":
        """``self * other``: ``other`` is expressed in this pose's frame."""
        s, c = sincos(self.theta)
        x = self.x + c * other.x - s * other.y
        y = self.y + s * other.x + c * other.y
        return Pose2(jnp.stack([x, y, wrap_angle(self.theta + other.theta)], -1))

    def compose_columns(self, x, y, theta) -> Float[Array, "*b 3"]:
        """``(self * other).xyt`` for ``other`` given as separate columns ``x, y, theta`` (each ``(*b,)``): the
        values of :meth:`compose`, assembled by column updates instead of a stack.

        For particle sets: XLA:CPU compiles the ``(p, 3)`` stack of :meth:`compose` into one loop over all ``3 p``
        output elements that recomputes each column's producers (the heading's cos / sin, the motion draws) per
        element and does not vectorise; written column by column, each column is one vectorised loop over ``p``
        (the particle filter's predict, :func:`floorjax.localize.particle_filter.predict`)."""
        s, c = sincos(self.theta)
        nx = self.x + c * x - s * y
        ny = self.y + s * x + c * y
        nt = wrap_angle(self.theta + theta)
        out = jnp.zeros((*nx.shape, 3), jnp.result_type(nx, ny, nt))
        return out.at[..., 0].set(nx).at[..., 1].set(ny).at[..., 2].set(nt)

    def inverse(self) -> "Pose2":
        s, c = sincos(self.theta)
        x = -(c * self.x + s * self.y)
        y = -(-s * self.x + c * self.y)
        return Pose2(jnp.stack([x, y, wrap_angle(-self.theta)], -1))

    def between(self, other: "Pose2") -> "Pose2":
        """Relative pose ``self^-1 * other`` (e.g. odometry from consecutive poses)."""
        return self.inverse().compose(other)
