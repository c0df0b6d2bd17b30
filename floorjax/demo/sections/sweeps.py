"""The demo's sweep section: a PCAM threshold sweep and a colour threshold x space sweep through the sweep engine
(tidy tables, resumable), with their figures."""

from __future__ import annotations

import time

import jax
import numpy as np

from floorjax.demo.context import (
    Context,
    frame_at,
    jit_once,
    planes_of_real_frames,
    pyplot,
)
from floorjax.demo.report import Report


def section_sweep(rep: Report, ctx: Context) -> None:
    from floorjax import sweep
    from floorjax.colour import segment as S
    from floorjax.depth import planes as P
    from floorjax.pcam import detector as pcam
    from floorjax.sweep import stages

    n = len(ctx.approach_poses)
    ids = [f"synth{k}" for k in range(n)]
    pf_frames = [stages.pcam_frame(np.asarray(ctx.approach.rgb[k]), np.asarray(ctx.approach.floor_mask[k])) for k in range(n)]
    real_same = [i for i, (_, f) in enumerate(ctx.real) if f.depth.shape == (ctx.intr.height, ctx.intr.width)]
    if real_same:
        _, truths = planes_of_real_frames(ctx)
        real_same = [i for i in real_same if truths[i].any()]  # frames without a depth floor have no truth
        for i in real_same:
            name, f = ctx.real[i]
            ids.append(name)
            pf_frames.append(stages.pcam_frame(np.asarray(f.rgb), truths[i], np.asarray(f.depth)))
    grid = {"rule": ["text"] if ctx.quick else ["algorithm", "text"],
            "threshold": sweep.linspace_values(20.0, 140.0, 4 if ctx.quick else 7)}
    t0 = time.perf_counter()
    res_p = sweep.run_sweep(stages.pcam_stage(pcam.PcamConfig()), sweep.Dataset(ids, lambda i: pf_frames[i]), grid,
                            out=ctx.out / "pcam_sweep.csv", configs_per_chunk=8, progress=False)
    t_p = time.perf_counter() - t0
    best_p = res_p.best("cell_accuracy")
    # colour: every space with the paper's threshold grid (HSV x10), on synthetic approach frames and real frames
    cfg = S.SegmentConfig(k=3, obstacle_k=0, stride=4)
    build = jit_once("sweep_inputs", S.sweep_inputs)
    det = jit_once("detect_planes", P.detect_planes)
    cids, cframes = [], []
    for k in (0, n // 2, n - 1):
        fr = frame_at(ctx.approach, k).rgbd(ctx.intr)
        fp = det(jax.random.fold_in(jax.random.key(ctx.seed), 100 + k), fr)
        cids.append(f"synth{k}")
        cframes.append(stages.colour_frame(jax.device_get(build(fr, fp.floor, fp.walls, ctx.approach.floor_mask[k], cfg,
                                                                floor_ok=fp.floor_ok))))
    if real_same:
        fps, truths = planes_of_real_frames(ctx)
        for i in real_same:
            name, f = ctx.real[i]
            cids.append(name)
            cframes.append(stages.colour_frame(jax.device_get(build(f, fps[i].floor, fps[i].walls, truths[i], cfg,
                                                                    floor_ok=fps[i].floor_ok))))
    spaces = ("lab",) if ctx.quick else ("rgb", "hsv", "lab")
    nt = 5 if ctx.quick else 10
    points = stages.colour_grid(spaces, steps=nt)  # the paper's grids (segment.PAPER_THRESHOLDS), nt steps
    t0 = time.perf_counter()
    res_c = sweep.run_sweep(stages.colour_stage(cfg), sweep.Dataset(cids, lambda i: cframes[i]), points,
                            out=ctx.out / "colour_sweep.csv", progress=False,
                            key=jax.random.fold_in(jax.random.key(ctx.seed), 1))
    t_c = time.perf_counter() - t0
    best_c = res_c.best("f")
    rep.section("Sweeps (`floorjax.sweep`)",
                f"PCAM: adaptive rule x initial threshold, {len(res_p.grid.points)} configs on {len(ids)} frames "
                f"(synthetic approach with exact truth{', real frames with the depth floor' if real_same else ''}); "
                f"colour: colour space x the paper's threshold grid (HSV distances x10), {len(points)} configs on "
                f"{len(cids)} frames. The tables are tidy CSVs next to the report (`pcam_sweep.csv`, "
                "`colour_sweep.csv`), identical between runs.")
    ps, cs = res_p.stats, res_c.stats
    rep.table(["sweep", "best config", "mean over frames", "configs x frames", "s (incl. compile)",
               "configs x frames / s", "compilations"], [
        ["PCAM (cell accuracy)", best_p["values"], best_p["mean"], ps["items_computed"], t_p, ps["items_per_s"], ps["traces"]],
        ["colour (F)", best_c["values"], best_c["mean"], cs["items_computed"], t_c, cs["items_per_s"], cs["traces"]],
    ])
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    sweep.pr_curves(res_c.table, along="threshold", by=("space",), ax=ax[0])
    ax[0].set_title("colour: precision-recall")
    sweep.f_vs_threshold(res_c.table, by=("space",), ax=ax[1])
    ax[1].set_title("colour: F vs threshold")
    sweep.f_vs_threshold(res_p.table, metric="cell_accuracy", by=("rule",), ax=ax[2])
    ax[2].set_title("PCAM: cell accuracy vs initial threshold")
    fig.tight_layout()
    rep.figure("sweeps", fig, "Sweep curves: colour PR and F per space, PCAM cell accuracy per adaptive rule.")
    ctx.summary["sweep_pcam_best"] = {**best_p["values"], "cell_accuracy": round(best_p["mean"], 4)}
    ctx.summary["sweep_colour_best"] = {**best_c["values"], "f": round(best_c["mean"], 4)}
    ctx.summary["sweep_pcam_items_per_s"] = ps["items_per_s"]
    ctx.summary["sweep_colour_items_per_s"] = cs["items_per_s"]

