"""The RGB-D ground-edge pipeline on a sequence folder written by ``floorjax synth`` (what ``floorjax localize
FOLDER`` runs): :func:`localize_folder`, a library function with explicit arguments and key.

Steps (host side, then one jitted call):

1. :func:`floorjax.io.synth_folder.read_sequence` reads the folder (depth in metres, NaN = no reading; robot poses and
   dead-reckoned odometry poses in the world frame; the nominal camera mount; the exact occupancy map).
2. Floor calibration from frame 0 (the robot standing at the path's start): with a chessboard in the folder
   (``chessboard.json`` gives the inner-corner pattern and the square size), :func:`floorjax.localize.floorcal.calibrate_floor`
   (``method="auto"``: corner depths, PnP when too few corners have a reading); without one, or when the board is
   not found, the recorded floor plane of frame 0 (``meta.json``): a fallback, reported as
   ``SequenceRun.calibration == "recorded"`` (and a warning when a board was there but not found);
   ``require_calibration=True`` makes it an error instead.
3. The map's :meth:`~floorjax.localize.distance_field.DistanceField.from_map`.
4. Odometry increments ``(dx, dy, dtheta)`` of frame ``k`` in frame ``k-1``'s robot frame from consecutive
   odometry poses (:func:`floorjax.core.odometry.increments`; the first increment of the window is zero: the
   particles start at frame ``start``).
5. Particles: ``track`` Gaussian around the true pose of frame ``start`` (:data:`floorjax.localize.carmen.TRACK_INIT_STD`),
   ``box`` uniform in +-2 m and +-10 degrees around it, ``global`` uniform over the free cells, exactly as the
   CARMEN path; then :func:`floorjax.localize.rgbd.run_sequence` with the mount of the folder's nominal extrinsics
   (:func:`~floorjax.localize.rgbd.mount_from_extrinsics`).

The odometry noise is the folder's own (rendered by ``floorjax synth``); ``key`` drives only the initial particles,
the filter and the front end's RANSAC here.
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np


class SequenceRun(NamedTuple):
    """What :func:`localize_folder` returns (host numpy except ``info``).

    Fields: ``info`` (:class:`~floorjax.localize.particle_filter.PFInfo` stacked over the updates); ``truth (n, 3)`` the
    recorded robot poses of the window; ``timestamps (n,)`` s; ``num_updates``; ``floor_source`` (how the floor was
    calibrated, for the text report); ``calibration`` (``"chessboard"`` or ``"recorded"``: which floor the front end
    used, the second a fallback); ``num_edges (n,)`` int edge points per frame; ``band_status (n,)`` int the front
    end's band status per frame; ``calib_status`` int the calibrated ground frame's
    :data:`floorjax.core.mount.GROUND_STATUS` (0 = ok).
    """

    info: object
    truth: np.ndarray
    timestamps: np.ndarray
    num_updates: int
    floor_source: str
    calibration: str
    num_edges: np.ndarray
    band_status: np.ndarray
    calib_status: int = 0


@functools.lru_cache(maxsize=None)
def _run_jit():
    """:func:`floorjax.localize.rgbd.run_sequence` jitted once per process (every argument traced or static by its
    own fields, so runs of the same shapes share one compilation)."""
    import jax

    from floorjax.localize import rgbd as rl

    def go(key, state, depths, odoms, intr, calib, field, pf_cfg, front_cfg, mount):
        return rl.run_sequence(key, state, depths, odoms, intr, calib, field, pf_cfg, front_cfg, mount=mount)

    return jax.jit(go)


def floor_calibration(seq, *, require_calibration: bool = False):
    """``(GroundFrame, description, source)``: the chessboard calibration of frame 0 when the folder has a board and
    it is found (source ``"chessboard"``), else the recorded floor plane of frame 0 (source ``"recorded"``, a
    fallback; ``require_calibration`` raises ValueError instead)."""
    from floorjax.core.geometry import Plane
    from floorjax.core.mount import ground_frame
    from floorjax.localize import floorcal

    board = seq.chessboard
    if board is not None:
        pattern = tuple(int(v) for v in board["pattern_size"])
        cal = floorcal.calibrate_floor(seq.rgb[0], seq.depth[0], seq.intrinsics, pattern,
                                       square_m=float(board["square_m"]), method="auto")
        if cal.status == floorcal.STATUS_OK:
            return cal.frame, f"chessboard {pattern[0]}x{pattern[1]} in frame 0 ({cal.method})", "chessboard"
        if require_calibration:
            raise ValueError(f"{seq.folder}: chessboard calibration of frame 0 failed "
                             f"({floorcal.STATUS.describe(cal.status)}) and require_calibration is set")
        warnings.warn(f"{seq.folder}: chessboard calibration of frame 0 failed "
                      f"({floorcal.STATUS.describe(cal.status)}); using the recorded floor plane of frame 0",
                      stacklevel=2)
    elif require_calibration:
        raise ValueError(f"{seq.folder}: no chessboard in this sequence and require_calibration is set")
    plane = Plane.from_coefficients(np.asarray(seq.floor_planes[0], np.float32))
    return ground_frame(plane), "recorded floor plane of frame 0", "recorded"


def localize_folder(folder, *, key, particles: int, init: str = "track", start: int = 0, updates: int | None = None,
                    pf_cfg=None, front_cfg=None, require_calibration: bool = False) -> SequenceRun:
    """Run the RGB-D ground-edge particle filter on a ``floorjax synth`` folder (see the module docstring).

    Args:
      folder: the sequence folder.
      key: PRNG key, split into the initial particles' key and the run's (filter and front-end RANSAC).
      particles: number of particles (>= 1).
      init: ``"track"``, ``"box"`` or ``"global"``.
      start: first frame index; ``updates``: number of frames (default: to the end).
      pf_cfg: :class:`~floorjax.localize.particle_filter.PFConfig` (default ``PFConfig()``; validated here).
      front_cfg: :class:`~floorjax.localize.rgbd.FrontEndConfig` (default settings).
      require_calibration: fail instead of falling back to the recorded floor plane (see :func:`floor_calibration`).

    Raises:
      ValueError naming ``particles`` / ``start`` / ``updates`` / ``init`` when out of range.
    """
    import jax
    import jax.numpy as jnp

    from floorjax.core.odometry import increments
    from floorjax.core.pose import Pose2
    from floorjax.io.synth_folder import read_sequence
    from floorjax.localize import carmen
    from floorjax.localize import particle_filter as pf
    from floorjax.localize import rgbd as rl
    from floorjax.localize.distance_field import DistanceField

    if particles < 1:
        raise ValueError(f"particles: expected >= 1, got {particles}")
    if init not in carmen.INIT_MODES:
        raise ValueError(f"init: expected one of {carmen.INIT_MODES}, got {init!r}")
    seq = read_sequence(Path(folder))
    T = len(seq)
    if T < 1:
        raise ValueError(f"{folder}: the sequence has no frames")
    if not 0 <= start < T:
        raise ValueError(f"start: expected a frame index in [0, {T - 1}], got {start}")
    n = T - start if updates is None else updates
    if not 1 <= n <= T - start:
        raise ValueError(f"updates: expected 1..{T - start} (sequence has {T} frames, start {start}), got {n}")
    stop = start + n

    calib, floor_source, calibration = floor_calibration(seq, require_calibration=require_calibration)
    pf_cfg = pf.validate(pf.PFConfig() if pf_cfg is None else pf_cfg)
    field = DistanceField.from_map(seq.occupancy)
    odoms = increments(Pose2(jnp.asarray(seq.odometry[start:stop], jnp.float32))).xyt  # row 0: identity
    truth = np.asarray(seq.poses[start:stop], np.float64)
    depths = jnp.asarray(seq.depth[start:stop], jnp.float32)
    intr = seq.intrinsics
    mount = rl.mount_from_extrinsics(seq.extrinsics)
    front_cfg = rl.validate(rl.FrontEndConfig() if front_cfg is None else front_cfg)

    k_init, k_run = jax.random.split(key)
    center = jnp.asarray(truth[0], jnp.float32)
    if init == "track":
        state = pf.init_gaussian(k_init, particles, center, jnp.asarray(carmen.TRACK_INIT_STD))
    elif init == "box":
        state = pf.init_uniform(k_init, particles, center, carmen.BOX_HALF_SIZE, carmen.BOX_HALF_ANGLE)
    else:
        state = pf.init_global(k_init, particles, seq.occupancy)

    res = _run_jit()(k_run, state, depths, odoms, intr, calib, field, pf_cfg, front_cfg, mount)
    return SequenceRun(res.info, truth, np.asarray(seq.timestamps[start:stop], np.float64), int(n), floor_source, calibration,
                       np.asarray(res.frames.num_edges), np.asarray(res.frames.status), int(calib.status))
