"""Calibrating a real camera from RGB-D frames (or organized clouds): height, pitch and roll of its mount.

Pipeline (:func:`calibrate_frames`, host driver; its stages are jitted and vmapped over frames):

1. **Floor without labels**, per frame: :func:`floorjax.depth.planes.detect_planes` (RANSAC + classification on
   every 4th pixel, refined on every pixel). Its floor only *selects* the candidate points: every ``stride``-th
   pixel within a generous band of it (``select_base`` m + ``select_sigmas`` sigma of the Kinect noise,
   :func:`floorjax.depth.noise.on_plane`).
2. **One pooled, robust, noise-weighted solve** of ``(height, pitch, roll)`` over the candidates of all frames (the
   camera is rigid on the robot, so the floor is one plane in the camera frame): optimistix Levenberg-Marquardt on
   the whitened residuals ``u_i = (n(pitch, roll) . p_i + height) / s_i`` with
   ``s_i = sqrt(f^2 + sigma_i^2)`` and ``sigma_i = 1.425e-3 z_i |n . p_i|`` the Kinect distance noise
   (:func:`floorjax.depth.noise.plane_tolerance` with base 0, one sigma): far points weigh less. Cauchy loss at
   ``cauchy_scale`` sigmas (mis-selected points, a box's foot, do not pull). ``f``, the floor's noise beside the
   Kinect model (carpet, the sensor's depth ripple: about 1 cm on the real Kinect frames, 2-3 mm on the PCL tiff
   frames), is **estimated from the residuals** (:func:`estimate_floor_sigma`, a median-based variance-components
   fit) and the solve repeated ``refine_rounds`` times from the last solution. A fixed 4 mm (the old default) let
   the near floor's many points dominate: 1 cm off a least-squares fit of the whole floor on home 2 and TUM desk 1.
3. **Uncertainty**: a cluster-robust sandwich (:func:`sandwich_std`) with the residuals of one image tile
   (``tile_px``) free to be correlated. The independent-residual Jacobian std (:func:`jacobian_std`, kept as
   ``std_iid``) is 10-100x too small on real depth, whose residuals are smooth over tens of pixels. A depth-scale
   bias common to the whole image is in neither.
4. **Per-frame solves** (the same solve on each frame's points alone, vmapped) for the ``FRAMES_DISAGREE`` check: a
   hand-held camera or a robot that tilted between frames has no single mount.

Sign conventions (:mod:`floorjax.calibrate.params`): height of the camera centre above the floor (m); pitch > 0
looks down; roll > 0 dips the image-right side towards the floor (clockwise seen from behind the camera). Camera
frame x right, y down, z forward.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.calibrate.costs import point_plane_distances, robust_residual
from floorjax.calibrate.params import PLANE_FIELDS, CalibParams, floor_plane, from_floor_plane
from floorjax.calibrate.solve import CalibResult, solve_least_squares
from floorjax.core.camera import RGBDFrame, depth_to_points
from floorjax.core.geometry import Plane
from floorjax.core.status import OK, StatusFlags
from floorjax.depth import noise
from floorjax.depth.planes import detect_planes

STATUS = StatusFlags(
    "calibrate",
    NO_FLOOR="no floor was found in any frame: the result is the default guess",
    FLOOR_TOO_SMALL="too few floor points, or the floor seen is too narrow, to constrain pitch and roll",
    FLOOR_TOO_FAR="the floor is seen only far away (median range above max_range): depth noise dominates",
    POORLY_CONSTRAINED="the Jacobian uncertainty exceeds the limits (height_std_max, angle_std_max_deg)",
    SOLVER_FAILED="the pooled solve did not converge",
    FRAMES_DISAGREE="per-frame solutions differ from the pooled one (the camera moved on its mount, or hand-held)",
)
NO_FLOOR, FLOOR_TOO_SMALL, FLOOR_TOO_FAR = STATUS.NO_FLOOR, STATUS.FLOOR_TOO_SMALL, STATUS.FLOOR_TOO_FAR
POORLY_CONSTRAINED, SOLVER_FAILED, FRAMES_DISAGREE = (STATUS.POORLY_CONSTRAINED, STATUS.SOLVER_FAILED,
                                                      STATUS.FRAMES_DISAGREE)


class FloorConfig(NamedTuple):
    """Settings of :func:`calibrate_frames` (metres unless said).

    Fields:
      stride: every ``stride``-th pixel per axis is a candidate (static).
      max_depth: candidates beyond this depth are dropped.
      select_base, select_sigmas: the candidate band around the detected floor (base + sigmas of Kinect noise).
      floor_sigma: depth-independent noise of a floor point (surface roughness, carpet, unmodelled depth error);
        with ``auto_sigma`` the smallest value the estimate may take.
      auto_sigma: estimate the depth-independent noise from the residuals (:func:`estimate_floor_sigma`) before
        each refinement round (static).
      refine_rounds: solves after the first, each from the last solution with the noise re-estimated (static).
      refine_base: > 0: before each refinement round the candidates are re-selected within ``refine_base`` m +
        3 sigma of the last solution (0: the first selection is kept).
      cauchy_scale: Cauchy scale in units of a point's sigma (2.0: chosen among 1.5, 2, 2.5, 3 on the 13 real
        frames, ``experiments/calibrate_real.py``; leave-one-dataset-out it picks 2.0 for five datasets, 1.5 for TUM).
      tile_px: side (pixels) of the image tiles whose residuals are taken as correlated by the uncertainty
        (:func:`sandwich_std`, static; 64: the size whose 2-std coverage on the real frames is nearest 95 %,
        ``experiments/calibrate_real.py``, among 16, 32, 64, 128; leave-one-dataset-out it gives 92 %).
      min_points: fewer pooled floor points -> ``FLOOR_TOO_SMALL``.
      min_spread: the floor's smaller in-plane standard deviation below this -> ``FLOOR_TOO_SMALL``.
      max_range: median distance of the floor points beyond this -> ``FLOOR_TOO_FAR``.
      height_std_max, angle_std_max_deg: Jacobian uncertainty limits -> ``POORLY_CONSTRAINED``.
      disagree_height, disagree_deg: a per-frame solution this far from the pooled one -> ``FRAMES_DISAGREE``.
      max_steps: solver iterations (static).
    """

    stride: int = 2
    max_depth: float = 6.0
    select_base: float = 0.04
    select_sigmas: float = 3.0
    floor_sigma: float = 0.004
    auto_sigma: bool = True
    refine_rounds: int = 2
    refine_base: float = 0.0
    cauchy_scale: float = 2.0
    tile_px: int = 64
    min_points: int = 500
    min_spread: float = 0.15
    max_range: float = 4.5
    height_std_max: float = 0.01
    angle_std_max_deg: float = 0.3
    disagree_height: float = 0.02
    disagree_deg: float = 1.0
    max_steps: int = 100


class FloorPoints(NamedTuple):
    """Candidate floor points of ``t`` frames: ``points (t, n, 3)`` camera frame (m, invalid rows 0), ``valid
    (t, n)``, ``sigma (t, n)`` the Kinect distance noise of each point (m), ``plane`` the detected floors
    (normal ``(t, 3)``, offset ``(t,)``), ``plane_ok (t,)`` and ``plane_status (t,)`` (:data:`floorjax.depth.planes.STATUS`), ``tile (t, n)`` int32 the
    image tile of each point (:func:`pixel_tiles`; :func:`angular_tiles` for a cloud) for :func:`sandwich_std`
    (None: one tile per frame)."""

    points: Float[Array, "t n 3"]
    valid: Bool[Array, "t n"]
    sigma: Float[Array, "t n"]
    plane: Plane
    plane_ok: Bool[Array, " t"]
    plane_status: Int[Array, " t"]
    tile: Int[Array, "t n"] | None = None


def pixel_tiles(height: int, width: int, stride: int, tile_px: int) -> np.ndarray:
    """``(n,)`` int32 tile index of each candidate of a ``height x width`` image sampled every ``stride`` pixels
    (row-major, as :func:`_select` flattens it): tiles of ``tile_px x tile_px`` pixels, row-major (host side)."""
    rows, cols = np.arange(0, height, stride), np.arange(0, width, stride)
    ntc = -(-width // tile_px)
    return ((rows[:, None] // tile_px) * ntc + cols[None, :] // tile_px).reshape(-1).astype(np.int32)


def angular_tiles(points: Float[Array, "n 3"], tile_px: int, focal_px: float = 525.0) -> Int[Array, " n"]:
    """Tile index of unorganized camera-frame points: the pixel tiles of a nominal ``focal_px`` camera, from the
    ray slopes ``x / z`` and ``y / z`` (an unorganized cloud has no pixel grid)."""
    z = jnp.where(points[:, 2] > 1e-6, points[:, 2], 1.0)
    a = tile_px / focal_px
    u = jnp.clip(jnp.floor(points[:, 0] / z / a), -64, 63).astype(jnp.int32) + 64
    v = jnp.clip(jnp.floor(points[:, 1] / z / a), -64, 63).astype(jnp.int32) + 64
    return v * 128 + u


def _select(depth, intr, plane: Plane, ok, cfg: FloorConfig):
    xyz, valid = depth_to_points(depth, intr, max_depth=cfg.max_depth)
    s = cfg.stride
    xyz, valid = xyz[::s, ::s].reshape(-1, 3), valid[::s, ::s].reshape(-1)
    on = noise.on_plane(xyz, valid, plane, cfg.select_base, cfg.select_sigmas) & ok
    sigma = noise.plane_tolerance(xyz, plane.normal, 0.0, 1.0)
    return jnp.where(on[:, None], xyz, 0.0), on, jnp.where(on, sigma, 0.0)


def frame_floor_points(keys, depth: Float[Array, "t h w"], rgb, intr, cfg: FloorConfig = FloorConfig()) -> FloorPoints:
    """Stage 1 for ``t`` frames of one camera (vmapped): the label-free floor of each frame
    (:func:`~floorjax.depth.planes.detect_planes`) and its candidate points. ``keys (t,)`` PRNG keys, ``depth
    (t, h, w)`` metres NaN = none, ``rgb (t, h, w, 3)`` uint8 (not used by the geometry), ``intr`` shared. Pure."""

    def one(k, d, c):
        fp = detect_planes(k, RGBDFrame(c, d, intr))
        pts, on, sig = _select(d, intr, fp.floor, fp.floor_ok, cfg)
        return pts, on, sig, fp.floor.normal, fp.floor.offset, fp.floor_ok, fp.status

    pts, on, sig, n, d, ok, st = jax.vmap(one)(keys, depth, rgb)
    _, h, w = depth.shape
    tile = jnp.asarray(pixel_tiles(h, w, cfg.stride, cfg.tile_px))
    tile = jnp.broadcast_to(tile, on.shape)
    return FloorPoints(pts, on, sig, Plane(n, d), ok, st, tile)


def cloud_floor_points(points: Float[Array, "n 3"], valid: Bool[Array, " n"], plane: Plane, ok,
                       cfg: FloorConfig = FloorConfig()) -> FloorPoints:
    """Stage 1 for one (unorganized) cloud whose floor was found by
    :func:`floorjax.depth.planes.detect_cloud_planes`: the candidates within the band of ``plane``, ``t = 1``."""
    ok = jnp.asarray(ok, bool)
    valid = valid & (points[:, 2] <= cfg.max_depth)
    on = noise.on_plane(points, valid, plane, cfg.select_base, cfg.select_sigmas) & ok
    sigma = noise.plane_tolerance(points, plane.normal, 0.0, 1.0)
    return FloorPoints(jnp.where(on[:, None], points, 0.0)[None], on[None], jnp.where(on, sigma, 0.0)[None],
                       Plane(plane.normal[None], jnp.asarray(plane.offset)[None]), ok[None],
                       jnp.zeros((1,), jnp.int32), angular_tiles(points, cfg.tile_px)[None])


# ------------------------------------------------------------------------------------------- weighted solve
class _WArgs(NamedTuple):
    points: Float[Array, "n 3"]
    valid: Bool[Array, " n"]
    sigma: Float[Array, " n"]
    floor_sigma: Float[Array, ""]
    scale: Float[Array, ""]


def _whitened(p: CalibParams, a: _WArgs):
    """Robust whitened residuals ``(n,)`` (not normalised by the count; invalid rows 0)."""
    d = point_plane_distances(p, jnp.where(a.valid[:, None], a.points, 0.0))
    s = jnp.sqrt(a.floor_sigma ** 2 + a.sigma ** 2)
    u = d / s
    return jnp.where(a.valid, robust_residual(u, "cauchy", a.scale), 0.0)


def _weighted_residuals(p: CalibParams, a: _WArgs):
    n = jnp.maximum(jnp.sum(a.valid), 1).astype(a.points.dtype)
    return _whitened(p, a) / jnp.sqrt(n)


def _plane_jacobian(params: CalibParams, args: _WArgs):
    """``(J (n, 3), r (n,))``: the robust whitened residuals and their Jacobian in (height, pitch, roll)."""
    y0 = jnp.stack([getattr(params, k) for k in PLANE_FIELDS])

    def r_of(y):
        return _whitened(params.replace(**{k: y[i] for i, k in enumerate(PLANE_FIELDS)}), args)

    return jax.jacfwd(r_of)(y0), r_of(y0)


def jacobian_std(params: CalibParams, args: _WArgs) -> Float[Array, "3"]:
    """``(height_std m, pitch_std rad, roll_std rad)`` from the Jacobian of the robust whitened residuals at
    ``params``: ``sqrt(diag(s^2 (J^T J)^-1))`` with ``s^2 = sum r^2 / (m - 3)`` (as ``scipy.optimize.curve_fit``):
    the uncertainty if every residual were independent. Depth residuals of neighbouring pixels are not (a real
    floor's residuals are correlated over tens of pixels), so this is far too small on real frames: see
    :func:`sandwich_std`. A singular ``J^T J`` gives large finite values, never NaN."""
    j, r = _plane_jacobian(params, args)
    dt = r.dtype
    m = jnp.sum(args.valid).astype(dt)
    s2 = jnp.sum(r * r) / jnp.maximum(m - 3.0, 1.0)
    jtj = j.T @ j + 1e-9 * jnp.eye(3, dtype=dt)
    cov = s2 * jnp.linalg.inv(jtj)
    std = jnp.sqrt(jnp.clip(jnp.diag(cov), 0.0, 1e6))
    return jnp.where(m > 3, std, 1e3)


def sandwich_std(params: CalibParams, args: _WArgs, tile: Int[Array, " n"]) -> Float[Array, "3"]:
    """Cluster-robust (sandwich) standard deviations ``(height m, pitch rad, roll rad)`` at ``params``.

    ``cov = A^-1 B A^-1 G / (G - 1)`` with ``A = J^T J`` (Gauss-Newton Hessian of the robust whitened residuals
    ``r``), ``B = sum_g s_g s_g^T`` and ``s_g = sum_{i in g} J_i^T r_i`` the score of tile ``g`` (``tile (n,)``
    int32 ids < n, e.g. :func:`pixel_tiles`; ``G`` tiles with points): residuals are allowed any correlation inside
    a tile and none across tiles (Liang & Zeger 1986), which is what a real depth floor needs (its residuals are
    smooth over tens of pixels: the per-point :func:`jacobian_std` is 10-100x too small there). Fewer than 4
    tiles, or a singular ``A``, give large finite values, never NaN. Pure."""
    j, r = _plane_jacobian(params, args)
    dt = r.dtype
    n = r.shape[0]
    v = args.valid
    g = jnp.where(v, jnp.clip(tile, 0, n - 1), 0)
    score = jax.ops.segment_sum(j * r[:, None], g, num_segments=n)  # (n, 3); invalid rows add r = 0
    cnt = jax.ops.segment_sum(v.astype(dt), g, num_segments=n)
    ng = jnp.sum(cnt > 0).astype(dt)
    a = j.T @ j + 1e-9 * jnp.eye(3, dtype=dt)
    b = score.T @ score * ng / jnp.maximum(ng - 1.0, 1.0)
    ai = jnp.linalg.inv(a)
    cov = ai @ b @ ai
    std = jnp.sqrt(jnp.clip(jnp.diag(cov), 0.0, 1e6))
    return jnp.where(ng >= 4, std, 1e3)


def estimate_floor_sigma(residual: Float[Array, " n"], valid: Bool[Array, " n"], sigma: Float[Array, " n"],
                         lo: float, hi: float = 0.1, steps: int = 24) -> Float[Array, ""]:
    """The depth-independent noise ``f`` (m) of the floor points: the ``f`` in ``[lo, hi]`` for which the median
    of ``residual^2 / (f^2 + sigma^2)`` is the median of a chi-square with one degree of freedom (0.455), i.e.
    a robust (median-based) variance-components fit of ``residual (n,)`` (m) given the Kinect noise ``sigma (n,)``
    (m); ``lo`` where even the Kinect noise alone over-explains the residuals. Bisection on ``log f`` (``steps``,
    static) of the fraction of points with ``residual^2 <= 0.455 (f^2 + sigma^2)``. Pure."""
    dt = residual.dtype
    r2, s2 = residual * residual, sigma * sigma
    m = jnp.maximum(jnp.sum(valid), 1).astype(dt)

    def frac(lf):
        return jnp.sum(valid & (r2 <= 0.455 * (jnp.exp(2.0 * lf) + s2))).astype(dt) / m

    def body(_, ab):
        a, b = ab
        c = 0.5 * (a + b)
        under = frac(c) < 0.5
        return jnp.where(under, c, a), jnp.where(under, b, c)

    a, b = jax.lax.fori_loop(0, steps, body, (jnp.log(jnp.asarray(lo, dt)), jnp.log(jnp.asarray(hi, dt))))
    return jnp.exp(0.5 * (a + b))


class FloorCalibration(NamedTuple):
    """Result of :func:`solve_pooled` / :func:`calibrate_frames`.

    Fields:
      result: the pooled :class:`CalibResult` (height, pitch, roll; yaw/x/y are the initial guess's, 0).
      std: ``(3,)`` standard deviations (height m, pitch rad, roll rad): the tile-clustered sandwich
        (:func:`sandwich_std`).
      std_iid: ``(3,)`` the same from the Jacobian alone (:func:`jacobian_std`, independent residuals).
      floor_sigma: the depth-independent noise used by the last solve (m; estimated with ``auto_sigma``).
      used: ``(t, n)`` bool, the candidates the last solve used (after the refinement's re-selection).
      per_frame: :class:`CalibResult` with a leading ``(t,)`` axis (each frame's points alone).
      per_frame_points: ``(t,)`` int32 floor points per frame.
      num_points: int32 pooled floor points.
      median_range: median distance (m) of the floor points from the camera.
      spread: the floor points' smaller in-plane standard deviation (m).
      status: int32 bit flags of :data:`STATUS`.
    """

    result: CalibResult
    std: Float[Array, "3"]
    std_iid: Float[Array, "3"]
    floor_sigma: Float[Array, ""]
    used: Bool[Array, "t n"]
    per_frame: CalibResult
    per_frame_points: Int[Array, " t"]
    num_points: Int[Array, ""]
    median_range: Float[Array, ""]
    spread: Float[Array, ""]
    status: Int[Array, ""]


def _init_from_planes(fp: FloorPoints) -> CalibParams:
    """Median (over frames with a floor) of the detected floors' height, pitch and roll; the default guess
    (0.5 m, level) when none has one."""
    p = from_floor_plane(fp.plane)
    ok = fp.plane_ok
    has = jnp.any(ok)

    def med(v, default):
        v = jnp.where(ok, v, jnp.nan)
        return jnp.where(has, jnp.nanmedian(jnp.where(has, v, 0.0)), default)

    return CalibParams(med(p.height, 0.5), med(p.pitch, 0.0), med(p.roll, 0.0))


def solve_pooled(fp: FloorPoints, cfg: FloorConfig = FloorConfig()) -> FloorCalibration:
    """Stages 2-4 on the candidates of all frames (pure; wrap in ``jax.jit`` with ``cfg`` static)."""
    dt = fp.points.dtype
    init = _init_from_planes(fp)
    sc = jnp.asarray(cfg.cauchy_scale, dt)
    fs = jnp.asarray(cfg.floor_sigma, dt)
    pts, cand, sig = fp.points.reshape(-1, 3), fp.valid.reshape(-1), fp.sigma.reshape(-1)
    n_per = fp.points.shape[1]
    tile = (fp.tile if fp.tile is not None else jnp.zeros(fp.valid.shape, jnp.int32))
    tile = (tile + jnp.arange(fp.valid.shape[0], dtype=jnp.int32)[:, None] * n_per).reshape(-1)
    valid = cand
    res = solve_least_squares(_weighted_residuals, init, _WArgs(pts, valid, sig, fs, sc), free=PLANE_FIELDS,
                              max_steps=cfg.max_steps)
    for _ in range(cfg.refine_rounds):  # static count: re-estimate the noise (and the band), solve again
        plane = floor_plane(res.params)
        r = jnp.where(cand, point_plane_distances(res.params, jnp.where(cand[:, None], pts, 0.0)), 0.0)
        sig = jnp.where(cand, noise.plane_tolerance(pts, plane.normal, 0.0, 1.0), 0.0)
        if cfg.refine_base > 0:
            valid = cand & (jnp.abs(r) <= cfg.refine_base + 3.0 * sig)
        if cfg.auto_sigma:
            fs = estimate_floor_sigma(r, valid, sig, cfg.floor_sigma)
        res = solve_least_squares(_weighted_residuals, res.params, _WArgs(pts, valid, sig, fs, sc),
                                  free=PLANE_FIELDS, max_steps=cfg.max_steps)
    flat = _WArgs(pts, valid, sig, fs, sc)
    std = sandwich_std(res.params, flat, tile)
    std_iid = jacobian_std(res.params, flat)
    fp = fp._replace(valid=valid.reshape(fp.valid.shape), sigma=sig.reshape(fp.sigma.shape))

    def one(pts, val, sig):
        return solve_least_squares(_weighted_residuals, res.params, _WArgs(pts, val, sig, fs, sc),
                                   free=PLANE_FIELDS, max_steps=cfg.max_steps)

    per = jax.vmap(one)(fp.points, fp.valid, fp.sigma)
    per_n = jnp.sum(fp.valid, axis=1).astype(jnp.int32)
    n_pts = jnp.sum(per_n).astype(jnp.int32)

    # geometry of the floor seen: range and in-plane spread
    rng = jnp.linalg.norm(flat.points, axis=-1)
    med_range = jnp.nanmedian(jnp.where(flat.valid, rng, jnp.nan))
    med_range = jnp.where(n_pts > 0, med_range, 0.0)
    w = flat.valid.astype(dt)
    nw = jnp.maximum(jnp.sum(w), 1.0)
    c = jnp.sum(flat.points * w[:, None], 0) / nw
    q = (flat.points - c) * w[:, None]
    cov = q.T @ q / nw
    ev = jnp.linalg.eigvalsh(cov)  # ascending: [normal, small in-plane, large in-plane]
    spread = jnp.sqrt(jnp.maximum(ev[1], 0.0))

    deg = jnp.pi / 180.0
    dh = jnp.abs(per.params.height - res.params.height)
    da = jnp.maximum(jnp.abs(per.params.pitch - res.params.pitch), jnp.abs(per.params.roll - res.params.roll))
    frame_used = per_n >= cfg.min_points
    disagree = jnp.any(frame_used & ((dh > cfg.disagree_height) | (da > cfg.disagree_deg * deg)))
    has_floor = jnp.any(fp.plane_ok) & (n_pts > 0)
    too_small = (n_pts < cfg.min_points) | (spread < cfg.min_spread)
    poor = (std[0] > cfg.height_std_max) | (jnp.max(std[1:]) > cfg.angle_std_max_deg * deg)
    status = (jnp.where(has_floor, OK, NO_FLOOR)
              | jnp.where(has_floor & too_small, FLOOR_TOO_SMALL, OK)
              | jnp.where(has_floor & (med_range > cfg.max_range), FLOOR_TOO_FAR, OK)
              | jnp.where(has_floor & poor, POORLY_CONSTRAINED, OK)
              | jnp.where(has_floor & ~res.converged, SOLVER_FAILED, OK)
              | jnp.where(has_floor & disagree, FRAMES_DISAGREE, OK)).astype(jnp.int32)
    res = res._replace(converged=res.converged & has_floor)
    return FloorCalibration(res, std, std_iid, fs, fp.valid, per, per_n, n_pts, med_range, spread, status)


_frame_points_jit = jax.jit(frame_floor_points, static_argnames="cfg")
_solve_jit = jax.jit(solve_pooled, static_argnames="cfg")


def calibrate_frames(key, frames, cfg: FloorConfig = FloorConfig()) -> tuple[FloorCalibration, FloorPoints]:
    """Height, pitch and roll of a camera from one or more RGB-D frames of it (host driver, notebook use).

    Args:
      key: PRNG key (the RANSAC samples of each frame's floor detection; split per frame).
      frames: a :class:`~floorjax.core.camera.RGBDFrame` or a sequence of them, all of one camera (same size
        and intrinsics), the camera rigid between them.
      cfg: :class:`FloorConfig` (hashable: static under jit).

    Returns:
      ``(FloorCalibration, FloorPoints)``; ``result.params.to_dict()`` gives the CLI's keys, ``STATUS.names``
      the status.
    """
    if isinstance(frames, RGBDFrame):
        frames = [frames]
    frames = list(frames)
    if not frames:
        raise ValueError("frames: expected at least one RGBDFrame, got none")
    intr = frames[0].intrinsics
    ref = tuple(float(getattr(intr, k)) for k in ("fx", "fy", "cx", "cy")) + (intr.width, intr.height)
    for i, f in enumerate(frames):
        if not isinstance(f, RGBDFrame):
            raise ValueError(f"frames[{i}]: expected an RGBDFrame, got {type(f).__name__}")
        got = tuple(float(getattr(f.intrinsics, k)) for k in ("fx", "fy", "cx", "cy")) + (f.intrinsics.width,
                                                                                           f.intrinsics.height)
        if not np.allclose(got, ref):
            raise ValueError(f"frames[{i}]: expected the intrinsics of frames[0] {ref} (one camera), got {got}")
    if not (isinstance(cfg.stride, int) and cfg.stride >= 1):
        raise ValueError(f"cfg.stride: expected an integer >= 1, got {cfg.stride!r}")
    depth = jnp.stack([jnp.asarray(f.depth, jnp.float32) for f in frames])
    rgb = jnp.stack([jnp.asarray(f.rgb) for f in frames])
    keys = jax.random.split(key, len(frames))
    fp = _frame_points_jit(keys, depth, rgb, intr, cfg=cfg)
    return _solve_jit(fp, cfg=cfg), fp


def calibrate_cloud(points, valid, plane: Plane, plane_ok, cfg: FloorConfig = FloorConfig()):
    """The same solve for one unorganized cloud and its detected floor (``t = 1``; host driver)."""
    fp = jax.jit(cloud_floor_points, static_argnames="cfg")(jnp.asarray(points, jnp.float32), jnp.asarray(valid, bool),
                                                             plane, plane_ok, cfg=cfg)
    return _solve_jit(fp, cfg=cfg), fp


def summary(cal: FloorCalibration) -> dict:
    """Host side: the JSON fields of a :class:`FloorCalibration` (metres, degrees)."""
    d = cal.result.params.to_dict()
    std = np.asarray(cal.std, np.float64)
    iid = np.asarray(cal.std_iid, np.float64)
    return {"height_m": round(d["height_m"], 6), "pitch_deg": round(d["pitch_deg"], 6),
            "roll_deg": round(d["roll_deg"], 6), "height_std_m": float(std[0]),
            "pitch_std_deg": float(np.degrees(std[1])), "roll_std_deg": float(np.degrees(std[2])),
            "iid_std": {"height_m": float(iid[0]), "pitch_deg": float(np.degrees(iid[1])),
                        "roll_deg": float(np.degrees(iid[2]))},
            "floor_sigma_m": float(cal.floor_sigma),
            "cost": float(cal.result.cost), "iterations": int(cal.result.iterations),
            "converged": bool(cal.result.converged), "floor_points": int(cal.num_points),
            "floor_median_range_m": float(cal.median_range), "floor_spread_m": float(cal.spread),
            "status": STATUS.to_json(cal.status)}
