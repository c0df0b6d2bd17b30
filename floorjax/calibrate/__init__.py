"""Differentiable calibration: camera extrinsics on the robot (plane and map-alignment costs solved with
optimistix) and soft, differentiable versions of the thresholded decisions (threshold tuning by gradient).

See :mod:`.params` (parameters, floor plane), :mod:`.costs` (residuals, robust losses), :mod:`.solve`
(optimistix solves, :class:`CalibResult`), :mod:`.soft` (sigmoid PCAM, soft Mahalanobis labels, soft F-score).
"""

from .costs import (
    LOSSES as LOSSES,
    MapObservations as MapObservations,
    half_sq as half_sq,
    joint_residuals as joint_residuals,
    map_residuals as map_residuals,
    plane_residuals as plane_residuals,
    point_plane_distances as point_plane_distances,
    points_to_world as points_to_world,
    robust_loss as robust_loss,
    robust_residual as robust_residual,
    signed_distance_field as signed_distance_field,
)
from .params import (
    FIELDS as FIELDS,
    PLANE_FIELDS as PLANE_FIELDS,
    CalibParams as CalibParams,
    camera_to_robot as camera_to_robot,
    floor_plane as floor_plane,
    from_floor_plane as from_floor_plane,
)
from .solve import (
    SOLVERS as SOLVERS,
    CalibResult as CalibResult,
    calibrate_map as calibrate_map,
    calibrate_plane as calibrate_plane,
    calibrate_plane_annealed as calibrate_plane_annealed,
    result_message as result_message,
    solve_least_squares as solve_least_squares,
    solve_minimise as solve_minimise,
)
