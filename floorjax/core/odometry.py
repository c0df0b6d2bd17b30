"""Odometry: relative motion between planar poses and the one odometry-noise model of floorjax.

**Relative motion.** The odometry increment of pose ``k`` is ``u_k = pose_{k-1}^-1 * pose_k``
(:meth:`~floorjax.core.pose.Pose2.between`): ``(dx, dy, dtheta)`` of the new robot pose in the previous robot frame
(metres, radians; robot frame x forward, y left, see :mod:`floorjax.core.mount`). :func:`increments` computes a
sequence of them (row 0 is the identity), :func:`dead_reckon` chains them back.

**Odometry motion model** (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 5.4,
``sample_motion_model_odometry``). An increment is decomposed into a rotation towards the direction of travel,
a translation and a final rotation (:func:`decompose`)::

    trans = |(dx, dy)|,   rot1 = atan2(dy, dx) (0 when trans < MIN_TRANS_M),   rot2 = wrap(dtheta - rot1)

and each part is perturbed by zero-mean Gaussian noise with standard deviations (:func:`motion_std`)::

    std(rot1)  = a1 |rot1| + a2 trans
    std(trans) = a3 trans + a4 (|rot1| + |rot2|)
    std(rot2)  = a1 |rot2| + a2 trans

``alphas = (a1, a2, a3, a4)`` are **standard-deviation** coefficients (rad/rad, rad/m, m/m, m/rad), not the
variances of the book. The noisy increment is ``(trans' cos rot1', trans' sin rot1', wrap(rot1' + rot2'))``
(:func:`sample_motion`). The same model simulates odometry (:func:`noisy_odometry`: synthetic sequences, the
CARMEN benchmark) and moves the particles in the particle filter's predict step
(:func:`floorjax.localize.particle_filter.predict`, which adds its fixed ``predict_noise`` on top).

Every function is pure, takes its PRNG key from the caller and works under ``jax.jit`` and ``jax.vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Key

from floorjax.core.pose import Pose2, wrap_angle

#: metres; below this translation the direction of travel is undefined and ``rot1 = 0`` (all rotation in rot2)
MIN_TRANS_M = 1e-4


def increments(poses: Pose2) -> Pose2:
    """Odometry increments of a trajectory: ``Pose2 (t, 3)``, row ``k`` = ``poses[k-1]^-1 * poses[k]``, row 0 the
    identity (float32, like every :class:`Pose2`).

    Args:
      poses: ``Pose2`` with ``xyt (t, 3)``, ``t >= 1`` (world frame, metres / radians).
    """
    xyt = poses.xyt
    rel = Pose2(xyt[:-1]).between(Pose2(xyt[1:])).xyt
    return Pose2(jnp.concatenate([jnp.zeros((1, 3), rel.dtype), rel], axis=0))


def dead_reckon(start: Pose2, incs: Pose2) -> Pose2:
    """Chain increments ``(t, 3)`` (row 0 ignored, as :func:`increments` writes it) from ``start`` ``(3,)``:
    ``Pose2 (t, 3)`` with row 0 = ``start`` and row ``k`` = row ``k-1`` composed with ``incs[k]``."""

    def step(pose, d):
        nxt = Pose2(pose).compose(Pose2(d)).xyt
        return nxt, nxt

    _, rest = jax.lax.scan(step, start.xyt, incs.xyt[1:])
    return Pose2(jnp.concatenate([start.xyt[None], rest], axis=0))


def decompose(u: Float[Array, "*n 3"]):
    """``(rot1, trans, rot2)`` of relative motions ``u (..., 3)`` (radians, metres, radians; see the module
    docstring). Gradient-safe at zero translation."""
    dx, dy = u[..., 0], u[..., 1]
    trans = jnp.hypot(dx, dy)
    moved = trans > MIN_TRANS_M
    rot1 = jnp.where(moved, jnp.arctan2(jnp.where(moved, dy, 0.0), jnp.where(moved, dx, 1.0)), 0.0)
    rot2 = wrap_angle(u[..., 2] - rot1)
    return rot1, trans, rot2


def recompose(rot1, trans, rot2) -> Float[Array, "*n 3"]:
    """Inverse of :func:`decompose`: ``(trans cos rot1, trans sin rot1, wrap(rot1 + rot2))``."""
    return jnp.stack([trans * jnp.cos(rot1), trans * jnp.sin(rot1), wrap_angle(rot1 + rot2)], axis=-1)


def motion_std(u: Float[Array, "*n 3"], alphas) -> Float[Array, "*n 3"]:
    """Standard deviations ``(std rot1 rad, std trans m, std rot2 rad)`` of the model for motions ``u (..., 3)``.

    Args:
      alphas: ``(4,)`` ``(a1, a2, a3, a4)``, standard-deviation coefficients (module docstring).
    """
    a = jnp.asarray(alphas, jnp.float32)
    rot1, trans, rot2 = decompose(u)
    return jnp.stack([a[0] * jnp.abs(rot1) + a[1] * trans,
                      a[2] * trans + a[3] * (jnp.abs(rot1) + jnp.abs(rot2)),
                      a[0] * jnp.abs(rot2) + a[1] * trans], axis=-1)


def sample_motion(key: Key, u: Float[Array, "*n 3"], alphas, shape: tuple[int, ...] = ()) -> Float[Array, "*s *n 3"]:
    """Noisy relative motions drawn from the odometry motion model around the true motions ``u (*n, 3)``.

    Args:
      key: PRNG key.
      u: ``(*n, 3)`` true relative motions ``(dx m, dy m, dtheta rad)`` in the previous robot frame.
      alphas: ``(4,)`` standard-deviation coefficients ``(a1, a2, a3, a4)``.
      shape: leading sample shape (static), e.g. ``(p,)`` for one draw per particle.

    Returns:
      ``(*shape, *n, 3)`` float32 noisy motions (zero alphas return ``u`` with its angle wrapped).
    """
    u = jnp.asarray(u, jnp.float32)
    rot1, trans, rot2 = decompose(u)
    std = motion_std(u, alphas)
    e = jax.random.normal(key, (*shape, *u.shape), jnp.float32)
    return recompose(rot1 + std[..., 0] * e[..., 0], trans + std[..., 1] * e[..., 1], rot2 + std[..., 2] * e[..., 2])


class Odometry(NamedTuple):
    """Simulated odometry of a trajectory.

    Fields:
      increments: ``Pose2 (t, 3)`` noisy relative motion from pose ``k-1`` to ``k`` in the robot frame of ``k-1``
        (row 0 the identity).
      poses: ``Pose2 (t, 3)`` dead-reckoned poses (world frame), starting at the true first pose.
    """

    increments: Pose2
    poses: Pose2


def noisy_odometry(key: Key, poses: Pose2, alphas) -> Odometry:
    """Simulated odometry: the true increments of ``poses (t, 3)`` (:func:`increments`) corrupted by the odometry
    motion model (:func:`sample_motion`, one draw per increment; row 0 stays the identity), then dead-reckoned
    from the true first pose.

    Args:
      key: PRNG key (from the caller; split it per sequence).
      poses: ``Pose2`` with ``xyt (t, 3)``, ``t >= 1``.
      alphas: ``(4,)`` standard-deviation coefficients ``(a1, a2, a3, a4)``.
    """
    true = increments(poses).xyt
    noisy = sample_motion(key, true[1:], alphas)  # (t - 1, 3) draws
    incs = Pose2(jnp.concatenate([true[:1], noisy], axis=0))
    return Odometry(incs, dead_reckon(Pose2(poses.xyt[0]), incs))
