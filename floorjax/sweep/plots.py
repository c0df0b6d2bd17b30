"""Summaries of a sweep table: best config per metric, PR curves, metric vs threshold, per-frame heat maps.

Figures are matplotlib (Agg backend, no display needed); :func:`save_figure` writes them atomically. Every function
takes a :class:`~floorjax.sweep.table.Table` (``SweepResult.table`` or ``Table.read_csv(path)``). Means are over
frames (NaN metric values are ignored; a config whose values are all NaN has no mean).
"""

from __future__ import annotations

import io
import math
from typing import Sequence

import numpy as np

from floorjax.io import atomic_write_bytes
from floorjax.sweep.table import Table


def _cols(table: Table):
    c = table.columns
    return c.index("config"), c.index("frame"), c.index("metric"), c.index("value")


def config_means(table: Table, metric: str) -> dict[int, tuple[dict, float, int]]:
    """``{config index: (config values, mean over frames, frames counted)}`` for one metric."""
    ic, _, im, iv = _cols(table)
    keys = table.config_keys
    kidx = [table.columns.index(k) for k in keys]
    acc: dict[int, list] = {}
    vals: dict[int, dict] = {}
    for r in table.rows:
        if r[im] != metric:
            continue
        acc.setdefault(r[ic], []).append(float(r[iv]))
        vals.setdefault(r[ic], {k: r[i] for k, i in zip(keys, kidx)})
    out = {}
    for ci, xs in acc.items():
        a = np.asarray(xs, float)
        ok = np.isfinite(a)
        out[ci] = (vals[ci], float(a[ok].mean()) if ok.any() else float("nan"), int(ok.sum()))
    return out


def best_configs(table: Table, metric: str | None = None, *, maximize: bool = True) -> dict[str, dict]:
    """Best config per metric by its mean over frames.

    Args:
        table: a sweep table.
        metric: one metric, or None for every metric in the table.
        maximize: best = largest mean (False: smallest).

    Returns:
        ``{metric: {"config": index, "values": {key: value}, "mean": float, "frames": int}}``; ties go to the
        lowest config index. Metrics whose means are all NaN are left out.
    """
    metrics = table.unique("metric") if metric is None else [metric]
    if metric is not None and metric not in table.unique("metric"):
        raise ValueError(f"metric: expected one of {table.unique('metric')}, got {metric!r}")
    out = {}
    for m in metrics:
        means = config_means(table, m)
        cand = [(ci, v) for ci, v in means.items() if math.isfinite(v[1])]
        if not cand:
            continue
        sign = -1.0 if maximize else 1.0
        ci, (vals, mean, n) = min(cand, key=lambda t: (sign * t[1][1], t[0]))
        out[m] = {"config": ci, "values": vals, "mean": mean, "frames": n}
    return out


def best_along(table: Table, *, by: str = "space", along: str = "threshold", metric: str = "f",
               report: Sequence[str] = ("precision", "recall")) -> dict:
    """Per value of the ``by`` column: the ``along`` value with the best (largest) mean ``metric``.

    A pivot of the tidy table: for each ``(by, along)`` pair the mean of each metric over its rows (frames, and
    any other config columns), NaN values ignored; ties go to the ``along`` value met first in the table (the
    grid's order).

    Returns:
        ``{by value: {along: best value, metric: mean, <report metric>: mean, ..., "per_frame_<metric>":
        {frame: mean}}}`` in the order the ``by`` values appear; a group whose means are all NaN is left out.
        For the colour sweep (the defaults): per space the threshold with the best mean F, with its mean
        precision and recall and the per-frame F.
    """
    for k in (by, along):
        if k not in table.config_keys:
            raise ValueError(f"{k!r}: expected a config column of the table, one of {table.config_keys}")
    have = set(table.unique("metric"))
    for m in (metric, *report):
        if m not in have:
            raise ValueError(f"metric: expected one of {sorted(have)}, got {m!r}")
    ib, ia, ifr = table.columns.index(by), table.columns.index(along), table.columns.index("frame")
    im, iv = table.columns.index("metric"), table.columns.index("value")
    want = (metric, *report)
    acc: dict = {}
    for r in table.rows:
        if r[im] in want:
            acc.setdefault(r[ib], {}).setdefault(r[ia], {}).setdefault(r[im], {}).setdefault(r[ifr], []).append(
                float(r[iv]))

    def mean(xs):
        a = np.asarray(xs, float)
        a = a[np.isfinite(a)]
        return float(a.mean()) if a.size else float("nan")

    out = {}
    for g, by_along in acc.items():
        means = {a: mean([x for xs in d.get(metric, {}).values() for x in xs]) for a, d in by_along.items()}
        cand = [a for a in by_along if math.isfinite(means[a])]
        if not cand:
            continue
        best = max(cand, key=lambda a: means[a])  # max keeps the first of equal means
        d = by_along[best]
        res = {along: best, metric: means[best]}
        for m in report:
            res[m] = mean([x for xs in d.get(m, {}).values() for x in xs])
        res[f"per_frame_{metric}"] = {fr: mean(xs) for fr, xs in d.get(metric, {}).items()}
        out[g] = res
    return out


