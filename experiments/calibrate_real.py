"""Plane-cost calibration on the five real RGB-D frames of ../shared/data (issue 7's real-data accuracy check).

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

    .venv/bin/python experiments/calibrate_real.py [--data ../shared/data] [--json]

``--rgbd`` (issue 18) instead runs ``floorjax.calibrate.rgbd.calibrate_frames`` (label-free floor, pooled noise-weighted
Cauchy solve) on all twelve real frames (pcl tiff x3, five_people, office1, home 1-5, desk 1-2) against the
independent reference of ``tests/_calibrate_floor_regions.py`` (hand boxes + numpy SVD), and the same solve on the
boxes' pixels only; writes ``results/calibrate_rgbd_real.json``. Nothing is tuned on these frames (FloorConfig
defaults were set before the comparison), so the figures are held-out in that sense.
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
from _floor_truth import PCL_DATASETS, floor_truth, plane_error, real_frames  # noqa: E402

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


def rgbd_table(data):
    sys.path.insert(0, str(ROOT / "tests"))
    import _calibrate_floor_regions as R
    from _results import write

    from floorjax.calibrate import rgbd as CR

    cfg, rows = CR.FloorConfig(), []
    keys = ("height_m", "pitch_deg", "roll_deg")
    for name in R.FRAMES:
        fr, _ = R.load(name, data)
        mask = R.region_mask(name, np.asarray(fr.depth).shape)
        n, d, k, trim = R.svd_floor(np.asarray(fr.depth), fr.intrinsics, mask)
        ref = np.array(R.hpr(n, d))
        cal, fp = CR.calibrate_frames(jax.random.key(0), [fr], cfg)
        sub = jnp.asarray(mask[::cfg.stride, ::cfg.stride].reshape(1, -1)) & fp.valid
        reg = CR._solve_jit(fp._replace(valid=sub), cfg=cfg)
        s = CR.summary(cal)
        free = np.array([s[k] for k in keys])
        regv = np.array([reg.result.params.to_dict()[k] for k in keys])
        row = {"frame": name, "ref": dict(zip(keys, ref.round(4).tolist())), "ref_points": k, "ref_trimmed": trim,
               "label_free_err": dict(zip(keys, (free - ref).round(4).tolist())),
               "region_err": dict(zip(keys, (regv - ref).round(4).tolist())),
               "std": [s["height_std_m"], s["pitch_std_deg"], s["roll_std_deg"]], "status": s["status"],
               "floor_points": s["floor_points"]}
        row["label_free_within"] = bool(abs(row["label_free_err"]["height_m"]) < 0.01
                                        and max(abs((free - ref)[1:])) < 0.3)
        rows.append(row)
        print(f"{name:12s} ref h {ref[0]:.4f} p {ref[1]:7.3f} r {ref[2]:7.3f} | label-free dh {100 * (free - ref)[0]:6.2f} cm "
              f"dp {(free - ref)[1]:6.3f} dr {(free - ref)[2]:6.3f} | region dh {100 * (regv - ref)[0]:6.2f} cm "
              f"dp {(regv - ref)[1]:6.3f} dr {(regv - ref)[2]:6.3f} | trim {trim:.3f} {s['status']}")
    write("calibrate_rgbd_real", {"frames": rows, "within_target": sum(r["label_free_within"] for r in rows),
                                  "note": "reference = hand boxes + numpy SVD (tests/_calibrate_floor_regions.py)"})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--rgbd", action="store_true", help="issue 18: the RGB-D calibration table")
    args = ap.parse_args()
    if args.rgbd:
        return rgbd_table(args.data)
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
    main()
