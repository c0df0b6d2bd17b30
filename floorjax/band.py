"""Dynamic threshold band around the calibrated floor, and the true ground plane inside it (paper 002, sec. 2.1).

During motion the camera vibrates, so the floor seen in a frame is tilted against the calibrated plane by a
few degrees: a floor point at horizontal range ``r`` from the robot moves off the calibrated plane by about
``r * tan(tilt)``. The paper's dynamic threshold is two planes placed symmetrically below and above the
calibrated plane whose distance from it grows with the distance from the robot (its Fig. 2); a point is kept
when

    ``|n_cal . p + d_cal| < t0 + k * r``,    ``r`` = horizontal range of ``p`` in the calibrated ground frame

(:func:`band_mask`; ``k`` is roughly the tangent of the largest tilt to tolerate). What survives is the floor
plus obstacles' feet and, further away, low obstacles; a RANSAC restricted to the band (:func:`true_ground_plane`)
then finds the frame's true ground plane, and its inliers (range-dependent tolerance ``a + b r^2``, the growth
of Kinect depth noise) are the floor points.

The RANSAC on the band: ``num_hypotheses`` (static) triples of band points drawn uniformly from the band (one
cumulative sum, then sorted lookups: no per-hypothesis pass over the cloud), candidate planes from cross
products, hypotheses more than ``max_tilt_deg`` from the calibrated normal or degenerate (collinear) rejected,
every hypothesis scored on all band points at once (a ``(hypotheses, n)`` matrix), the best refitted by total
least squares on its inliers. Everything is pure, NaN-free and fixed-shape; one frame per call.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, Key

from ._checks import check_array, check_range
from .floorcal import GroundFrame
from .geometry import Plane, PointCloud, fit_plane_lstsq

STATUS_OK = 0
STATUS_FEW_BAND_POINTS = 1  #: fewer than ``min_points`` in the band: calibrated plane used
STATUS_NO_HYPOTHESIS = 2  #: no admissible hypothesis: calibrated plane used

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731


class BandConfig(eqx.Module):
    """Band and in-band RANSAC settings.

    Static: ``num_hypotheses``; ``min_points`` (band points needed to attempt the fit).
    Traced: ``t0_m`` and ``k`` (band half-width ``t0 + k r``, metres and m/m), ``max_range_m`` (points further
    than this horizontal range are not in the band), ``inlier_a_m`` and ``inlier_b`` (inlier tolerance
    ``a + b r^2``, m and 1/m), ``max_tilt_deg`` (largest angle between a hypothesis and the calibrated normal).
    """

    num_hypotheses: int = eqx.field(static=True, default=64)
    min_points: int = eqx.field(static=True, default=30)
    t0_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.04)
    k: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    max_range_m: Float[Array, ""] = eqx.field(converter=_f32, default=6.0)
    inlier_a_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.012)
    inlier_b: Float[Array, ""] = eqx.field(converter=_f32, default=0.004)
    max_tilt_deg: Float[Array, ""] = eqx.field(converter=_f32, default=12.0)


def validate(cfg: BandConfig) -> BandConfig:
    """Boundary checks of a concrete :class:`BandConfig` (ValueError naming the field)."""
    for name in ("num_hypotheses", "min_points"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"cfg.{name}: expected a positive int, got {v!r}")
    for name in ("t0_m", "k", "inlier_b"):
        check_range(f"cfg.{name}", getattr(cfg, name), 0.0)
    for name in ("max_range_m", "inlier_a_m"):
        check_range(f"cfg.{name}", getattr(cfg, name), 0.0, lo_open=True)
    check_range("cfg.max_tilt_deg", cfg.max_tilt_deg, 0.0, 90.0, lo_open=True)
    return cfg


class BandResult(NamedTuple):
    """Result of :func:`true_ground_plane`.

    Fields:
      plane: the frame's ground plane (camera frame, unit normal up towards the camera, ``d > 0``).
      band: ``(n,)`` bool, points inside the dynamic band around the calibrated plane.
      floor: ``(n,)`` bool, inliers of ``plane`` (range-dependent tolerance) among the valid points.
      num_band, num_floor: int32 counts.
      tilt_deg: angle between ``plane`` and the calibrated plane (degrees).
      status: int32 ``STATUS_*``.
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


