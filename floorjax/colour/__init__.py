"""Learned colour floor segmentation, RGB-D (paper 001): colour spaces (:mod:`~floorjax.colour.spaces`),
weighted k-means (:mod:`~floorjax.colour.kmeans`), Gaussian colour models and Mahalanobis scoring
(:mod:`~floorjax.colour.gaussians`), the region of interest (:mod:`~floorjax.colour.roi`), the per-frame pipeline
and the learned model over a sequence (:mod:`~floorjax.colour.segment`) and the top-down floor map
(:mod:`~floorjax.colour.floormap`). Plane detection comes from :mod:`floorjax.depth`."""

from floorjax.colour import floormap, gaussians, kmeans, roi, segment, spaces

__all__ = ["floormap", "gaussians", "kmeans", "roi", "segment", "spaces"]
