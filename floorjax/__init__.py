"""floorjax: JAX-vectorised floor perception for mobile robots.

One subpackage per method over a small core:

* :mod:`floorjax.core`: camera, rays, points and planes, poses and odometry, occupancy maps, the camera mount;
* :mod:`floorjax.depth`: voxel grid, RANSAC, plane segmentation and labels (shared by papers 001 and 002);
* :mod:`floorjax.pcam`: PCAM monocular floor detection and obstacle avoidance (paper 000);
* :mod:`floorjax.colour`: learned colour floor segmentation and the top-down floor map (paper 001);
* :mod:`floorjax.localize`: ground edges, distance field and particle filter (paper 002);
* :mod:`floorjax.calibrate`: differentiable camera calibration (optimistix);
* :mod:`floorjax.sweep`: resumable, sharded parameter sweeps;
* :mod:`floorjax.synth`: synthetic RGB-D scenes with exact truth; :mod:`floorjax.io`: loaders and writers.

Every stage function is pure, works on one example and is not jitted inside: wrap it in ``jax.jit`` and batch
it with ``jax.vmap``. The command line (:mod:`floorjax.cli`) and the demo (:mod:`floorjax.demo`) sit on top and
are not imported here.
"""

from floorjax import calibrate, colour, core, depth, io, localize, pcam, sweep, synth
from floorjax.core.camera import (
    Intrinsics,
    RGBDFrame,
    back_project,
    depth_to_points,
    project,
)
from floorjax.core.geometry import Plane, PointCloud, fit_plane_lstsq
from floorjax.core.occupancy import OccupancyMap
from floorjax.core.pose import Pose2, wrap_angle

__version__ = "0.1.0"

__all__ = [
    "calibrate", "colour", "core", "depth", "io", "localize", "pcam", "sweep", "synth",
    "Intrinsics", "RGBDFrame", "project", "back_project", "depth_to_points",
    "PointCloud", "Plane", "fit_plane_lstsq", "OccupancyMap", "Pose2", "wrap_angle",
]
