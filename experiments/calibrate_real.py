"""Calibrating a real camera (height, pitch, roll) on the real RGB-D frames of ../shared/data (issues 18, 16).

The default run (issue 18; ``--rgbd`` kept as an alias) is the accuracy figure:
``floorjax.calibrate.rgbd`` (floor found without labels, pooled noise-weighted Cauchy solve with the floor noise
estimated from the residuals, tile-clustered sandwich standard deviations) on all 13 real frames against the
**frozen truth planes** of ``tests/data/truth`` (``_floor_truth.load_truth``: a numpy TLS fit of the truth's floor
pixels, made once; floorjax's RANSAC takes no part). The Cauchy scale is the only setting chosen here, among
:data:`GRID`, **leave-one-dataset-out** (chosen on the other five datasets; the held-out errors are the headline,
``within_target``); the in-sample choice (the shipped ``FloorConfig`` default) and the old default (fixed 4 mm
floor noise, one solve) are reported beside it. Calibration of the standard deviations: the fraction of
(frame, parameter) errors within 2 std (``coverage_2std``; target about 0.95), for several tile sizes. Writes
``results/calibrate_rgbd_real.json``; ``--smoke`` runs one frame and one setting and exits 1 when it misses.

``--consistency`` runs the older table (the plane-cost solves against floorjax's own RANSAC floor): a
consistency check, not an accuracy figure (issue 16):

For each frame: the floor found by RANSAC (``floorjax.depth.planes.find_floor`` on every 4th pixel) is the reference
(where RANSAC finds none, office1, the careful ground truth of ``experiments/_floor_truth.py`` is, flagged); the
start is that floor tilted 5 degrees (pitch +5, roll +3) and 5 cm higher. Two plane-cost solves from there:

* ``labelled``: the floor points are the reference floor's pixels (``floorjax.depth.planes.floor_mask``, 2 cm + Kinect
  noise band), solved with ``calibrate_plane`` (Huber, 2 cm): the cost + solver recovering the RANSAC floor;
* ``unlabelled``: every 2nd pixel's point, no floor labels, ``calibrate_plane_annealed`` (Cauchy, decreasing
  scale): works when the floor dominates the view (looking down), fails when a level camera sees the floor only
  far away (the floor is a minority and 5 degrees moves it by 30+ cm at 4 m).

Each result is compared with the reference and with the ground truth (angle, offset at the camera origin).
Also: threshold tuning by gradient (soft F) vs the hard sweep for PCAM on the same frames (cell truth from the
floor-truth masks).

    .venv/bin/python experiments/calibrate_real.py [--data ../shared/data] [--smoke] [--consistency [--json]]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from _floor_truth import ALL_DATASETS, PCL_DATASETS, floor_truth, plane_error, real_frames  # noqa: E402

from floorjax import calibrate as C  # noqa: E402
from floorjax.calibrate import soft  # noqa: E402
from floorjax.core.camera import depth_to_points  # noqa: E402
from floorjax.core.geometry import Plane, PointCloud  # noqa: E402
from floorjax.depth import planes  # noqa: E402
from floorjax.pcam import detector as pcam


def cloud_of(depth, intr, stride):
    xyz, valid = depth_to_points(jnp.asarray(depth), intr)
    xyz, valid = xyz[::stride, ::stride].reshape(-1, 3), valid[::stride, ::stride].reshape(-1)
    return xyz, valid


#: the solve settings the table chooses among, leave-one-dataset-out (FloorConfig fields; everything else default)
GRID = tuple({"cauchy_scale": c} for c in (1.5, 2.0, 2.5, 3.0))
#: the old default (fixed 4 mm floor noise, one solve), for the "what each change did" rows
BASELINE = {"auto_sigma": False, "refine_rounds": 0, "floor_sigma": 0.004, "cauchy_scale": 3.0}
H_TOL, ANG_TOL = 0.01, 0.3
TILES = (16, 32, 64, 128)


def _norm_err(e):
    """Error in units of the target (> 1 misses): max(|dh| / 1 cm, |dpitch| / 0.3, |droll| / 0.3)."""
    e = np.asarray(e, np.float64)
    return np.maximum(np.abs(e[..., 0]) / H_TOL, np.abs(e[..., 1:]).max(-1) / ANG_TOL)


def _score(norm, datasets, use):
    """Selection score of each setting on the frames ``use``: mean over datasets of the fraction within target,
    ties broken by the mean over datasets of the mean normalised error (higher is better)."""
    ds = sorted({datasets[i] for i in use})
    within = np.mean([np.mean(norm[:, [i for i in use if datasets[i] == d]] < 1, 1) for d in ds], 0)
    mean = np.mean([np.mean(norm[:, [i for i in use if datasets[i] == d]], 1) for d in ds], 0)
    return within - 1e-3 * mean


def rgbd_table(data, smoke=False):
    """Issue 18: the label-free RGB-D calibration on every real frame against the frozen truth planes."""
    from _floor_truth import load_truth, real_frames
    from _results import write

    from floorjax.calibrate import rgbd as CR
    from floorjax.calibrate.params import floor_plane
    from floorjax.core.camera import RGBDFrame
    from floorjax.depth import noise

    sys.path.insert(0, str(ROOT / "tests"))
    from _calibrate_floor_regions import hpr

    frames = real_frames(data, ("pcl_seq",) if smoke else ALL_DATASETS)[:1 if smoke else None]
    base = CR.FloorConfig()
    grid = ({"cauchy_scale": base.cauchy_scale},) if smoke else GRID
    tiles = jnp.stack([jnp.asarray(CR.pixel_tiles(480, 640, base.stride, t)) for t in TILES])

    @jax.jit
    def stds_by_tile(cal, fp, scale):  # the sandwich std of the final solve for each tile size
        pts = fp.points[0]
        sig = noise.plane_tolerance(pts, floor_plane(cal.result.params).normal, 0.0, 1.0)
        a = CR._WArgs(pts, cal.used[0], sig, cal.floor_sigma, scale)
        return jax.vmap(lambda t: CR.sandwich_std(cal.result.params, a, t))(tiles)

    names, datasets, refs, fps = [], [], [], []
    for f in frames:
        t = load_truth(f.dataset, f.name)
        names.append(f"{f.dataset}/{f.name}")
        datasets.append(f.dataset)
        refs.append(np.array(hpr(t.plane[:3], t.plane[3])))
        if f.depth.shape != (480, 640):
            raise ValueError(f"{names[-1]}: expected a 480x640 frame, got {f.depth.shape}")
        fr = RGBDFrame(jnp.asarray(f.rgb), jnp.asarray(f.depth), f.intr)
        fps.append(CR._frame_points_jit(jax.random.split(jax.random.key(0), 1), fr.depth[None], fr.rgb[None],
                                        f.intr, cfg=base))
    keys = ("height_m", "pitch_deg", "roll_deg")

    def run(setting):
        cfg = base._replace(**setting)
        out = []
        for fp, ref in zip(fps, refs):
            cal = CR._solve_jit(fp, cfg=cfg)
            s = CR.summary(cal)
            st = np.asarray(stds_by_tile(cal, fp, jnp.float32(cfg.cauchy_scale)), np.float64)
            st[:, 1:] = np.degrees(st[:, 1:])
            out.append({"err": (np.array([s[k] for k in keys]) - ref), "std": np.array([s[k] for k in
                        ("height_std_m", "pitch_std_deg", "roll_std_deg")]), "iid": np.array(
                        [s["iid_std"][k] for k in keys]), "tiles": st, "status": s["status"],
                        "floor_sigma_m": s["floor_sigma_m"], "points": s["floor_points"]})
        return out

    runs = [run(g) for g in grid]
    base_run = None if smoke else run(BASELINE)
    err = np.array([[r["err"] for r in rr] for rr in runs])  # (g, f, 3)
    norm = _norm_err(err)
    allf = list(range(len(frames)))
    chosen_all = int(np.argmax(_score(norm, datasets, allf)))
    held = {}
    for d in sorted(set(datasets)):
        train = [i for i in allf if datasets[i] != d] or allf  # smoke: one dataset, in-sample
        g = int(np.argmax(_score(norm, datasets, train)))
        for i in allf:
            if datasets[i] == d:
                held[i] = g

    def frame_row(i, g, label):
        r = runs[g][i] if g is not None else base_run[i]
        e, s = r["err"], r["std"]
        return {"frame": names[i], "dataset": datasets[i], "setting": grid[g] if g is not None else BASELINE,
                "selection": label, "truth": dict(zip(keys, refs[i].round(5).tolist())),
                "err": dict(zip(keys, e.round(5).tolist())), "std": dict(zip(keys, s.round(5).tolist())),
                "iid_std": dict(zip(keys, r["iid"].round(6).tolist())),
                "within_target": bool(_norm_err(e) < 1), "within_2std": (np.abs(e) < 2 * s).tolist(),
                "floor_sigma_m": r["floor_sigma_m"], "floor_points": r["points"], "status": r["status"]}

    held_rows = [frame_row(i, held[i], "held-out (leave-one-dataset-out)") for i in allf]
    ins_rows = [frame_row(i, chosen_all, "in-sample (chosen on all frames: the shipped default)") for i in allf]
    base_rows = [] if smoke else [frame_row(i, None, "old default (fixed 4 mm, one solve; not tuned here)") for i in allf]
    inside = np.array([[np.abs(runs[held[i]][i]["err"]) < 2 * runs[held[i]][i]["tiles"][k] for i in allf]
                       for k in range(len(TILES))])  # (tiles, f, 3)
    cover = {str(t): float(inside[k].mean()) for k, t in enumerate(TILES)}
    # the tile size, chosen leave-one-dataset-out too: the one whose coverage on the other datasets is nearest 95 %
    tile_held, inside_held = {}, []
    for d in sorted(set(datasets)):
        train = [i for i in allf if datasets[i] != d] or allf
        k = int(np.argmin([abs(inside[k][train].mean() - 0.95) for k in range(len(TILES))]))
        tile_held[d] = TILES[k]
        inside_held += [inside[k][i] for i in allf if datasets[i] == d]
    cover_held = float(np.mean(inside_held))
    tile_in_sample = TILES[int(np.argmin([abs(inside[k].mean() - 0.95) for k in range(len(TILES))]))]
    cover_iid = float(np.mean([np.abs(runs[held[i]][i]["err"]) < 2 * runs[held[i]][i]["iid"] for i in allf]))
    for rows, title in ((held_rows, "HELD-OUT"), (ins_rows, "IN-SAMPLE"), (base_rows, "OLD DEFAULT")):
        print(f"-- {title}: {sum(r['within_target'] for r in rows)}/{len(rows)} within 1 cm / 0.3 deg")
        for r in rows:
            e, s = r["err"], r["std"]
            print(f"  {r['frame'][:30]:30s} dh {100 * e['height_m']:6.2f} cm dp {e['pitch_deg']:6.3f} dr "
                  f"{e['roll_deg']:6.3f} | std {100 * s['height_m']:5.2f} cm {s['pitch_deg']:.3f} {s['roll_deg']:.3f} "
                  f"| {'ok' if r['within_target'] else 'MISS'} {r['setting']} {r['status']}")
    print(f"2-std coverage (held-out settings): sandwich by tile {cover}, iid Jacobian {cover_iid:.3f}; tile chosen "
          f"leave-one-dataset-out {tile_held}: {cover_held:.3f}; in-sample tile {tile_in_sample}")
    within = sum(r["within_target"] for r in held_rows)
    write("calibrate_rgbd_real", {
        "frames": held_rows, "in_sample_frames": ins_rows, "old_default_frames": base_rows,
        "within_target": within, "num_frames": len(held_rows),
        "within_target_in_sample": sum(r["within_target"] for r in ins_rows),
        "within_target_old_default": sum(r["within_target"] for r in base_rows),
        "coverage_2std": cover[str(base.tile_px)], "coverage_2std_by_tile_px": cover, "coverage_2std_iid": cover_iid,
        "coverage_2std_tile_held_out": cover_held, "tile_px_held_out": tile_held, "tile_px_in_sample": tile_in_sample,
        "tile_px_default": base.tile_px,
        "grid": list(grid), "chosen_in_sample": grid[chosen_all], "smoke": smoke,
        "note": "truth = frozen planes of tests/data/truth (experiments/_floor_truth.py load_truth); settings chosen "
                "leave-one-dataset-out; coverage = fraction of (frame, parameter) errors within 2 std"})
    if smoke and within < len(held_rows):
        print("smoke: the frame missed the target", file=sys.stderr)
        return 1
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--json", action="store_true", help="--consistency: print the rows as JSON")
    ap.add_argument("--smoke", action="store_true", help="smallest setting: one frame, one setting (a few seconds)")
    ap.add_argument("--rgbd", action="store_true", help="the RGB-D calibration table against the truth (the default)")
    ap.add_argument("--consistency", action="store_true",
                    help="the older consistency check against floorjax's own RANSAC floor (not an independent truth)")
    args = ap.parse_args()
    if not args.consistency:
        return rgbd_table(args.data, smoke=args.smoke)
    return consistency(args)


def consistency(args):
    """The plane-cost solves against floorjax's own RANSAC floor: a consistency check, not an accuracy figure."""
    frames = [f[1:] for f in real_frames(args.data, PCL_DATASETS)]
    find = jax.jit(lambda k, c: planes.find_floor(k, c, planes.SegmentConfig(), planes.ClassifyConfig()))
    solve = jax.jit(C.calibrate_plane_annealed)
    label_solve = jax.jit(lambda q, x, v: C.calibrate_plane(q, x, v, loss="huber", scale=0.02))
    rows = []
    for name, rgb, depth, intr in frames:
        truth, mask = floor_truth(name, rgb, depth, intr)
        xyz4, v4 = cloud_of(depth, intr, 4)
        fl = find(jax.random.key(0), PointCloud(xyz4, v4))
        found = bool(fl.classes.floor_index >= 0)
        ransac = fl.classes.floor.oriented_towards(jnp.zeros(3)) if found else Plane.from_coefficients(truth)
        ref = C.from_floor_plane(ransac)
        init = ref.replace(pitch=ref.pitch + np.deg2rad(5.0), roll=ref.roll + np.deg2rad(3.0), height=ref.height + 0.05)
        start_plane = C.floor_plane(init)
        xyz2, v2 = cloud_of(depth, intr, 2)
        fmask = planes.floor_mask(jnp.asarray(depth), intr, ransac).reshape(-1)
        xyz1, v1 = cloud_of(depth, intr, 1)
        lab = jax.block_until_ready(label_solve(init, xyz1, v1 & fmask))
        t0 = time.perf_counter()
        res = jax.block_until_ready(solve(init, xyz2, v2))
        dt = time.perf_counter() - t0
        got = C.floor_plane(res.params)
        got_lab = C.floor_plane(lab.params)
        coeff = lambda p: np.asarray(p.coefficients(), np.float64)  # noqa: E731
        xyz_np = np.asarray(depth_to_points(jnp.asarray(depth), intr)[0]).reshape(-1, 3)
        centroid = xyz_np[mask.reshape(-1)].mean(axis=0)
        row = {
            "frame": name,
            "ransac_found": found,
            "reference": "ransac" if found else "floor_truth (RANSAC found no floor)",
            "start_vs_ransac_deg_m": plane_error(coeff(start_plane), coeff(ransac)),
            "labelled_points": int(jnp.sum(v1 & fmask)),
            "labelled_vs_ransac_deg_m": plane_error(coeff(got_lab), coeff(ransac)),
            "labelled_vs_truth_deg_m": plane_error(coeff(got_lab), truth),
            "labelled_converged": bool(lab.converged), "labelled_iterations": int(lab.iterations),
            "calib_vs_ransac_deg_m": plane_error(coeff(got), coeff(ransac)),
            "calib_vs_truth_deg_m": plane_error(coeff(got), truth),
            "calib_vs_truth_at_centroid_m": plane_error(coeff(got), truth, centroid)[1],
            "ransac_vs_truth_deg_m": plane_error(coeff(ransac), truth),
            "height_m": float(res.params.height), "pitch_deg": float(np.rad2deg(res.params.pitch)),
            "roll_deg": float(np.rad2deg(res.params.roll)), "iterations": int(res.iterations),
            "converged": bool(res.converged), "solve_s_incl_compile": dt,
        }
        rows.append(row)
        if not args.json:
            la, lo = row["labelled_vs_ransac_deg_m"]
            print(f"{name:34s} [{row['reference'][:6]}] labelled: calib-ref {la:5.2f} deg {100 * lo:5.2f} cm "
                  f"({row['labelled_points']} pts, conv {row['labelled_converged']}, it {row['labelled_iterations']})")
            a, o = row["calib_vs_ransac_deg_m"]
            ta, to = row["calib_vs_truth_deg_m"]
            ra, ro = row["ransac_vs_truth_deg_m"]
            print(f"{'':34s} unlabelled: calib-ref {a:5.2f} deg {100 * o:5.2f} cm | calib-truth {ta:5.2f} deg {100 * to:5.2f} cm"
                  f" | RANSAC-truth {ra:5.2f} deg {100 * ro:5.2f} cm | h {row['height_m']:.3f} pitch "
                  f"{row['pitch_deg']:6.2f} roll {row['roll_deg']:6.2f} it {row['iterations']} conv {row['converged']}")

    # ---- PCAM threshold: gradient (soft F over cells) vs hard sweep, on the five frames together
    cfg = pcam.PcamConfig.paper()
    vals, truths = [], []
    for name, rgb, depth, intr in frames:
        truth, mask = floor_truth(name, rgb, depth, intr)
        det = pcam.detect(jnp.asarray(rgb), 40.0, cfg)
        # cell truth: majority of the pixels with depth in the cell's image block are floor
        h, w = depth.shape
        r0 = h // 2
        gr, gc = cfg.grid
        ok = np.isfinite(depth)
        ys = np.linspace(r0, h, gr + 1).astype(int)
        xs = np.linspace(0, w, gc + 1).astype(int)
        ct = np.zeros((gr, gc), bool)
        for i in range(gr):
            for j in range(gc):
                blk, okb = mask[ys[i]:ys[i + 1], xs[j]:xs[j + 1]], ok[ys[i]:ys[i + 1], xs[j]:xs[j + 1]]
                ct[i, j] = okb.sum() > 0 and blk[okb].mean() > 0.5
        vals.append(np.asarray(det.pcam))
        truths.append(ct)
    v = jnp.asarray(np.stack(vals))
    y = jnp.asarray(np.stack(truths))
    sweep = soft.hard_sweep(v, y, None, jnp.arange(1.0, 150.0, 0.5))
    tuned = jax.jit(soft.tune_threshold)(v, y, None, 40.0, 2.0)
    pcam_row = {"sweep_best_t": float(sweep.threshold), "sweep_best_f": float(sweep.f),
                "tuned_t": float(tuned.threshold), "tuned_hard_f": float(tuned.hard_f), "tuned_soft_f": float(tuned.soft_f),
                "tuned_converged": bool(tuned.converged), "tau": 2.0, "start_t": 40.0,
                "note": "PCAM paper config without connectivity; cells: 37x5 over the bottom half; truth = majority floor"}
    if args.json:
        print(json.dumps({"frames": rows, "pcam_threshold": pcam_row}))
    else:
        print("PCAM threshold (paper config, no connect):", pcam_row)


if __name__ == "__main__":
    sys.exit(main())
