"""CARMEN laser logs as a ground-edge localization benchmark (host-side numpy, plus small helpers).

Two protocols (:func:`prepare`):

* ``odometry="log"`` (issue 12, the real task): the robot's own wheel odometry (:func:`log_odometry`: the logs'
  re-anchored ``ODOM`` lines, ``u_k = P_(k-1)^-1 (+) O_last``; segments without odometry are gaps, NaN rows and
  ``odom_known`` False; a log without odometry, orebro, is refused with a ValueError), and with ``split="even-odd"``
  the map from the even-indexed scans and the localization sequence the odd-indexed scans, their odometry composed
  between consecutive odd scans (:func:`floorjax.core.odometry.subsequence_increments`);
* ``odometry="simulated"`` (issue 6, a **simulation**): the true relative motion corrupted by the filter's own
  motion model (below); with ``split="none"`` the map is built from the very scans that are matched.

The simulated protocol of issue 6: the map is built at 0.05 m from the scans at their SLAM-corrected poses; the
ground-edge observation of each scan is the set of laser end points within +-28.5 degrees of the heading and
0.6-3.5 m range (what a tilted RGB-D camera would see as the floor/wall boundary), at most 64 points; odometry is
the relative motion between consecutive corrected poses corrupted by the odometry motion model
(:func:`floorjax.core.odometry.noisy_odometry`, alphas :data:`ODOM_ALPHAS`, a PRNG key from the caller). Laser and
robot frames coincide (CARMEN's FLASER pose is the laser pose).

Index convention: ``odom[t]`` is the motion from scan ``t - 1`` to scan ``t`` (``odom[0] = 0``), so a filter
initialised at the pose of scan ``K`` runs ``step(odom[K] := 0, edges[K])``, ``step(odom[K+1], edges[K+1])``...
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from floorjax.core.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from floorjax.core.odometry import MODELS, check_model, noisy_odometry
from floorjax.core.pose import Pose2
from floorjax.localize.edges import EdgePoints

EDGE_HALF_FOV = np.deg2rad(28.5)  #: radians, half the camera's horizontal field of view
EDGE_MIN_RANGE = 0.6  #: metres
EDGE_MAX_RANGE = 3.5  #: metres
EDGE_CAPACITY = 64
ODOM_ALPHAS = (0.05, 0.05, 0.05, 0.05)  #: default odometry noise ``(a1..a4)`` of :mod:`floorjax.core.odometry`
ODOMETRY_MODES = ("log", "simulated")
SPLITS = ("even-odd", "none")
#: a log whose increments are unknown for more than this fraction of its scans has no usable odometry
NO_ODOMETRY_GAP_FRACTION = 0.5
#: motion-model alphas ``(a1..a4)`` fitted (:func:`fit_odometry_alphas`) on the even-odd real odometry of intel,
#: csail, aces, fhw, freiburg-079 and infinite-corridor pooled, 200 evenly spaced increments per log (in-sample
#: for all six);
#: the experiment's held-out figures use the leave-one-log-out fits instead (``results/localize_carmen.json``).
LOG_ODOM_ALPHAS = (0.674, 0.0939, 0.0401, 0.1525)
#: multipliers of the fitted alphas in the filter (``filter_alphas``): the maximum-likelihood fit describes one
#: step's odometry error, but the filter tracks better with less heading noise than that (its measurement update
#: corrects the heading every step); chosen leave-one-log-out on tracking ATE (``experiments/localize_carmen.py``
#: docstring, issue 12), the same choice on every held-out log
LOG_ODOM_ALPHA_SCALE = (0.5, 0.5, 1.0, 1.0)
#: the robust weight's gain on real odometry (``PFConfig.gain``; chosen with ``LOG_ODOM_ALPHA_SCALE``)
LOG_FILTER_GAIN = 12.0
#: the motion models of real odometry: ``"thrun"`` (:mod:`floorjax.core.odometry`'s default, with AMCL's noise
#: angles: ``PFConfig.motion_noise="amcl"``) and ``"frame"`` (the robot-frame model, heading noise decoupled from
#: the direction of travel: ``motion_noise="frame"``; issue 12)
MOTION_MODELS = MODELS
MOTION_NOISE = {"thrun": "amcl", "frame": "frame"}  #: ``PFConfig.motion_noise`` of each model
#: the model :func:`filter_config` uses on real odometry: ``"frame"`` since the recovery learns its odometry's
#: noise scale online (:mod:`floorjax.localize.recovery` item 8, ``adapt_noise``). Without that adaptation it had
#: lost the rule "better on csail / infinite-corridor, nothing worse" on dev seed 3 (csail's odometry, heading
#: error 10-20x the other logs', wants more heading noise than the other five logs' fit gives). With it, chosen
#: leave-one-log-out on dev seeds 3-5 (never the headline seeds 0-2) by: fewest lost tracking runs, then most box
#: starts converged, then the geometric-mean tracking ATE over the other logs (fhw excluded): every held-out log
#: chose ``"frame"`` (more box starts converged in every fold, 86-90 vs 81-87 of 96; tracking ATE within 3 %).
#: That rule was written after the headline seeds' ``--motion-model frame`` run had been seen (issue 12's closing
#: note); ``"thrun"`` stays an option (``results/localize_carmen_thrun.json``)
LOG_MOTION_MODEL = "frame"
#: robot-frame alphas ``(a1..a4)`` (``std dtheta = a1 |dtheta| + a2 trans``, ``std dx = std dy = a3 trans +
#: a4 |dtheta|``) fitted (:func:`fit_odometry_alphas` ``model="frame"``) like :data:`LOG_ODOM_ALPHAS`: the six logs
#: pooled, in-sample; the experiment's held-out figures use leave-one-log-out fits
LOG_FRAME_ALPHAS = (0.1804, 0.0257, 0.0430, 0.1077)
#: filter multipliers of the robot-frame alphas: chosen leave-one-log-out on tracking ATE of dev seed 3 (geometric
#: mean over the other logs, fhw excluded) among (1, 1, 1, 1), 0.5 or 1.5 on the heading terms (a1, a2) and 0.5 or 2
#: on the position terms (a3, a4); every held-out log chose (1, 1, 1, 1): the ML fit itself (issue 12's report)
LOG_FRAME_ALPHA_SCALE = (1.0, 1.0, 1.0, 1.0)
#: the robust gain with the robot-frame model (the Thrun model's :data:`LOG_FILTER_GAIN`, not re-tuned)
LOG_FRAME_FILTER_GAIN = 12.0


def filter_alphas(fitted, model: str = "thrun") -> np.ndarray:
    """The motion-model alphas the filter runs with on real odometry: ``fitted (4,)`` times
    :data:`LOG_ODOM_ALPHA_SCALE` (``model="thrun"``) or :data:`LOG_FRAME_ALPHA_SCALE` (``"frame"``)."""
    check_model(model)
    a = np.asarray(fitted, np.float64)
    if a.shape != (4,):
        raise ValueError(f"fitted: expected 4 alphas, got shape {a.shape}")
    return a * np.asarray(LOG_ODOM_ALPHA_SCALE if model == "thrun" else LOG_FRAME_ALPHA_SCALE)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def build_map(log, resolution: float = 0.05, *, max_hit_range: float = 20.0, margin: float = 1.0) -> OccupancyMap:
    """Occupancy map from the scans at their corrected poses.

    A cell is **occupied** where at least one beam end point (a real return, range below the log's no-return
    value and ``<= max_hit_range``) falls; **free** where it lies inside some scan's visible polygon (laser
    origin plus the end points, no-return beams cut at ``max_hit_range``) and is not occupied -- i.e. free along
    the beams; unknown elsewhere.

    Args:
      log: :class:`floorjax.io.CarmenLog`.
      resolution: metres per cell.
      max_hit_range: metres; longer returns are ignored (their angular error smears walls).
      margin: metres around the data.
    """
    if resolution <= 0:
        raise ValueError(f"resolution: expected > 0, got {resolution}")
    poses = np.asarray(log.poses, np.float64)
    r = np.asarray(log.ranges, np.float64)
    hit = (r < log.max_range) & (r > 0) & (r <= max_hit_range)
    rc = np.minimum(r, max_hit_range)
    a = poses[:, 2:3] + np.asarray(log.angles, np.float64)[None]
    ex = poses[:, 0:1] + rc * np.cos(a)
    ey = poses[:, 1:2] + rc * np.sin(a)
    allx = np.concatenate([ex.ravel(), poses[:, 0]])
    ally = np.concatenate([ey.ravel(), poses[:, 1]])
    lo = np.array([allx.min(), ally.min()]) - margin
    hi = np.array([allx.max(), ally.max()]) + margin
    w, h = (np.ceil((hi - lo) / resolution).astype(int) + 1).tolist()
    seen = np.zeros((h, w), np.uint8)
    shift = 4  # sub-cell precision of cv2.fillPoly
    scale = (1 << shift) / resolution
    for t in range(len(poses)):
        poly = np.concatenate([[[poses[t, 0], poses[t, 1]]], np.stack([ex[t], ey[t]], -1)])
        pts = np.round((poly - lo) * scale - (1 << shift) / 2).astype(np.int32)
        cv2.fillPoly(seen, [pts], 1, lineType=cv2.LINE_8, shift=shift)
    grid = np.where(seen > 0, FREE, UNKNOWN).astype(np.int8)
    cells = np.floor((np.stack([ex[hit], ey[hit]], -1) - lo) / resolution).astype(int)
    grid[cells[:, 1], cells[:, 0]] = OCCUPIED
    return OccupancyMap(jnp.asarray(grid), resolution, np.array([lo[0], lo[1], 0.0]))


def scan_edges(
    log,
    *,
    half_fov: float = EDGE_HALF_FOV,
    min_range: float = EDGE_MIN_RANGE,
    max_range: float = EDGE_MAX_RANGE,
    capacity: int = EDGE_CAPACITY,
) -> EdgePoints:
    """Ground-edge proxy observations: end points of real returns within ``+-half_fov`` of the heading and
    ``[min_range, max_range]`` metres, in the robot frame.

    More than ``capacity`` points (0.5-degree logs) are subsampled evenly across the field of view.

    Returns:
      :class:`EdgePoints` with ``xy (T, capacity, 2)``, ``valid (T, capacity)``.
    """
    r = np.asarray(log.ranges, np.float64)
    ang = np.asarray(log.angles, np.float64)
    ok = (r < log.max_range) & (r >= min_range) & (r <= max_range) & (np.abs(ang)[None] <= half_fov + 1e-9)
    T = r.shape[0]
    xy = np.zeros((T, capacity, 2), np.float32)
    valid = np.zeros((T, capacity), bool)
    for t in range(T):
        idx = np.nonzero(ok[t])[0]
        if len(idx) > capacity:
            idx = idx[np.round(np.linspace(0, len(idx) - 1, capacity)).astype(int)]
        n = len(idx)
        xy[t, :n, 0] = r[t, idx] * np.cos(ang[idx])
        xy[t, :n, 1] = r[t, idx] * np.sin(ang[idx])
        valid[t, :n] = True
    return EdgePoints(jnp.asarray(xy), jnp.asarray(valid))


_noisy_odometry_jit = jax.jit(noisy_odometry)


class LogOdometry(NamedTuple):
    """The wheel odometry of a log, as increments (host-side numpy).

    Fields:
      increments: ``(T, 3)`` float32 ``(dx m, dy m, dtheta rad)`` from scan ``k-1`` to scan ``k`` in the robot
        frame of ``k-1`` (row 0 zero); NaN rows where unknown.
      known: ``(T,)`` bool (``known[0]`` True).
    """

    increments: np.ndarray
    known: np.ndarray

    @property
    def gap_fraction(self) -> float:
        """Share of the increments ``1 .. T-1`` that are unknown."""
        return float(np.mean(~self.known[1:])) if len(self.known) > 1 else 0.0


def log_odometry(log) -> LogOdometry:
    """Real odometry increments of a re-anchored CARMEN log (see the data README and :mod:`floorjax.io.carmen`).

    The first ``ODOM`` line after scan ``k`` is the reset to the corrected pose ``P_k``; the last one before scan
    ``k+1`` is ``O = P_k (+) raw motion``, so ``u_(k+1) = P_k^-1 (+) O``
    (:func:`floorjax.core.odometry.reanchored_increments`). Order is file order (timestamps are unusable in some
    logs). A segment is a **gap** (increment unknown, NaN) when it has no ``ODOM`` line after the reset, or its
    first ``ODOM`` line is not the reset (within 1 mm / 1 mrad: the anchor is unknown then).
    """
    from floorjax.core.odometry import reanchored_increments

    if log.odom_count is None:
        raise ValueError("log: expected a CarmenLog read by floorjax.io.read_carmen (odom_count/first/last), got None")
    P = np.asarray(log.poses, np.float64)
    first, last = np.asarray(log.odom_first), np.asarray(log.odom_last)
    with np.errstate(invalid="ignore"):
        anchored = (np.all(np.abs(first[:, :2] - P[:, :2]) < 1e-3, axis=1)
                    & (np.abs(_wrap(first[:, 2] - P[:, 2])) < 1e-3))
    seg_ok = anchored & (np.asarray(log.odom_count) >= 2)
    known = np.concatenate([[True], seg_ok[:-1]])
    ends = np.where(seg_ok[:, None], last, P)  # (float32 absolute poses of a <= 1 km map: < 0.1 mm per increment)
    inc = np.asarray(reanchored_increments(Pose2(jnp.asarray(P, jnp.float32)), Pose2(jnp.asarray(ends, jnp.float32)),
                                           jnp.asarray(known)).xyt)
    return LogOdometry(inc.astype(np.float32), known)


def split_indices(num_scans: int, split: str):
    """``(map_scans, localization_scans)`` host int arrays: ``"even-odd"`` even / odd indices, ``"none"`` all / all."""
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    idx = np.arange(num_scans)
    if split == "none":
        return idx, idx
    if num_scans < 4:
        raise ValueError(f"split: 'even-odd' needs at least 4 scans, the log has {num_scans}")
    return idx[0::2], idx[1::2]


def subset(log, idx):
    """The scans ``idx`` of a :class:`floorjax.io.CarmenLog` (per-scan arrays indexed; the odometry summary
    fields are dropped because they describe segments of the full log)."""
    idx = np.asarray(idx)
    return log._replace(ranges=log.ranges[idx], poses=log.poses[idx], odom=log.odom[idx],
                        timestamps=log.timestamps[idx], odom_count=None, odom_first=None, odom_last=None)


def fit_odometry_alphas(measured, true, *, min_trans: float = 0.05, trim_z: float = 4.0, iters: int = 3,
                        model: str = "thrun"):
    """Maximum-likelihood alphas ``(a1..a4)`` of the odometry motion model (:mod:`floorjax.core.odometry`) from
    pairs of measured and true increments ``(n, 3)`` (NaN rows skipped).

    ``model="frame"`` fits the robot-frame model instead: residuals ``true - measured`` in ``(dx, dy, dtheta)``
    (heading wrapped; every pair, ``min_trans`` unused) with the standard deviations of
    ``motion_std(measured, model="frame")``, the same likelihood, optimiser and trimming.

    The model is read as the filter uses it: the true motion's ``(rot1, trans, rot2)`` is Gaussian around the
    measured one with the standard deviations :func:`floorjax.core.odometry.motion_std` of the *measured* motion.
    The negative log-likelihood (per-part residuals, rotations wrapped; rotation parts only where the true
    translation exceeds ``min_trans`` metres, where ``rot1`` is defined) is minimised over ``log alphas``
    (scipy L-BFGS); then pairs with any ``|z| > trim_z`` (reversals logged as forward motion, slips) are dropped and
    the fit repeated (``iters`` rounds), so the alphas describe ordinary motion and recovery handles the rest.

    Returns ``(alphas (4,) float64, kept fraction)``.
    """
    from floorjax.core.odometry import decompose, noise_angles

    check_model(model)
    m = np.asarray(measured, np.float64)
    t = np.asarray(true, np.float64)
    ok = np.all(np.isfinite(m), 1) & np.all(np.isfinite(t), 1)
    m, t = m[ok], t[ok]
    if model == "frame":
        return _fit_frame_alphas(m, t, trim_z, iters)
    r1m, tm, r2m = (np.asarray(v, np.float64) for v in decompose(jnp.asarray(m, jnp.float32)))
    r1t, tt, r2t = (np.asarray(v, np.float64) for v in decompose(jnp.asarray(t, jnp.float32)))
    n1, _, n2 = (np.asarray(v, np.float64) for v in noise_angles(jnp.asarray(m, jnp.float32)))
    e = np.stack([_wrap(r1t - r1m), tt - tm, _wrap(r2t - r2m)], -1)
    rot_ok = (tt > min_trans) & (tm > min_trans)
    feats = [np.stack([n1, tm], -1), np.stack([tm, n1 + n2], -1), np.stack([n2, tm], -1)]
    use = [rot_ok, np.ones_like(rot_ok), rot_ok]

    def stds(a):
        return [np.maximum(feats[0] @ a[[0, 1]], 1e-3), np.maximum(feats[1] @ a[[2, 3]], 1e-3),
                np.maximum(feats[2] @ a[[0, 1]], 1e-3)]

    return _trimmed_ml(e, stds, use, trim_z, iters)


def _fit_frame_alphas(m, t, trim_z, iters):
    """:func:`fit_odometry_alphas` of the robot-frame model on finite pairs ``m, t (n, 3)`` (float64)."""
    tm = np.hypot(m[:, 0], m[:, 1])
    dth = np.abs(_wrap(m[:, 2]))
    e = np.stack([t[:, 0] - m[:, 0], t[:, 1] - m[:, 1], _wrap(t[:, 2] - m[:, 2])], -1)
    fxy, fth = np.stack([tm, dth], -1), np.stack([dth, tm], -1)

    def stds(a):
        sxy = np.maximum(fxy @ a[[2, 3]], 1e-3)
        return [sxy, sxy, np.maximum(fth @ a[[0, 1]], 1e-3)]

    return _trimmed_ml(e, stds, [np.ones(len(m), bool)] * 3, trim_z, iters)


def _trimmed_ml(e, stds, use, trim_z: float, iters: int):
    """Maximum-likelihood ``alphas (4,)`` of zero-mean Gaussian residuals ``e (n, 3)`` whose per-part standard
    deviations are ``stds(alphas)`` (three ``(n,)`` arrays), part ``j`` counted where ``use[j] (n,)``: L-BFGS over
    ``log alphas``, then the pairs with any used ``|z| > trim_z`` dropped and the fit repeated (``iters`` rounds).
    Returns ``(alphas, kept fraction)``."""
    from scipy.optimize import minimize

    keep = np.ones(e.shape[0], bool)
    x = np.log(np.full(4, 0.05))
    for _ in range(iters):
        def nll(la, keep=keep):
            return sum(np.sum((np.log(s) + 0.5 * (e[:, j] / s) ** 2)[use[j] & keep])
                       for j, s in enumerate(stds(np.exp(la))))

        x = minimize(nll, x, method="L-BFGS-B", bounds=[(-12, 1)] * 4).x
        s = stds(np.exp(x))
        z = np.stack([np.where(use[j], np.abs(e[:, j]) / s[j], 0.0) for j in range(3)], -1)
        keep = np.all(z <= trim_z, axis=1)
    return np.exp(x), float(keep.mean())


class TrackErrors(NamedTuple):
    """Errors of an estimated trajectory against the truth (host-side numpy)."""

    position: np.ndarray  #: (N,) metres
    heading: np.ndarray  #: (N,) radians, absolute wrapped difference

    @property
    def ate_rmse(self) -> float:
        """Absolute trajectory error RMSE (metres), no alignment (both trajectories are in the map frame)."""
        return float(np.sqrt(np.mean(self.position**2)))


def trajectory_errors(estimate, truth) -> TrackErrors:
    """Per-pose errors of ``estimate (N, 3)`` against ``truth (N, 3)``."""
    e = np.asarray(estimate, np.float64)
    g = np.asarray(truth, np.float64)
    if e.shape != g.shape or e.ndim != 2 or e.shape[1] != 3:
        raise ValueError(f"estimate/truth: expected equal (N, 3) shapes, got {e.shape} and {g.shape}")
    return TrackErrors(np.hypot(e[:, 0] - g[:, 0], e[:, 1] - g[:, 1]), np.abs(_wrap(e[:, 2] - g[:, 2])))


CONVERGED_POSITION_M = 0.3
CONVERGED_HEADING_RAD = np.deg2rad(5.0)
CONVERGED_SPREAD_M = 0.5


def converged(position_error, heading_error, spread):
    """Issue 6's criterion: position error < 0.3 m, heading error < 5 degrees and weighted RMS spread < 0.5 m."""
    return (np.asarray(position_error) < CONVERGED_POSITION_M) & (np.asarray(heading_error) < CONVERGED_HEADING_RAD) & (
        np.asarray(spread) < CONVERGED_SPREAD_M
    )


