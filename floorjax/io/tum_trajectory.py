"""Trajectories in the TUM RGB-D benchmark format (``evo_ape tum ...`` reads them).

One pose per line: ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, unit quaternion in x y z w order);
lines starting with ``#`` are comments. A planar pose ``(x, y, theta)`` is written with ``z = 0`` and the yaw
quaternion ``(0, 0, sin(theta/2), cos(theta/2))``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from floorjax.core._checks import check_array
from floorjax.io._files import atomic_write_text, bad_file, read_text


class TumTrajectory(NamedTuple):
    """A TUM-format trajectory (host-side numpy).

    Fields:
      timestamps: ``(N,)`` float64 seconds.
      positions: ``(N, 3)`` float64 metres ``tx ty tz``.
      quaternions: ``(N, 4)`` float64 unit quaternions ``qx qy qz qw``.
    """

    timestamps: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.timestamps.shape[0])

    def yaw(self) -> np.ndarray:
        """``(N,)`` heading (radians) about z: the rotation's x axis projected on the x-y plane."""
        x, y, z, w = self.quaternions.T
        return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def xyt(self) -> np.ndarray:
        """``(N, 3)`` planar poses ``(x, y, yaw)``."""
        return np.concatenate([self.positions[:, :2], self.yaw()[:, None]], axis=1)


def yaw_quaternions(theta) -> np.ndarray:
    """``(N, 4)`` quaternions ``qx qy qz qw`` of rotations by ``theta`` (radians) about z."""
    t = np.asarray(theta, np.float64)
    z = np.zeros_like(t)
    return np.stack([z, z, np.sin(t / 2), np.cos(t / 2)], axis=-1)


def write_tum_trajectory(path, timestamps, poses_xyt) -> None:
    """Write planar poses as a TUM trajectory (atomically: temporary file + rename).

    Args:
      path: output file.
      timestamps: ``(N,)`` seconds (strictly increasing, as evo expects).
      poses_xyt: ``(N, 3)`` poses ``x y theta`` (metres, radians).
    """
    ts = np.asarray(timestamps, np.float64)
    xyt = np.asarray(poses_xyt, np.float64)
    check_array("timestamps", ts, ndim=1)
    check_array("poses_xyt", xyt, shape=(ts.shape[0], 3))
    if not (np.all(np.isfinite(ts)) and np.all(np.isfinite(xyt))):
        raise ValueError("timestamps/poses_xyt: expected finite values")
    if ts.size > 1 and np.any(np.diff(ts) <= 0):
        raise ValueError("timestamps: expected strictly increasing values")
    q = yaw_quaternions(xyt[:, 2])
    rows = np.column_stack([ts, xyt[:, 0], xyt[:, 1], np.zeros_like(ts), q])
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [f"{r[0]:.6f} " + " ".join(f"{v:.9g}" for v in r[1:]) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_tum_trajectory(path) -> TumTrajectory:
    """Read a TUM trajectory (or a TUM RGB-D ``groundtruth.txt``).

    Raises:
      ValueError naming the file and line: a line without 8 numbers, a non-unit quaternion, or no poses.
    """
    rows = []
    for lineno, line in enumerate(read_text(path).splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.replace(",", " ").split()
        if len(tok) != 8:
            raise bad_file(path, f"expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(tok)}", line=lineno)
        try:
            vals = np.array(tok, np.float64)
        except ValueError:
            raise bad_file(path, f"non-numeric value in {s!r}", line=lineno) from None
        if not np.all(np.isfinite(vals)):
            raise bad_file(path, "non-finite value", line=lineno)
        if abs(np.linalg.norm(vals[4:]) - 1.0) > 1e-3:
            raise bad_file(path, f"quaternion norm {np.linalg.norm(vals[4:]):.4f}, expected 1", line=lineno)
        rows.append(vals)
    if not rows:
        raise bad_file(path, "no poses (empty TUM trajectory)")
    a = np.stack(rows)
    q = a[:, 4:] / np.linalg.norm(a[:, 4:], axis=1, keepdims=True)
    return TumTrajectory(np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1:4]), q)
