"""``floorjax sweep INPUT... --spaces rgb,hsv,lab --out TABLE.csv``: thresholds x colour spaces (seed 001, 3.1).

Every INPUT (as in ``floorjax segment``) is swept by the sweep engine (:func:`floorjax.sweep.run_sweep` with
:func:`floorjax.sweep.stages.colour_stage`, frames from :func:`floorjax.sweep.datasets.colour_dataset`): per frame
and space the colour model is fitted once (k-means++ from the frame's own key, split from ``--seed``) and its
labelling distance compared with every threshold of that space's grid.

The CSV is the engine's tidy table, written incrementally and atomically: one row per (config, frame, metric),
columns ``config, frame, space, threshold, metric, value``; the metrics are ``precision``, ``recall``, ``f``,
``iou`` against the depth-labelled floor on the pixels with depth (the paper's protocol; see ``floorjax
segment``) and ``floor_fraction``. (Its wide form, one row per frame x space x threshold, is a pivot:
``floorjax.sweep.Table.read_csv(path).where(metric="f")``.) Frames of another size than the first, or that cannot
be read, are reported on stderr and skipped (exit status 1).

Threshold grids: ``--thresholds`` for RGB and LAB, ``--hsv-thresholds`` for HSV, both ``LO:HI:N``; the defaults are
the paper's (:data:`floorjax.colour.segment.PAPER_THRESHOLDS`: 2:5:10 and 20:50:10). The paper plots HSV distances
multiplied by 10 (Fig. 11), so HSV thresholds are compared with 10 x the HSV Mahalanobis distance; the table reports
the thresholds as given.

``--json`` prints one summary object: ``out``, ``rows`` (of the table), ``frames`` (the frame ids swept),
``spaces``, ``thresholds`` (per space), ``best`` (per space the threshold with the best mean F over frames, with its
``f``, ``precision``, ``recall`` and ``per_frame_f``; :func:`floorjax.sweep.best_along`) and ``plot`` when given.

With any other sweep-engine option (``--stage pcam|colour|localize``, ``--grid KEY=V1,V2|KEY=LO:HI:N``,
``--memory-budget``, ``--resume``, ``--devices``, ``--figures``, ``--independent``, ``--parquet``, the multi-host
``--coordinator HOST:PORT --num-processes N --process-id I``) the same engine runs with that stage and grid and
prints the engine's summary instead (see :mod:`floorjax.cli._sweep_engine`): resumable after a kill (``--resume``
refuses a table written by another sweep and says what changed), sharded over devices and hosts.

``--stage localize`` takes CARMEN logs as INPUTs: the particle filter started at scan 0's true pose, over
``--localize-steps`` scans of each log, swept over particles x weight x motion noise by default (``--grid``
otherwise); metrics per scan include ``within_0_5m``, ``lost`` and ``false_confidence``. Several logs: one table
per log (``OUT-<log>.csv``, each resumable) and their rows together in OUT.

Multi-host: start the same command on every host with ``--coordinator HOST0:PORT --num-processes N
--process-id I`` (or inside ``srun`` / ``mpirun`` without them: JAX detects the job); process 0 writes OUT and
prints the summary (see :mod:`floorjax.sweep.distributed`).
"""

from __future__ import annotations

from floorjax.cli.cmd_segment import add_input_arguments

NAME = "sweep"
HELP = "colour floor segmentation over thresholds x colour spaces: tidy precision / recall / F table (and PR figure)"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="RGB-D frames (as in floorjax segment)")
    p.add_argument("--spaces", default="rgb,hsv,lab", help="comma-separated colour spaces (default rgb,hsv,lab)")
    p.add_argument("--thresholds", default=None, metavar="LO:HI:N",
                   help="RGB/LAB threshold grid (default: the paper's, floorjax.colour.segment.PAPER_THRESHOLDS)")
    p.add_argument("--hsv-thresholds", default=None, metavar="LO:HI:N",
                   help="HSV threshold grid, x10 scale (default: the paper's, floorjax.colour.segment.PAPER_THRESHOLDS)")
    p.add_argument("--out", required=True,
                   help="CSV to write: the tidy table (config, frame, space, threshold, metric, value), atomically")
    p.add_argument("--plot", default=None, help="write a PR-curve and F-vs-threshold figure (PNG)")
    p.add_argument("--k", type=int, default=3, help="k-means clusters of floor colour (default 3)")
    p.add_argument("--obstacle-k", type=int, default=3, help="obstacle colour clusters, 0 = off (default 3)")
    p.add_argument("--min-mass", type=float, default=0.1, help="smallest usable Gaussian mass fraction (default 0.1)")
    p.add_argument("--no-roi", action="store_true", help="label the whole image")
    add_input_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")
    # the sweep engine's own options: --stage pcam|colour|localize, --grid KEY=..., --memory-budget, --resume, ...
    from floorjax.cli._sweep_engine import add_engine_arguments

    add_engine_arguments(p)


def run(args) -> int:
    from floorjax.cli._common import emit_json
    from floorjax.cli._sweep_engine import (
        colour_setup,
        run_engine,
        sweep_with_args,
        wants_engine,
    )
    from floorjax.sweep import best_along, colour_figure, save_figure

    if wants_engine(args):  # another stage or grid, resume, devices, figures: the engine's summary
        return run_engine(args)

    stage, grid, dataset, key, spaces = colour_setup(args)
    res = sweep_with_args(args, stage, dataset, grid, key)
    table = res.table
    best = best_along(table, by="space", along="threshold", metric="f", report=("precision", "recall"))
    if args.plot:
        save_figure(colour_figure(table), args.plot)
    thresholds = {sp: [p["threshold"] for p in grid if p["space"] == sp] for sp in spaces}
    summary = {"out": args.out, "rows": len(table), "frames": table.unique("frame"), "spaces": list(spaces),
               "thresholds": thresholds, "best": best, "over_memory_budget": res.stats["over_memory_budget"],
               "memory_source": res.stats["memory_source"]}
    if args.plot:
        summary["plot"] = args.plot
    if args.json:
        emit_json(summary)
    else:
        print(f"wrote {len(table)} rows to {args.out}")
        for sp, b in best.items():
            print(f"  {sp}: best th {b['threshold']:g}  F {b['f']:.3f}  P {b['precision']:.3f}  R {b['recall']:.3f}")
    return 1 if res.skipped_frames else 0
