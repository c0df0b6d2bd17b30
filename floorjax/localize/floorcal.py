"""Floor calibration from a chessboard on the floor, and the ground-plane frame (paper 002, section 2.1).

Calibration: the robot stands still with a chessboard lying on the floor in view. The board's inner corners are
found on the colour image (``cv2.findChessboardCorners`` + ``cv2.cornerSubPix``, :func:`detect_corners`), their
depths are read from the registered depth image (:func:`corner_points`) and a plane is fitted to them by least
squares with optimistix's Levenberg-Marquardt (:func:`fit_plane`). Cameras without depth at the board use the
PnP route (:func:`calibrate_pnp`: ``cv2.solvePnP`` with the known square size; the board plane is the floor).
:func:`calibrate_floor` runs either route on one frame.

Plane conventions (:class:`~floorjax.core.geometry.Plane`, camera frame x right, y down, z forward, metres): the
calibrated floor ``n . p + d = 0`` has its unit normal pointing **up**, towards the camera, so ``d > 0`` is the
camera's height above the floor.

The calibrated floor's ground-plane frame (the paper's ``(X_cp, Y_cp, Z_cp)``, "/viewpoint_projection" of its
Fig. 3: x forward, y left, z up, origin at the camera's foot) is :class:`floorjax.core.mount.GroundFrame`, the one
top-down frame of floorjax (defined in :mod:`floorjax.core.mount`).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_range
from floorjax.core.camera import Intrinsics, pixel_rays
from floorjax.core.geometry import Plane, fit_plane_lstsq
from floorjax.core.mount import GroundFrame, ground_frame
from floorjax.core.status import OK, StatusFlags

#: status bit flags of ``PlaneFit.status`` / ``Calibration.status``
STATUS = StatusFlags(
    "floorcal",
    TOO_FEW_POINTS="fewer than 3 usable corners",
    SOLVER_FAILED="the solver did not report success (max steps or non-finite); the plane is its last iterate",
    NOT_FOUND="the chessboard was not detected",
)
STATUS_OK = OK
STATUS_TOO_FEW_POINTS = STATUS.TOO_FEW_POINTS
STATUS_SOLVER_FAILED = STATUS.SOLVER_FAILED
STATUS_NOT_FOUND = STATUS.NOT_FOUND  # host wrappers only

METHODS = ("depth", "pnp", "auto")
RESIDUALS = ("depth", "point")

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731


# --------------------------------------------------------------------------------------- corners (host, OpenCV)


def detect_corners(rgb: np.ndarray, pattern_size: tuple[int, int], *, window: int = 5):
    """Chessboard inner corners on an RGB image (host side, OpenCV).

    ``cv2.findChessboardCorners`` refined by ``cv2.cornerSubPix``; when it fails (small, foreshortened and
    slightly rotated boards defeat its quad detector), ``cv2.findChessboardCornersSB`` (sub-pixel by itself).

    Args:
      rgb: ``(h, w, 3)`` uint8, RGB order (or ``(h, w)`` grey).
      pattern_size: ``(cols - 1, rows - 1)`` inner corners per row and column (OpenCV's ``patternSize``).
      window: half size of the ``cornerSubPix`` search window (pixels); shrunk for small boards.

    Returns:
      ``(uv, found)``: ``uv (n, 2)`` float32 pixel coordinates (column, row; OpenCV's corner order, row-major over
      ``pattern_size``) with ``n = prod(pattern_size)``, zeros when not found; ``found`` bool.
    """
    img = np.asarray(rgb)
    check_array("rgb", img, ndim=(2, 3), dtypes=("uint8",))
    pw, ph = (int(v) for v in pattern_size)
    if pw < 2 or ph < 2:
        raise ValueError(f"pattern_size: expected at least (2, 2) inner corners, got {pattern_size}")
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, (pw, ph), flags=flags)
    n = pw * ph
    if not found or corners is None or len(corners) != n:
        # small, strongly foreshortened boards that are slightly rotated defeat the quad detector; the
        # sector-based detector finds them (its corners are already sub-pixel accurate)
        found, corners = cv2.findChessboardCornersSB(grey, (pw, ph), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if not found or corners is None or len(corners) != n:
            return np.zeros((n, 2), np.float32), False
        return corners.reshape(n, 2).astype(np.float32), True
    c = corners.reshape(-1, 1, 2).astype(np.float32)
    # the sub-pixel window must stay inside one square: at most ~ half the smallest corner spacing
    grid = c.reshape(ph, pw, 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(), np.linalg.norm(np.diff(grid, axis=0), axis=-1).min())
    win = int(max(1, min(window, np.floor(spacing / 2.0) - 1)))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    c = cv2.cornerSubPix(grey, c, (win, win), (-1, -1), crit)
    return c.reshape(n, 2).astype(np.float32), True


def board_object_points(pattern_size: tuple[int, int], square_m: float) -> np.ndarray:
    """Inner corners in the board's own frame ``(n, 3)`` float64 (z = 0), in OpenCV's detection order:
    corner ``(i, j)`` (``i`` along the first pattern dimension) at ``(i s, j s, 0)``, index ``j * pw + i``."""
    pw, ph = (int(v) for v in pattern_size)
    if not square_m > 0:
        raise ValueError(f"square_m: expected > 0, got {square_m}")
    jj, ii = np.meshgrid(np.arange(ph), np.arange(pw), indexing="ij")
    return np.stack([ii.ravel() * square_m, jj.ravel() * square_m, np.zeros(pw * ph)], -1).astype(np.float64)


# -------------------------------------------------------------------------------------- corners -> 3-D points


def sample_depth(depth: Float[Array, "h w"], uv: Float[Array, "n 2"]):
    """Depth (m) at sub-pixel positions by bilinear interpolation of the **inverse** depth over the valid
    neighbours (inverse depth is affine in the pixel coordinates on a plane, so this is exact on the floor).

    Args:
      depth: ``(h, w)`` float32 metres, NaN / <= 0 = no reading.
      uv: ``(n, 2)`` pixel coordinates (column, row; pixel centres at integers).

    Returns:
      ``(z (n,), valid (n,))``: ``valid`` needs at least one of the four neighbours with a reading (their
      weights renormalised) and ``uv`` inside the image; ``z`` is 0 where invalid.
    """
    h, w = depth.shape
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u = jnp.where(inside, u, 0.0)
    v = jnp.where(inside, v, 0.0)
    u0 = jnp.clip(jnp.floor(u), 0, max(w - 2, 0)).astype(jnp.int32)
    v0 = jnp.clip(jnp.floor(v), 0, max(h - 2, 0)).astype(jnp.int32)
    fu, fv = jnp.clip(u - u0, 0.0, 1.0), jnp.clip(v - v0, 0.0, 1.0)
    good = jnp.isfinite(depth) & (depth > 0)
    inv = jnp.where(good, 1.0 / jnp.where(good, depth, 1.0), 0.0)
    acc = jnp.zeros_like(u)
    wsum = jnp.zeros_like(u)
    for dv, du, wt in ((0, 0, (1 - fu) * (1 - fv)), (0, 1, fu * (1 - fv)), (1, 0, (1 - fu) * fv), (1, 1, fu * fv)):
        vv, uu = jnp.minimum(v0 + dv, h - 1), jnp.minimum(u0 + du, w - 1)
        g = good[vv, uu]
        acc = acc + jnp.where(g, wt * inv[vv, uu], 0.0)
        wsum = wsum + jnp.where(g, wt, 0.0)
    valid = inside & (wsum > 1e-6) & (acc > 0)
    z = jnp.where(valid, wsum / jnp.where(valid, acc, 1.0), 0.0)
    return z, valid


def corner_points(uv: Float[Array, "n 2"], depth: Float[Array, "h w"], intr: Intrinsics, found=True):
    """Chessboard corners with their depths -> camera-frame 3-D points.

    Returns ``(xyz (n, 3), valid (n,))`` (metres; invalid rows are 0): ``xyz = z * pixel_rays(uv)`` with ``z`` from
    :func:`sample_depth`; ``found`` (bool, e.g. from :func:`detect_corners`) masks every corner when False."""
    z, valid = sample_depth(depth, uv)
    valid = valid & jnp.asarray(found)
    xyz = pixel_rays(uv, intr) * z[:, None]
    return jnp.where(valid[:, None], xyz, 0.0), valid


# ---------------------------------------------------------------------------------------- least-squares plane


class PlaneFitConfig(eqx.Module):
    """Least-squares plane fit (optimistix Levenberg-Marquardt).

    Static:
      residual: ``"depth"`` (default) -- per corner ``(z_i - z_plane(ray_i)) / sigma(z_i)``: the measured depth
        against the depth at which the corner's ray meets the plane, ``z_plane = -d / (n . ray)``, in units of the
        Kinect depth noise ``sigma(z) = a + b (z - z0)^2``; the maximum-likelihood fit when the corner pixels are
        exact and the depth is noisy. ``"point"`` -- orthogonal distances ``n . p_i + d`` (total least squares).
      max_steps: iteration limit of the solver.
      rtol, atol: solver tolerances.
    Traced:
      sigma_a, sigma_b, sigma_z0: the depth noise model (m, 1/m, m) of the ``"depth"`` residual.
    """

    residual: str = eqx.field(static=True, default="depth")
    max_steps: int = eqx.field(static=True, default=64)
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-8)
    sigma_a: Float[Array, ""] = eqx.field(converter=_f32, default=0.0012)
    sigma_b: Float[Array, ""] = eqx.field(converter=_f32, default=0.0019)
    sigma_z0: Float[Array, ""] = eqx.field(converter=_f32, default=0.4)


def validate_fit_config(cfg: PlaneFitConfig) -> PlaneFitConfig:
    """Boundary checks of a concrete :class:`PlaneFitConfig` (ValueError naming the field)."""
    if cfg.residual not in RESIDUALS:
        raise ValueError(f"cfg.residual: expected one of {RESIDUALS}, got {cfg.residual!r}")
    if not isinstance(cfg.max_steps, int) or cfg.max_steps < 1:
        raise ValueError(f"cfg.max_steps: expected a positive int, got {cfg.max_steps!r}")
    check_range("cfg.sigma_a", cfg.sigma_a, 0.0, lo_open=True)
    check_range("cfg.sigma_b", cfg.sigma_b, 0.0)
    return cfg


class PlaneFit(NamedTuple):
    """Result of :func:`fit_plane`.

    Fields:
      plane: fitted :class:`~floorjax.core.geometry.Plane` (camera frame, normal towards the camera, ``d > 0``).
      rms_m: RMS orthogonal distance (m) of the valid points to the plane.
      num_points: int32 number of valid points used.
      steps: int32 solver steps taken.
      status: int32 bit flags of :data:`STATUS`: ``STATUS_OK`` / ``STATUS_TOO_FEW_POINTS`` / ``STATUS_SOLVER_FAILED``.
    """

    plane: Plane
    rms_m: Float[Array, ""]
    num_points: Int[Array, ""]
    steps: Int[Array, ""]
    status: Int[Array, ""]


def _tangent_basis(n):
    """Two unit vectors orthogonal to ``n`` and to each other."""
    a = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0.0, 0.0], n.dtype), jnp.array([0.0, 1.0, 0.0], n.dtype))
    t1 = jnp.cross(n, a)
    t1 = t1 / jnp.linalg.norm(t1)
    return t1, jnp.cross(n, t1)


def _plane_from_params(y, n0, t1, t2, d0):
    n = n0 + y[0] * t1 + y[1] * t2
    n = n / jnp.linalg.norm(n)
    return n, d0 + y[2]


def _residuals(y, args):
    points, valid, n0, t1, t2, d0, cfg = args
    n, d = _plane_from_params(y, n0, t1, t2, d0)
    if cfg.residual == "point":
        r = points @ n + d
    else:
        z = points[:, 2]
        ray = points / jnp.where(valid, z, 1.0)[:, None]
        den = ray @ n
        ok = valid & (den < -1e-6)
        z_plane = -d / jnp.where(ok, den, -1.0)
        sigma = cfg.sigma_a + cfg.sigma_b * (z - cfg.sigma_z0) ** 2
        r = jnp.where(ok, (z - z_plane) / jnp.where(ok, sigma, 1.0), 0.0)
    return jnp.where(valid, r, 0.0)


def fit_plane(points: Float[Array, "n 3"], valid: Bool[Array, " n"], cfg: PlaneFitConfig) -> PlaneFit:
    """Least-squares plane through camera-frame points (pure, jit-able, vmappable; never raises on data).

    Initial guess: the total-least-squares plane (:func:`~floorjax.core.geometry.fit_plane_lstsq`) oriented towards
    the camera; then ``optimistix.least_squares`` with ``LevenbergMarquardt`` on the parameters ``(a, b, dd)``
    of ``n = normalise(n0 + a t1 + b t2)``, ``d = d0 + dd`` (``t1, t2`` span the initial plane's tangent space:
    no singularity near the initial normal). The residual is set by ``cfg.residual``.

    Args:
      points: ``(n, 3)`` camera-frame points (m); invalid rows may hold anything finite.
      valid: ``(n,)`` bool.
      cfg: :class:`PlaneFitConfig`.

    Returns:
      :class:`PlaneFit`. With fewer than 3 valid points: ``STATUS_TOO_FEW_POINTS`` and a zero-normal plane.
    """
    check_array("points", points, ndim=2, dtype_kind="f")
    if points.shape[1] != 3:
        raise ValueError(f"points: expected shape (n, 3), got {tuple(points.shape)}")
    check_array("valid", valid, shape=(points.shape[0],), dtype_kind="b")
    points = jnp.where(valid[:, None], jnp.asarray(points, jnp.float32), 0.0)
    count = jnp.sum(valid).astype(jnp.int32)
    enough = count >= 3
    init = fit_plane_lstsq(points, valid.astype(jnp.float32))
    n0 = jnp.where(enough, init.normal, jnp.array([0.0, -1.0, 0.0]))
    d0 = jnp.where(enough, init.offset, 1.0)
    s = jnp.where(d0 < 0, -1.0, 1.0)  # orient towards the camera (origin)
    n0, d0 = n0 * s, d0 * s
    n0 = jnp.where(jnp.linalg.norm(n0) > 0.5, n0, jnp.array([0.0, -1.0, 0.0]))
    t1, t2 = _tangent_basis(n0)
    solver = optx.LevenbergMarquardt(rtol=cfg.rtol, atol=cfg.atol)
    sol = optx.least_squares(
        _residuals, solver, jnp.zeros(3, jnp.float32), args=(points, valid, n0, t1, t2, d0, cfg),
        max_steps=cfg.max_steps, throw=False,
    )
    n, d = _plane_from_params(sol.value, n0, t1, t2, d0)
    finite = jnp.all(jnp.isfinite(n)) & jnp.isfinite(d)
    n = jnp.where(finite, n, n0)
    d = jnp.where(finite, d, d0)
    solved = (sol.result == optx.RESULTS.successful) & finite
    n = jnp.where(enough, n, 0.0)
    d = jnp.where(enough, d, 0.0)
    r = jnp.where(valid, points @ n + d, 0.0)
    rms = jnp.sqrt(jnp.sum(r * r) / jnp.maximum(count, 1))
    status = jnp.where(~enough, STATUS_TOO_FEW_POINTS, jnp.where(solved, STATUS_OK, STATUS_SOLVER_FAILED))
    return PlaneFit(Plane(n, d), rms, count, jnp.asarray(sol.stats["num_steps"], jnp.int32), status.astype(jnp.int32))


# ------------------------------------------------------------------------------------------------- PnP route


class PnPResult(NamedTuple):
    """Board pose from PnP (host side, numpy float64).

    Fields: ``plane`` (:class:`~floorjax.core.geometry.Plane`, camera frame, normal towards the camera);
    ``rotation (3, 3)`` and ``translation (3,)`` ``T_cam_board``; ``reprojection_rms_px``; ``ok`` bool."""

    plane: Plane
    rotation: np.ndarray
    translation: np.ndarray
    reprojection_rms_px: float
    ok: bool


def calibrate_pnp(uv: np.ndarray, pattern_size: tuple[int, int], square_m: float, intr: Intrinsics,
                  dist_coeffs: np.ndarray | None = None) -> PnPResult:
    """Floor plane from the chessboard's pose (no depth needed): ``cv2.solvePnP`` (IPPE, the planar-target
    solver) refined by ``cv2.solvePnPRefineLM``; the board's ``z = 0`` plane is the floor.

    Args:
      uv: ``(n, 2)`` detected corners in OpenCV's order (:func:`detect_corners`).
      pattern_size: ``(cols - 1, rows - 1)``.
      square_m: square size (m).
      intr: intrinsics (pixels).
      dist_coeffs: OpenCV distortion coefficients (default none).

    Returns:
      :class:`PnPResult`. A reversed corner order (OpenCV may start at either end) only rotates the board frame
      in its plane; a mirrored one flips its z axis; the plane is oriented towards the camera either way.
    """
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    obj = board_object_points(pattern_size, square_m)
    if uv.shape[0] != obj.shape[0]:
        raise ValueError(f"uv: expected {obj.shape[0]} corners for pattern_size {tuple(pattern_size)}, got {uv.shape[0]}")
    k = np.asarray(intr.matrix(), np.float64)
    dist = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, uv, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if ok:
        rvec, tvec = cv2.solvePnPRefineLM(obj, uv, k, dist, rvec, tvec)
    if not ok or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return PnPResult(Plane(jnp.zeros(3), jnp.zeros(())), np.eye(3), np.zeros(3), float("inf"), False)
    rot, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - uv) ** 2, axis=1))))
    n = rot[:, 2]
    d = -float(n @ t)
    if d < 0:
        n, d = -n, -d
    return PnPResult(Plane(jnp.asarray(n, jnp.float32), jnp.asarray(d, jnp.float32)), rot, t, rms, True)


# -------------------------------------------------------------------------------------------- one-call wrapper


class Calibration(NamedTuple):
    """Result of :func:`calibrate_floor`.

    Fields:
      frame: :class:`GroundFrame` of the calibrated plane (``frame.plane`` is the floor).
      corners_uv: ``(n, 2)`` detected corners (pixels; zeros if not found).
      corners_valid: ``(n,)`` corners used (with a depth reading for the depth route).
      rms_m: RMS distance of the corners to the plane (m; NaN for PnP, whose corners have no depth).
      reprojection_rms_px: PnP reprojection RMS (pixels; NaN for the depth route).
      method: ``"depth"`` or ``"pnp"`` (the route actually used).
      status: int bit flags of :data:`STATUS` (``STATUS_NOT_FOUND`` when no board was detected).
    """

    frame: GroundFrame
    corners_uv: np.ndarray
    corners_valid: np.ndarray
    rms_m: float
    reprojection_rms_px: float
    method: str
    status: int


def calibrate_floor(rgb: np.ndarray, depth: np.ndarray | None, intr: Intrinsics, pattern_size: tuple[int, int], *,
                    square_m: float | None = None, method: str = "auto",
                    fit_cfg: PlaneFitConfig | None = None, min_corners: int = 6) -> Calibration:
    """Calibrate the floor from one frame with a chessboard on it (host wrapper; the paper's calibration step).

    Args:
      rgb: ``(h, w, 3)`` uint8 RGB.
      depth: ``(h, w)`` float32 metres, NaN = no reading; None for a camera without depth.
      intr: intrinsics.
      pattern_size: ``(cols - 1, rows - 1)`` inner corners.
      square_m: square size (m), needed by the PnP route.
      method: ``"depth"`` (corner depths + least squares), ``"pnp"``, or ``"auto"`` (depth when at least
        ``min_corners`` corners have a reading, else PnP if ``square_m`` is given).
      fit_cfg: :class:`PlaneFitConfig` of the depth route.
      min_corners: corners with depth needed by ``"auto"`` to choose the depth route.

    Returns:
      :class:`Calibration`.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if method == "pnp" and square_m is None:
        raise ValueError("square_m: expected the square size in metres for method='pnp', got None")
    if method == "depth" and depth is None:
        raise ValueError("depth: expected an (h, w) depth image for method='depth', got None")
    cfg = validate_fit_config(PlaneFitConfig() if fit_cfg is None else fit_cfg)
    uv, found = detect_corners(rgb, pattern_size)
    n = uv.shape[0]
    nan = float("nan")
    bad_frame = ground_frame(Plane(jnp.zeros(3), jnp.zeros(())))
    if not found:
        return Calibration(bad_frame, uv, np.zeros(n, bool), nan, nan, method, STATUS_NOT_FOUND)
    use_depth = method == "depth"
    if method != "pnp" and depth is not None:
        d = np.asarray(depth, np.float32)
        check_array("depth", d, shape=(intr.height, intr.width), dtype_kind="f")
        xyz, valid = corner_points(jnp.asarray(uv), jnp.asarray(d), intr)
        if method == "auto":
            use_depth = int(np.sum(np.asarray(valid))) >= min_corners or square_m is None
    if use_depth:
        fit = jax.jit(fit_plane)(xyz, valid, cfg)
        frame = ground_frame(fit.plane)
        return Calibration(frame, uv, np.asarray(valid), float(fit.rms_m), nan, "depth", int(fit.status))
    if square_m is None:
        raise ValueError("square_m: expected the square size in metres (no depth at the board), got None")
    pnp = calibrate_pnp(uv, pattern_size, square_m, intr)
    status = STATUS_OK if pnp.ok else STATUS_SOLVER_FAILED
    return Calibration(ground_frame(pnp.plane), uv, np.full(n, pnp.ok), nan, pnp.reprojection_rms_px, "pnp", status)
