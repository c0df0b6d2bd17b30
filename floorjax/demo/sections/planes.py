"""The demo's planes section: RANSAC planes and floor / wall / ceiling labels, the floor plane against the
renderer's exact plane (and the real frames' planes)."""

from __future__ import annotations

import jax
import numpy as np

from floorjax.demo.context import (
    Context,
    frame_at,
    jit_once,
    planes_of_real_frames,
    timed,
)
from floorjax.demo.report import Report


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
    frame = frame_at(ctx.approach, k)
    cloud = frame.rgbd(intr).to_cloud()
    seg = planes.SegmentConfig()
    cls = planes.ClassifyConfig()
    find = jit_once("find_floor", planes.find_floor)
    t, res = timed(lambda c: find(jax.random.key(ctx.seed), c, seg, cls), cloud)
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

        fps, _ = planes_of_real_frames(ctx)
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
        rep.text("Real frames (`floorjax.depth.planes.detect_planes`: RANSAC on every 4th pixel, floor refined on all "
                 "pixels), no prior on the camera:")
        rep.table(["frame", "floor", "floor coefficients", "walls", "floor pixel fraction"], rrows)
        img = np.concatenate([np.asarray(__import__("cv2").resize(i, (intr.width, intr.height))) for i in imgs], axis=1)
    rep.figure("planes", img, "Plane segmentation: floor green, walls and other planes in other colours "
                              "(synthetic frame first, then real frames when given).")