# --------------------------------------------------------------------------------- running the filter on a log
INIT_MODES = ("track", "box", "global")
TRACK_INIT_STD = (0.1, 0.1, float(np.deg2rad(3.0)))  #: metres, metres, radians
BOX_HALF_SIZE = 2.0  #: metres (the paper's 4 x 4 m square)
BOX_HALF_ANGLE = float(np.deg2rad(10.0))  #: radians


class CarmenSequence(NamedTuple):
    """Everything a localization run on one log needs (arrays ready for :func:`localize_window`).

    Pass it to jitted functions as an *argument* (``seq.device()`` drops the host-only fields): closing over it
    embeds the map as a constant, which XLA:CPU runs about 2x slower.

    Fields (``T`` = scans of the localization sequence: all scans, or the odd ones with ``split="even-odd"``):
      omap: the :class:`OccupancyMap`; field: its :class:`~floorjax.localize.distance_field.DistanceField`;
      edges: :class:`EdgePoints` ``(T, e)``; odom: ``(T, 3)`` float32 odometry increments (row 0 zero; NaN rows
      where unknown); truth: ``(T, 3)`` float32 corrected poses; timestamps: ``(T,)`` float64 seconds (scan index
      where the log's timestamps do not increase); odom_known: ``(T,)`` bool (False: a gap, motion unknown);
      free_xy: ``(m, 2)`` float32 free-space points of the map (global injection,
      :func:`floorjax.localize.recovery.free_space_points`); scan_index: ``(T,)`` host int, each step's scan in the
      log; odometry / split: the protocol (host strings).
    """

    omap: OccupancyMap
    field: object
    edges: EdgePoints
    odom: jnp.ndarray
    truth: jnp.ndarray
    timestamps: np.ndarray | None
    odom_known: jnp.ndarray | None = None
    free_xy: jnp.ndarray | None = None
    scan_index: np.ndarray | None = None
    odometry: str | None = None
    split: str | None = None

    def device(self) -> "CarmenSequence":
        """The traced part (host-only fields set to None), to pass to ``jax.jit``-ed functions."""
        return self._replace(timestamps=None, scan_index=None, odometry=None, split=None)


