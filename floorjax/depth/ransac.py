"""Vectorised RANSAC for planes (seed 001 section 2.2; seed 002 section 2.1 calls it on a band of points).

All ``K`` minimal samples are drawn at once (explicit key), turned into planes through three points, the
near-collinear ones rejected, and every hypothesis is scored against every usable point in one vectorised pass
(``lax.map`` over chunks of hypotheses bounds the memory to ``chunk x n`` distances). Each hypothesis gets an
inlier count and an MSAC score (truncated quadratic, Torr & Zisserman 2000: ``sum_i min(d_i^2, t^2)``, lower is
better). The best one is refined by total least squares (eigenvector of the inlier scatter) and re-scored; a
refinement is kept only when it does not worsen the score.

Planes are ``n . p + d = 0`` with a unit normal oriented towards the origin (the sensor in the camera frame),
i.e. ``d >= 0``. Distances and the threshold are metres.

Status (``PlaneFit.status``, int32 bit flags of :data:`STATUS`, :mod:`floorjax.core.status`): ``OK`` 0,
``TOO_FEW_POINTS`` (< 3 usable points), ``DEGENERATE`` (every sample was near-collinear; set alone, as fewer
than 3 points make every sample degenerate too). When the status is not OK the plane is all zeros
(``Plane.is_valid`` False), there are no inliers, and nothing is NaN.

Inlier tests use the package's one "on a plane" tolerance, :func:`floorjax.depth.noise.plane_tolerance`.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_range
from floorjax.core.chunks import chunk_for_budget, chunked_map
from floorjax.core.geometry import Plane, PointCloud, fit_plane_lstsq
from floorjax.core.status import OK, StatusFlags
from floorjax.depth import noise

STATUS = StatusFlags("ransac", TOO_FEW_POINTS="no plane: fewer than 3 usable points",
                     DEGENERATE="no plane: every minimal sample was degenerate (collinear points)")
TOO_FEW_POINTS, DEGENERATE = STATUS.TOO_FEW_POINTS, STATUS.DEGENERATE


def _f32(v):
    return jnp.asarray(v, jnp.float32)


class RansacConfig(eqx.Module):
    """RANSAC settings.

    Fields:
      distance: inlier threshold ``t`` (metres), array leaf.
      noise_sigmas: sigmas of the Kinect distance noise added to ``t`` by the range-aware threshold
        (:func:`floorjax.depth.noise.plane_tolerance`), array leaf; used only when ``range_aware``.
      min_sine: a sample is degenerate when the sine of its angle at the first point is below this, array leaf.
      num_hypotheses: ``K`` minimal samples (static).
      chunk: hypotheses scored together (static, :func:`floorjax.core.chunks.chunked_map`); None = as many as
        keep ``chunk * n`` near ``2**18`` distances (:func:`floorjax.core.chunks.chunk_for_budget`).
      refine_iterations: least-squares refinement rounds of the best hypothesis (static).
      select: ``"msac"`` (lowest truncated-quadratic cost, default) or ``"count"`` (most inliers, like PCL and
        Open3D; ties go to the lowest sample index) (static).
      range_aware: False (default): a point is an inlier when ``|d| <= t`` (PCL, Open3D). True: when
        ``|d| <=`` :func:`floorjax.depth.noise.plane_tolerance` ``(p, n, t, noise_sigmas)`` = ``t + noise_sigmas
        * 1.425e-3 z |n . p|``, i.e. the threshold grows with the depth noise of a structured-light sensor
        projected on the plane normal. On Kinect clouds this keeps a far wall, which depth quantisation splits
        into slabs ~7 cm apart at 5 m, one plane instead of five (static).
    """

    distance: Float[Array, ""] = eqx.field(converter=_f32, default=0.02)
    noise_sigmas: Float[Array, ""] = eqx.field(converter=_f32, default=1.0)
    min_sine: Float[Array, ""] = eqx.field(converter=_f32, default=1e-3)
    num_hypotheses: int = eqx.field(static=True, default=1000)
    chunk: int | None = eqx.field(static=True, default=None)
    refine_iterations: int = eqx.field(static=True, default=2)
    select: str = eqx.field(static=True, default="msac")
    range_aware: bool = eqx.field(static=True, default=False)


def validate(cfg: RansacConfig) -> RansacConfig:
    """Boundary checks: ValueError naming the field, the expectation and the value."""
    if not isinstance(cfg.num_hypotheses, int) or cfg.num_hypotheses < 1:
        raise ValueError(f"num_hypotheses: expected a positive int, got {cfg.num_hypotheses!r}")
    if cfg.chunk is not None and (not isinstance(cfg.chunk, int) or cfg.chunk < 1):
        raise ValueError(f"chunk: expected a positive int or None, got {cfg.chunk!r}")
    if not isinstance(cfg.refine_iterations, int) or cfg.refine_iterations < 0:
        raise ValueError(f"refine_iterations: expected an int >= 0, got {cfg.refine_iterations!r}")
    if cfg.select not in ("msac", "count"):
        raise ValueError(f"select: expected 'msac' or 'count', got {cfg.select!r}")
    check_range("distance", cfg.distance, 0.0, None, lo_open=True)
    check_range("min_sine", cfg.min_sine, 0.0, 1.0)
    check_range("noise_sigmas", cfg.noise_sigmas, 0.0, None)
    return cfg


class PlaneFit(NamedTuple):
    """Result of :func:`fit_plane`.

    Fields:
      plane: the refined best plane (unit normal towards the origin), zeros when ``status != OK``.
      inliers: ``(n,)`` bool, usable points within the threshold of ``plane``.
      num_inliers: int32.
      msac: float32 MSAC cost of ``plane`` (m^2, lower is better).
      rms: float32 RMS distance of the inliers (metres).
      num_points: int32 usable points (valid, finite, inside the mask).
      num_good_hypotheses: int32 non-degenerate samples.
      best_hypothesis: int32 index of the winning sample (before refinement).
      status: int32 bit flags of :data:`STATUS` (module docstring).
    """

    plane: Plane
    inliers: Bool[Array, " n"]
    num_inliers: Int[Array, ""]
    msac: Float[Array, ""]
    rms: Float[Array, ""]
    num_points: Int[Array, ""]
    num_good_hypotheses: Int[Array, ""]
    best_hypothesis: Int[Array, ""]
    status: Int[Array, ""]


def usable_points(cloud: PointCloud, mask=None) -> Bool[Array, " n"]:
    """Valid rows with finite coordinates (and inside ``mask`` when given)."""
    ok = cloud.valid & jnp.all(jnp.isfinite(cloud.xyz), axis=-1)
    return ok if mask is None else ok & mask


def sample_indices(key, usable: Bool[Array, " n"], num_samples: int) -> Int[Array, "k 3"]:
    """``(k, 3)`` point indices, each drawn uniformly from the usable points (probabilities usable / count).

    Implementation: the usable indices are compacted into a table (cumsum + scatter) and uniform integers in
    ``[0, count)`` index it, which is exact and costs O(n + k). With no usable point every index is 0.
    """
    n = usable.shape[0]
    count = jnp.sum(usable.astype(jnp.int32))
    pos = jnp.cumsum(usable.astype(jnp.int32)) - 1
    table = jnp.zeros((n,), jnp.int32).at[jnp.where(usable, pos, n)].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    u = jax.random.randint(key, (num_samples, 3), 0, jnp.maximum(count, 1))
    return table[u]


def planes_from_samples(triples: Float[Array, "k 3 3"], min_sine) -> tuple[Float[Array, "k 4"], Bool[Array, " k"]]:
    """Plane coefficients ``(k, 4)`` (unit normal towards the origin) through 3 points each, and ``ok (k,)``.

    A sample is degenerate (``ok`` False, coefficients 0) when two points coincide or the sine of the angle between
    ``b - a`` and ``c - a`` is below ``min_sine`` (near-collinear).
    """
    a, b, c = triples[:, 0], triples[:, 1], triples[:, 2]
    u, v = b - a, c - a
    nrm = jnp.cross(u, v)
    norm = jnp.linalg.norm(nrm, axis=-1)
    lu, lv = jnp.linalg.norm(u, axis=-1), jnp.linalg.norm(v, axis=-1)
    denom = lu * lv
    sine = jnp.where(denom > 0, norm / jnp.where(denom > 0, denom, 1.0), 0.0)
    ok = (norm > 1e-12) & (sine >= min_sine) & jnp.all(jnp.isfinite(triples), axis=(1, 2))
    n = jnp.where(ok[:, None], nrm / jnp.where(ok, norm, 1.0)[:, None], 0.0)
    d = -jnp.sum(n * a, axis=-1)
    s = jnp.where(d < 0, -1.0, 1.0)  # orient towards the origin
    coeffs = jnp.concatenate([n * s[:, None], (d * s)[:, None]], axis=-1)
    return jnp.where(ok[:, None], coeffs, 0.0), ok


def score_planes(coeffs: Float[Array, "k 4"], xyz: Float[Array, "n 3"], usable: Bool[Array, " n"], distance,
                 *, chunk: int | None = None, counts: bool = True, msac: bool = True, noise_coeff=None):
    """Inlier counts ``(k,)`` int32 and MSAC costs ``(k,)`` float32 (m^2) of ``k`` planes over the usable points.

    Args:
      coeffs: ``(k, 4)`` planes (unit normals). xyz: ``(n, 3)``. usable: ``(n,)`` bool. distance: threshold (m).
      chunk: hypotheses per chunk (static; default :func:`floorjax.core.chunks.chunk_for_budget`: ``chunk * n``
        near 2^18, at least 8).
      counts, msac: which scores to compute (static; each is one fused pass, the other is returned as None).
      noise_coeff: None (fixed threshold) or ``k`` of the range-aware threshold (``RansacConfig.range_aware``);
        then residuals are normalised by each point's threshold ``T_i``: cost ``t^2 sum min(d_i^2 / T_i^2, 1)``.

    Each chunk of hypotheses is one fused elementwise pass over the points laid out as ``(3, n)`` rows
    (:func:`floorjax.core.chunks.chunked_map`, so memory stays ``O(chunk * n)``). A point is an
    inlier when ``d^2 <= t^2``; the MSAC cost is ``sum_usable min(d^2, t^2)`` (unusable points are counted as
    outliers inside the pass, a constant subtracted afterwards, which costs less than a weight).
    """
    n = xyz.shape[0]
    c = chunk_for_budget(n) if chunk is None else chunk
    xt = jnp.where(usable[:, None], xyz, 0.0).T  # (3, n)
    t = jnp.asarray(distance, jnp.float32)
    t2 = t * t
    n_out = (n - jnp.sum(usable.astype(jnp.int32))).astype(jnp.float32)

    def d2_t2(h):  # h (c, 4) -> squared distances and squared thresholds, (c, n) each
        sp = h[:, 0:1] * xt[0] + h[:, 1:2] * xt[1] + h[:, 2:3] * xt[2]
        d = sp + h[:, 3:4]
        if noise_coeff is None:
            return d * d, t2
        tt = t + jnp.asarray(noise_coeff, jnp.float32) * xt[2] * jnp.abs(sp)
        return d * d, tt * tt

    out_cnt = out_cost = None
    if counts:
        def one_cnt(h):
            d2, tt2 = d2_t2(h)
            return jnp.sum((usable & (d2 <= tt2)).astype(jnp.int32), axis=1)

        out_cnt = chunked_map(one_cnt, coeffs, c)
    if msac:
        def one(h):
            d2, tt2 = d2_t2(h)
            if noise_coeff is not None:  # normalised residuals: every point costs at most t^2
                d2 = d2 * (t2 / tt2)
            return jnp.sum(jnp.where(usable & (d2 <= t2), d2, t2), axis=1)

        cost = chunked_map(one, coeffs, c) - n_out * t2
        out_cost = jnp.maximum(cost, 0.0)
    return out_cnt, out_cost


def point_thresholds(plane: Plane, xyz, cfg: RansacConfig):
    """Per-point inlier thresholds ``(n,)`` (metres) of ``plane``: ``t``, or, when range-aware,
    :func:`floorjax.depth.noise.plane_tolerance` with base ``t`` and ``cfg.noise_sigmas``."""
    t = jnp.asarray(cfg.distance, jnp.float32)
    if not cfg.range_aware:
        return jnp.broadcast_to(t, xyz.shape[:1])
    return noise.plane_tolerance(xyz, plane.normal, t, cfg.noise_sigmas)


def plane_inliers(plane: Plane, cloud: PointCloud, cfg: RansacConfig, *, mask=None) -> Bool[Array, " n"]:
    """``(n,)`` usable points within the (possibly range-aware) threshold of ``plane``."""
    usable = usable_points(cloud, mask)
    xyz = jnp.where(usable[:, None], cloud.xyz.astype(jnp.float32), 0.0)
    n, d = plane.normal, plane.offset
    dist = jnp.abs(xyz[:, 0] * n[0] + xyz[:, 1] * n[1] + xyz[:, 2] * n[2] + d)
    return usable & (dist <= point_thresholds(plane, xyz, cfg)) & plane.is_valid()


def _plane_stats(plane: Plane, xyz, usable, cfg: RansacConfig):
    n, d = plane.normal, plane.offset
    dist = jnp.abs(xyz[:, 0] * n[0] + xyz[:, 1] * n[1] + xyz[:, 2] * n[2] + d)
    ti = point_thresholds(plane, xyz, cfg)
    inl = usable & (dist <= ti)
    cnt = jnp.sum(inl.astype(jnp.int32))
    t = jnp.asarray(cfg.distance, jnp.float32)
    cost = jnp.sum(jnp.where(usable, jnp.minimum(dist * dist * (t * t) / (ti * ti), t * t), 0.0))
    rms = jnp.sqrt(jnp.sum(jnp.where(inl, dist * dist, 0.0)) / jnp.maximum(cnt, 1).astype(jnp.float32))
    return inl, cnt, cost, rms


def _oriented(plane: Plane) -> Plane:
    s = jnp.where(plane.offset < 0, -1.0, 1.0)
    return Plane(plane.normal * s, plane.offset * s)


def fit_plane_from_hypotheses(coeffs: Float[Array, "k 4"], good: Bool[Array, " k"], cloud: PointCloud,
                              cfg: RansacConfig, *, mask: Bool[Array, " n"] | None = None) -> PlaneFit:
    """Score given hypotheses on ``cloud``, pick the best, refine it (the deterministic half of :func:`fit_plane`).

    Args:
      coeffs: ``(k, 4)`` plane hypotheses (unit normals); good: ``(k,)`` which of them are usable.
      cloud: the points (metres); mask: optional ``(n,)`` restriction (e.g. a band around a prior floor plane).
    """
    xyz = cloud.xyz.astype(jnp.float32)
    usable = usable_points(cloud, mask)
    xyz = jnp.where(usable[:, None], xyz, 0.0)
    t = cfg.distance
    num_points = jnp.sum(usable.astype(jnp.int32))
    k = cfg.noise_sigmas * noise.KINECT_SIGMA_COEFF if cfg.range_aware else None
    if cfg.select == "count":  # most inliers, lowest index on ties (PCL / Open3D)
        cnt, _ = score_planes(coeffs, xyz, usable, t, chunk=cfg.chunk, counts=True, msac=False, noise_coeff=k)
        best = jnp.argmax(jnp.where(good, cnt, -1)).astype(jnp.int32)
    else:
        _, cost = score_planes(coeffs, xyz, usable, t, chunk=cfg.chunk, counts=False, msac=True, noise_coeff=k)
        best = jnp.argmin(jnp.where(good, cost, jnp.inf)).astype(jnp.int32)
    num_good = jnp.sum(good.astype(jnp.int32))
    h = coeffs[best]
    plane = Plane(h[:3], h[3])
    inl, n_in, c_in, rms = _plane_stats(plane, xyz, usable, cfg)

    def refine(carry, _):
        plane, inl, n_in, c_in, rms = carry
        cand = _oriented(fit_plane_lstsq(xyz, inl.astype(jnp.float32)))
        ok_c = cand.is_valid() & jnp.all(jnp.isfinite(cand.normal)) & jnp.isfinite(cand.offset)
        cand = Plane(jnp.where(ok_c, cand.normal, plane.normal), jnp.where(ok_c, cand.offset, plane.offset))
        i2, n2, c2, r2 = _plane_stats(cand, xyz, usable, cfg)
        better = ok_c & ((c2 <= c_in) if cfg.select == "msac" else ((n2 > n_in) | ((n2 == n_in) & (c2 <= c_in))))
        pick = lambda a, b: jnp.where(better, a, b)  # noqa: E731
        new = (Plane(pick(cand.normal, plane.normal), pick(cand.offset, plane.offset)),
               pick(i2, inl), pick(n2, n_in), pick(c2, c_in), pick(r2, rms))
        return new, None

    if cfg.refine_iterations > 0:
        (plane, inl, n_in, c_in, rms), _ = jax.lax.scan(refine, (plane, inl, n_in, c_in, rms), None,
                                                        length=cfg.refine_iterations)
    status = jnp.where(num_points < 3, TOO_FEW_POINTS, jnp.where(num_good == 0, DEGENERATE, OK)).astype(jnp.int32)
    good_fit = status == OK
    plane = Plane(jnp.where(good_fit, plane.normal, 0.0), jnp.where(good_fit, plane.offset, 0.0))
    return PlaneFit(
        plane=plane,
        inliers=inl & good_fit,
        num_inliers=jnp.where(good_fit, n_in, 0).astype(jnp.int32),
        msac=jnp.where(good_fit, c_in, 0.0),
        rms=jnp.where(good_fit, rms, 0.0),
        num_points=num_points.astype(jnp.int32),
        num_good_hypotheses=num_good.astype(jnp.int32),
        best_hypothesis=jnp.where(good_fit, best, -1).astype(jnp.int32),
        status=status,
    )


def fit_plane(key, cloud: PointCloud, cfg: RansacConfig, *, mask: Bool[Array, " n"] | None = None) -> PlaneFit:
    """Fit one plane by RANSAC + MSAC + least-squares refinement.

    Args:
      key: PRNG key (the result is deterministic for a given key).
      cloud: ``(n,)``-capacity cloud (metres); invalid / non-finite rows are ignored.
      cfg: :class:`RansacConfig` (``num_hypotheses``, ``chunk``, ``refine_iterations``, ``select`` static).
      mask: optional ``(n,)`` bool restricting the points that are sampled and scored, e.g. the points inside a
        band around a calibrated floor plane (seed 002) or those not yet explained by earlier planes.

    Returns:
      :class:`PlaneFit`. Pure and not jitted: wrap in ``jax.jit`` (``cfg`` is a pytree argument).
    """
    usable = usable_points(cloud, mask)
    idx = sample_indices(key, usable, cfg.num_hypotheses)
    xyz = jnp.where(usable[:, None], cloud.xyz.astype(jnp.float32), 0.0)
    coeffs, good = planes_from_samples(xyz[idx], cfg.min_sine)
    good = good & (jnp.sum(usable.astype(jnp.int32)) >= 3)
    return fit_plane_from_hypotheses(coeffs, good, cloud, cfg, mask=mask)


def fit_plane_checked(key, cloud: PointCloud, cfg: RansacConfig, *, mask=None) -> PlaneFit:
    """:func:`fit_plane` with boundary validation (ValueError for bad shapes, dtypes or settings)."""
    if not isinstance(cloud, PointCloud):
        raise ValueError(f"cloud: expected a PointCloud, got {type(cloud).__name__}")
    check_array("cloud.xyz", cloud.xyz, ndim=2, dtype_kind="f")
    if mask is not None:
        check_array("mask", mask, shape=(cloud.capacity,), dtypes=("bool",))
    validate(cfg)
    return fit_plane(key, cloud, cfg, mask=mask)


def refine_plane(plane: Plane, cloud: PointCloud, cfg: RansacConfig, *, iterations: int = 3,
                 mask: Bool[Array, " n"] | None = None) -> Plane:
    """Total-least-squares refinement of ``plane`` on (another, e.g. the full-resolution) cloud.

    Each of ``iterations`` (static) rounds refits the plane to the usable points within the (range-aware, if
    configured) threshold. An invalid plane, or one with fewer than 3 inliers, is returned unchanged.
    Used to refine planes found on a voxelized cloud against the original points.
    """
    usable = usable_points(cloud, mask)
    xyz = jnp.where(usable[:, None], cloud.xyz.astype(jnp.float32), 0.0)

    def step(p, _):
        dist = jnp.abs(xyz @ p.normal + p.offset)
        inl = usable & (dist <= point_thresholds(p, xyz, cfg)) & p.is_valid()
        cand = _oriented(fit_plane_lstsq(xyz, inl.astype(jnp.float32)))
        ok = cand.is_valid() & (jnp.sum(inl.astype(jnp.int32)) >= 3)
        return Plane(jnp.where(ok, cand.normal, p.normal), jnp.where(ok, cand.offset, p.offset)), None

    out, _ = jax.lax.scan(step, plane, None, length=iterations)
    return out