def colour_figure(table: Table, title: str = ""):
    """Figs. 10-11 of paper 001 from a colour sweep table: mean precision-recall curves per space and mean F vs
    threshold, HSV thresholds drawn divided by :data:`floorjax.colour.segment.HSV_DISTANCE_SCALE` (the paper's
    scaling), so every space shares the axis. Returns the matplotlib Figure (save it with :func:`save_figure`)."""
    from floorjax.colour.segment import distance_scale

    plt = _figure()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for (sp,), pts in _groups(table, "threshold", ("space",), ["precision", "recall", "f"]).items():
        s = distance_scale(sp)
        ax1.plot([p[1]["recall"] for p in pts], [p[1]["precision"] for p in pts], "o-", label=str(sp).upper())
        ax2.plot([p[0] / s for p in pts], [p[1]["f"] for p in pts], "o-",
                 label=str(sp).upper() + (f" (th / {s:g})" if s != 1.0 else ""))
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
    return fig


def _groups(table: Table, along: str, by: Sequence[str], metrics: Sequence[str]):
    """``{by values: sorted [(along value, {metric: mean})]}`` with means over frames and any other keys."""
    for k in (along, *by):
        if k not in table.config_keys:
            raise ValueError(f"{k!r}: expected a config column of the table, one of {table.config_keys}")
    ia = table.columns.index(along)
    ib = [table.columns.index(k) for k in by]
    im, iv = table.columns.index("metric"), table.columns.index("value")
    acc: dict = {}
    for r in table.rows:
        if r[im] not in metrics:
            continue
        g = tuple(r[i] for i in ib)
        acc.setdefault(g, {}).setdefault(r[ia], {}).setdefault(r[im], []).append(float(r[iv]))
    out = {}
    for g, d in acc.items():
        pts = []
        for a in sorted(d, key=lambda v: (isinstance(v, str), v)):
            pts.append((a, {m: float(np.nanmean(xs)) if np.isfinite(xs).any() else float("nan")
                            for m, xs in d[a].items()}))
        out[g] = pts
    return out


def _figure():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def pr_curves(table: Table, *, along: str = "threshold", by: Sequence[str] = (), precision: str = "precision",
              recall: str = "recall", ax=None):
    """Precision vs recall, one curve per combination of ``by`` columns, points ordered by ``along``.

    Returns the matplotlib Figure.
    """
    plt = _figure()
    fig, ax = (plt.subplots(figsize=(5, 4)) if ax is None else (ax.figure, ax))
    for g, pts in _groups(table, along, by, [precision, recall]).items():
        r = [p[1].get(recall, np.nan) for p in pts]
        pr = [p[1].get(precision, np.nan) for p in pts]
        ax.plot(r, pr, marker="o", ms=3, label=", ".join(f"{k}={v}" for k, v in zip(by, g)) or None)
    ax.set_xlabel(recall)
    ax.set_ylabel(precision)
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(f"PR curves (along {along})")
    if by:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def metric_vs(table: Table, *, metric: str = "f", along: str = "threshold", by: Sequence[str] = (), ax=None):
    """Mean ``metric`` over frames against the ``along`` column (e.g. F vs threshold), one line per ``by`` group."""
    plt = _figure()
    fig, ax = (plt.subplots(figsize=(5, 4)) if ax is None else (ax.figure, ax))
    for g, pts in _groups(table, along, by, [metric]).items():
        ax.plot([p[0] for p in pts], [p[1].get(metric, np.nan) for p in pts], marker="o", ms=3,
                label=", ".join(f"{k}={v}" for k, v in zip(by, g)) or None)
    ax.set_xlabel(along)
    ax.set_ylabel(f"mean {metric}")
    ax.grid(alpha=0.3)
    ax.set_title(f"{metric} vs {along}")
    if by:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def f_vs_threshold(table: Table, *, threshold: str = "threshold", by: Sequence[str] = (), metric: str = "f",
                   ax=None):
    """F (or ``metric``) vs threshold: :func:`metric_vs` with the usual names."""
    return metric_vs(table, metric=metric, along=threshold, by=by, ax=ax)


