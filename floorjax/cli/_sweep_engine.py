"""The command line of the sweep engine behind ``floorjax sweep --stage pcam|colour [--grid KEY=...] [--resume] ...``.

``floorjax/cli/cmd_sweep.py`` adds these arguments and hands over to :func:`run_engine` when any of them is
given; the frames come from :mod:`floorjax.sweep.datasets`.

Grid arguments (repeatable, Cartesian product in the order given): ``--grid KEY=V1,V2,..`` or ``--grid
KEY=LO:HI:N`` (``N`` evenly spaced values, ends included). Keys are the stage config's field names
(``floorjax.pcam.detector.PcamConfig`` for ``pcam``: ``threshold``, ``size`` as ``300x535``, ``grid`` as ``37x5``, ``rule``,
``chroma_weight``, ...; ``floorjax.colour.segment.SegmentConfig`` for ``colour``: ``threshold``, ``space``, ``k``, ...). A
vector leaf takes values written ``a/b/c``. Without ``--grid``, the colour stage sweeps ``--spaces`` x their
``--thresholds`` / ``--hsv-thresholds`` grids (default the paper's, :data:`floorjax.colour.segment.PAPER_THRESHOLDS`)
and the PCAM stage the paper's thresholds 20, 30, 40, 50.
"""

from __future__ import annotations

import re
import sys

import numpy as np

ENGINE_FLAGS = ("stage", "grid", "resume", "memory_budget", "devices", "figures", "independent", "coordinator",
                "num_processes", "process_id", "parquet")


def add_engine_arguments(p) -> None:
    """The engine's options (added to ``floorjax sweep``)."""
    p.add_argument("--stage", choices=("colour", "pcam", "localize"), default=None,
                   help="stage to sweep with the sweep engine (tidy table: config, frame, <keys>, metric, value)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2|KEY=LO:HI:N",
                   help="config field values to sweep (repeatable; Cartesian product)")
    p.add_argument("--memory-budget", default=None, metavar="BYTES",
                   help="memory per device for one chunk, e.g. 2G, 512M (default 2G)")
    p.add_argument("--resume", action="store_true", help="continue a killed sweep into --out, skipping what is done")
    p.add_argument("--devices", type=int, default=None, help="devices to shard configs over (default all)")
    p.add_argument("--independent", action="store_true",
                   help="pcam: detect every frame independently (no threshold carried from frame to frame)")
    p.add_argument("--figures", default=None, metavar="DIR", help="write summary figures (PR, metric vs key, heat maps)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--parquet", action="store_true",
                   help="also write the table as Parquet (OUT with a .parquet suffix; needs pyarrow)")
    g = p.add_argument_group("multi-host (jax.distributed; without these, JAX's cluster auto-detection, e.g. "
                             "SLURM srun or mpirun, when it finds a multi-task job)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="process 0's coordinator address")
    g.add_argument("--num-processes", type=int, default=None, metavar="N", help="processes in the job")
    g.add_argument("--process-id", type=int, default=None, metavar="I", help="this process's rank, 0..N-1")
    p.add_argument("--localize-steps", type=int, default=None, metavar="T",
                   help="localize: scans per CARMEN log (from scan 0; default the whole log)")
    p.add_argument("--particles", type=int, default=None, help="localize: particles (a static grid key also works)")


def wants_engine(args) -> bool:
    return bool(args.stage or args.grid or args.resume or args.memory_budget or args.devices or args.figures
                or args.independent or args.coordinator or args.num_processes or args.process_id is not None
                or args.parquet)


def parse_bytes(text: str) -> int:
    """'2G' / '512M' / '1.5e9' -> bytes."""
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([kKmMgGtT]?)[iI]?[bB]?\s*", str(text))
    if not m:
        raise ValueError(f"--memory-budget: expected bytes like 2G, 512M or 2e9, got {text!r}")
    try:
        v = float(m.group(1))
    except ValueError:
        raise ValueError(f"--memory-budget: expected bytes like 2G, 512M or 2e9, got {text!r}") from None
    mult = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3, "t": 1024**4}[m.group(2).lower()]
    if not v > 0:
        raise ValueError(f"--memory-budget: expected a positive size, got {text!r}")
    return int(v * mult)


