"""The shared core every method builds on: camera model and pixel rays (:mod:`~floorjax.core.camera`), points and
planes (:mod:`~floorjax.core.geometry`), planar poses and odometry (:mod:`~floorjax.core.pose`), occupancy maps
(:mod:`~floorjax.core.occupancy`), the camera-on-robot mount and its floor plane (:mod:`~floorjax.core.mount`),
detection scores (:mod:`~floorjax.core.metrics`) and boundary checks (:mod:`~floorjax.core._checks`).

``core`` imports no other floorjax subpackage.
"""

from floorjax.core import camera, geometry, metrics, mount, occupancy, pose

__all__ = ["camera", "geometry", "metrics", "mount", "occupancy", "pose"]
