"""CARMEN laser logs as a ground-edge localization benchmark (host-side numpy, plus small helpers).

The protocol of issue 6: the map is built at 0.05 m from the scans at their SLAM-corrected poses; the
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
from floorjax.core.odometry import noisy_odometry
from floorjax.core.pose import Pose2
from floorjax.localize.edges import EdgePoints

EDGE_HALF_FOV = np.deg2rad(28.5)  #: radians, half the camera's horizontal field of view
EDGE_MIN_RANGE = 0.6  #: metres
EDGE_MAX_RANGE = 3.5  #: metres
EDGE_CAPACITY = 64
ODOM_ALPHAS = (0.05, 0.05, 0.05, 0.05)  #: default odometry noise ``(a1..a4)`` of :mod:`floorjax.core.odometry`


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

    Pass it to jitted functions as an *argument* (``seq.device()`` drops the host-only timestamps): closing
    over it embeds the map as a constant, which XLA:CPU runs about 2x slower.

    Fields:
      omap: the :class:`OccupancyMap`; field: its :class:`~floorjax.localize.distance_field.DistanceField`;
      edges: :class:`EdgePoints` ``(T, e)``; odom: ``(T, 3)`` float32 noisy odometry (row 0 zero);
      truth: ``(T, 3)`` float32 corrected poses; timestamps: ``(T,)`` float64 seconds (scan index where the
      log's timestamps do not increase).
    """

    omap: OccupancyMap
    field: object
    edges: EdgePoints
    odom: jnp.ndarray
    truth: jnp.ndarray
    timestamps: np.ndarray | None

    def device(self) -> "CarmenSequence":
        """The traced part (``timestamps`` set to None), to pass to ``jax.jit``-ed functions."""
        return self._replace(timestamps=None)


def prepare(log, *, odom_key, omap: OccupancyMap | None = None, resolution: float = 0.05,
            odom_alphas=ODOM_ALPHAS) -> CarmenSequence:
    """Map (built from the log unless given), distance field, edge observations and simulated odometry.

    Args:
      log: :class:`floorjax.io.CarmenLog`.
      odom_key: PRNG key of the odometry noise (:func:`floorjax.core.odometry.noisy_odometry` on the corrected
        poses, ``odom_alphas``).
      omap: the map (default :func:`build_map` at ``resolution``).
    """
    from floorjax.localize.distance_field import DistanceField

    if omap is None:
        omap = build_map(log, resolution)
    ts = np.asarray(log.timestamps, np.float64)
    if len(ts) > 1 and not np.all(np.diff(ts) > 0):
        ts = np.arange(len(ts), dtype=np.float64)
    return CarmenSequence(
        omap=omap,
        field=DistanceField.from_map(omap),
        edges=scan_edges(log),
        odom=_noisy_odometry_jit(odom_key, Pose2(jnp.asarray(log.poses, jnp.float32)),
                                 jnp.asarray(odom_alphas, jnp.float32)).increments.xyt,
        truth=jnp.asarray(log.poses, jnp.float32),
        timestamps=ts,
    )


def localize_window(key, start, seq: CarmenSequence, cfg, *, num_particles: int, num_updates: int, init: str = "track"):
    """Run the filter on scans ``start .. start + num_updates - 1`` (traceable; ``vmap`` over ``key, start``).

    ``init``: ``"track"`` Gaussian around the true pose of scan ``start`` (``TRACK_INIT_STD``), ``"box"`` uniform in
    ``+-BOX_HALF_SIZE`` metres and ``+-BOX_HALF_ANGLE`` around it, ``"global"`` uniform over the free cells. The
    first step applies no motion (the particles are initialised at scan ``start``). ``start + num_updates`` must
    not exceed the log length (the caller checks; slices are clamped under tracing).

    Returns:
      ``(final PFState, PFInfo stacked over num_updates)``.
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
    return pf.run(k_run, state, odom, edges, seq.field, cfg)