def _numbers(text: str, key: str, cast=float) -> list:
    lohin = text.split(":")
    from floorjax.sweep.grid import linspace_values

    if len(lohin) == 3:
        try:
            lo, hi, n = float(lohin[0]), float(lohin[1]), int(lohin[2])
        except ValueError:
            raise ValueError(f"--grid {key}: expected LO:HI:N like 20:50:4, got {text!r}") from None
        if n < 1:
            raise ValueError(f"--grid {key}: expected N >= 1 in LO:HI:N, got {text!r}")
        vals = linspace_values(lo, hi, n)
        if cast is int:
            if any(v != round(v) for v in vals):
                raise ValueError(f"--grid {key}: integer field, but {text!r} gives non-integers {vals}")
            return [int(round(v)) for v in vals]
        return vals
    out = []
    for t in text.split(","):
        try:
            v = float(t)
        except ValueError:
            raise ValueError(f"--grid {key}: expected numbers, got {t!r} in {text!r}") from None
        if cast is int:
            if v != round(v):
                raise ValueError(f"--grid {key}: expected integers, got {t!r}")
            v = int(round(v))
        out.append(v)
    return out


def parse_grid_args(items, config, choices=None) -> dict:
    """``["threshold=20:50:4", "rule=algorithm,text", "size=300x535"]`` -> ``{key: [values]}`` typed by the
    config's fields. Raises ValueError naming the key (and listing the valid ones when unknown)."""
    from floorjax.sweep.grid import config_fields

    fields = config_fields(config, choices)
    grid: dict = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid: expected KEY=V1,V2,.. or KEY=LO:HI:N, got {item!r}")
        key, spec = (s.strip() for s in item.split("=", 1))
        if key not in fields:
            valid = ", ".join(fields)
            raise ValueError(f"--grid: unknown key {key!r}; valid keys for {type(config).__name__}: {valid}")
        if key in grid:
            raise ValueError(f"--grid: key {key!r} given twice")
        if not spec:
            raise ValueError(f"--grid {key}: expected values after '='")
        fi = fields[key]
        if fi.kind == "traced":
            if fi.shape:
                vals = []
                for t in spec.split(","):
                    try:
                        vals.append(np.asarray([float(x) for x in t.split("/")], np.float64).reshape(fi.shape))
                    except ValueError:
                        raise ValueError(f"--grid {key}: expected values of shape {fi.shape} written a/b/c, "
                                         f"got {t!r}") from None
            else:
                vals = _numbers(spec, key, int if np.dtype(fi.dtype).kind in "iu" else float)
        else:
            d = fi.default
            if isinstance(d, bool):
                table = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
                try:
                    vals = [table[t.strip().lower()] for t in spec.split(",")]
                except KeyError as e:
                    raise ValueError(f"--grid {key}: expected true/false, got {e.args[0]!r}") from None
            elif isinstance(d, int):
                vals = _numbers(spec, key, int)
            elif isinstance(d, float):
                vals = _numbers(spec, key, float)
            elif isinstance(d, tuple):
                vals = []
                for t in spec.split(","):
                    try:
                        vals.append(tuple(int(x) for x in t.lower().split("x")))
                    except ValueError:
                        raise ValueError(f"--grid {key}: expected values like "
                                         f"{'x'.join(str(v) for v in d)}, got {t!r}") from None
            else:
                vals = [t.strip() for t in spec.split(",")]
        grid[key] = vals
    return grid


# --------------------------------------------------------------------------------------------------- running


def threshold_grids(args) -> dict:
    """``{space: (lo, hi, n)}`` from ``--thresholds`` (RGB, LAB) and ``--hsv-thresholds``; the paper's grids
    (:data:`floorjax.colour.segment.PAPER_THRESHOLDS`) where not given."""
    from floorjax.cli._common import parse_grid
    from floorjax.colour.segment import PAPER_THRESHOLDS

    out = dict(PAPER_THRESHOLDS)
    if args.thresholds is not None:
        rl = parse_grid(args.thresholds, "--thresholds")
        out.update(rgb=rl, lab=rl)
    if args.hsv_thresholds is not None:
        out["hsv"] = parse_grid(args.hsv_thresholds, "--hsv-thresholds")
    return out


def colour_setup(args):
    """``(stage, grid, dataset, key, spaces)`` of a colour sweep from the CLI options: the colour stage with the
    ``floorjax segment`` options, ``--grid`` or else every ``--spaces`` space with its threshold grid, the
    inputs' frames (planes from ``fold_in(key(seed), 2 i)``) and the sweep key ``fold_in(key(seed), 1)``."""
    import jax

    from floorjax.cli._common import parse_spaces
    from floorjax.cli.cmd_segment import make_config
    from floorjax.sweep.datasets import colour_dataset
    from floorjax.sweep.stages import colour_grid, colour_stage

    spaces = parse_spaces(args.spaces)
    cfg = make_config(args, space=spaces[0])
    stage = colour_stage(cfg)
    if getattr(args, "grid", None):
        grid = parse_grid_args(args.grid, stage.config, stage.choices)
    else:
        grid = colour_grid(spaces, thresholds=threshold_grids(args))
    root = jax.random.key(args.seed)
    dataset = colour_dataset(args.inputs, cfg, key=root, frame=args.frame)
    return stage, grid, dataset, jax.random.fold_in(root, 1), spaces


