"""Colour spaces for learned floor segmentation (seed 001, section 3): real frames and synthetic corridors.

Protocol (the paper's): depth teaches the colour model, the floor plane and the ROI but never labels a pixel;
precision / recall / F are computed against the floor labelled by depth, on the pixels that have depth. Planes
come from floorjax's RANSAC (:func:`floorjax.depth.planes.detect_planes`); the reference floor of the real frames is
``experiments/_floor_truth.py`` (an independent numpy fit), of the synthetic frames the renderer's exact floor mask.

Sweeps run through the sweep engine (:func:`floorjax.sweep.run_sweep` with
:func:`floorjax.sweep.stages.colour_stage`; frame ``i`` fits its model from ``fold_in(key, i)``). HSV thresholds are
in the paper's x10 units everywhere (:data:`floorjax.colour.segment.HSV_DISTANCE_SCALE`): the "wide" grid, th 2..9
in Mahalanobis units in every space, is 20..90 for HSV.

Writes ``results/colour_spaces/``: ``real.csv`` and ``synth.csv`` (the engine's tidy tables), ``real.png`` and
``synth.png`` (Figs. 10-11 style: PR curves, F vs th), ``maps/<frame>.png`` (top-down floor maps),
``overlays/<frame>.png`` and ``summary.json`` (best F per space, the baseline, an ablation of what earns the F,
the failures and the sequence model). Usage: ``python experiments/colour_spaces.py [--data DIR] [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from floorjax import sweep  # noqa: E402
from floorjax.cli.cmd_segment import map_image  # noqa: E402
from floorjax.colour import gaussians as G  # noqa: E402
from floorjax.colour import segment as S
from floorjax.colour.floormap import FloorMapConfig  # noqa: E402
from floorjax.core.camera import RGBDFrame  # noqa: E402
from floorjax.depth import planes as P  # noqa: E402
from floorjax.sweep import stages  # noqa: E402

OUT = ROOT / "results" / "colour_spaces"
SPACES = ("rgb", "hsv", "lab")


def stack(xs):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)


def best_summary(table):
    b = sweep.best_along(table)
    return {sp: {"threshold": v["threshold"], "f": round(v["f"], 4), "precision": round(v["precision"], 4),
                 "recall": round(v["recall"], 4), "per_frame_f": {k: round(f, 4) for k, f in v["per_frame_f"].items()}}
            for sp, v in b.items()}


def run_grid(inputs, names, cfg, points, key):
    """The engine's tidy table of the colour stage over ``points`` (frames: :class:`SweepInputs`)."""
    frames = [stages.colour_frame(jax.device_get(i)) for i in inputs]
    ds = sweep.Dataset(names, lambda i: frames[i])
    return sweep.run_sweep(stages.colour_stage(cfg), ds, points, progress=False, key=key).table


def save_plot(table, path, title):
    sweep.save_figure(sweep.colour_figure(table, title), path)


def load_real(data_dir):
    from _floor_truth import floor_truth, real_frames

    frames = []
    for name, rgb, depth, intr in real_frames(data_dir):
        _, mask = floor_truth(name, rgb, depth, intr)
        frames.append((name.replace("frame_20121214T", "tiff_"), RGBDFrame(jnp.asarray(rgb), jnp.asarray(depth), intr),
                       jnp.asarray(mask)))
    return frames