def filter_config(weight: str = "robust", odometry: str = "log", motion_model: str | None = None):
    """The particle filter's configuration for each weight (:meth:`PFConfig.for_weight`) and odometry: with
    ``odometry="log"`` the motion model ``motion_model`` (default :data:`LOG_MOTION_MODEL`) with the alphas fitted on
    real wheel odometry, scaled by :func:`filter_alphas`: ``"thrun"`` :data:`LOG_ODOM_ALPHAS` with AMCL's noise
    angles (``motion_noise="amcl"``) and gain :data:`LOG_FILTER_GAIN`, ``"frame"`` :data:`LOG_FRAME_ALPHAS`
    (``motion_noise="frame"``) and gain :data:`LOG_FRAME_FILTER_GAIN`; ``"simulated"`` keeps the simulation's own
    model (``motion_model`` ignored)."""
    import dataclasses

    from floorjax.localize import particle_filter as pf

    if odometry not in ODOMETRY_MODES:
        raise ValueError(f"odometry: expected one of {ODOMETRY_MODES}, got {odometry!r}")
    model = LOG_MOTION_MODEL if motion_model is None else motion_model
    check_model(model)
    cfg = pf.PFConfig.for_weight(weight)
    if odometry == "log":
        fitted, gain = (LOG_ODOM_ALPHAS, LOG_FILTER_GAIN) if model == "thrun" else (LOG_FRAME_ALPHAS,
                                                                                  LOG_FRAME_FILTER_GAIN)
        cfg = dataclasses.replace(cfg, alphas=jnp.asarray(filter_alphas(fitted, model), jnp.float32),
                                  motion_noise=MOTION_NOISE[model], gain=jnp.asarray(gain, jnp.float32))
    return cfg


