"""Depth geometry (paper 001, sections 2.1-2.2, shared with paper 002): voxel grid (:mod:`~floorjax.depth.voxel`),
vectorised RANSAC and plane refinement (:mod:`~floorjax.depth.ransac`), multi-plane segmentation and
floor / wall / ceiling labels (:mod:`~floorjax.depth.planes`)."""

from floorjax.depth import planes, ransac, voxel

__all__ = ["planes", "ransac", "voxel"]
