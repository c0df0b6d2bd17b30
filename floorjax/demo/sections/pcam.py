"""The demo's PCAM section (paper 000): the filtered matrix, the adaptive threshold and the avoidance commands on the
approach to an obstacle, scored per cell against the renderer's floor (and the depth floor of real frames)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.demo.context import Context, jit_once, planes_of_real_frames, timed
from floorjax.demo.report import Report


def _cell_fraction(mask_stack, cfg):
    """Fraction of ``True`` pixels per PCAM cell ``(t, R, C)`` (the area map is linear: the mask goes through it
    as an image)."""
    from floorjax.pcam import detector as pcam

    img = np.repeat((np.asarray(mask_stack, np.float32) * 255.0)[..., None], 3, axis=-1)
    return np.asarray(pcam.grid_means(jnp.asarray(img), pcam.output_cells(cfg))) / 255.0


def _cell_accuracy(filtered, floor, known, cfg):
    """Per-frame cell accuracy ``(t,)``: a cell is floor when at least half of its known pixels are; cells with
    less than half their pixels known are left out."""
    kf = _cell_fraction(known, cfg)
    ff = _cell_fraction(floor & known, cfg) / np.maximum(kf, 1e-6)
    use = kf >= 0.5
    ok = ((np.asarray(filtered) == 0) == (ff >= 0.5)) & use
    return ok.sum(axis=(1, 2)) / np.maximum(use.sum(axis=(1, 2)), 1)


def _overlay(rgb, filtered, cfg):
    """The image with the bottom-half grid tinted (floor green, not floor red)."""
    import cv2

    h, w = rgb.shape[:2]
    top = h // 2
    fm = np.asarray(filtered)
    tint = np.zeros((*fm.shape, 3), np.float32)
    tint[fm == 0] = (0, 255, 0)
    tint[fm != 0] = (255, 0, 0)
    big = cv2.resize(tint, (w, h - top), interpolation=cv2.INTER_NEAREST)
    out = rgb.astype(np.float32).copy()
    out[top:] = 0.55 * out[top:] + 0.45 * big
    return out.clip(0, 255).astype(np.uint8)


def section_pcam(rep: Report, ctx: Context) -> None:
    from floorjax.pcam import avoidance
    from floorjax.pcam import detector as pcam

    fr = ctx.approach
    rgb = fr.rgb
    floor = np.asarray(fr.floor_mask)
    known = np.ones_like(floor)
    cfg = pcam.PcamConfig()
    paper = pcam.PcamConfig.paper()
    rows, res = [], {}
    text = pcam.PcamConfig(rule="text")
    methods = [("floorjax default", cfg), ("default with the text rule", text), ("paper (t=40, Algorithm 1)", paper)]
    for name, c in methods[:2] if ctx.quick else methods:  # quick: one compilation less
        run = jit_once(f"pcam_run_{name}", lambda f, c=c: pcam.run(pcam.init(c), f, c))
        t, (state, info) = timed(run, rgb)
        acc = _cell_accuracy(info.filtered, floor, known, c)
        rows.append([name, float(acc.mean()), float(acc.min()), float(np.asarray(info.threshold)[-1]), len(rgb) / t])
        res[name] = (info, acc)
    rep.section("PCAM floor detection (paper 000)",
                "Grey-level grid means of the bottom half (300x535 area resize, 37x5 grid) compared with the sample "
                "cell by the percentage change of the arithmetic mean; the threshold adapts frame to frame "
                "(`lax.scan`). The default adds a chromaticity term and region growing from the sample cell; "
                "`PcamConfig.paper()` is the plain transcription. Cell accuracy on the approach frames against the "
                "exact floor (a cell is floor when at least half its pixels are):")
    rep.table(["method", "cell accuracy (mean)", "worst frame", "final threshold", "frames/s (jit, this machine)"], rows)
    cmds = {n: jax.vmap(lambda fm: avoidance.command(fm, avoidance.AvoidanceConfig()))(res[n][0].filtered)
            for n in ("floorjax default", "default with the text rule")}
    dist = np.asarray(ctx.approach_poses[:, :2])
    box = np.asarray(ctx.scene.boxes.center[0])
    rep.text("Per approach frame (distance from the robot to the box centre), cell accuracy and the obstacle-avoidance "
             "command (`floorjax.pcam.avoidance`: 0.25 m/s when the corridor ahead is free, slower as the free distance "
             "shrinks) for the default (algorithm rule) / text rule:")
    rows_k = []
    for k in range(len(dist)):
        a = [res[n][1][k] for n in cmds]
        sp = [float(cmds[n].speed_mps[k]) for n in cmds]
        st = [float(np.degrees(cmds[n].steer_rad[k])) for n in cmds]
        rows_k.append([k, float(np.hypot(*(box - dist[k]))), f"{a[0]:.3f} / {a[1]:.3f}", f"{sp[0]:.3f} / {sp[1]:.3f}",
                       f"{st[0]:.1f} / {st[1]:.1f}"])
    rep.table(["frame", "distance to box (m)", "cell accuracy", "speed (m/s)", "steer (deg)"], rows_k)
    ks = sorted({0, len(dist) // 2, len(dist) - 1})
    rep.figure("pcam_overlay", np.concatenate(
        [np.concatenate([_overlay(np.asarray(rgb[k]), res[n][0].filtered[k], cfg) for k in ks], axis=1) for n in res], axis=0),
        "PCAM on the approach (far, middle, near); rows: floorjax default, text rule and (full run) the paper's "
        "method; green = floor.")
    ctx.summary["pcam_cell_accuracy_synth"] = rows[0][1]
    ctx.summary["pcam_cell_accuracy_synth_text"] = rows[1][1]
    if len(rows) > 2:
        ctx.summary["pcam_cell_accuracy_synth_paper"] = rows[2][1]
    ctx.summary["pcam_fps"] = rows[0][4]
    cf = _cell_fraction(floor[-1:], cfg)[0]
    ctx.summary["pcam_truth_floor_cells_nearest"] = float(np.mean(cf >= 0.5))  # < 1: the box is in the grid
    for n, key in (("floorjax default", "pcam"), ("default with the text rule", "pcam_text")):
        ctx.summary[f"{key}_speed_far_near_mps"] = [float(cmds[n].speed_mps[0]), float(cmds[n].speed_mps[-1])]
    if ctx.real:
        _, truths = planes_of_real_frames(ctx)
        imgs = np.stack([np.asarray(f.rgb) for _, f in ctx.real])
        kn = np.stack([np.isfinite(np.asarray(f.depth)) for _, f in ctx.real])
        det = jit_once("pcam_detect_stack", pcam.detect_stack)
        rrows, accs = [], {}
        for name, c in (("default", cfg), ("paper", paper)):
            d = det(jnp.asarray(imgs), c.threshold, c)
            accs[name] = (_cell_accuracy(d.filtered, np.stack(truths), kn, c), d)
        has = np.array([t.any() for t in truths])
        for i, (n, _) in enumerate(ctx.real):
            rrows.append([n, float(accs["default"][0][i]) if has[i] else "no depth floor",
                          float(accs["paper"][0][i]) if has[i] else ""])
        rep.text("Real frames: cell accuracy against the depth-derived floor (RANSAC floor plane, pixels within "
                 "2 cm + 3 sigma of Kinect noise), cells with at least half their pixels having depth, fixed initial "
                 "threshold:")
        rep.table(["frame", "default", "paper"], rrows)
        ctx.summary["pcam_cell_accuracy_real"] = float(np.mean(accs["default"][0][has]))
        ctx.summary["pcam_cell_accuracy_real_paper"] = float(np.mean(accs["paper"][0][has]))
        rep.figure("pcam_real", np.concatenate([_overlay(imgs[i], accs["default"][1].filtered[i], cfg)
                                                for i in range(min(3, len(imgs)))], axis=1),
                   "PCAM (default configuration) on real frames.")

