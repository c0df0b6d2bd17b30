"""Differentiable calibration: camera extrinsics on the robot (plane and map-alignment costs solved with
optimistix) and soft, differentiable versions of the thresholded decisions (threshold tuning by gradient).

See :mod:`.params` (parameters, floor plane), :mod:`.costs` (residuals, robust losses), :mod:`.solve`
(optimistix solves, :class:`CalibResult`), :mod:`.soft` (sigmoid PCAM, soft Mahalanobis labels, soft F-score).
"""

from floorjax.calibrate.costs import LOSSES as LOSSES
from floorjax.calibrate.costs import MapObservations as MapObservations
from floorjax.calibrate.costs import half_sq as half_sq
from floorjax.calibrate.costs import joint_residuals as joint_residuals
from floorjax.calibrate.costs import map_residuals as map_residuals
from floorjax.calibrate.costs import plane_residuals as plane_residuals
from floorjax.calibrate.costs import point_plane_distances as point_plane_distances
from floorjax.calibrate.costs import points_to_world as points_to_world
from floorjax.calibrate.costs import robust_loss as robust_loss
from floorjax.calibrate.costs import robust_residual as robust_residual
from floorjax.calibrate.costs import signed_distance_field as signed_distance_field
from floorjax.calibrate.params import FIELDS as FIELDS
from floorjax.calibrate.params import PLANE_FIELDS as PLANE_FIELDS
from floorjax.calibrate.params import CalibParams as CalibParams
from floorjax.calibrate.params import camera_to_robot as camera_to_robot
from floorjax.calibrate.params import floor_plane as floor_plane
from floorjax.calibrate.params import from_floor_plane as from_floor_plane
from floorjax.calibrate.solve import SOLVERS as SOLVERS
from floorjax.calibrate.solve import CalibResult as CalibResult
from floorjax.calibrate.solve import calibrate_map as calibrate_map
from floorjax.calibrate.solve import calibrate_plane as calibrate_plane
from floorjax.calibrate.solve import (
    calibrate_plane_annealed as calibrate_plane_annealed,
)
from floorjax.calibrate.solve import result_message as result_message
from floorjax.calibrate.solve import solve_least_squares as solve_least_squares
from floorjax.calibrate.solve import solve_minimise as solve_minimise