def overlay(rgb, labels, truth, known, roi):
    o = (np.asarray(rgb) // 2).astype(np.uint8)
    lab, t, k = np.asarray(labels), np.asarray(truth), np.asarray(known)
    o[lab & t] = [0, 200, 0]          # floor, right
    o[lab & ~t & k] = [255, 0, 0]     # labelled floor, depth says not floor
    o[~lab & t] = [0, 0, 255]         # missed floor
    o[lab & ~k] = [230, 230, 0]       # floor beyond depth (no reference)
    r = np.asarray(roi)
    o[~r] = o[~r] // 2
    return o


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--quick", action="store_true", help="skip the ablation and the synthetic corridors")
    args = ap.parse_args(argv)
    import cv2

    (OUT / "maps").mkdir(parents=True, exist_ok=True)
    (OUT / "overlays").mkdir(parents=True, exist_ok=True)
    key = jax.random.key(0)
    t0 = time.time()
    summary: dict = {"protocol": "depth teaches model, plane and ROI; scored vs depth-labelled floor on depth pixels"}

    # ------------------------------------------------------------------ real frames
    real = load_real(args.data)
    names = [n for n, _, _ in real]
    detect = jax.jit(P.detect_planes)
    planes = [detect(jax.random.fold_in(key, i), fr) for i, (_, fr, _) in enumerate(real)]

    summary["planes"] = {}
    for (n, fr, _), fp in zip(real, planes):
        summary["planes"][n] = {"floor": np.round(np.asarray(fp.floor.coefficients()), 4).tolist(),
                                "floor_ok": bool(fp.floor_ok), "walls_found": int(jnp.sum(fp.walls.valid))}
    cfg = S.SegmentConfig()
    build = jax.jit(S.sweep_inputs)
    inputs = [build(fr, fp.floor, fp.walls, truth, cfg, floor_ok=fp.floor_ok)
              for (_, fr, truth), fp in zip(real, planes)]
    paper_grid = stages.colour_grid(SPACES)  # segment.PAPER_THRESHOLDS
    wide_grid = stages.colour_grid(SPACES, thresholds={sp: (2.0 * S.distance_scale(sp), 9.0 * S.distance_scale(sp), 15)
                                                       for sp in SPACES})  # th 2..9 in Mahalanobis units
    k_sweep = jax.random.fold_in(key, 3000)  # the sweep key (frame i: fold_in(k_sweep, i))
    rows_paper = run_grid(inputs, names, cfg, paper_grid, k_sweep)
    rows_wide = run_grid(inputs, names, cfg, wide_grid, k_sweep)
    (OUT / "real.csv").write_text(rows_paper.to_csv_text())
    (OUT / "real_wide.csv").write_text(rows_wide.to_csv_text())
    save_plot(rows_paper, OUT / "real.png", "real frames (PCL tiff x3, five_people, office1), paper's grids")
    save_plot(rows_wide, OUT / "real_wide.png", "real frames, th 2..9 in every space (HSV 20..90, x10)")
    summary["real_paper_grid"] = best_summary(rows_paper)
    summary["real_wide_grid"] = best_summary(rows_wide)
    print("real, paper grids:", json.dumps({k: (v["threshold"], v["f"]) for k, v in summary["real_paper_grid"].items()}))
    print("real, wide grid:  ", json.dumps({k: (v["threshold"], v["f"]) for k, v in summary["real_wide_grid"].items()}))

    # baseline of the issue: k = 3 on the whole image, taught on the true floor pixels, plain Mahalanobis
    base_cfg = dataclasses.replace(cfg, use_roi=False, obstacle_k=0, min_mass_fraction=0.0, compare="mahalanobis")
    base_inputs = [i._replace(train=truth, roi=jnp.ones_like(truth)) for i, (_, _, truth) in zip(inputs, real)]
    rows_base = run_grid(base_inputs, names, base_cfg, wide_grid, k_sweep)
    summary["baseline_whole_image_true_floor"] = best_summary(rows_base)
    print("baseline:         ", json.dumps({k: (v["threshold"], v["f"]) for k, v in summary["baseline_whole_image_true_floor"].items()}))

    if not args.quick:
        ablation = {}
        steps = [
            ("depth-taught, whole image, plain", dataclasses.replace(base_cfg, erode=0), "nowalls", False),
            ("+ horizon ROI", dataclasses.replace(base_cfg, use_roi=True, erode=0), "nowalls", False),
            ("+ wall ROI", dataclasses.replace(base_cfg, use_roi=True, erode=0), "walls", False),
            ("+ contact band (erode 6)", dataclasses.replace(base_cfg, use_roi=True), "walls", False),
            ("+ light Gaussians dropped (bright patches)", dataclasses.replace(base_cfg, use_roi=True, min_mass_fraction=0.1), "walls", False),
            ("+ obstacle model (floorjax default)", cfg, "walls", False),
        ]
        for label, c, walls, _ in steps:
            ins = [build(fr, fp.floor, fp.walls if walls == "walls" else P.Walls.none(), truth, c, floor_ok=fp.floor_ok)
                   for (_, fr, truth), fp in zip(real, planes)]
            b = best_summary(run_grid(ins, names, c, wide_grid, k_sweep))
            ablation[label] = {sp: (v["threshold"], v["f"]) for sp, v in b.items()}
            print(f"ablation {label:<45}", json.dumps(ablation[label]))
        summary["ablation_best_f_per_space"] = ablation

    # per-frame segmentation at the best LAB threshold: overlays, maps, failure analysis
    best = summary["real_wide_grid"]["lab"]["threshold"]
    seg_cfg = dataclasses.replace(cfg, space="lab", threshold=best,
                                  map=FloorMapConfig(rows=320, cols=400, resolution=0.05, x_min=0.0, y_min=-8.0))
    seg_fn = jax.jit(S.segment_frame)
    nomass = dataclasses.replace(seg_cfg, min_mass_fraction=0.0)
    noobs = dataclasses.replace(seg_cfg, obstacle_k=0)
    per = {}
    for i, ((n, fr, truth), fp) in enumerate(zip(real, planes)):
        k = jax.random.fold_in(key, 100 + i)
        seg = seg_fn(k, fr, fp.floor, fp.walls, seg_cfg, floor_ok=fp.floor_ok)
        known = jnp.isfinite(fr.depth)
        sc = S.evaluate(seg.labels, truth, fr.depth)
        above = S.above_floor(fr.depth, fr.intrinsics, fp.floor, 0.05) & seg.roi.mask
        s_nomass = S.evaluate(seg_fn(k, fr, fp.floor, fp.walls, nomass, floor_ok=fp.floor_ok).labels, truth, fr.depth)
        seg_noobs = seg_fn(k, fr, fp.floor, fp.walls, noobs, floor_ok=fp.floor_ok)
        s_noobs = S.evaluate(seg_noobs.labels, truth, fr.depth)
        g = seg.gaussians
        use = np.asarray(G.usable(g, seg_cfg.min_mass_fraction))
        depth_range = float(jnp.nanmax(fr.depth))
        from floorjax.colour.floormap import pixels_to_plane

        xy, hit, _ = pixels_to_plane(fr.intrinsics, fp.floor)
        rng = jnp.linalg.norm(xy, axis=-1)
        depth_floor_range = float(jnp.max(jnp.where(truth & hit, rng, 0.0)))
        per[n] = {
            "f": round(float(sc.f), 4), "precision": round(float(sc.precision), 4), "recall": round(float(sc.recall), 4),
            "iou": round(float(sc.iou), 4), "status": int(seg.status), "walls_used": int(seg.roi.num_walls),
            "training_pixels": int(seg.num_train),
            "gaussian_masses": [round(float(m), 1) for m, v in zip(np.asarray(g.mass), np.asarray(g.valid)) if v],
            "gaussians_dropped_as_light": int(np.sum(np.asarray(g.valid) & ~use)),
            "f_without_dropping_light_gaussians": round(float(s_nomass.f), 4),
            "f_without_obstacle_model": round(float(s_noobs.f), 4),
            "obstacle_pixels_in_roi": int(jnp.sum(above)),
            "obstacle_pixels_labelled_floor": int(jnp.sum(above & seg.labels)),
            "obstacle_pixels_labelled_floor_without_obstacle_model": int(jnp.sum(above & seg_noobs.labels)),
            "floor_labelled_without_depth_px": int(jnp.sum(seg.labels & ~known)),
            "depth_floor_max_range_m": round(depth_floor_range, 2),
            "map_floor_max_range_m": round(float(seg.map.max_floor_range), 2),
            "max_depth_m": round(depth_range, 2),
        }
        cv2.imwrite(str(OUT / "overlays" / f"{n}.png"),
                    np.concatenate([np.asarray(fr.rgb), overlay(fr.rgb, seg.labels, truth, known, seg.roi.mask)], 1)[..., ::-1])
        cv2.imwrite(str(OUT / "maps" / f"{n}.png"), map_image(seg.map))
        print(n, json.dumps(per[n]))
    summary["real_frames_at_best_lab_threshold"] = {"threshold": best, "frames": per}

    # model learning over the three consecutive tiff frames (lax.scan): learned model vs per-frame model
    tiff = [(n, fr, t, fp) for (n, fr, t), fp in zip(real, planes) if n.startswith("tiff_")]
    frames = stack([fr for _, fr, _, _ in tiff])
    floors = stack([fp.floor for *_, fp in tiff])
    walls = P.Walls(stack([fp.walls.planes for *_, fp in tiff]), jnp.stack([fp.walls.valid for *_, fp in tiff]))
    st, info = jax.jit(S.segment_sequence)(jax.random.fold_in(key, 7), frames, floors, walls, seg_cfg,
                                           G.ModelConfig(capacity=8), floor_ok=jnp.stack([fp.floor_ok for *_, fp in tiff]))
    summary["sequence_tiff"] = {
        "f_learned_model": [round(float(S.evaluate(info.labels[i], t, fr.depth).f), 4) for i, (_, fr, t, _) in enumerate(tiff)],
        "f_per_frame_model": [per[n]["f"] for n, *_ in tiff],
        "learned_gaussians": int(info.update.num_valid[-1]),
        "merged": np.asarray(info.update.merged).tolist(),
    }
    print("sequence:", json.dumps(summary["sequence_tiff"]))

    (OUT / "summary.json").write_text(json.dumps(summary, indent=1))  # the real-frame part, before the synthetic one

    # ------------------------------------------------------------------ synthetic corridors (people, bins, boxes)
    if not args.quick:
      try:
          from floorjax import synth

          intr = synth.kinect_intrinsics(320, 240)
          syn_names, syn_inputs, beyond = [], [], []
          for seed in range(3):
              scene = synth.make_scene("corridor", seed)
              seq = synth.make_sequence(jax.random.key(seed), scene, 3, intrinsics=intr, step_m=0.5)
              for t in range(3):
                  f = jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)[t]), seq.frames)
                  fr = RGBDFrame(f.rgb, f.depth, intr)
                  fp = detect(jax.random.fold_in(key, 1000 + 3 * seed + t), fr)
                  truth = f.floor_mask & jnp.isfinite(fr.depth)
                  syn_inputs.append(build(fr, fp.floor, fp.walls, truth, cfg, floor_ok=fp.floor_ok))
                  syn_names.append(f"corridor{seed}_{t}")
                  seg = seg_fn(jax.random.fold_in(key, 2000 + 3 * seed + t), fr, fp.floor, fp.walls, seg_cfg, floor_ok=fp.floor_ok)
                  far = f.floor_mask & ~jnp.isfinite(fr.depth)  # floor beyond the depth range (exact truth)
                  beyond.append((float(jnp.sum(seg.labels & far)) / max(float(jnp.sum(far)), 1.0),
                                 float(jnp.sum(seg.labels & ~f.floor_mask & ~jnp.isfinite(fr.depth)))
                                 / max(float(jnp.sum(seg.labels & ~jnp.isfinite(fr.depth))), 1.0)))
          rows_syn = run_grid(syn_inputs, syn_names, cfg, wide_grid, k_sweep)
          (OUT / "synth.csv").write_text(rows_syn.to_csv_text())
          save_plot(rows_syn, OUT / "synth.png", "synthetic corridors with people, bins and boxes")
          summary["synth_corridors"] = best_summary(rows_syn)
          summary["synth_beyond_depth_range_lab_best"] = {
              "recall_of_floor_beyond_depth": round(float(np.mean([b[0] for b in beyond])), 4),
              "false_share_of_labels_beyond_depth": round(float(np.mean([b[1] for b in beyond])), 4)}
          print("synthetic:", json.dumps({k: (v["threshold"], v["f"]) for k, v in summary["synth_corridors"].items()}),
                json.dumps(summary["synth_beyond_depth_range_lab_best"]))
      except Exception as e:  # noqa: BLE001 - record the failure, keep the real-frame results
        summary["synth_corridors_error"] = f"{type(e).__name__}: {e}"
        print("synthetic part failed:", summary["synth_corridors_error"])

    summary["seconds"] = round(time.time() - t0, 1)
    (OUT / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {OUT} in {summary['seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