LOCALIZE_GRID = {"num_particles": [200, 500], "pf.weight": ["inverse", "robust"],
                 "pf.predict_noise": [np.asarray([0.03, 0.03, 0.0175]), np.asarray([0.06, 0.06, 0.035])]}


def localize_setup(args) -> list:
    """``[(log name, stage, grid, dataset)]`` of a localization sweep over CARMEN logs (the INPUTs): per log its
    map and distance field (:func:`floorjax.sweep.datasets.carmen_dataset`: the log's real wheel odometry, even-odd
    split), the filter configured for real odometry (:func:`floorjax.localize.carmen.filter_config`) and started
    around step 0's true pose (``floorjax.localize.carmen.TRACK_INIT_STD``), ``--grid`` or else particles x weight x
    motion noise (:data:`LOCALIZE_GRID`)."""
    from floorjax.localize import carmen
    from floorjax.sweep.datasets import carmen_dataset, carmen_name
    from floorjax.sweep.stages import localize_config, localize_stage

    names = [carmen_name(p) for p in args.inputs]
    if len(set(names)) != len(names):
        raise ValueError(f"INPUT: expected CARMEN logs with distinct names, got {names}")
    out = []
    for i, path in enumerate(args.inputs):
        dataset, seq = carmen_dataset(path, steps=args.localize_steps)
        base = localize_config(seq.field, pf=carmen.filter_config("robust", "log"), num_particles=args.particles or 500,
                               start=np.asarray(seq.truth[0]), start_std=carmen.TRACK_INIT_STD, seed=args.seed)
        stage = localize_stage(base)
        grid = parse_grid_args(args.grid, stage.config, stage.choices) if args.grid else dict(LOCALIZE_GRID)
        out.append((names[i], stage, grid, dataset))
    return out


def per_log_path(out, name: str):
    """Where one log's table of a several-log localize sweep goes: ``<stem>-<log><suffix>`` beside ``out``."""
    from pathlib import Path

    out = Path(out)
    return out.with_name(f"{out.stem}-{name}{out.suffix}")


def _localize_sweeps(args):
    """One sweep per log (its own table and fingerprint, resumable), merged into one tidy table at ``--out``."""
    from types import SimpleNamespace

    from floorjax.io import atomic_write_text
    from floorjax.sweep.table import Table, write_parquet

    runs = localize_setup(args)
    results = []
    for name, stage, grid, dataset in runs:
        out = args.out if len(runs) == 1 else per_log_path(args.out, name)
        results.append(sweep_with_args(args, stage, dataset, grid, None, out=out,
                                       parquet=len(runs) == 1 and args.parquet))
    first = results[0]
    if len(runs) == 1 or jax_process_index() != 0:
        return first
    table = Table(first.table.columns, [r for res in results for r in res.table.rows])
    atomic_write_text(args.out, table.to_csv_text())
    if args.parquet:
        from pathlib import Path

        write_parquet(table, Path(args.out).with_suffix(".parquet"))
    stats = dict(first.stats)
    for k in ("seconds", "chunks_computed", "chunks_skipped", "items_computed", "compile_s"):
        stats[k] = sum(r.stats[k] for r in results)
    stats["items_per_s"] = stats["items_computed"] / stats["seconds"] if stats["seconds"] > 0 else float("nan")
    stats["over_memory_budget"] = any(r.stats["over_memory_budget"] for r in results)
    stats["memory_source"] = "estimate" if any(r.stats["memory_source"] == "estimate" for r in results) else "backend"
    return SimpleNamespace(table=table, grid=first.grid, stats=stats,
                           skipped_frames=[s for r in results for s in r.skipped_frames])


def jax_process_index() -> int:
    import jax

    return jax.process_index()


