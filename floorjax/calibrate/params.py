"""Calibration parameters of a camera mounted on a robot, and the closed-form floor plane they imply.

Conventions are those of :mod:`floorjax.core.mount` (one definition of the mount geometry in the package): the
camera centre sits at ``(x, y, height)`` in the robot frame (x forward, y left, z up, metres) and its rotation is
``R_robot_cam = Rz(yaw) @ Ry(pitch) @ R_BASE @ Rz(roll)``; ``pitch > 0`` looks down, ``yaw > 0`` turns left,
``roll > 0`` dips the image-right side towards the floor. :class:`CalibParams` holds the same six numbers as
:class:`floorjax.synth.CameraExtrinsics` but with angles in **radians** and leaves that keep their dtype
(float64 under x64), which is what the solvers and the gradient checks need; ``to_extrinsics`` /
``from_extrinsics`` convert (degrees there).

Floor plane in the camera frame (camera frame: x right, y down, z forward): unit normal pointing up,
``n = R_robot_cam^T e_z = (-sin(roll) cos(pitch), -cos(roll) cos(pitch), -sin(pitch))`` and offset
``d = height`` (the camera centre has signed distance ``+height``). **Yaw and the x/y offset do not change the
floor plane**: a single plane (or any set of floor points) observes only height, pitch and roll; yaw and x/y need
a map (see :mod:`floorjax.calibrate.costs`, the map-alignment cost).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from floorjax.core import mount as rig
from floorjax.core.geometry import Plane

FIELDS = ("height", "pitch", "roll", "yaw", "x", "y")
#: names of the same fields in :class:`floorjax.synth.CameraExtrinsics` (degrees for the angles)
EXTRINSICS_FIELDS = ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m")
#: the fields a plane (floor points) observes
PLANE_FIELDS = ("height", "pitch", "roll")
_ANGLES = ("pitch", "roll", "yaw")
_DEG = 180.0 / jnp.pi
_RAD = jnp.pi / 180.0


def _float(v):
    """Array leaf that keeps a floating dtype (python floats -> the default float dtype, float64 under x64)."""
    v = jnp.asarray(v)
    dt = v.dtype if jnp.issubdtype(v.dtype, jnp.floating) else jnp.result_type(float)
    return jnp.asarray(v, dtype=dt)  # an explicit dtype makes the leaf strongly typed (not a weak python float)


class CalibParams(eqx.Module):
    """Camera extrinsics on the robot (all leaves, any common batch shape ``(*b)``).

    Fields:
      height: camera centre above the floor (m).
      pitch: optical axis below the horizontal (rad, > 0 looks down).
      roll: about the optical axis (rad, > 0 = image-right side dips towards the floor).
      yaw: heading offset from the robot's forward axis (rad, > 0 = to the left).
      x, y: camera centre in the robot frame (m, x forward, y left).
    """

    height: Float[Array, "*b"] = eqx.field(converter=_float, default=0.5)
    pitch: Float[Array, "*b"] = eqx.field(converter=_float, default=0.0)
    roll: Float[Array, "*b"] = eqx.field(converter=_float, default=0.0)
    yaw: Float[Array, "*b"] = eqx.field(converter=_float, default=0.0)
    x: Float[Array, "*b"] = eqx.field(converter=_float, default=0.0)
    y: Float[Array, "*b"] = eqx.field(converter=_float, default=0.0)

    @classmethod
    def from_degrees(cls, height_m, pitch_deg, roll_deg, yaw_deg=0.0, x_m=0.0, y_m=0.0) -> "CalibParams":
        """From metres and degrees (the CLI's and :class:`~floorjax.synth.CameraExtrinsics`' units); the six
        values are broadcast to one shape, so a batch of initial guesses can be vmapped directly."""
        h, p, r, yw, x, y = jnp.broadcast_arrays(*(_float(v) for v in (height_m, pitch_deg, roll_deg, yaw_deg, x_m, y_m)))
        return cls(h, p * _RAD, r * _RAD, yw * _RAD, x, y)

    @classmethod
    def from_extrinsics(cls, extr: rig.CameraExtrinsics) -> "CalibParams":
        return cls.from_degrees(*(getattr(extr, k) for k in EXTRINSICS_FIELDS))

    def to_extrinsics(self) -> rig.CameraExtrinsics:
        """As :class:`floorjax.synth.CameraExtrinsics` (degrees; its converter makes the leaves float32)."""
        return rig.CameraExtrinsics(*self.degrees())

    def degrees(self) -> tuple:
        """``(height_m, pitch_deg, roll_deg, yaw_deg, x_m, y_m)`` arrays (dtype kept)."""
        return (self.height, self.pitch * _DEG, self.roll * _DEG, self.yaw * _DEG, self.x, self.y)

    def to_dict(self) -> dict:
        """Host-side plain floats with the CLI's keys (``height_m, pitch_deg, ...``); unbatched only."""
        return {k: float(v) for k, v in zip(EXTRINSICS_FIELDS, self.degrees())}

    def to_vector(self) -> Float[Array, "*b 6"]:
        """``(*b, 6)`` in :data:`FIELDS` order (m, rad)."""
        return jnp.stack(jnp.broadcast_arrays(*(getattr(self, k) for k in FIELDS)), axis=-1)

    @classmethod
    def from_vector(cls, v: Float[Array, "*b 6"]) -> "CalibParams":
        return cls(*(v[..., i] for i in range(6)))

    def replace(self, **fields) -> "CalibParams":
        """A copy with some fields replaced (keeps the others; no converter, so dtypes are the caller's)."""
        names = tuple(fields)
        return eqx.tree_at(lambda p: tuple(getattr(p, k) for k in names), self, tuple(_float(fields[k]) for k in names))


