"""Robot and camera frames of the synthetic scenes, and the closed-form floor plane of a mounted camera.

Frames (all metres, radians inside, degrees only in :class:`CameraExtrinsics` fields):

* **World**: ``x, y`` on the floor, ``z`` up; the floor is the plane ``z = 0``.
* **Robot** (pose :class:`~floorjax.core.pose.Pose2` ``(x, y, theta)`` in the world): origin on the floor under the
  robot, ``x`` forward, ``y`` left, ``z`` up (ROS REP 103); ``theta`` counter-clockwise from world ``+x``.
* **Camera** (the package convention): ``x`` right, ``y`` down, ``z`` forward (optical axis).

Camera mount (:class:`CameraExtrinsics`): the camera centre sits at ``(x_m, y_m, height_m)`` in the robot frame,
and its rotation is

    ``R_robot_cam = Rz(yaw) @ Ry(pitch) @ R_BASE @ Rz(roll)``

where ``R_BASE`` maps camera axes to robot axes for a level camera looking forward (camera ``z`` -> robot ``x``,
camera ``x`` -> robot ``-y``, camera ``y`` -> robot ``-z``), ``Rz``/``Ry`` are right-handed rotations about the
robot's ``z``/``y`` axes and the last ``Rz(roll)`` turns about the camera's own optical axis. So

* ``pitch > 0`` tilts the optical axis **down** towards the floor,
* ``yaw > 0`` turns the camera to the robot's **left** (counter-clockwise seen from above),
* ``roll > 0`` turns the camera about its optical axis so that its ``x`` axis (image right) dips towards the
  floor (clockwise seen from behind the camera; the floor's horizon appears rotated counter-clockwise).

Floor plane in the camera frame (``n . p + d = 0``, unit normal pointing **up**, away from the floor, so the
camera centre has signed distance ``+height``) — independent of yaw and of the x/y offset:

    ``n = (-sin(roll) cos(pitch), -cos(roll) cos(pitch), -sin(pitch))``, ``d = height``.

Transforms are 4x4 homogeneous matrices ``T_a_b`` mapping points of frame ``b`` into frame ``a``:
``p_a = T[:3, :3] @ p_b + T[:3, 3]``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from floorjax.core.geometry import Plane
from floorjax.core.pose import Pose2

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731

#: Columns are the camera axes (x right, y down, z forward) in robot coordinates (x forward, y left, z up).
R_BASE = jnp.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], jnp.float32)


class CameraExtrinsics(eqx.Module):
    """Camera mounted on the robot; every field is a float32 array leaf (differentiable, vmappable).

    Fields:
      height_m: camera centre above the floor (m).
      pitch_deg: tilt of the optical axis below the horizontal (degrees, positive = looking down).
      roll_deg: rotation about the optical axis (degrees, positive = image-right side dips to the floor).
      yaw_deg: heading offset from the robot's forward axis (degrees, positive = to the left).
      x_m, y_m: camera centre in the robot frame (m, x forward, y left).
    """

    height_m: Float[Array, "*b"] = eqx.field(converter=_f32, default=0.5)
    pitch_deg: Float[Array, "*b"] = eqx.field(converter=_f32, default=20.0)
    roll_deg: Float[Array, "*b"] = eqx.field(converter=_f32, default=0.0)
    yaw_deg: Float[Array, "*b"] = eqx.field(converter=_f32, default=0.0)
    x_m: Float[Array, "*b"] = eqx.field(converter=_f32, default=0.0)
    y_m: Float[Array, "*b"] = eqx.field(converter=_f32, default=0.0)

    def to_dict(self) -> dict:
        """Plain floats (host side; unbatched extrinsics only)."""
        return {k: float(getattr(self, k)) for k in ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m")}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraExtrinsics":
        return cls(**{k: float(d.get(k, 0.0)) for k in ("height_m", "pitch_deg", "roll_deg", "yaw_deg", "x_m", "y_m")})


def rot_x(a):
    """Right-handed rotation about x by ``a`` radians, ``(..., 3, 3)``."""
    c, s, o, z = jnp.cos(a), jnp.sin(a), jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([o, z, z], -1), jnp.stack([z, c, -s], -1), jnp.stack([z, s, c], -1)], -2)


def rot_y(a):
    """Right-handed rotation about y by ``a`` radians, ``(..., 3, 3)``."""
    c, s, o, z = jnp.cos(a), jnp.sin(a), jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2)


def rot_z(a):
    """Right-handed rotation about z by ``a`` radians, ``(..., 3, 3)``."""
    c, s, o, z = jnp.cos(a), jnp.sin(a), jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def _homogeneous(r, t):
    top = jnp.concatenate([r, t[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], r.dtype), (*r.shape[:-2], 1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def camera_to_robot(extr: CameraExtrinsics) -> Float[Array, "4 4"]:
    """``T_robot_cam``: camera-frame points -> robot frame (see the module docstring for the rotation order)."""
    rad = jnp.pi / 180.0
    r = rot_z(extr.yaw_deg * rad) @ rot_y(extr.pitch_deg * rad) @ R_BASE @ rot_z(extr.roll_deg * rad)
    t = jnp.stack([extr.x_m, extr.y_m, extr.height_m], axis=-1)
    return _homogeneous(r, t)


def robot_to_world(pose: Pose2) -> Float[Array, "4 4"]:
    """``T_world_robot`` of a planar pose (the robot frame's origin is on the floor, z = 0)."""
    t = jnp.stack([pose.x, pose.y, jnp.zeros_like(pose.x)], axis=-1)
    return _homogeneous(rot_z(pose.theta), t)


def camera_to_world(pose: Pose2, extr: CameraExtrinsics) -> Float[Array, "4 4"]:
    """``T_world_cam = T_world_robot(pose) @ T_robot_cam(extr)``: camera-frame points -> world frame."""
    return robot_to_world(pose) @ camera_to_robot(extr)


def transform_points(t: Float[Array, "4 4"], points: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
    """Apply a 4x4 transform to points ``(..., 3)``."""
    return points @ t[:3, :3].T + t[:3, 3]


def invert_transform(t: Float[Array, "4 4"]) -> Float[Array, "4 4"]:
    """Inverse of a rigid 4x4 transform."""
    r = jnp.swapaxes(t[..., :3, :3], -1, -2)
    return _homogeneous(r, -(r @ t[..., :3, 3:4])[..., 0])


def camera_extrinsics_to_floor_plane(height_m, pitch_deg, roll_deg) -> Plane:
    """Floor plane in the camera frame from the camera's height, pitch and roll (closed form).

    Args:
      height_m: camera centre above the floor (m), any shape ``(*b)``.
      pitch_deg: degrees, positive = looking down.
      roll_deg: degrees, positive = image-right side dips towards the floor.

    Returns:
      ``Plane`` with normal ``(-sin r cos p, -cos r cos p, -sin p)`` (unit, pointing up, away from the floor) and
      offset ``height_m``: floor points ``p`` (camera frame, m) satisfy ``n . p + d = 0`` and the camera centre
      has signed distance ``+height_m``. Yaw and the camera's x/y offset on the robot do not change it.
    """
    rad = jnp.pi / 180.0
    p = jnp.asarray(pitch_deg, jnp.float32) * rad
    r = jnp.asarray(roll_deg, jnp.float32) * rad
    h = jnp.asarray(height_m, jnp.float32)
    p, r, h = jnp.broadcast_arrays(p, r, h)
    n = jnp.stack([-jnp.sin(r) * jnp.cos(p), -jnp.cos(r) * jnp.cos(p), -jnp.sin(p)], axis=-1)
    return Plane(n, h)


def floor_plane_to_camera_extrinsics(plane: Plane):
    """Inverse of :func:`camera_extrinsics_to_floor_plane`: ``(height_m, pitch_deg, roll_deg)``.

    The plane is first oriented so the camera centre is on its positive side (``d >= 0``); valid for
    ``|pitch| < 90`` degrees. The normal is renormalised.
    """
    n, d = plane.normal, plane.offset
    s = jnp.where(d < 0, -1.0, 1.0)
    n = n * s[..., None]
    d = d * s
    norm = jnp.linalg.norm(n, axis=-1)
    norm = jnp.where(norm > 1e-12, norm, 1.0)
    n = n / norm[..., None]
    d = d / norm
    deg = 180.0 / jnp.pi
    pitch = jnp.arcsin(jnp.clip(-n[..., 2], -1.0, 1.0)) * deg
    roll = jnp.arctan2(-n[..., 0], -n[..., 1]) * deg
    return d, pitch, roll