def prepare(log, *, odom_key=None, omap: OccupancyMap | None = None, resolution: float = 0.05,
            odom_alphas=ODOM_ALPHAS, odometry: str | None = None, split: str = "none") -> CarmenSequence:
    """Map (built from the log's map scans unless given), distance field, edge observations and odometry.

    Args:
      log: :class:`floorjax.io.CarmenLog`.
      odom_key: PRNG key of the simulated odometry noise (``odometry="simulated"``).
      omap: the map (default :func:`build_map` at ``resolution`` from the map scans of ``split``).
      odometry: ``"log"`` (the wheel odometry, :func:`log_odometry`) or ``"simulated"``
        (:func:`floorjax.core.odometry.noisy_odometry` on the corrected poses of the localization scans,
        ``odom_alphas``, ``odom_key``: a simulation). Default: ``"simulated"`` when ``odom_key`` is given (the
        issue-6 call), else ``"log"``.
      split: ``"none"`` (all scans for map and localization) or ``"even-odd"`` (map from the even scans,
        localization on the odd ones; see the module docstring).

    Raises:
      ValueError: unknown ``odometry`` / ``split``; ``odometry="simulated"`` without ``odom_key``;
        ``odometry="log"`` on a log without odometry (more than ``NO_ODOMETRY_GAP_FRACTION`` of its increments
        unknown, e.g. orebro, whose ODOM lines are only the resets).
    """
    from floorjax.core.odometry import subsequence_increments
    from floorjax.localize.distance_field import DistanceField
    from floorjax.localize.recovery import free_space_points

    if odometry is None:
        odometry = "simulated" if odom_key is not None else "log"
    if odometry not in ODOMETRY_MODES:
        raise ValueError(f"odometry: expected one of {ODOMETRY_MODES}, got {odometry!r}")
    map_idx, loc_idx = split_indices(log.num_scans, split)
    if odometry == "log":
        lo = log_odometry(log)
        if lo.gap_fraction > NO_ODOMETRY_GAP_FRACTION:
            raise ValueError(
                f"odometry: 'log' needs the log's wheel odometry, but {lo.gap_fraction:.0%} of its scan-to-scan "
                "increments are unknown (its ODOM lines are only the resets to the corrected pose: no odometry); "
                "use odometry 'simulated'")
        odom = subsequence_increments(Pose2(jnp.asarray(lo.increments)), loc_idx).xyt
    else:
        if odom_key is None:
            raise ValueError("odom_key: expected a PRNG key for odometry 'simulated', got None")
        odom = _noisy_odometry_jit(odom_key, Pose2(jnp.asarray(log.poses[loc_idx], jnp.float32)),
                                   jnp.asarray(odom_alphas, jnp.float32)).increments.xyt
    loc = subset(log, loc_idx) if split != "none" else log
    if omap is None:
        omap = build_map(subset(log, map_idx) if split != "none" else log, resolution)
    ts = np.asarray(loc.timestamps, np.float64)
    if len(ts) > 1 and not np.all(np.diff(ts) > 0):
        ts = np.arange(len(ts), dtype=np.float64)
    known = jnp.all(jnp.isfinite(odom), axis=-1)
    return CarmenSequence(
        omap=omap,
        field=DistanceField.from_map(omap),
        edges=scan_edges(loc),
        odom=jnp.asarray(odom, jnp.float32),
        truth=jnp.asarray(loc.poses, jnp.float32),
        timestamps=ts,
        odom_known=known,
        free_xy=jnp.asarray(free_space_points(omap)),
        scan_index=np.asarray(loc_idx),
        odometry=odometry,
        split=split,
    )


