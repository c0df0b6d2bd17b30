"""PCAM floor detection, monocular (paper 000): grid cell means, percentage change against a sample floor cell,
the filtered matrix and the adaptive threshold (:mod:`~floorjax.pcam.detector`), and the obstacle-avoidance
commands it drives (:mod:`~floorjax.pcam.avoidance`)."""

from floorjax.pcam import avoidance, detector

__all__ = ["avoidance", "detector"]