def sweep_with_args(args, stage, dataset, grid, key=None, *, out=None, parquet=None):
    """:func:`floorjax.sweep.run_sweep` with the engine options of ``args`` (``out``/``parquet`` override
    ``--out``/``--parquet``); skipped frames are printed on stderr (once each)."""
    import warnings

    import jax

    from floorjax.sweep import run_sweep

    devices = getattr(args, "devices", None)
    if devices is not None and not 1 <= devices <= len(jax.devices()):
        raise ValueError(f"--devices: expected 1..{len(jax.devices())} (this process sees {len(jax.devices())}; "
                         "on CPU set XLA_FLAGS=--xla_force_host_platform_device_count=N before starting)")
    budget = parse_bytes(args.memory_budget) if getattr(args, "memory_budget", None) else 2 * 1024**3
    with warnings.catch_warnings():  # skipped frames are reported once, below
        warnings.filterwarnings("ignore", message="sweep: skipping")
        res = run_sweep(stage, dataset, grid, out=args.out if out is None else out,
                        resume=getattr(args, "resume", False), memory_budget=budget, devices=devices,
                        progress=not args.no_progress, key=key,
                        parquet=getattr(args, "parquet", False) if parquet is None else parquet)
    for fid, reason in res.skipped_frames:
        print(f"floorjax sweep: skipped {fid}: {reason}", file=sys.stderr)
    return res


def run_engine(args) -> int:
    """``floorjax sweep`` through the sweep engine; prints a summary (``--json``: one object)."""
    import jax

    from floorjax.cli._common import emit_json
    from floorjax.sweep import best_configs, summary_figures
    from floorjax.sweep.datasets import pcam_dataset
    from floorjax.sweep.distributed import initialize
    from floorjax.sweep.stages import pcam_stage

    pid, _ = initialize(args.coordinator, args.num_processes, args.process_id)  # before any JAX backend use
    stage_name = args.stage or "colour"
    if stage_name == "localize":
        main_metric, along_default = "within_0_5m", "num_particles"
    elif stage_name == "pcam":
        from floorjax.pcam import detector as pcam

        stage = pcam_stage(pcam.PcamConfig(), sequential=not args.independent)
        grid = parse_grid_args(args.grid, stage.config, stage.choices) if args.grid else \
            {"threshold": [20.0, 30.0, 40.0, 50.0]}
        dataset = pcam_dataset(args.inputs, key=jax.random.key(args.seed), frame=args.frame)
        key = None
        main_metric, along_default = "cell_accuracy", "threshold"
    else:
        stage, grid, dataset, key, _ = colour_setup(args)
        main_metric, along_default = "f", "threshold"

    res = _localize_sweeps(args) if stage_name == "localize" else sweep_with_args(args, stage, dataset, grid, key)
    if pid != 0:  # process 0 writes the table and prints the summary
        return 0
    table = res.table
    best = best_configs(table)
    figures = []
    keys = table.config_keys
    numeric = [k for k in keys if all(isinstance(v, (int, float)) for v in table.column(k))]
    along = along_default if along_default in numeric else (numeric[0] if numeric else None)
    by = tuple(k for k in keys if k != along and len(table.unique(k)) > 1)
    if args.figures:
        figures += [str(p) for p in summary_figures(table, args.figures, along=along, by=by)]
    if args.plot:
        figures.append(_plot(table, args.plot, main_metric if main_metric in best else
                             next(iter(best), None), along, by))
    stats = {k: res.stats[k] for k in ("seconds", "items_per_s", "chunks_computed", "chunks_skipped",
                                       "configs_per_chunk", "frames_per_chunk", "devices", "processes",
                                       "compile_s", "shared_block")}
    summary = {"out": args.out, "stage": stage_name, "rows": len(table), "configs": len(res.grid),
               "frames": len(table.unique("frame")), "skipped_frames": [list(s) for s in res.skipped_frames],
               "best": best, "figures": figures, "stats": stats,
               "over_memory_budget": res.stats["over_memory_budget"], "memory_source": res.stats["memory_source"]}
    if args.json:
        emit_json(summary)
    else:
        print(f"wrote {len(table)} rows ({len(res.grid)} configs x {summary['frames']} frames) to {args.out}")
        for m, b in best.items():
            print(f"  best {m}: {b['mean']:.4g} at {b['values']}")
        print(f"  {stats['items_per_s']:.0f} config x frame items/s on {stats['devices']} device(s), "
              f"{stats['processes']} process(es); compiling took {stats['compile_s']:.1f} s", file=sys.stderr)
    return 1 if res.skipped_frames else 0


def _plot(table, path, metric, along, by) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from floorjax.sweep.plots import metric_vs, pr_curves, save_figure

    has_pr = {"precision", "recall"} <= set(table.unique("metric"))
    fig, axes = plt.subplots(1, 2 if has_pr else 1, figsize=(10 if has_pr else 5, 4))
    axes = np.atleast_1d(axes)
    if along is not None and metric is not None:
        metric_vs(table, metric=metric, along=along, by=by, ax=axes[-1])
    if has_pr and along is not None:
        pr_curves(table, along=along, by=by, ax=axes[0])
    save_figure(fig, path)
    return str(path)
