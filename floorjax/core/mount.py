"""Robot, camera and ground frames, the camera mount, and the closed-form floor plane of a mounted camera.

Frames (all metres, radians inside, degrees only in :class:`CameraExtrinsics` fields):

* **World**: ``x, y`` on the floor, ``z`` up; the floor is the plane ``z = 0``.
* **Robot** (pose :class:`~floorjax.core.pose.Pose2` ``(x, y, theta)`` in the world): origin on the floor under the
  robot, ``x`` forward, ``y`` left, ``z`` up (ROS REP 103); ``theta`` counter-clockwise from world ``+x``.
* **Camera** (the package convention): ``x`` right, ``y`` down, ``z`` forward (optical axis).
* **Ground** (:class:`GroundFrame`, :func:`ground_frame`; the paper 002 ``(X_cp, Y_cp, Z_cp)``,
  "/viewpoint_projection" of its Fig. 3): **the one frame of every top-down product** -- the floor-calibration
  frame, the ground-edge points and the particle filter's observations (:mod:`floorjax.localize`), and the colour
  floor map and its occupancy grid (:mod:`floorjax.colour.floormap`). Metres, origin at the foot of the camera
  centre on the floor plane (``-d n``), ``x`` forward = the normalised projection of the camera's ``z`` axis onto
  the plane, ``z = n`` up, ``y = z x x`` left. (Paper 002 writes ``Y_cp`` as "the external product of X_cp with
  Z_cp"; ``X_cp x Z_cp`` would point right and make a left-handed frame, so floorjax uses ``Z_cp x X_cp``.) It
  has the robot frame's axes (x forward, y left, z up); for a camera mounted without yaw or lateral offset the two
  differ only by the camera's forward offset ``x_m``. Should the camera look straight down (no forward
  direction), ``x`` falls back to the projection of the image's up direction (camera ``-y``). A top-down grid in
  this frame follows :class:`~floorjax.core.occupancy.OccupancyMap`: ``grid[iy, ix]``, ``ix`` along ``x``
  (forward), ``iy`` along ``y`` (left).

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
from jaxtyping import Array, Bool, Float, Int

from floorjax.core.geometry import Plane
from floorjax.core.pose import Pose2
from floorjax.core.status import OK, StatusFlags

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


# ------------------------------------------------------------------------------------------ ground-plane frame


GROUND_STATUS = StatusFlags("ground_frame", DEGENERATE_PLANE="zero floor normal: an identity-like frame (ok False)",
                            X_FROM_IMAGE_UP="the optical axis is perpendicular to the floor: X_cp is the image up "
                                            "(-y) projected on the floor instead of the optical axis")
DEGENERATE_PLANE, X_FROM_IMAGE_UP = GROUND_STATUS.DEGENERATE_PLANE, GROUND_STATUS.X_FROM_IMAGE_UP


class GroundFrame(eqx.Module):
    """The ground-plane frame of a floor plane given in the camera frame (module docstring, **Ground**).

    Fields:
      plane: the floor in the camera frame, unit normal up (towards the camera), ``offset = d`` = camera height (m).
      rotation: ``(3, 3)``; rows are ``X_cp, Y_cp, Z_cp`` in camera coordinates (``R_ground_cam``).
      origin: ``(3,)`` the foot of the camera centre on the floor, camera frame (m).
      ok: scalar bool; False for a degenerate plane (zero normal).
      status: scalar int32 bit flags of :data:`GROUND_STATUS` (:data:`DEGENERATE_PLANE` = ``~ok``;
        :data:`X_FROM_IMAGE_UP`: the x axis fell back to the image up).
    """

    plane: Plane
    rotation: Float[Array, "3 3"]
    origin: Float[Array, "3"]
    ok: Bool[Array, ""]
    status: Int[Array, ""]

    def cam_to_ground(self, points: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
        """Camera-frame points (m) -> ground frame (m): ``R (p - origin)``; floor points have z = 0."""
        return (points - self.origin) @ self.rotation.T

    def ground_to_cam(self, points: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
        """Ground-frame points (m) -> camera frame (m): ``R^T p + origin``."""
        return points @ self.rotation + self.origin

    def matrix(self) -> Float[Array, "4 4"]:
        """``T_ground_cam`` (4x4 homogeneous): camera-frame points -> ground frame."""
        t = -self.rotation @ self.origin
        top = jnp.concatenate([self.rotation, t[:, None]], axis=1)
        return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], top.dtype)], axis=0)

    def inverse_matrix(self) -> Float[Array, "4 4"]:
        """``T_cam_ground`` (4x4): ground-frame points -> camera frame."""
        top = jnp.concatenate([self.rotation.T, self.origin[:, None]], axis=1)
        return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], top.dtype)], axis=0)

    @property
    def height(self) -> Float[Array, ""]:
        """Camera height above the floor (m)."""
        return self.plane.offset


def _unit(v, fallback):
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    ok = n > 1e-6
    return jnp.where(ok, v / jnp.where(ok, n, 1.0), fallback), ok[..., 0]


def ground_frame(plane: Plane) -> GroundFrame:
    """The ground-plane frame of a floor plane given in the camera frame (pure, jit-able, vmappable).

    The plane is first oriented so the camera centre is on its positive side (normal up, ``d >= 0``) and
    renormalised. ``X_cp = normalise(e_z - (e_z . n) n)``; if the optical axis is (nearly) perpendicular to the
    floor, ``X_cp`` is the projection of ``-e_y`` (image up) instead. ``Y_cp = n x X_cp``, ``Z_cp = n``.

    Args:
      plane: :class:`~floorjax.core.geometry.Plane` with ``normal (3,)``, ``offset ()``, camera frame.

    Returns:
      :class:`GroundFrame` (``ok`` False and an identity-like frame for a zero normal; ``status`` says which
      fallback was taken, :data:`GROUND_STATUS`).
    """
    n_raw, d_raw = plane.normal, plane.offset
    norm = jnp.linalg.norm(n_raw)
    ok = norm > 1e-6
    inv = jnp.where(ok, 1.0 / jnp.where(ok, norm, 1.0), 0.0)
    n, d = n_raw * inv, d_raw * inv
    s = jnp.where(d < 0, -1.0, 1.0)
    n, d = n * s, d * s
    n = jnp.where(ok, n, jnp.array([0.0, -1.0, 0.0], n.dtype))
    ez = jnp.array([0.0, 0.0, 1.0], n.dtype)
    up_img = jnp.array([0.0, -1.0, 0.0], n.dtype)
    x_fb, _ = _unit(up_img - jnp.dot(up_img, n) * n, jnp.array([1.0, 0.0, 0.0], n.dtype))
    x_axis, x_ok = _unit(ez - jnp.dot(ez, n) * n, x_fb)
    y_axis = jnp.cross(n, x_axis)
    rot = jnp.stack([x_axis, y_axis, n])
    status = jnp.where(ok, OK, DEGENERATE_PLANE) | jnp.where(x_ok | ~ok, OK, X_FROM_IMAGE_UP)
    return GroundFrame(Plane(n, d), rot, -d * n, ok, status.astype(jnp.int32))
