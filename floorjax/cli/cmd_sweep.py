"""``floorjax sweep INPUT... --spaces rgb,hsv,lab --out TABLE.csv``: thresholds x colour spaces (seed 001, 3.1).

Every INPUT (as in ``floorjax segment``) is segmented by the colour model in every space at every threshold, in one
jitted, vmapped computation per frame size (:func:`floorjax.colour.segment.sweep`): the minimum Mahalanobis distance is
computed once per (pixel, space) and compared with all thresholds. The CSV has one row per (frame, space,
threshold) with precision, recall, F and IoU against the depth-labelled floor on the pixels with depth (the
paper's protocol; see ``floorjax segment``). The CSV is written atomically.

Threshold grids: ``--thresholds`` for RGB and LAB (default 2:5:10, the paper's), ``--hsv-thresholds`` for HSV
(default 20:50:10, the paper's). The paper plots HSV distances multiplied by 10 (Fig. 11), so HSV thresholds are
compared with 10 x the HSV Mahalanobis distance; the table reports the thresholds as given.

With any sweep-engine option (``--stage pcam|colour|localize``, ``--grid KEY=V1,V2|KEY=LO:HI:N``,
``--memory-budget``, ``--resume``, ``--devices``, ``--figures``, ``--independent``) the sweep runs through
:mod:`floorjax.sweep` instead (see :mod:`floorjax.cli._sweep_engine`): a tidy table (config, frame, <grid keys>, metric,
value) written incrementally and atomically, resumable after a kill, sharded over devices.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from floorjax.cli._common import parse_grid, parse_spaces
from floorjax.cli.cmd_segment import add_input_arguments, load_frame, make_config

NAME = "sweep"
HELP = "colour floor segmentation over thresholds x colour spaces: precision / recall / F table (and PR figure)"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="RGB-D frames (as in floorjax segment)")
    p.add_argument("--spaces", default="rgb,hsv,lab", help="comma-separated colour spaces (default rgb,hsv,lab)")
    p.add_argument("--thresholds", default="2:5:10", help="RGB/LAB grid LO:HI:N (default 2:5:10)")
    p.add_argument("--hsv-thresholds", default="20:50:10", help="HSV grid LO:HI:N, x10 scale (default 20:50:10)")
    p.add_argument("--out", required=True, help="CSV table to write (atomically)")
    p.add_argument("--plot", default=None, help="write a PR-curve and F-vs-threshold figure (PNG)")
    p.add_argument("--k", type=int, default=3, help="k-means clusters of floor colour (default 3)")
    p.add_argument("--obstacle-k", type=int, default=3, help="obstacle colour clusters, 0 = off (default 3)")
    p.add_argument("--min-mass", type=float, default=0.1, help="smallest usable Gaussian mass fraction (default 0.1)")
    p.add_argument("--no-roi", action="store_true", help="label the whole image")
    add_input_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")
    # the sweep engine (issue 8): --stage pcam|colour|localize, --grid KEY=..., --memory-budget, --resume, --devices
    from floorjax.cli._sweep_engine import add_engine_arguments

    add_engine_arguments(p)


def thresholds_for(spaces, rgb_lab, hsv) -> tuple[np.ndarray, np.ndarray]:
    """``(thresholds (s, t), distance_scale (s,))`` for the given grids."""
    from floorjax.colour import segment as S

    if rgb_lab[2] != hsv[2] and "hsv" in spaces and any(s != "hsv" for s in spaces):
        raise ValueError(f"--hsv-thresholds: expected as many steps as --thresholds ({rgb_lab[2]}), got {hsv[2]}")
    n = hsv[2] if all(s == "hsv" for s in spaces) else rgb_lab[2]
    rows = [np.linspace(*(hsv[:2] if s == "hsv" else rgb_lab[:2]), n, dtype=np.float32) for s in spaces]
    return np.stack(rows), S.paper_distance_scale(spaces)


def run_sweep(frames: list, names: list[str], spaces, thresholds, scale, cfg, seed: int) -> list[dict]:
    """Plane detection, sweep inputs and the batched sweep for frames grouped by size; tidy rows."""
    import jax
    import jax.numpy as jnp

    from floorjax.colour import segment as S
    from floorjax.depth import planes as P

    detect = jax.jit(S.detect_planes)
    build = jax.jit(S.sweep_inputs)
    sweep = jax.jit(S.sweep, static_argnames="spaces")
    key = jax.random.key(seed)
    groups: dict = {}
    for i, fr in enumerate(frames):
        groups.setdefault(fr.shape, []).append(i)
    rows_by_frame: dict[int, list[dict]] = {}
    for shape, idx in groups.items():
        inputs = []
        for i in idx:
            fp = detect(jax.random.fold_in(key, 2 * i), frames[i])
            truth = P.floor_mask(frames[i].depth, frames[i].intrinsics, fp.floor) & fp.floor_ok
            inputs.append(build(frames[i], fp.floor, fp.walls, truth, cfg, floor_ok=fp.floor_ok))
        batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *inputs)
        sc = sweep(jax.random.fold_in(key, 1), batch, jnp.asarray(thresholds), cfg, spaces, jnp.asarray(scale))
        rows = S.sweep_table(sc, thresholds, [names[i] for i in idx], spaces)
        per = len(spaces) * thresholds.shape[1]
        for j, i in enumerate(idx):
            rows_by_frame[i] = rows[j * per:(j + 1) * per]
    return [r for i in range(len(frames)) for r in rows_by_frame[i]]


def table_csv(rows: list[dict]) -> str:
    from floorjax.colour.segment import SWEEP_COLUMNS

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SWEEP_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def plot_sweep(rows: list[dict], path, title: str = "") -> None:
    """Figs. 10-11 of the paper: mean precision-recall curves and mean F vs threshold, one line per space
    (HSV thresholds drawn divided by 10, the paper's scaling). Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from floorjax.cli._common import atomic_write_bytes

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for sp in dict.fromkeys(r["space"] for r in rows):
        ths = sorted({r["threshold"] for r in rows if r["space"] == sp})
        mean = {k: [np.mean([r[k] for r in rows if r["space"] == sp and r["threshold"] == t]) for t in ths]
                for k in ("precision", "recall", "f")}
        ax1.plot(mean["recall"], mean["precision"], "o-", label=sp.upper())
        x = np.asarray(ths) / (10.0 if sp == "hsv" else 1.0)
        ax2.plot(x, mean["f"], "o-", label=sp.upper() + (" (th / 10)" if sp == "hsv" else ""))
    ax1.set_xlabel("recall")
    ax1.set_ylabel("precision")
    ax1.set_title("precision / recall (mean over frames)")
    ax2.set_xlabel("threshold th")
    ax2.set_ylabel("F")
    ax2.set_title("F vs threshold")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run(args) -> int:
    from floorjax.cli._common import atomic_write_text, emit_json
    from floorjax.cli._sweep_engine import run_engine, wants_engine
    from floorjax.colour import segment as S

    if wants_engine(args):  # any engine option: tidy table, resumable, sharded (floorjax.sweep)
        return run_engine(args)

    spaces = parse_spaces(args.spaces)
    thresholds, scale = thresholds_for(spaces, parse_grid(args.thresholds, "--thresholds"),
                                       parse_grid(args.hsv_thresholds, "--hsv-thresholds"))
    cfg = make_config(args, space=spaces[0])
    frames, names = [], []
    for p in args.inputs:
        fr, _ = load_frame(p, args)
        frames.append(fr)
        names.append(Path(p).stem if Path(p).is_file() else Path(p).name)
    if len(set(names)) != len(names):  # disambiguate repeated stems
        names = [f"{n}#{i}" for i, n in enumerate(names)]
    rows = run_sweep(frames, names, spaces, thresholds, scale, cfg, args.seed)
    atomic_write_text(args.out, table_csv(rows))
    if args.plot:
        plot_sweep(rows, args.plot)
    best = S.best_by_space(rows)
    summary = {"out": args.out, "rows": len(rows), "frames": names, "spaces": list(spaces),
               "thresholds": {sp: thresholds[i].tolist() for i, sp in enumerate(spaces)},
               "best": {sp: {k: v for k, v in b.items()} for sp, b in best.items()}}
    if args.plot:
        summary["plot"] = args.plot
    if args.json:
        emit_json(summary)
    else:
        print(f"wrote {len(rows)} rows to {args.out}")
        for sp, b in best.items():
            print(f"  {sp}: best th {b['threshold']:g}  F {b['f']:.3f}  P {b['precision']:.3f}  R {b['recall']:.3f}")
    return 0
