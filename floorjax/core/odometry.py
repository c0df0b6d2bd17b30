"""Odometry: relative motion between planar poses and the one odometry-noise model of floorjax.

**Relative motion.** The odometry increment of pose ``k`` is ``u_k = pose_{k-1}^-1 * pose_k``
(:meth:`~floorjax.core.pose.Pose2.between`): ``(dx, dy, dtheta)`` of the new robot pose in the previous robot frame
(metres, radians; robot frame x forward, y left, see :mod:`floorjax.core.mount`). :func:`increments` computes a
sequence of them (row 0 is the identity), :func:`dead_reckon` chains them back.

**Logged odometry.** :func:`reanchored_increments` reads increments off an odometry stream that is reset to a
reference pose at every scan (``u_k = anchor_{k-1}^-1 * end_{k-1}``), with unknown rows (gaps) NaN;
:func:`subsequence_increments` composes the increments between the kept scans of a subsequence (a gap anywhere in a
run makes that row NaN).

**Odometry motion model** (Thrun, Burgard & Fox, *Probabilistic Robotics*, sec. 5.4,
``sample_motion_model_odometry``). An increment is decomposed into a rotation towards the direction of travel,
a translation and a final rotation (:func:`decompose`)::

    trans = |(dx, dy)|,   rot1 = atan2(dy, dx) (0 when trans < MIN_TRANS_M),   rot2 = wrap(dtheta - rot1)

and each part is perturbed by zero-mean Gaussian noise with standard deviations (:func:`motion_std`)::

    std(rot1)  = a1 |rot1| + a2 trans
    std(trans) = a3 trans + a4 (|rot1| + |rot2|)
    std(rot2)  = a1 |rot2| + a2 trans

where, with ``amcl=True`` and in these noise terms only (as ROS AMCL's ``sample_motion_model_odometry``), ``|rot1|`` and ``|rot2|`` are the
angles to the nearer of forward and backward travel (``min(|r|, pi - |r|)``, so backing up is not a half-turn) and
below ``NOISE_MIN_TRANS_M`` of translation the direction of travel is ignored (``rot1 -> 0``, ``rot2 -> dtheta``:
a turn in place is not scattered by an ill-defined heading of travel) (:func:`noise_angles`).

``alphas = (a1, a2, a3, a4)`` are **standard-deviation** coefficients (rad/rad, rad/m, m/m, m/rad), not the
variances of the book. The noisy increment is ``(trans' cos rot1', trans' sin rot1', wrap(rot1' + rot2'))``
(:func:`sample_motion`). This is ``model="thrun"``, the default.

**Robot-frame model** (``model="frame"``, issue 12, for real wheel odometry). The Thrun model draws rot1 and rot2
independently, so its heading change ``rot1 + rot2`` carries both rotation noises; on real odometry the errors of
rot1 (the direction of travel: lateral slip) and rot2 are strongly anti-correlated (the heading change is
accurate), and the fitted model scatters the heading several times more than the odometry errs. This model
perturbs the increment ``(dx, dy, dtheta)`` of the previous robot frame directly, with independent Gaussians::

    std(dx) = std(dy) = a3 trans + a4 |dtheta|     (isotropic in position, metres)
    std(dtheta)       = a1 |dtheta| + a2 trans     (radians)

with ``|dtheta|`` the wrapped heading change (a reversal logged as forward motion has a small ``|dtheta|``: no
angle folding is needed). The heading noise is decoupled from the direction-of-travel noise; the same
``alphas (4,)`` slots keep their units (a1 rad/rad, a2 rad/m, a3 m/m, a4 m/rad). Chosen on the logs' even-odd
increments (issue 12's report): the isotropic form fits the held-out logs as well as separate along-track and
lateral terms (6 coefficients). :func:`motion_std` / :func:`sample_motion` with ``model="frame"``. The same model simulates odometry (:func:`noisy_odometry`: synthetic sequences, the
CARMEN benchmark) and moves the particles in the particle filter's predict step
(:func:`floorjax.localize.particle_filter.predict`, which adds its fixed ``predict_noise`` on top).

Every function is pure, takes its PRNG key from the caller and works under ``jax.jit`` and ``jax.vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Key

from floorjax.core.pose import Pose2, sincos, wrap_angle

#: metres; below this translation the direction of travel is undefined and ``rot1 = 0`` (all rotation in rot2)
MIN_TRANS_M = 1e-4
#: metres; below this translation the noise terms treat the motion as a turn in place (:func:`noise_angles`)
NOISE_MIN_TRANS_M = 0.01
#: the noise models of :func:`motion_std` / :func:`sample_motion` (module docstring)
MODELS = ("thrun", "frame")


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


def reanchored_increments(anchors: Pose2, ends: Pose2, known) -> Pose2:
    """Increments of re-anchored odometry: row ``k`` (``k >= 1``) = ``anchors[k-1]^-1 * ends[k-1]``, the motion
    from scan ``k-1`` to scan ``k`` in the robot frame of ``k-1``, where ``known[k]``; NaN rows where not (gaps);
    row 0 the identity.

    Args:
      anchors: ``Pose2 (t, 3)`` the pose the odometry was reset to at each scan (world frame).
      ends: ``Pose2 (t, 3)`` the last odometry pose before the next scan (same frame; row ``t-1`` unused).
      known: ``(t,)`` bool, whether row ``k`` is measured (``known[0]`` ignored).
    """
    rel = Pose2(anchors.xyt[:-1]).between(Pose2(ends.xyt[:-1])).xyt
    rel = jnp.where(jnp.asarray(known)[1:, None], rel, jnp.nan)
    return Pose2(jnp.concatenate([jnp.zeros((1, 3), rel.dtype), rel], axis=0))


def subsequence_increments(incs: Pose2, keep) -> Pose2:
    """Increments ``(m, 3)`` between consecutive kept scans: row ``j`` = the composition of ``incs`` rows
    ``keep[j-1] + 1 .. keep[j]`` (row 0 the identity); NaN where any of those rows is NaN (a gap).

    Args:
      incs: ``Pose2 (t, 3)`` increments as :func:`increments` writes them (row 0 ignored; NaN rows = gaps).
      keep: ``(m,)`` increasing host int indices into ``0 .. t-1``.
    """
    import numpy as np

    keep = np.asarray(keep)
    if keep.ndim != 1 or len(keep) < 1 or np.any(np.diff(keep) <= 0):
        raise ValueError(f"keep: expected increasing indices, got {keep[:8]}...")
    xyt = incs.xyt
    gap = ~jnp.all(jnp.isfinite(xyt), axis=-1)
    gap = gap.at[0].set(False)
    chain = dead_reckon(Pose2(jnp.zeros(3, xyt.dtype)), Pose2(jnp.where(gap[:, None], 0.0, xyt))).xyt
    ngap = jnp.cumsum(gap.astype(jnp.int32))
    rel = Pose2(chain[keep[:-1]]).between(Pose2(chain[keep[1:]])).xyt
    rel = jnp.where((ngap[keep[1:]] > ngap[keep[:-1]])[:, None], jnp.nan, rel)
    return Pose2(jnp.concatenate([jnp.zeros((1, 3), rel.dtype), rel], axis=0))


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
    s, c = sincos(rot1)
    x, y, theta = trans * c, trans * s, wrap_angle(rot1 + rot2)
    # assembled column by column: XLA:CPU compiles the (..., 3) stack into one loop over all elements that
    # recomputes each column's producers per element (see Pose2.compose_columns); the same values, ~30 % cheaper
    out = jnp.zeros((*x.shape, 3), x.dtype)
    return out.at[..., 0].set(x).at[..., 1].set(y).at[..., 2].set(theta)


def noise_angles(u: Float[Array, "*n 3"]):
    """``(|rot1|, trans, |rot2|)`` as the noise terms of :func:`motion_std` read them (module docstring): angles to
    the nearer of forward / backward travel, a turn in place below ``NOISE_MIN_TRANS_M``."""
    rot1, trans, rot2 = decompose(u)
    small = trans < NOISE_MIN_TRANS_M
    r1 = jnp.where(small, 0.0, rot1)
    r2 = jnp.where(small, wrap_angle(u[..., 2]), rot2)
    fold = lambda r: jnp.minimum(jnp.abs(r), jnp.pi - jnp.abs(r))
    return fold(r1), trans, fold(r2)


def check_model(model: str):
    """ValueError unless ``model`` is one of :data:`MODELS`."""
    if model not in MODELS:
        raise ValueError(f"model: expected one of {MODELS}, got {model!r}")


def motion_std(u: Float[Array, "*n 3"], alphas, *, amcl: bool = False, model: str = "thrun") -> Float[Array, "*n 3"]:
    """Standard deviations of the model for motions ``u (..., 3)``: ``(std rot1 rad, std trans m, std rot2 rad)``
    (``model="thrun"``) or ``(std dx m, std dy m, std dtheta rad)`` (``model="frame"``; ``amcl`` ignored).

    Args:
      alphas: ``(4,)`` ``(a1, a2, a3, a4)``, standard-deviation coefficients (module docstring).
      amcl: static; AMCL's noise angles (:func:`noise_angles`, Thrun model only).
      model: static, ``"thrun"`` or ``"frame"`` (module docstring).
    """
    check_model(model)
    a = jnp.asarray(alphas, jnp.float32)
    if model == "frame":
        trans = jnp.hypot(u[..., 0], u[..., 1])
        dth = jnp.abs(wrap_angle(u[..., 2]))
        sxy = a[2] * trans + a[3] * dth
        return jnp.stack([sxy, sxy, a[0] * dth + a[1] * trans], axis=-1)
    if amcl:
        r1, trans, r2 = noise_angles(u)
    else:
        rot1, trans, rot2 = decompose(u)
        r1, r2 = jnp.abs(rot1), jnp.abs(rot2)
    return jnp.stack([a[0] * r1 + a[1] * trans,
                      a[2] * trans + a[3] * (r1 + r2),
                      a[0] * r2 + a[1] * trans], axis=-1)


def sample_motion(key: Key, u: Float[Array, "*n 3"], alphas, shape: tuple[int, ...] = (), *,
                  amcl: bool = False, model: str = "thrun") -> Float[Array, "*s *n 3"]:
    """Noisy relative motions drawn from the odometry motion model around the true motions ``u (*n, 3)``.

    Args:
      key: PRNG key.
      u: ``(*n, 3)`` true relative motions ``(dx m, dy m, dtheta rad)`` in the previous robot frame.
      alphas: ``(4,)`` standard-deviation coefficients ``(a1, a2, a3, a4)``.
      shape: leading sample shape (static), e.g. ``(p,)`` for one draw per particle.
      amcl: static; the noise terms of :func:`noise_angles` (module docstring), for real odometry (Thrun model).
      model: static; ``"thrun"`` (default: perturb ``(rot1, trans, rot2)``) or ``"frame"`` (perturb
        ``(dx, dy, dtheta)``: ``u + motion_std(u) * N(0, I)``, heading noise decoupled; module docstring).

    Returns:
      ``(*shape, *n, 3)`` float32 noisy motions (zero alphas return ``u`` with its angle wrapped).
    """
    check_model(model)
    u = jnp.asarray(u, jnp.float32)
    if model == "frame":
        std = motion_std(u, alphas, model="frame")
        v = u + std * jax.random.normal(key, (*shape, *u.shape), jnp.float32)
        return jnp.concatenate([v[..., :2], wrap_angle(v[..., 2:])], axis=-1)
    rot1, trans, rot2 = decompose(u)
    std = motion_std(u, alphas, amcl=amcl)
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
