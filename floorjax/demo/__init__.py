"""``floorjax demo``: every stage end to end on synthetic scenes (and the shared real data when given), written
as a markdown report with figures (:mod:`~floorjax.demo.report`)."""

from floorjax.demo.run import run_demo

__all__ = ["run_demo"]
