"""Sweeps at scale: a stage's config grid x a dataset's frames, vmapped in chunks, sharded, resumable.

Quick use::

    from floorjax import sweep
    stage = sweep.Stage("threshold", MyConfig(), evaluate=lambda frame, cfg: {"frac": ...})
    res = sweep.run_sweep(stage, frames, {"threshold": [0.1, 0.2, 0.3]}, out="table.csv")
    res.table                     # tidy: config, frame, <grid keys>, metric, value
    sweep.best_configs(res.table)  # best config per metric (mean over frames)
    sweep.best_along(res.table, by="space", along="threshold", metric="f")  # per space, the best threshold

Modules: :mod:`.grid` (validation, static/traced split), :mod:`.engine` (chunking, sharding, prefetch,
resume), :mod:`.table` (the table, its journal, Parquet and :func:`read_table`), :mod:`.fingerprint` (what a
resumed sweep must match), :mod:`.distributed` (multi-host on ``jax.distributed``), :mod:`.plots` (summaries),
:mod:`.stages` (adapters for floorjax's stages: PCAM, colour segmentation, localization), :mod:`.datasets`
(frames from files and CARMEN logs).
"""

from floorjax.sweep.engine import Dataset as Dataset
from floorjax.sweep.engine import Stage as Stage
from floorjax.sweep.engine import SweepResult as SweepResult
from floorjax.sweep.engine import run_sweep as run_sweep
from floorjax.sweep.grid import Grid as Grid
from floorjax.sweep.grid import config_fields as config_fields
from floorjax.sweep.grid import linspace_values as linspace_values
from floorjax.sweep.grid import make_grid as make_grid
from floorjax.sweep.plots import best_along as best_along
from floorjax.sweep.plots import best_configs as best_configs
from floorjax.sweep.plots import colour_figure as colour_figure
from floorjax.sweep.plots import f_vs_threshold as f_vs_threshold
from floorjax.sweep.plots import frame_heatmap as frame_heatmap
from floorjax.sweep.plots import metric_vs as metric_vs
from floorjax.sweep.plots import pr_curves as pr_curves
from floorjax.sweep.plots import save_figure as save_figure
from floorjax.sweep.plots import summary_figures as summary_figures
from floorjax.sweep.table import Table as Table
from floorjax.sweep.table import read_table as read_table

__all__ = [
    "Dataset", "Stage", "SweepResult", "run_sweep", "Grid", "config_fields", "linspace_values", "make_grid",
    "best_along", "best_configs", "colour_figure", "f_vs_threshold", "frame_heatmap", "metric_vs", "pr_curves",
    "save_figure", "summary_figures", "Table", "read_table",
]