def frame_matrix(table: Table, metric: str):
    """``(frames, configs, matrix (n_frames, n_configs))`` of one metric, NaN where missing."""
    ic, ifr, im, iv = _cols(table)
    frames, configs = [], []
    fpos, cpos = {}, {}
    cells = []
    for r in table.rows:
        if r[im] != metric:
            continue
        if r[ifr] not in fpos:
            fpos[r[ifr]] = len(frames)
            frames.append(r[ifr])
        if r[ic] not in cpos:
            cpos[r[ic]] = len(configs)
            configs.append(r[ic])
        cells.append((fpos[r[ifr]], cpos[r[ic]], float(r[iv])))
    mat = np.full((len(frames), len(configs)), np.nan)
    for a, b, v in cells:
        mat[a, b] = v
    return frames, configs, mat


def frame_heatmap(table: Table, metric: str, ax=None):
    """Per-frame heat map: frames (rows) x configs (columns) of one metric."""
    plt = _figure()
    frames, configs, mat = frame_matrix(table, metric)
    fig, ax = (plt.subplots(figsize=(min(12, 2 + 0.15 * len(configs)), min(10, 1.5 + 0.3 * len(frames))))
               if ax is None else (ax.figure, ax))
    im = ax.imshow(mat, aspect="auto", interpolation="nearest", cmap="viridis")
    ax.set_xlabel("config index")
    ax.set_ylabel("frame")
    if len(frames) <= 40:
        ax.set_yticks(range(len(frames)))
        ax.set_yticklabels([str(f)[-24:] for f in frames], fontsize=6)
    step = max(1, len(configs) // 20)
    ax.set_xticks(range(0, len(configs), step))
    ax.set_xticklabels([str(c) for c in configs[::step]], fontsize=6)
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_title(f"{metric} per frame and config")
    fig.tight_layout()
    return fig


def save_figure(fig, path, dpi: int = 110) -> None:
    """Write ``fig`` to ``path`` (format from the suffix) atomically, then close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fmt = str(path).rsplit(".", 1)[-1] if "." in str(path) else "png"
    fig.savefig(buf, format=fmt, dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def summary_figures(table: Table, out_dir, *, along: str | None = None, by: Sequence[str] = ()) -> list:
    """Write every applicable summary figure into ``out_dir``; returns the paths written.

    PR curves when the table has ``precision`` and ``recall``; ``<metric> vs <along>`` for each metric when
    ``along`` is a config column; a per-frame heat map for each metric.
    """
    from pathlib import Path

    out_dir = Path(out_dir)
    paths = []
    metrics = table.unique("metric")
    if along is None:
        numeric = [k for k in table.config_keys if all(isinstance(v, (int, float)) for v in table.column(k))]
        along = numeric[0] if numeric else None
    if along is not None:
        if {"precision", "recall"} <= set(metrics):
            p = out_dir / "pr_curves.png"
            save_figure(pr_curves(table, along=along, by=by), p)
            paths.append(p)
        for m in metrics:
            p = out_dir / f"{m}_vs_{along}.png"
            save_figure(metric_vs(table, metric=m, along=along, by=by), p)
            paths.append(p)
    for m in metrics:
        p = out_dir / f"heatmap_{m}.png"
        save_figure(frame_heatmap(table, m), p)
        paths.append(p)
    return paths
