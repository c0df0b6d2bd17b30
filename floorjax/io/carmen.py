"""CARMEN laser logs (old ``FLASER`` format, as in the Radish ``*-corrected.log`` data sets).

A line ``FLASER n r_0 .. r_{n-1} x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp``:
``n`` ranges (metres), then the corrected robot pose (use as ground truth), then the raw odometry pose, then
timestamps. ``ODOM x y theta tv rv accel timestamp host logger_timestamp`` lines are the wheel odometry,
re-anchored in these gmapping-corrected logs (data README): the first ``ODOM`` line after ``FLASER k`` repeats the
corrected pose ``P_k`` (the reset) and the following ones are ``P_k`` composed with the raw motion since scan
``k``. The reader keeps, per scan, how many ``ODOM`` lines follow it (before the next ``FLASER``), the first and the
last of them (file order: some logs' timestamps are constant or zero); the increments themselves are
:func:`floorjax.localize.carmen.log_odometry`. Other messages (``PARAM``, ``NEFF``, ...) are skipped. Beam ``i`` points at
``-90 deg + i * step`` in the robot frame (counter-clockwise), with ``step = 180 deg / (n - n % 2)``: 1 degree for
180 and 181 beams, 0.5 degree for 360 and 361. "No return" is written as the log's maximum range value.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from floorjax.io._files import bad_file, read_text

_TAIL = 6  # x y theta odom_x odom_y odom_theta


class CarmenLog(NamedTuple):
    """The ``FLASER`` scans of one CARMEN log (host-side numpy).

    Fields:
      ranges: ``(T, B)`` float32 metres; ``== max_range`` where the beam had no return.
      angles: ``(B,)`` float32 radians, beam directions in the robot frame (x forward, counter-clockwise).
      poses: ``(T, 3)`` float64 corrected ``x y theta`` (metres, radians) of the robot in the world frame.
      odom: ``(T, 3)`` float64 raw odometry poses (the Radish logs' odometry is unreliable).
      timestamps: ``(T,)`` float64 seconds (``ipc_timestamp``; unusable in some logs, index by scan then).
      max_range: the log's no-return value (the maximum of ``ranges``), metres.
      odom_count: ``(T,)`` int32 number of ``ODOM`` lines between ``FLASER k`` and ``FLASER k+1`` (or the end).
      odom_first: ``(T, 3)`` float64 the first of them (the reset, ``== poses[k]`` in these logs); NaN if none.
      odom_last: ``(T, 3)`` float64 the last of them (``P_k`` (+) raw motion up to scan ``k+1``); NaN if none.
      odom_skipped: malformed ``ODOM`` lines after the first scan that were skipped (not counted in ``odom_count``).
      scans_dropped: scans a reader left out (:func:`floorjax.io.read_bag_scans`: outside the odometry's time span).
    """

    ranges: np.ndarray
    angles: np.ndarray
    poses: np.ndarray
    odom: np.ndarray
    timestamps: np.ndarray
    max_range: float
    odom_count: np.ndarray | None = None
    odom_first: np.ndarray | None = None
    odom_last: np.ndarray | None = None
    odom_skipped: int = 0
    scans_dropped: int = 0

    @property
    def num_scans(self) -> int:
        return int(self.ranges.shape[0])

    @property
    def num_beams(self) -> int:
        return int(self.ranges.shape[1])

    @property
    def hits(self) -> np.ndarray:
        """``(T, B)`` bool: beams with a return (range below the no-return value and positive)."""
        return (self.ranges < self.max_range) & (self.ranges > 0)

    def endpoints(self) -> np.ndarray:
        """``(T, B, 2)`` float64 world coordinates of every beam's end point (laser at the robot's origin)."""
        a = self.poses[:, 2:3] + self.angles[None, :].astype(np.float64)
        r = self.ranges.astype(np.float64)
        return np.stack([self.poses[:, 0:1] + r * np.cos(a), self.poses[:, 1:2] + r * np.sin(a)], axis=-1)


def carmen_beam_angles(num_beams: int, angle_step: float | None = None) -> np.ndarray:
    """``(num_beams,)`` float32 beam angles (radians): ``-pi/2 + i * step`` (see the module docstring)."""
    if num_beams < 2:
        raise ValueError(f"num_beams: expected >= 2, got {num_beams}")
    step = np.pi / (num_beams - num_beams % 2) if angle_step is None else float(angle_step)
    return (-np.pi / 2 + np.arange(num_beams) * step).astype(np.float32)


def read_carmen(path, *, angle_step: float | None = None) -> CarmenLog:
    """Read the ``FLASER`` scans of a CARMEN log (plain or gzip, detected by content).

    Args:
      path: the log file.
      angle_step: beam spacing in radians; default from the beam count (see the module docstring).

    Returns:
      :class:`CarmenLog`.

    Raises:
      ValueError naming the file and line number: a malformed ``FLASER`` line (bad count, non-numeric or
      missing values), beam counts that change within the log, no ``FLASER`` line at all, or truncated gzip.
    """
    text = read_text(path)
    rows, stamps, lines = [], [], []
    od_count, od_first, od_last = [], [], []
    od_skipped = 0
    num_beams = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.startswith("ODOM"):
            if rows:  # ODOM lines before the first scan carry no increment
                pose = _odom_pose(line)
                if pose is None:
                    od_skipped += 1  # reported in the result (odom_skipped), not silently lost
                else:
                    if od_count[-1] == 0:
                        od_first[-1] = pose
                    od_last[-1] = pose
                    od_count[-1] += 1
            continue
        if not line.startswith("FLASER"):
            continue
        tok = line.split()
        if tok[0] != "FLASER":
            continue
        try:
            n = int(tok[1])
        except (IndexError, ValueError):
            raise bad_file(path, f"FLASER: expected the number of beams after FLASER, got {tok[1:2]}", line=lineno) from None
        if n < 2:
            raise bad_file(path, f"FLASER: expected >= 2 beams, got {n}", line=lineno)
        if num_beams is None:
            num_beams = n
        elif n != num_beams:
            raise bad_file(path, f"FLASER: beam count {n} differs from the log's first scan ({num_beams})", line=lineno)
        need = 2 + n + _TAIL + 1
        if len(tok) < need:
            raise bad_file(
                path, f"FLASER: expected {n} ranges, 6 pose values and a timestamp ({need} fields), got {len(tok)} fields",
                line=lineno,
            )
        try:
            vals = np.array(tok[2 : need], dtype=np.float64)
        except ValueError:
            bad = next(t for t in tok[2:need] if not _is_float(t))
            raise bad_file(path, f"FLASER: non-numeric value {bad!r}", line=lineno) from None
        if not np.all(np.isfinite(vals)):
            raise bad_file(path, "FLASER: non-finite value", line=lineno)
        rows.append(vals)
        lines.append(lineno)
        od_count.append(0)
        od_first.append(_NAN3)
        od_last.append(_NAN3)
    if not rows:
        raise bad_file(path, "no FLASER lines (not a CARMEN laser log?)")
    data = np.stack(rows)
    n = num_beams
    ranges = data[:, :n].astype(np.float32)
    if np.any(ranges < 0):
        t = int(np.nonzero(np.any(ranges < 0, axis=1))[0][0])
        raise bad_file(path, "FLASER: negative range", line=lines[t])
    return CarmenLog(
        ranges=ranges,
        angles=carmen_beam_angles(n, angle_step),
        poses=np.ascontiguousarray(data[:, n : n + 3]),
        odom=np.ascontiguousarray(data[:, n + 3 : n + 6]),
        timestamps=np.ascontiguousarray(data[:, n + 6]),
        max_range=float(ranges.max()),
        odom_count=np.asarray(od_count, np.int32),
        odom_first=np.asarray(od_first, np.float64).reshape(-1, 3),
        odom_last=np.asarray(od_last, np.float64).reshape(-1, 3),
        odom_skipped=od_skipped,
    )


_NAN3 = (float("nan"),) * 3


def _odom_pose(line: str):
    """``(x, y, theta)`` of an ``ODOM`` line, or None when it is malformed (skipped; counted in ``odom_skipped``)."""
    tok = line.split()
    if tok[0] != "ODOM" or len(tok) < 4:
        return None
    try:
        pose = (float(tok[1]), float(tok[2]), float(tok[3]))
    except ValueError:
        return None
    return pose if all(np.isfinite(pose)) else None


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False
