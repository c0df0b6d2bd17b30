"""The demo's colour section (paper 001): planes from depth teach the Gaussian colour model, Mahalanobis labels inside
the ROI, the top-down floor map; scored against the renderer's floor (and the depth floor of real frames)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.demo.context import (
    Context,
    frame_at,
    jit_once,
    planes_of_real_frames,
    pyplot,
)
from floorjax.demo.report import Report


def section_colour(rep: Report, ctx: Context) -> None:
    from floorjax.colour import segment as S
    from floorjax.core import metrics
    from floorjax.depth import planes as P

    cfg = S.SegmentConfig()
    det = jit_once("detect_planes", P.detect_planes)
    segf = jit_once("segment_frame", S.segment_frame)
    n = len(ctx.approach_poses)
    ks = [0, n // 2, n - 1]
    rows, shown, summ = [], [], {"synth": [], "real": []}
    intr = ctx.intr
    warm = True
    for k in ks:
        f = frame_at(ctx.approach, k)
        fr = f.rgbd(intr)
        fp = det(jax.random.fold_in(jax.random.key(ctx.seed), 100 + k), fr)
        if warm:  # compile once, so the times below are per frame
            jax.block_until_ready(segf(jax.random.key(ctx.seed), fr, fp.floor, fp.walls, cfg, floor_ok=fp.floor_ok))
            warm = False
        t0 = time.perf_counter()
        sg = jax.block_until_ready(segf(jax.random.key(ctx.seed), fr, fp.floor, fp.walls, cfg, floor_ok=fp.floor_ok))
        dt = time.perf_counter() - t0
        truth = np.asarray(f.floor_mask)
        s_all = metrics.scores(sg.labels, jnp.asarray(truth))  # exact truth on every pixel, depth or not
        s_d = S.evaluate(sg.labels, jnp.asarray(truth), fr.depth)
        rows.append([f"synthetic approach {k}", float(s_all.precision), float(s_all.recall), float(s_all.f),
                     float(s_all.iou), float(s_d.f), float(sg.map.max_floor_range), dt * 1e3])
        summ["synth"].append(float(s_all.f))
        shown.append((f"synthetic {k}", np.asarray(f.rgb), np.asarray(sg.labels), truth, np.ones_like(truth), sg.map))
    if ctx.real:
        fps, truths = planes_of_real_frames(ctx)
        from floorjax.colour.floormap import floor_reach

        for (name, f), fp, truth in zip(ctx.real, fps, truths):
            if not truth.any():
                rows.append([name, "no depth floor (no truth, not scored)", "", "", "", "", "", ""])
                continue
            t0 = time.perf_counter()
            sg = jax.block_until_ready(segf(jax.random.key(ctx.seed), f, fp.floor, fp.walls, cfg, floor_ok=fp.floor_ok))
            dt = time.perf_counter() - t0
            s_d = S.evaluate(sg.labels, jnp.asarray(truth), f.depth)
            reach = float(floor_reach(f.intrinsics, fp.floor, jnp.asarray(truth)))
            rows.append([name, float(s_d.precision), float(s_d.recall), float(s_d.f), float(s_d.iou), float(s_d.f),
                         f"{float(sg.map.max_floor_range):.2f} (depth floor {reach:.2f})", dt * 1e3])
            summ["real"].append(float(s_d.f))
            if len(shown) < 5:
                shown.append((name, np.asarray(f.rgb), np.asarray(sg.labels), truth, np.isfinite(np.asarray(f.depth)),
                              sg.map))
    rep.section("Learned colour floor segmentation and the floor map (paper 001)",
                "Depth teaches the model: floor pixels from the RANSAC floor plane train a k-means Gaussian mixture "
                f"in {cfg.space.upper()} (k={cfg.k}, an obstacle model with k={cfg.obstacle_k}); pixels inside the "
                f"ROI are floor where the Mahalanobis distance is below {float(cfg.threshold)}. Synthetic frames "
                "are scored against the exact floor on every pixel (also beyond the depth range) and, like the "
                "real frames, against the floor on pixels with depth (the paper's protocol; on real frames the "
                "truth is the depth-derived floor).")
    rep.table(["frame", "precision", "recall", "F", "IoU", "F (pixels with depth)", "map reach (m)",
               "ms (jit)"], rows)
    plt = pyplot()
    fig, ax = plt.subplots(3, len(shown), figsize=(3.2 * len(shown), 8.5), squeeze=False)
    for j, (name, rgb, lab, truth, known, fmap) in enumerate(shown):
        over = rgb.astype(np.float32).copy()
        over[lab] = 0.5 * over[lab] + 0.5 * np.array([40, 200, 40])
        ax[0, j].imshow(over.astype(np.uint8)); ax[0, j].set_title(f"{name}: colour floor", fontsize=8)
        err = np.zeros((*lab.shape, 3), np.uint8)
        err[lab & truth] = (40, 200, 40)
        err[lab & ~truth] = (230, 40, 40)
        err[~lab & truth] = (40, 80, 230)
        err[~known] = (128, 128, 128)
        ax[1, j].imshow(err); ax[1, j].set_title("TP green, FP red, FN blue, grey no truth", fontsize=8)
        occ = np.asarray(fmap.occupancy().grid)  # [iy, ix], ground frame: x forward, y left
        im = np.full(occ.shape, 0.5)
        im[occ == 0] = 1.0
        im[occ == 1] = 0.0
        im = im.T[:, ::-1]  # rows forward, columns to the right (-y)
        res_m = float(fmap.resolution)
        x0, y0 = np.asarray(fmap.corner, float)
        ext = (-(y0 + occ.shape[0] * res_m), -y0, x0, x0 + occ.shape[1] * res_m)
        ax[2, j].imshow(im, origin="lower", extent=ext, cmap="gray", vmin=0, vmax=1)
        top = max(float(fmap.max_floor_range) + 1.5, 5.0)  # the ROI's rays reach the horizon: show the floor's part
        ax[2, j].set_xlim(-0.7 * top, 0.7 * top)
        ax[2, j].set_ylim(0.0, top)
        ax[2, j].axhline(4.0, color="r", lw=0.8, ls="--")
        ax[2, j].set_title(f"map: reach {float(fmap.max_floor_range):.1f} m (red: 4 m)", fontsize=8)
        ax[2, j].set_xlabel("m (right)", fontsize=7); ax[2, j].set_ylabel("m (forward)", fontsize=7)
    for a in ax[:2].ravel():
        a.axis("off")
    fig.tight_layout()
    rep.figure("colour_masks_maps", fig, "Colour floor masks (top), errors against the truth (middle) and the "
                                         "top-down floor maps (bottom: white floor, black seen-not-floor, grey unknown).")
    ctx.summary["colour_f_synth"] = float(np.mean(summ["synth"]))
    if summ["real"]:
        ctx.summary["colour_f_real"] = float(np.mean(summ["real"]))