def _hypotheses(key, points, band, num):
    """``num`` candidate planes from triples of band points: ``(normals (num, 3), offsets (num,), ok (num,))``."""
    count = jnp.sum(band).astype(jnp.int32)
    cdf = jnp.cumsum(band.astype(jnp.int32))
    ranks = jax.random.randint(key, (num, 3), 0, jnp.maximum(count, 1))
    idx = jnp.searchsorted(cdf, ranks + 1, side="left", method="scan_unrolled")
    idx = jnp.clip(idx, 0, points.shape[0] - 1)
    p = points[idx]  # (num, 3, 3)
    nrm = jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = jnp.linalg.norm(nrm, axis=-1)
    distinct = (idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])
    ok = (ln > 1e-9) & distinct
    n = jnp.where(ok[:, None], nrm / jnp.where(ok, ln, 1.0)[:, None], 0.0)
    d = -jnp.sum(n * p[:, 0], axis=-1)
    s = jnp.where(d < 0, -1.0, 1.0)  # camera (origin) on the positive side
    return n * s[:, None], d * s, ok


def true_ground_plane(key: Key, cloud: PointCloud, calib: GroundFrame, cfg: BandConfig) -> BandResult:
    """The frame's true ground plane: the dynamic band around the calibrated plane, then RANSAC inside it.

    Args:
      key: PRNG key (hypothesis sampling).
      cloud: :class:`~floorjax.geometry.PointCloud` ``xyz (n, 3)`` camera frame (m), ``valid (n,)``; an
        organised frame's ``to_cloud()`` keeps the pixel order, so the masks reshape to ``(h, w)``.
      calib: the calibrated :class:`~floorjax.floorcal.GroundFrame`.
      cfg: :class:`BandConfig`.

    Returns:
      :class:`BandResult`; without enough band points or an admissible hypothesis the calibrated plane is used
      (status says which) and ``floor`` is its inliers.
    """
    check_array("cloud.xyz", cloud.xyz, ndim=2)
    pts = jnp.where(cloud.valid[:, None], cloud.xyz, 0.0)
    band, r = band_mask(pts, cloud.valid, calib, cfg)
    num_band = jnp.sum(band).astype(jnp.int32)
    tol = cfg.inlier_a_m + cfg.inlier_b * r * r  # (n,)

    n_h, d_h, ok_h = _hypotheses(key, pts, band, cfg.num_hypotheses)
    cos_max = jnp.cos(jnp.deg2rad(cfg.max_tilt_deg))
    ok_h = ok_h & (n_h @ calib.plane.normal >= cos_max)
    dist = jnp.abs(pts @ n_h.T + d_h)  # (n, H)
    score = jnp.sum((dist < tol[:, None]) & band[:, None], axis=0)
    score = jnp.where(ok_h, score, -1)
    best = jnp.argmax(score)
    any_ok = jnp.any(ok_h)
    inl = band & (dist[:, best] < tol)
    refit = fit_plane_lstsq(pts, inl.astype(jnp.float32)).oriented_towards(jnp.zeros(3))
    good = any_ok & (num_band >= cfg.min_points) & refit.is_valid() & (jnp.sum(inl) >= 3)
    good = good & (refit.normal @ calib.plane.normal >= cos_max)
    plane = Plane(jnp.where(good, refit.normal, calib.plane.normal), jnp.where(good, refit.offset, calib.plane.offset))
    floor = cloud.valid & (jnp.abs(plane.signed_distance(pts)) < tol)
    tilt = jnp.rad2deg(jnp.arccos(jnp.clip(plane.normal @ calib.plane.normal, -1.0, 1.0)))
    status = jnp.where(num_band < cfg.min_points, STATUS_FEW_BAND_POINTS, jnp.where(good, STATUS_OK, STATUS_NO_HYPOTHESIS))
    return BandResult(plane, band, floor, num_band, jnp.sum(floor).astype(jnp.int32), tilt, status.astype(jnp.int32))
