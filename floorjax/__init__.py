"""floorjax: JAX-vectorised floor perception for mobile robots.

Core types are re-exported here; each stage is a module (``floorjax.pcam``, ``floorjax.voxel``, ...).
Every stage function is pure, works on one example and is not jitted inside: wrap it in ``jax.jit`` and batch
it with ``jax.vmap``.
"""

from .camera import Intrinsics as Intrinsics, RGBDFrame as RGBDFrame, project as project
from .camera import back_project as back_project, depth_to_points as depth_to_points
from .geometry import PointCloud as PointCloud, Plane as Plane, fit_plane_lstsq as fit_plane_lstsq
from .occupancy import OccupancyMap as OccupancyMap
from .pose import Pose2 as Pose2, wrap_angle as wrap_angle

__version__ = "0.1.0"

# Stage modules load on first use (``floorjax.pcam``), so ``import floorjax`` stays cheap.
_STAGES = (
    "pcam", "avoidance",                                            # paper 000
    "voxel", "ransac", "planes",                                    # depth geometry
    "colour", "kmeans", "gaussians", "roi", "floormap", "metrics", "segment",  # paper 001
    "floorcal", "band", "ground_edges", "edges_types", "distance_field", "particle_filter",
    "rgbd_localize", "carmen",                                      # paper 002
    "calibrate", "sweep", "synth", "io", "report", "demo",
)


def __getattr__(name):
    if name in _STAGES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'floorjax' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_STAGES))

__all__ = [
    "Intrinsics", "RGBDFrame", "project", "back_project", "depth_to_points",
    "PointCloud", "Plane", "fit_plane_lstsq", "OccupancyMap", "Pose2", "wrap_angle",
]
