"""``floorjax demo``: the main job end to end on built-in synthetic data (and on a real data folder when given).

Sections (each measured, each a figure): synthetic RGB-D scenes with exact ground truth; PCAM floor detection
with obstacle-avoidance commands; RANSAC planes and floor/wall classification; learned colour floor segmentation
and the top-down floor map; ground-edge localization with the particle filter; a threshold sweep; and
differentiable calibration. A section that fails is reported as failed in the report (with its error), the other
sections still run, and the command exits non-zero: the report is always written (atomically, last).

The library never names files of a data set: the real-data parts run only when the caller passes ``data_dir``
(the Makefile passes ``../shared/data`` when it exists). Real Kinect frames are halved to 320x240 so that they
share the compiled functions of the synthetic frames (320x240, or 160x120 with ``quick``).
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.demo.report import Report


@dataclass
class Context:
    """What the sections share: the synthetic frames, optional real frames, and measured numbers.

    ``approach``: stacked SynthFrame ``(ta, ...)`` of the robot driving straight at the room's middle obstacle;
    ``path``: stacked SynthFrame ``(tp, ...)`` along the room's loop with true poses ``path_poses (tp, 3)``;
    ``real``: ``[(name, RGBDFrame)]`` (320x240); ``real_planes``/``real_truth``: their FramePlanes and depth floor
    masks (computed once, on first use)."""

    out: Path
    data_dir: Path | None
    seed: int
    quick: bool
    scene: object = None
    intr: object = None
    extrinsics: object = None
    approach: object = None
    approach_poses: np.ndarray | None = None
    path: object = None
    path_poses: np.ndarray | None = None
    real: list = field(default_factory=list)
    real_planes: list | None = None
    real_truth: list | None = None
    summary: dict = field(default_factory=dict)


def _timed(fn, *args, repeat: int = 3):
    """Median wall time (s) of ``fn(*args)`` after one warm-up call; returns (time, result)."""
    out = jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _frame(stack, i):
    return jax.tree_util.tree_map(lambda a: a[i], stack)


_JIT: dict = {}


def _jit(name, fn, **kw):
    """One compiled function per name for the whole demo (sections share compilations)."""
    if name not in _JIT:
        _JIT[name] = jax.jit(fn, **kw)
    return _JIT[name]


def _real_planes(ctx: Context):
    """FramePlanes and depth floor masks of the real frames (the floor truth of PCAM and colour segmentation)."""
    if ctx.real_planes is None:
        from floorjax.colour import segment as S
        from floorjax.depth import planes as P

        det = _jit("detect_planes", S.detect_planes)
        ctx.real_planes, ctx.real_truth = [], []
        for i, (_, f) in enumerate(ctx.real):
            fp = det(jax.random.fold_in(jax.random.key(ctx.seed), i), f)
            ctx.real_planes.append(fp)
            ctx.real_truth.append(np.asarray(P.floor_mask(f.depth, f.intrinsics, fp.floor) & fp.floor_ok))
    return ctx.real_planes, ctx.real_truth


# ------------------------------------------------------------------------------------------------ sections


def _approach_poses(scene, n: int, near: float = 0.7, far: float = 2.7) -> np.ndarray:
    """``(n, 3)`` poses driving straight at the room's middle box (the first box) from ``far`` to ``near`` metres in
    front of it (from its centre less its largest half size), along the world axis with the most room behind."""
    c = np.asarray(scene.boxes.center[0], float)
    half = float(np.max(np.asarray(scene.boxes.half_size[0])))
    lo, hi = np.asarray(scene.room_min, float), np.asarray(scene.room_max, float)
    room = [c[0] - lo[0], hi[0] - c[0], c[1] - lo[1], hi[1] - c[1]]  # space towards -x, +x, -y, +y
    j = int(np.argmax(room))
    u = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])[j]  # from the box towards the robot
    far = min(far, room[j] - 0.5 - half)
    dist = np.linspace(far, near, n) + half
    xy = c[None] + dist[:, None] * u[None]
    heading = np.arctan2(-u[1], -u[0])
    return np.concatenate([xy, np.full((n, 1), heading)], 1).astype(np.float32)


def section_synth(rep: Report, ctx: Context) -> None:
    from floorjax import synth
    from floorjax.core.pose import Pose2

    na, npth = (6, 12) if ctx.quick else (8, 30)
    w, h = (160, 120) if ctx.quick else (320, 240)
    intr = synth.kinect_intrinsics(w, h)
    scene = synth.make_scene("room", 1 + ctx.seed)
    ext = synth.CameraExtrinsics(0.55, 25.0, 0.0)
    approach = _approach_poses(scene, na)
    path = np.asarray(synth.path_poses(scene, npth, step_m=0.25).xyt)
    poses = np.concatenate([approach, path]).astype(np.float32)
    render = _jit("render", synth.render_frames)
    t0 = time.perf_counter()
    frames = jax.block_until_ready(render(jax.random.key(ctx.seed), scene, Pose2(jnp.asarray(poses)), ext, intr,
                                          synth.RenderConfig()))
    dt = time.perf_counter() - t0
    ctx.scene, ctx.intr, ctx.extrinsics = scene, intr, ext
    ctx.approach = jax.tree_util.tree_map(lambda a: a[:na], frames)
    ctx.path = jax.tree_util.tree_map(lambda a: a[na:], frames)
    ctx.approach_poses, ctx.path_poses = approach, path
    floor = np.asarray(frames.floor_mask)
    depth = np.asarray(frames.depth)
    from floorjax.core.camera import depth_to_points

    f0 = _frame(ctx.approach, 0)
    xyz, valid = depth_to_points(f0.depth_true, intr)
    dist = np.abs(np.asarray(f0.floor_plane.signed_distance(xyz)))[floor[0] & np.asarray(valid)]
    rep.section("Synthetic RGB-D scenes",
                f"A room (`floorjax.synth.make_scene('room', {1 + ctx.seed})`) rendered by the JAX ray caster at "
                f"{w}x{h}: {na} frames driving straight at the middle box (to 0.7 m in front of it: closer, the box would cover the sample cell PCAM takes as floor) and "
                f"{npth} frames 0.25 m apart along the room's loop, {len(poses)} frames in {dt:.1f} s including "
                "compilation. Carpet with a tiled corner, walls with skirting, boxes, bins and people, light "
                "falloff and contact shadows, Kinect-like depth noise growing with range and no reading beyond "
                "about 4 m. Camera 0.55 m high, 25 degrees down. Every frame has an exact floor mask, floor "
                "plane, robot pose and the room's map.")
    rep.table(["quantity", "value"], [
        ["frames (approach + loop)", f"{na} + {npth}"],
        ["floor pixel fraction (mean)", float(floor.mean())],
        ["valid depth fraction", float(np.isfinite(depth).mean())],
        ["max abs distance of exact floor pixels to the floor plane (m)", float(dist.max()) if dist.size else float("nan")],
    ])
    plt = _plt()
    fig, ax = plt.subplots(2, 3, figsize=(11, 5.5))
    for r, k in enumerate((0, na - 1)):
        ax[r, 0].imshow(np.asarray(ctx.approach.rgb[k])); ax[r, 0].set_title(f"approach frame {k}: rgb")
        im = ax[r, 1].imshow(depth[k], cmap="viridis"); ax[r, 1].set_title("depth (m), NaN = none")
        fig.colorbar(im, ax=ax[r, 1], fraction=0.046)
        ax[r, 2].imshow(floor[k], cmap="gray"); ax[r, 2].set_title("exact floor")
    for a in ax.ravel():
        a.axis("off")
    rep.figure("synth_frames", fig, "First and last approach frames with their ground truth.")
    ctx.summary["synth_frames"] = len(poses)
    ctx.summary["synth_render_s"] = dt


def _cell_fraction(mask_stack, cfg):
    """Fraction of ``True`` pixels per PCAM cell ``(t, R, C)`` (the area map is linear: the mask goes through it
    as an image)."""
    from floorjax.pcam import detector as pcam

    img = np.repeat((np.asarray(mask_stack, np.float32) * 255.0)[..., None], 3, axis=-1)
    return np.asarray(pcam.grid_means(jnp.asarray(img), cfg)) / 255.0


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
        run = _jit(f"pcam_run_{name}", lambda f, c=c: pcam.run(pcam.init(c), f, c))
        t, (state, info) = _timed(run, rgb)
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
        _, truths = _real_planes(ctx)
        imgs = np.stack([np.asarray(f.rgb) for _, f in ctx.real])
        kn = np.stack([np.isfinite(np.asarray(f.depth)) for _, f in ctx.real])
        det = _jit("pcam_detect_stack", pcam.detect_stack)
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


def _plane_colours(labels_img, kinds, rgb):
    """Pixels tinted by plane: floor green, walls blue shades, other planes orange shades; no plane untouched."""
    pal = {"floor": np.array([40, 200, 40])}
    out = rgb.astype(np.float32).copy()
    other = [np.array(c) for c in ([60, 90, 230], [230, 140, 30], [200, 60, 200], [40, 200, 220], [230, 220, 40],
                                   [150, 90, 40], [120, 120, 255], [255, 120, 120])]
    for j, kind in enumerate(kinds):
        m = labels_img == j
        c = pal.get(kind, other[j % len(other)])
        out[m] = 0.4 * out[m] + 0.6 * c
    return out.clip(0, 255).astype(np.uint8)


def section_planes(rep: Report, ctx: Context) -> None:
    from floorjax.depth import planes

    intr = ctx.intr
    k = len(ctx.approach_poses) // 2
    frame = _frame(ctx.approach, k)
    cloud = frame.rgbd(intr).to_cloud()
    seg = planes.SegmentConfig()
    cls = planes.ClassifyConfig()
    find = _jit("find_floor", planes.find_floor)
    t, res = _timed(lambda c: find(jax.random.key(ctx.seed), c, seg, cls), cloud)
    truth = frame.floor_plane
    fl = res.classes.floor
    ang = float(np.degrees(np.asarray(fl.angle_to(truth))))
    off = float(abs(abs(float(fl.offset)) - abs(float(truth.offset))))
    desc = planes.describe(res.planes, res.classes)
    rows = [[p["label"], [round(float(v), 4) for v in p["coefficients"]], p["inliers"]] for p in desc]
    rep.section("RANSAC planes and classification (paper 001, section 2)",
                f"Multi-plane RANSAC (vmapped hypothesis scoring, `lax.scan` over planes) on the synthetic approach "
                f"frame {k}'s {int(cloud.num_valid())} points in {t * 1e3:.0f} ms; the floor is within {ang:.2f} "
                f"degrees and {off * 100:.2f} cm of the true plane.")
    rep.table(["label", "coefficients (a, b, c, d)", "inliers"], rows)
    lab = np.asarray(res.planes.labels).reshape(intr.height, intr.width)
    kinds = [p["label"] for p in desc]
    img = _plane_colours(lab, kinds, np.asarray(frame.rgb))
    ctx.summary["planes_floor_error_deg"] = ang
    ctx.summary["planes_floor_error_cm"] = off * 100
    ctx.summary["planes_ms"] = t * 1e3
    if ctx.real:
        from floorjax.depth import planes as P

        fps, _ = _real_planes(ctx)
        rrows, imgs = [], [img]
        for (name, f), fp in zip(ctx.real, fps):
            # pixels of each plane: within 3 cm of the floor / the walls (first plane that claims a pixel wins)
            labels = np.full(f.depth.shape, -1)
            kinds_r = []
            walls = [j for j in range(len(fp.walls.valid)) if bool(fp.walls.valid[j])]
            pls = [("floor", fp.floor)] if bool(fp.floor_ok) else []
            pls += [("wall", jax.tree_util.tree_map(lambda a: a[j], fp.walls.planes)) for j in walls]
            for j, (kind, pl) in enumerate(pls):
                m = np.asarray(P.floor_mask(f.depth, f.intrinsics, pl, distance=0.03)) & (labels < 0)
                labels[m] = j
                kinds_r.append(kind)
            rrows.append([name, "found" if bool(fp.floor_ok) else "none",
                          [round(float(v), 4) for v in np.asarray(fp.floor.coefficients())], len(walls),
                          float(np.mean(labels == 0)) if bool(fp.floor_ok) else 0.0])
            if len(imgs) < 3:
                imgs.append(_plane_colours(labels, kinds_r, np.asarray(f.rgb)))
        rep.text("Real frames (`floorjax.colour.segment.detect_planes`: RANSAC on every 4th pixel, floor refined on all "
                 "pixels), no prior on the camera:")
        rep.table(["frame", "floor", "floor coefficients", "walls", "floor pixel fraction"], rrows)
        img = np.concatenate([np.asarray(__import__("cv2").resize(i, (intr.width, intr.height))) for i in imgs], axis=1)
    rep.figure("planes", img, "Plane segmentation: floor green, walls and other planes in other colours "
                              "(synthetic frame first, then real frames when given).")


def section_colour(rep: Report, ctx: Context) -> None:
    from floorjax.colour import segment as S
    from floorjax.core import metrics

    cfg = S.SegmentConfig()
    det = _jit("detect_planes", S.detect_planes)
    segf = _jit("segment_frame", S.segment_frame)
    n = len(ctx.approach_poses)
    ks = [0, n // 2, n - 1]
    rows, shown, summ = [], [], {"synth": [], "real": []}
    intr = ctx.intr
    warm = True
    for k in ks:
        f = _frame(ctx.approach, k)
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
        fps, truths = _real_planes(ctx)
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
    plt = _plt()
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
        occ = np.asarray(fmap.occupancy().grid)
        im = np.full(occ.shape, 0.5)
        im[occ == 0] = 1.0
        im[occ == 1] = 0.0
        res_m = float(fmap.resolution)
        x0, y0 = np.asarray(fmap.corner, float)
        ext = (x0, x0 + occ.shape[1] * res_m, y0, y0 + occ.shape[0] * res_m)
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


def _relative_odometry(poses: np.ndarray, rng: np.random.Generator, sigma=(0.01, 0.01, np.deg2rad(0.5))) -> np.ndarray:
    """``(t, 3)`` odometry: the true motion of frame k in frame k-1 plus Gaussian noise; row 0 zero."""
    from floorjax.core.pose import Pose2

    p = Pose2(jnp.asarray(poses))
    rel = np.asarray(Pose2(p.xyt[:-1]).between(Pose2(p.xyt[1:])).xyt)
    rel = rel + rng.normal(size=rel.shape) * np.asarray(sigma)
    return np.concatenate([np.zeros((1, 3)), rel]).astype(np.float32)


def _map_axes(ax, omap, title):
    grid = np.asarray(omap.grid)
    img = np.where(grid == 1, 0.0, np.where(grid == 0, 1.0, 0.75))
    r = float(omap.resolution)
    ox, oy = float(np.asarray(omap.origin)[0]), float(np.asarray(omap.origin)[1])
    ax.imshow(img, origin="lower", cmap="gray", vmin=0, vmax=1,
              extent=(ox, ox + grid.shape[1] * r, oy, oy + grid.shape[0] * r))
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")


def section_localize(rep: Report, ctx: Context) -> None:
    from floorjax import synth
    from floorjax.colour import segment as S
    from floorjax.localize import carmen, distance_field, floorcal, ground_edges
    from floorjax.localize import particle_filter as pf
    from floorjax.localize import rgbd as rgbd_localize

    n_part = 2000 if ctx.quick else 4000
    poses = ctx.path_poses
    omap = synth.occupancy_map(ctx.scene, 0.05)
    fld = distance_field.distance_field(omap, max_distance=1.0)
    det = _jit("detect_planes", S.detect_planes)
    fr0 = _frame(ctx.path, 0).rgbd(ctx.intr)
    fp = det(jax.random.key(ctx.seed + 5), fr0)
    calib = floorcal.ground_frame(fp.floor)  # the ground frame of the RANSAC floor of the first frame
    cfg = rgbd_localize.FrontEndConfig(edges=ground_edges.EdgeConfig(grid_x=100, grid_y=100, capacity=128))
    mount = rgbd_localize.mount_from_extrinsics(ctx.extrinsics)
    odoms = _relative_odometry(poses, np.random.default_rng(ctx.seed + 7))
    pcfg = pf.PFConfig()
    intr = ctx.intr
    run = _jit("rgbd_run", lambda k, s, d, o, c, f: rgbd_localize.run_sequence(k, s, d, o, intr, c, f, pcfg, cfg,
                                                                                mount=mount))
    depths = ctx.path.depth
    s0 = pf.init_gaussian(jax.random.key(10), n_part, poses[0], (0.1, 0.1, np.deg2rad(3)))
    t0 = time.perf_counter()
    res = jax.block_until_ready(run(jax.random.key(11), s0, depths, jnp.asarray(odoms), calib, fld))
    t_first = time.perf_counter() - t0
    t_run, res = _timed(lambda s: run(jax.random.key(11), s, depths, jnp.asarray(odoms), calib, fld), s0, repeat=1)
    est = np.asarray(res.info.estimate)
    err = carmen.trajectory_errors(est, poses)
    ate = float(np.sqrt(np.mean(err.position ** 2)))
    boxes = []
    for s in range(1 if ctx.quick else 3):
        sb = pf.init_uniform(jax.random.key(100 + s), n_part, poses[0], 2.0, np.deg2rad(10))
        rb = run(jax.random.key(200 + s), sb, depths, jnp.asarray(odoms), calib, fld)
        eb = np.asarray(rb.info.estimate)
        e = carmen.trajectory_errors(eb[-1:], poses[-1:])
        boxes.append((eb, bool(carmen.converged(e.position, e.heading, np.asarray(rb.info.spread)[-1:])[0]),
                      float(e.position[0])))
    edges_n = float(np.asarray(res.frames.edges.valid).sum(1).mean())
    rep.section("Ground-edge localization with the particle filter (paper 002)",
                f"The room's loop frames (depth only) through the whole pipeline (`floorjax.localize.rgbd.run_sequence`): "
                "per frame the floor band and RANSAC floor, the floor/wall edge points in the ground frame (the ground "
                "frame calibrated once from the first frame's RANSAC floor), then the particle filter against the "
                f"room map's distance field with noisy odometry; {n_part} particles, {len(poses)} frames, "
                f"{edges_n:.0f} edge points per frame on average.")
    rows = [["tracking (Gaussian start 0.1 m, 3 deg)", ate, float(err.position[-1]), "", t_run, len(poses) / t_run]]
    conv = float(np.mean([b[1] for b in boxes]))
    rows.append([f"box start (4 x 4 m, +-10 deg), {len(boxes)} seeds", "", float(np.median([b[2] for b in boxes])),
                 f"{conv:.2f}", "", ""])
    rep.table(["run", "ATE RMSE (m)", "final position error (m)", "converged fraction", "s (jit)", "frames/s"], rows)
    rep.text(f"First call (compilation included): {t_first:.1f} s.")
    plt = _plt()
    real = ctx.data_dir is not None and (ctx.data_dir / "carmen" / "intel-corrected.log.gz").is_file()
    fig, ax = plt.subplots(1, 2 if real else 1, figsize=(12 if real else 6, 5), squeeze=False)
    a = ax[0, 0]
    _map_axes(a, omap, f"synthetic room: ATE {ate:.3f} m")
    a.plot(poses[:, 0], poses[:, 1], "g.-", label="truth")
    a.plot(est[:, 0], est[:, 1], "r.-", label="tracking")
    for j, (eb, c, _) in enumerate(boxes[:2]):
        a.plot(eb[:, 0], eb[:, 1], "--", color=("m", "c")[j], lw=1, label=f"box start {j} ({'converged' if c else 'not'})")
    a.legend(fontsize=7)
    ctx.summary["localize_synth_ate_m"] = ate
    ctx.summary["localize_synth_box_converged"] = conv
    ctx.summary["localize_synth_frames_per_s"] = len(poses) / t_run
    if real:
        from floorjax.io import read_carmen

        t0 = time.perf_counter()
        log = read_carmen(ctx.data_dir / "carmen" / "intel-corrected.log.gz")
        seq = carmen.prepare(log)
        t_prep = time.perf_counter() - t0
        T = int(min(log.num_scans, 150 if ctx.quick else 400))
        ccfg = pf.PFConfig.for_weight("robust")
        tr = _jit("carmen_track", lambda k, q, c: carmen.localize_window(k, 0, q, c, num_particles=n_part,
                                                                         num_updates=T, init="track")[1])
        t_track, info = _timed(lambda q: tr(jax.random.key(ctx.seed), q, ccfg), seq.device(), repeat=1)
        cest = np.asarray(info.estimate, np.float64)
        truth = np.asarray(seq.truth)[:T]
        cerr = carmen.trajectory_errors(cest, truth)
        upd = 30
        starts = np.linspace(0, T - upd, 4).astype(np.int32)
        win = _jit("carmen_box", jax.vmap(lambda k, st, q, c: jax.tree_util.tree_map(
            lambda x: x[-1], carmen.localize_window(k, st, q, c, num_particles=n_part, num_updates=upd, init="box")[1]),
            in_axes=(0, 0, None, None)))
        binf = win(jax.random.split(jax.random.key(ctx.seed + 1), len(starts)), jnp.asarray(starts), seq.device(), ccfg)
        be = carmen.trajectory_errors(np.asarray(binf.estimate), np.asarray(seq.truth)[starts + upd - 1])
        bconv = float(np.mean(carmen.converged(be.position, be.heading, np.asarray(binf.spread))))
        rep.text(f"Real laser data, CARMEN `intel` log ({log.num_scans} scans; map built from the scans at their "
                 f"corrected poses, 0.05 m, {t_prep:.1f} s; edge points = laser end points within the camera's field "
                 f"of view and floor range; noisy odometry from the corrected poses): tracking over the first {T} "
                 f"scans with {n_part} particles, and {len(starts)} box starts (4 x 4 m, +-10 degrees, {upd} updates).")
        rep.table(["run", "ATE RMSE (m)", "max error (m)", "within 0.5 m", "converged fraction", "s (jit)", "scans/s"], [
            ["tracking", float(cerr.ate_rmse if hasattr(cerr, "ate_rmse") else np.sqrt(np.mean(cerr.position ** 2))),
             float(cerr.position.max()), float(np.mean(cerr.position < 0.5)), "", t_track, T / t_track],
            ["box starts", "", float(be.position.max()), "", bconv, "", ""]])
        a = ax[0, 1]
        _map_axes(a, seq.omap, f"intel: first {T} scans")
        a.plot(truth[:, 0], truth[:, 1], "g-", lw=3, alpha=0.6, label="corrected poses (truth)")
        a.plot(cest[:, 0], cest[:, 1], "r-", lw=1, label="particle filter")
        pad = 2.0
        a.set_xlim(truth[:, 0].min() - pad, truth[:, 0].max() + pad)
        a.set_ylim(truth[:, 1].min() - pad, truth[:, 1].max() + pad)
        a.legend(fontsize=7)
        ctx.summary["localize_intel_ate_m"] = float(np.sqrt(np.mean(cerr.position ** 2)))
        ctx.summary["localize_intel_box_converged"] = bconv
        ctx.summary["localize_intel_scans_per_s"] = T / t_track
    rep.figure("localization", fig, "Particle-filter trajectories over the maps (truth green, estimate red).")


def section_sweep(rep: Report, ctx: Context) -> None:
    from floorjax import sweep
    from floorjax.colour import segment as S
    from floorjax.pcam import detector as pcam
    from floorjax.sweep import stages

    n = len(ctx.approach_poses)
    ids = [f"synth{k}" for k in range(n)]
    pf_frames = [stages.pcam_frame(np.asarray(ctx.approach.rgb[k]), np.asarray(ctx.approach.floor_mask[k])) for k in range(n)]
    real_same = [i for i, (_, f) in enumerate(ctx.real) if f.depth.shape == (ctx.intr.height, ctx.intr.width)]
    if real_same:
        _, truths = _real_planes(ctx)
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
    build = _jit("sweep_inputs", S.sweep_inputs)
    det = _jit("detect_planes", S.detect_planes)
    cids, cframes = [], []
    for k in (0, n // 2, n - 1):
        fr = _frame(ctx.approach, k).rgbd(ctx.intr)
        fp = det(jax.random.fold_in(jax.random.key(ctx.seed), 100 + k), fr)
        cids.append(f"synth{k}")
        cframes.append(stages.colour_frame(jax.device_get(build(fr, fp.floor, fp.walls, ctx.approach.floor_mask[k], cfg,
                                                                floor_ok=fp.floor_ok))))
    if real_same:
        fps, truths = _real_planes(ctx)
        for i in real_same:
            name, f = ctx.real[i]
            cids.append(name)
            cframes.append(stages.colour_frame(jax.device_get(build(f, fps[i].floor, fps[i].walls, truths[i], cfg,
                                                                    floor_ok=fps[i].floor_ok))))
    spaces = ("lab",) if ctx.quick else ("rgb", "hsv", "lab")
    nt = 5 if ctx.quick else 10
    th = S.paper_thresholds(spaces, rgb_lab=(2.0, 5.0, nt), hsv=(20.0, 50.0, nt))
    points = [{"space": s, "threshold": float(t)} for s, row in zip(spaces, np.asarray(th)) for t in row]
    t0 = time.perf_counter()
    res_c = sweep.run_sweep(stages.colour_stage(cfg), sweep.Dataset(cids, lambda i: cframes[i]), points,
                            out=ctx.out / "colour_sweep.csv", progress=False)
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
    plt = _plt()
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


def section_calibrate(rep: Report, ctx: Context) -> None:
    from floorjax import calibrate as C
    from floorjax import synth
    from floorjax.calibrate.sequence import calibrate_depth_sequence

    ext = ctx.extrinsics
    t = 6
    depth = ctx.path.depth[:t]
    truth = np.array([float(ext.height_m), float(ext.pitch_deg), float(ext.roll_deg)])
    init = C.CalibParams.from_degrees(truth[0] + 0.05, truth[1] + 5.0, truth[2] - 5.0)
    solve = _jit("calibrate", calibrate_depth_sequence, static_argnames=("cost",))
    costs = ("plane",) if ctx.quick else ("plane", "map")
    fld = C.signed_distance_field(synth.occupancy_map(ctx.scene, 0.05))
    rows = []
    for cost in costs:
        t0 = time.perf_counter()
        out = jax.block_until_ready(solve(jax.random.key(7), depth, ctx.intr, init, jnp.asarray(ctx.path_poses[:t]), fld,
                                          cost=cost))
        dt = time.perf_counter() - t0
        got = np.asarray(jnp.stack(out.result.params.degrees()), np.float64)
        err = got[:3] - truth
        rows.append([cost, round(got[0], 4), round(got[1], 3), round(got[2], 3), 100 * err[0], err[1], err[2],
                     bool(out.result.converged), int(out.result.iterations), dt])
        ctx.summary[f"calib_{cost}_err_height_cm"] = float(100 * err[0])
        ctx.summary[f"calib_{cost}_err_pitch_deg"] = float(err[1])
        ctx.summary[f"calib_{cost}_err_roll_deg"] = float(err[2])
    rep.section("Calibration (`floorjax.calibrate`)",
                f"The camera mount from {t} depth frames of the loop: true height {truth[0]:.2f} m, pitch "
                f"{truth[1]:.1f} deg, roll {truth[2]:.1f} deg; the solver starts 5 cm and 5 degrees off (height "
                "+5 cm, pitch +5 deg, roll -5 deg). Plane cost: robust (annealed Cauchy) least squares of the "
                "points' distances to the floor implied by the mount; map cost (full run only): plus the distance "
                "of points above the floor to the room map's walls at the recorded poses (all six parameters).")
    rep.table(["cost", "height (m)", "pitch (deg)", "roll (deg)", "height error (cm)", "pitch error (deg)",
               "roll error (deg)", "converged", "iterations", "s (incl. compile)"], rows)


SECTIONS = [
    ("synthetic scenes", section_synth),
    ("PCAM", section_pcam),
    ("planes", section_planes),
    ("colour segmentation", section_colour),
    ("localization", section_localize),
    ("sweep", section_sweep),
    ("calibration", section_calibrate),
]


def _half(frame):
    """A 640x480 frame halved to 320x240: colour area-averaged, depth every second pixel, intrinsics scaled."""
    import cv2

    from floorjax.core.camera import Intrinsics, frame_from_numpy

    rgb = np.asarray(frame.rgb)
    h, w = rgb.shape[:2]
    if (h, w) == (240, 320):
        return frame
    s = 320 / w
    i = frame.intrinsics
    intr = Intrinsics(float(i.fx) * s, float(i.fy) * s, float(i.cx) * s, float(i.cy) * s, 320, 240)
    depth = np.asarray(frame.depth)[:: h // 240, :: w // 320][:240, :320]
    return frame_from_numpy(cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA), depth, intr)


def _load_real(data_dir: Path) -> list:
    from floorjax import io

    out = []
    pcl = data_dir / "pcl"
    if pcl.is_dir():
        for p in io.list_pcl_frames(pcl):
            out.append((p.stem.replace("frame_", "")[-13:], _half(io.load_pcl_frame(p.rgb, p.depth))))
        for name in ("office1", "five_people"):
            pcd = pcl / f"{name}.pcd"
            try:
                f = io.load_pcd_frame(pcd)
            except (ValueError, OSError):
                continue  # unorganized clouds have no image
            if np.asarray(f.rgb).shape[:2] == (480, 640):
                out.append((name, _half(f)))
    return out


def run_demo(out_dir, data_dir=None, *, seed: int = 0, quick: bool = False) -> tuple[Path, list[str], dict]:
    """Run every section, write ``report.md`` with figures into ``out_dir``.

    Returns ``(report path, names of failed sections, summary numbers)``."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    rep = Report(out, "floorjax demo report")
    ctx = Context(out=out, data_dir=Path(data_dir) if data_dir else None, seed=seed, quick=quick)
    rep.text(f"jax {jax.__version__} on `{jax.devices()[0]}`; seed {seed}{'; quick sizes' if quick else ''}. "
             "Times are wall-clock on this machine (shared, so they vary) and include compilation where said.")
    rep.text("Contents: synthetic scenes with exact truth; PCAM floor detection and avoidance commands (paper 000); "
             "RANSAC planes; learned colour floor segmentation and the floor map (paper 001); ground-edge "
             "localization with the particle filter (paper 002); PCAM and colour sweeps; calibration; the summary "
             "of every measured number at the end.")
    if ctx.data_dir is not None and ctx.data_dir.is_dir():
        ctx.real = _load_real(ctx.data_dir)
        rep.text(f"Real frames from `{ctx.data_dir}` (halved to 320x240): {', '.join(n for n, _ in ctx.real) or 'none'}.")
    failed = []
    for name, fn in SECTIONS:
        t0 = time.perf_counter()
        try:
            fn(rep, ctx)
            dt = time.perf_counter() - t0
            rep.text(f"_(section took {dt:.1f} s)_")
            ctx.summary[f"time_{name.replace(' ', '_')}_s"] = round(dt, 1)
        except Exception as e:  # a failed section is reported, the others still run
            failed.append(name)
            rep.section(f"{name}: FAILED", f"```\n{''.join(traceback.format_exception_only(e)).strip()}\n```")
            traceback.print_exc()
    ctx.summary["total_s"] = round(time.perf_counter() - t_start, 1)
    rep.section("Summary")
    rep.table(["measure", "value"], [[k, v] for k, v in ctx.summary.items()])
    if failed:
        rep.text(f"**Failed sections: {', '.join(failed)}**")
    return rep.save(), failed, ctx.summary
