"""Ground-edge localization (paper 002): chessboard floor calibration (:mod:`~floorjax.localize.floorcal`; its
ground-plane frame is :class:`floorjax.core.mount.GroundFrame`), the dynamic band + RANSAC for the true ground (:mod:`~floorjax.localize.band`),
ground edges (:mod:`~floorjax.localize.ground_edges`, :class:`~floorjax.localize.edges.EdgePoints`), the map's
distance field (:mod:`~floorjax.localize.distance_field`), the particle filter
(:mod:`~floorjax.localize.particle_filter`), the RGB-D front end over a sequence (:mod:`~floorjax.localize.rgbd`),
the synthetic-folder driver (:mod:`~floorjax.localize.sequence`) and CARMEN laser logs
(:mod:`~floorjax.localize.carmen`)."""

from floorjax.localize import (
    band,
    carmen,
    distance_field,
    edges,
    floorcal,
    ground_edges,
    particle_filter,
    rgbd,
    sequence,
)

__all__ = ["band", "carmen", "distance_field", "edges", "floorcal", "ground_edges", "particle_filter", "rgbd",
           "sequence"]
