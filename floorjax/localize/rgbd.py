"""The RGB-D front end of ground-edge localization (paper 002): depth frame -> ground edges -> particle filter.

Per frame (:func:`frame_edges`, pure, jit-able, vmappable over frames):

1. depth image -> organised camera-frame cloud (:func:`~floorjax.core.camera.depth_to_points`);
2. dynamic threshold band around the calibrated floor and RANSAC inside it -> the frame's true ground plane and
   its floor points (:func:`~floorjax.localize.band.true_ground_plane`);
3. the ground-plane frame of the true plane (:func:`~floorjax.core.mount.ground_frame`) and the floor points in it;
4. floor-region boundary minus field-of-view / range / occlusion edges -> fixed-capacity
   :class:`~floorjax.localize.edges.EdgePoints` in the robot frame
   (:func:`~floorjax.localize.ground_edges.extract_ground_edges`).

Sequences (:func:`sequence_edges`, :func:`run_sequence`): the per-frame step vmapped over ``t`` depth frames with
pre-split keys, then :func:`floorjax.particle_filter.run` over the odometry and the edges.

The camera mount (:func:`mount_from_extrinsics`) places the ground frame in the robot frame. With the synthetic
rig's conventions (:class:`~floorjax.synth.CameraExtrinsics`) the ground frame's origin is the camera's foot at
``(x_m, y_m)`` and its x axis (the optical axis projected on the floor) points at ``yaw``; height, pitch and
roll do not move it.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, Key

from floorjax.core._checks import check_array
from floorjax.core.camera import Intrinsics, depth_to_points
from floorjax.core.geometry import Plane, PointCloud
from floorjax.core.mount import GroundFrame, ground_frame
from floorjax.core.pose import Pose2
from floorjax.localize import band as band_mod
from floorjax.localize import ground_edges as ge_mod
from floorjax.localize import particle_filter as pf
from floorjax.localize.distance_field import DistanceField
from floorjax.localize.edges import EdgePoints


class FrontEndConfig(eqx.Module):
    """Per-frame front-end settings: ``band`` (:class:`~floorjax.localize.band.BandConfig`) and ``edges``
    (:class:`~floorjax.localize.ground_edges.EdgeConfig`)."""

    band: band_mod.BandConfig = eqx.field(default_factory=band_mod.BandConfig)
    edges: ge_mod.EdgeConfig = eqx.field(default_factory=ge_mod.EdgeConfig)


def validate(cfg: FrontEndConfig) -> FrontEndConfig:
    band_mod.validate(cfg.band)
    ge_mod.validate(cfg.edges)
    return cfg


class FrameEdges(NamedTuple):
    """Result of :func:`frame_edges` (a leading ``t`` axis when vmapped).

    Fields:
      edges: :class:`~floorjax.localize.edges.EdgePoints` (robot frame, m).
      plane: the frame's true ground plane (camera frame).
      floor: ``(h, w)`` bool floor pixels (inliers of ``plane``).
      num_band, num_floor, num_edges: int32 counts.
      tilt_deg: angle between the true and the calibrated plane (degrees).
      status: int32 bit flags of :data:`floorjax.localize.band.STATUS` (the front end's only degraded stage).
    """

    edges: EdgePoints
    plane: Plane
    floor: Bool[Array, "h w"]
    num_band: Int[Array, ""]
    num_floor: Int[Array, ""]
    num_edges: Int[Array, ""]
    tilt_deg: Float[Array, ""]
    status: Int[Array, ""]


def mount_from_extrinsics(extrinsics) -> Pose2:
    """Ground frame in the robot frame for a camera mounted as :class:`floorjax.core.mount.CameraExtrinsics`:
    ``(x_m, y_m, yaw)`` (m, m, rad); the optical axis' projection on the floor points at the mount's yaw for
    any pitch and roll."""
    return Pose2.from_xyt(extrinsics.x_m, extrinsics.y_m, jnp.deg2rad(extrinsics.yaw_deg))


def frame_edges(
    key: Key, depth: Float[Array, "h w"], intr: Intrinsics, calib: GroundFrame, cfg: FrontEndConfig,
    *, mount: Pose2 | None = None,
) -> FrameEdges:
    """Ground edges of one depth frame (pure; wrap in ``jax.jit``, vmap over ``(key, depth)``).

    Args:
      key: PRNG key (RANSAC hypotheses).
      depth: ``(h, w)`` float32 z-depth (m), NaN = no reading.
      intr: intrinsics (``width``/``height`` static).
      calib: calibrated :class:`~floorjax.core.mount.GroundFrame` (from
        :func:`floorjax.localize.floorcal.calibrate_floor`).
      cfg: :class:`FrontEndConfig`.
      mount: ground frame in the robot frame (default identity).

    Returns:
      :class:`FrameEdges`.
    """
    check_array("depth", depth, shape=(intr.height, intr.width), dtype_kind="f")
    h, w = intr.height, intr.width
    xyz, valid = depth_to_points(depth, intr)
    res = band_mod.true_ground_plane(key, PointCloud(xyz.reshape(h * w, 3), valid.reshape(h * w)), calib, cfg.band)
    frame = ground_frame(res.plane)
    floor = res.floor.reshape(h, w)
    pg = frame.cam_to_ground(xyz)
    out = ge_mod.extract_ground_edges(pg, floor, frame, intr, cfg.edges, mount=mount, depth=depth)
    return FrameEdges(out.edges, res.plane, floor, res.num_band, res.num_floor, out.edges.num_valid.astype(jnp.int32),
                      res.tilt_deg, res.status)


def sequence_edges(key: Key, depths: Float[Array, "t h w"], intr: Intrinsics, calib: GroundFrame,
                   cfg: FrontEndConfig, *, mount: Pose2 | None = None) -> FrameEdges:
    """:func:`frame_edges` over ``t`` frames (``jax.vmap`` with keys pre-split from ``key``)."""
    check_array("depths", depths, ndim=3, dtype_kind="f")
    keys = jax.random.split(key, depths.shape[0])
    return jax.vmap(lambda k, d: frame_edges(k, d, intr, calib, cfg, mount=mount))(keys, depths)


class SequenceResult(NamedTuple):
    """Result of :func:`run_sequence`: final :class:`~floorjax.localize.particle_filter.PFState`, the stacked
    :class:`~floorjax.localize.particle_filter.PFInfo` ``(t, ...)`` and the per-frame :class:`FrameEdges` ``(t, ...)``."""

    state: pf.PFState
    info: pf.PFInfo
    frames: FrameEdges


def run_sequence(
    key: Key,
    state: pf.PFState,
    depths: Float[Array, "t h w"],
    odoms: Float[Array, "t 3"],
    intr: Intrinsics,
    calib: GroundFrame,
    field: DistanceField,
    pf_cfg: pf.PFConfig,
    cfg: FrontEndConfig,
    *,
    mount: Pose2 | None = None,
) -> SequenceResult:
    """A depth sequence through the whole pipeline: edges of every frame, then the particle filter.

    Args:
      key: PRNG key (split into front-end and filter keys).
      state: initial :class:`~floorjax.localize.particle_filter.PFState` (``init_uniform`` / ``init_gaussian`` / ...).
      depths: ``(t, h, w)`` depth frames (m, NaN = none).
      odoms: ``(t, 3)`` odometry ``(dx, dy, dtheta)`` of frame ``k``'s robot pose in frame ``k-1``'s robot frame
        (row 0: motion before the first frame, usually zeros).
      intr, calib, cfg, mount: as in :func:`frame_edges`.
      field: the map's :class:`~floorjax.localize.distance_field.DistanceField`.
      pf_cfg: :class:`~floorjax.localize.particle_filter.PFConfig`.

    Returns:
      :class:`SequenceResult`.
    """
    check_array("odoms", odoms, shape=(depths.shape[0], 3))
    k_front, k_pf = jax.random.split(key)
    frames = sequence_edges(k_front, depths, intr, calib, cfg, mount=mount)
    final, info = pf.run(k_pf, state, odoms, frames.edges, field, pf_cfg)
    return SequenceResult(final, info, frames)
