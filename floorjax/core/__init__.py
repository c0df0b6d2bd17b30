"""The shared core every method builds on: camera model and pixel rays (:mod:`~floorjax.core.camera`), points and
planes (:mod:`~floorjax.core.geometry`), planar poses (:mod:`~floorjax.core.pose`), relative motion and the
odometry-noise model (:mod:`~floorjax.core.odometry`), occupancy maps (:mod:`~floorjax.core.occupancy`), the
camera-on-robot mount, the ground frame of every top-down product and the floor plane (:mod:`~floorjax.core.mount`),
memory-bounded chunked maps (:mod:`~floorjax.core.chunks`), status flags (:mod:`~floorjax.core.status`),
detection scores (:mod:`~floorjax.core.metrics`) and boundary checks (:mod:`~floorjax.core._checks`).

``core`` imports no other floorjax subpackage.
"""

from floorjax.core import (
    camera,
    chunks,
    geometry,
    metrics,
    mount,
    occupancy,
    odometry,
    pose,
    status,
)

__all__ = ["camera", "chunks", "geometry", "metrics", "mount", "occupancy", "odometry", "pose", "status"]