def localize_window(key, start, seq: CarmenSequence, cfg, *, num_particles: int, num_updates: int, init: str = "track",
                    recovery=None):
    """Run the filter on steps ``start .. start + num_updates - 1`` of the sequence (traceable; ``vmap`` over
    ``key, start``).

    ``init``: ``"track"`` Gaussian around the true pose of step ``start`` (``TRACK_INIT_STD``), ``"box"`` uniform in
    ``+-BOX_HALF_SIZE`` metres and ``+-BOX_HALF_ANGLE`` around it, ``"global"`` uniform over the free cells. The
    first step applies no motion (the particles are initialised at step ``start``). ``start + num_updates`` must
    not exceed the sequence length (the caller checks; slices are clamped under tracing).

    ``recovery``: None runs the plain filter (:func:`floorjax.localize.particle_filter.run`) and returns its
    ``PFInfo``; a :class:`floorjax.localize.recovery.RecoveryConfig` runs :func:`floorjax.localize.recovery.run`
    (injection, self-assessment) over ``seq.free_xy`` and returns ``MCLInfo`` (its ``.pf`` is the ``PFInfo``).

    Returns:
      ``(final state, info stacked over num_updates)``.
    """
    from floorjax.localize import particle_filter as pf

    if init not in INIT_MODES:
        raise ValueError(f"init: expected one of {INIT_MODES}, got {init!r}")
    k_init, k_run = jax.random.split(key)
    center = seq.truth[start]
    if init == "track":
        state = pf.init_gaussian(k_init, num_particles, center, jnp.asarray(TRACK_INIT_STD))
    elif init == "box":
        state = pf.init_uniform(k_init, num_particles, center, BOX_HALF_SIZE, BOX_HALF_ANGLE)
    else:
        state = pf.init_global(k_init, num_particles, seq.omap)
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, start, num_updates, axis=0)
    odom = sl(seq.odom).at[0].set(0.0)
    edges = EdgePoints(sl(seq.edges.xy), sl(seq.edges.valid))
    if recovery is None:
        return pf.run(k_run, state, odom, edges, seq.field, cfg)
    from floorjax.localize import recovery as rec

    if seq.free_xy is None:
        raise ValueError("seq.free_xy: expected the free-space points of prepare(), got None")
    # with recovery.odom_scale each particle's odometry scale is drawn from its prior (recovery docstring, item 5)
    mcl = rec.init(state, jax.random.fold_in(k_init, 1), recovery.scale_std) if recovery.odom_scale else rec.init(state)
    return rec.run(k_run, mcl, odom, edges, seq.field, cfg, recovery, seq.free_xy)
