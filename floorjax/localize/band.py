"""Dynamic threshold band around the calibrated floor, and the true ground plane inside it (paper 002, sec. 2.1).

During motion the camera vibrates, so the floor seen in a frame is tilted against the calibrated plane by a
few degrees: a floor point at horizontal range ``r`` from the robot moves off the calibrated plane by about
``r * tan(tilt)``. The paper's dynamic threshold is two planes placed symmetrically below and above the
calibrated plane whose distance from it grows with the distance from the robot (its Fig. 2); a point is kept
when

    ``|n_cal . p + d_cal| < t0 + k * r``,    ``r`` = horizontal range of ``p`` in the calibrated ground frame

(:func:`band_mask`; ``k`` is roughly the tangent of the largest tilt to tolerate). What survives is the floor
plus obstacles' feet and, further away, low obstacles; RANSAC restricted to the band (:func:`true_ground_plane`,
on :mod:`floorjax.depth.ransac`) then finds the frame's true ground plane, and its inliers over the whole cloud
(:mod:`floorjax.depth.ransac`'s range-aware threshold ``t + k_noise z |n . p|``: the Kinect depth noise projected on
the plane's normal) are the floor points.

The in-band RANSAC: :func:`floorjax.depth.ransac.sample_indices` draws ``num_hypotheses`` triples from the band,
:func:`floorjax.depth.ransac.planes_from_samples` makes the candidate planes, candidates more than ``max_tilt_deg``
from the calibrated normal are rejected here (the vibration prior: a box top or a wall cannot win), and
:func:`floorjax.depth.ransac.fit_plane_from_hypotheses` scores the rest on the band (MSAC) and refines the best by
total least squares. Everything is pure, NaN-free and fixed-shape; one frame per call.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, Key

from floorjax.core._checks import check_array, check_range
from floorjax.core.geometry import Plane, PointCloud
from floorjax.core.mount import GroundFrame
from floorjax.core.status import OK, StatusFlags
from floorjax.depth import ransac

#: status bit flags of ``BandResult.status`` (at most one is set: too few band points skip the hypothesis check)
STATUS = StatusFlags(
    "band",
    FEW_BAND_POINTS="fewer than min_points in the band: calibrated plane used",
    NO_HYPOTHESIS="no admissible hypothesis (or RANSAC failed): calibrated plane used",
)
STATUS_OK = OK
STATUS_FEW_BAND_POINTS = STATUS.FEW_BAND_POINTS
STATUS_NO_HYPOTHESIS = STATUS.NO_HYPOTHESIS

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731


def _default_ransac() -> ransac.RansacConfig:
    return ransac.RansacConfig(distance=0.02, noise_sigmas=3.5, num_hypotheses=128, range_aware=True)


class BandConfig(eqx.Module):
    """Band and in-band RANSAC settings.

    Static: ``min_points`` (band points needed to attempt the fit).
    Traced: ``t0_m`` and ``k`` (band half-width ``t0 + k r``, metres and m/m), ``max_range_m`` (points further
    than this horizontal range are not in the band), ``max_tilt_deg`` (largest angle between a hypothesis and the
    calibrated normal).
    ``ransac``: :class:`floorjax.depth.ransac.RansacConfig` (hypothesis count, inlier threshold, range-aware noise
    term; default 128 hypotheses, ``t = 2 cm``, ``k_noise = 0.005``, range-aware).
    """

    min_points: int = eqx.field(static=True, default=30)
    t0_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.04)
    k: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    max_range_m: Float[Array, ""] = eqx.field(converter=_f32, default=6.0)
    max_tilt_deg: Float[Array, ""] = eqx.field(converter=_f32, default=12.0)
    ransac: ransac.RansacConfig = eqx.field(default_factory=_default_ransac)


def validate(cfg: BandConfig) -> BandConfig:
    """Boundary checks of a concrete :class:`BandConfig` (ValueError naming the field)."""
    if not isinstance(cfg.min_points, int) or cfg.min_points < 3:
        raise ValueError(f"cfg.min_points: expected an int >= 3, got {cfg.min_points!r}")
    for name in ("t0_m", "k"):
        check_range(f"cfg.{name}", getattr(cfg, name), 0.0)
    check_range("cfg.max_range_m", cfg.max_range_m, 0.0, lo_open=True)
    check_range("cfg.max_tilt_deg", cfg.max_tilt_deg, 0.0, 90.0, lo_open=True)
    ransac.validate(cfg.ransac)
    return cfg


class BandResult(NamedTuple):
    """Result of :func:`true_ground_plane`.

    Fields:
      plane: the frame's ground plane (camera frame, unit normal up towards the camera, ``d > 0``).
      band: ``(n,)`` bool, points inside the dynamic band around the calibrated plane.
      floor: ``(n,)`` bool, inliers of ``plane`` (range-aware threshold) among all valid points.
      num_band, num_floor: int32 counts.
      tilt_deg: angle between ``plane`` and the calibrated plane (degrees).
      status: int32 bit flags of :data:`STATUS` (``STATUS_*``).
    """

    plane: Plane
    band: Bool[Array, " n"]
    floor: Bool[Array, " n"]
    num_band: Int[Array, ""]
    num_floor: Int[Array, ""]
    tilt_deg: Float[Array, ""]
    status: Int[Array, ""]


def horizontal_range(points: Float[Array, "n 3"], calib: GroundFrame) -> Float[Array, " n"]:
    """Horizontal distance (m) of camera-frame points from the robot (the calibrated ground frame's origin)."""
    g = calib.cam_to_ground(points)
    return jnp.sqrt(g[..., 0] ** 2 + g[..., 1] ** 2)


def band_mask(points: Float[Array, "n 3"], valid: Bool[Array, " n"], calib: GroundFrame, cfg: BandConfig):
    """The dynamic threshold band: ``(band (n,), range (n,))``, ``band = valid & |s| < t0 + k r & r <= max_range``
    with ``s`` the signed distance to the calibrated plane and ``r`` the horizontal range (m)."""
    s = calib.plane.signed_distance(points)
    r = horizontal_range(points, calib)
    band = valid & (jnp.abs(s) < cfg.t0_m + cfg.k * r) & (r <= cfg.max_range_m)
    return band, r


def true_ground_plane(key: Key, cloud: PointCloud, calib: GroundFrame, cfg: BandConfig) -> BandResult:
    """The frame's true ground plane: the dynamic band around the calibrated plane, then RANSAC inside it.

    Args:
      key: PRNG key (hypothesis sampling).
      cloud: :class:`~floorjax.core.geometry.PointCloud` ``xyz (n, 3)`` camera frame (m), ``valid (n,)``; an
        organised frame's ``to_cloud()`` keeps the pixel order, so the masks reshape to ``(h, w)``.
      calib: the calibrated :class:`~floorjax.core.mount.GroundFrame`.
      cfg: :class:`BandConfig`.

    Returns:
      :class:`BandResult`; without enough band points or an admissible hypothesis the calibrated plane is used
      (status says which) and ``floor`` is its inliers.
    """
    check_array("cloud.xyz", cloud.xyz, ndim=2)
    usable = ransac.usable_points(cloud)
    pts = jnp.where(usable[:, None], cloud.xyz.astype(jnp.float32), 0.0)
    cloud = PointCloud(pts, usable)
    band, _ = band_mask(pts, usable, calib, cfg)
    num_band = jnp.sum(band).astype(jnp.int32)

    rc = cfg.ransac
    idx = ransac.sample_indices(key, band, rc.num_hypotheses)
    coeffs, good = ransac.planes_from_samples(pts[idx], rc.min_sine)
    cos_max = jnp.cos(jnp.deg2rad(cfg.max_tilt_deg))
    good = good & (coeffs[:, :3] @ calib.plane.normal >= cos_max) & (num_band >= cfg.min_points)
    fit = ransac.fit_plane_from_hypotheses(coeffs, good, cloud, rc, mask=band)
    ok = (fit.status == ransac.OK) & jnp.any(good) & fit.plane.is_valid()
    ok = ok & (fit.plane.normal @ calib.plane.normal >= cos_max)
    plane = Plane(jnp.where(ok, fit.plane.normal, calib.plane.normal), jnp.where(ok, fit.plane.offset, calib.plane.offset))
    floor = ransac.plane_inliers(plane, cloud, rc)
    tilt = jnp.rad2deg(jnp.arccos(jnp.clip(plane.normal @ calib.plane.normal, -1.0, 1.0)))
    status = jnp.where(num_band < cfg.min_points, STATUS_FEW_BAND_POINTS, jnp.where(ok, STATUS_OK, STATUS_NO_HYPOTHESIS))
    return BandResult(plane, band, floor, num_band, jnp.sum(floor).astype(jnp.int32), tilt, status.astype(jnp.int32))