def _as_extrinsics(p: CalibParams) -> rig.CameraExtrinsics:
    """The same mount as a :class:`CameraExtrinsics` **without** its float32 converter (``tree_at`` replaces the
    leaves), so :func:`floorjax.core.mount.camera_to_robot` runs in the caller's dtype and stays differentiable."""
    return eqx.tree_at(lambda e: tuple(getattr(e, k) for k in EXTRINSICS_FIELDS), rig.CameraExtrinsics(), p.degrees())


def camera_to_robot(p: CalibParams) -> Float[Array, "*b 4 4"]:
    """``T_robot_cam`` (camera-frame points -> robot frame), :func:`floorjax.core.mount.camera_to_robot`."""
    return rig.camera_to_robot(_as_extrinsics(p))


def floor_plane(p: CalibParams) -> Plane:
    """The floor in the camera frame implied by the extrinsics: ``Plane(R_robot_cam^T e_z, height)``.

    Equals :func:`floorjax.synth.camera_extrinsics_to_floor_plane` (tested) but keeps the dtype; independent of
    yaw, x and y. Returns a :class:`~floorjax.core.geometry.Plane` with normal ``(*b, 3)`` (unit, up) and offset ``(*b)``.
    """
    r = camera_to_robot(p)[..., :3, :3]
    return Plane(r[..., 2, :], jnp.broadcast_to(p.height, r.shape[:-2]))


def from_floor_plane(plane: Plane, *, yaw=0.0, x=0.0, y=0.0) -> CalibParams:
    """Inverse of :func:`floor_plane`: height, pitch and roll of a floor plane (camera frame); yaw/x/y are not
    observable from a plane and are taken from the keyword arguments.

    NaN-safe (finite values and gradients everywhere): the plane is oriented so the camera centre is on its
    positive side, the normal is renormalised with a guarded norm (a zero normal gives height 0, pitch 0, roll 0);
    ``pitch = atan2(-n_z, |n_xy|)`` (valid for ``|pitch| <= 90`` degrees) and ``roll = atan2(-n_x, -n_y)``, with
    roll defined as 0 where it is not (camera looking straight down, ``n_xy = 0``).
    """
    n, d = plane.normal, plane.offset
    s = jnp.where(d < 0, -1.0, 1.0).astype(n.dtype)
    n = n * s[..., None]
    d = d * s
    nn = jnp.sum(n * n, axis=-1)
    ok = nn > 1e-24
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, nn, 1.0)), 0.0)
    n = n * inv[..., None]
    d = d * inv
    hxy2 = n[..., 0] ** 2 + n[..., 1] ** 2
    has_xy = hxy2 > 1e-24
    hxy = jnp.where(has_xy, jnp.sqrt(jnp.where(has_xy, hxy2, 1.0)), 0.0)
    pitch = jnp.arctan2(-n[..., 2], jnp.where(ok, hxy, 1.0))  # (0, 1) -> 0 for a zero normal
    roll = jnp.where(has_xy, jnp.arctan2(jnp.where(has_xy, -n[..., 0], 0.0), jnp.where(has_xy, -n[..., 1], 1.0)), 0.0)
    z = jnp.zeros_like(d)
    return CalibParams(d, pitch, roll, z + yaw, z + x, z + y)
