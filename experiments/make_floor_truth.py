"""Make the frozen per-pixel floor truth of every real RGB-D frame (run once; the files are committed).

    .venv/bin/python experiments/make_floor_truth.py [--data ../shared/data] [--only home] [--no-overlays] [--out DIR]
    .venv/bin/python experiments/make_floor_truth.py --smoke [--out DIR]   # one frame, outside the repo

Writes ``tests/data/truth/<dataset>/<frame>.png`` (uint8, one channel, the frame's size: 255 floor, 0 not floor,
128 unknown) and ``<frame>.json`` beside it (the floor plane ``a b c d`` in the camera frame, unit normal pointing up
towards the camera so ``d`` is the camera height in metres; pixel counts; the corrections applied), and overlays
``results/truth_overlays/<dataset>_<frame>.png`` (under ``$FLOORJAX_RESULTS_DIR`` when set; green floor, red not floor, blue unknown, yellow correction
polygons) to look at, and ``results/make_floor_truth.json`` (per frame: counts and the agreement with the frozen
truth it replaces).

The rule is depth-only and is not floorjax's (no floorjax RANSAC, PCAM, colour model or its 1.5 cm + 0.0043 z^2
training rule):
  1. plane: ``_floor_truth.compute_floor_truth`` (numpy sequential RANSAC + TLS fixed point; supporting-plane test
     with ``below_max`` 3 %), which also gives the depth-only floor mask ``|dist| <= 1.5 cm + 3 sigma_perp(z)``
     with agreeing local normals (35 degrees), components >= 60 px;
  2. floor (255) = that mask;
  3. unknown (128): no depth; pixels near the plane the mask did not take (``|dist| <= 2 tol + 2 cm``: bottoms of
     objects, noisy or normal-less floor, dropped small components); points under the floor by more than
     ``max(3 tol, 5 cm)`` (reflections on shiny floors, multipath); a 2-pixel band on each side of every floor /
     not-floor boundary (depth-to-colour registration and edge smearing);
  4. not floor (0): every other pixel with depth;
  5. manual corrections (``tests/data/truth/corrections.json``): polygons (pixel x, y) relabelled to floor,
     not_floor or unknown where the overlays showed depth lying, each with its reason; applied last, in order.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
sys.path.insert(0, str(ROOT))

from _floor_truth import (
    ALL_DATASETS,
    TRUTH_DIR,
    TRUTH_FLOOR,
    TRUTH_NOT_FLOOR,
    TRUTH_UNKNOWN,
    _points,
    compute_floor_truth,
    real_frames,
)

RULE_VERSION = 1
BELOW_MAX = 0.03
BAND_PX = 2


def rule_truth(rgb, depth, intr, *, hyps: int = 3000):
    """``(truth (H, W) uint8, coeffs (4,), info)`` by the depth-only rule of the module docstring (steps 1-4);
    ``hyps`` RANSAC hypotheses per candidate (the frozen truth: 3000)."""
    from scipy import ndimage

    coeffs, mask, info = compute_floor_truth(rgb, depth, intr, below_max=BELOW_MAX, hyps=hyps)
    n, d = coeffs[:3], coeffs[3]
    xyz, valid, rays = _points(depth, intr)
    dist = xyz @ n + d
    z = np.nan_to_num(np.asarray(depth, np.float64))
    tol = 0.015 + 3.0 * 1.425e-3 * z ** 2 * np.abs(rays @ n)
    truth = np.full(depth.shape, TRUTH_NOT_FLOOR, np.uint8)
    near = valid & (np.abs(dist) <= 2.0 * tol + 0.02) & ~mask
    under = valid & (dist < -np.maximum(3.0 * tol, 0.05))
    truth[near | under] = TRUTH_UNKNOWN
    truth[mask] = TRUTH_FLOOR
    truth[~valid] = TRUTH_UNKNOWN
    st = np.ones((3, 3), bool)
    f_d = ndimage.binary_dilation(truth == TRUTH_FLOOR, st, iterations=BAND_PX)
    n_d = ndimage.binary_dilation(truth == TRUTH_NOT_FLOOR, st, iterations=BAND_PX)
    truth[f_d & n_d] = TRUTH_UNKNOWN
    info = {k: v for k, v in info.items() if k not in ("normals", "normals_ok")}
    info.update(near=int(near.sum()), under=int(under.sum()))
    return truth, coeffs, info


def apply_corrections(truth, items):
    """Relabel the polygons of ``items`` (``{"polygon": [[x, y], ...], "label": floor|not_floor|unknown,
    "only": optional label the polygon may change, "why": str}``) in order; returns the new truth."""
    import cv2

    value = {"floor": TRUTH_FLOOR, "not_floor": TRUTH_NOT_FLOOR, "unknown": TRUTH_UNKNOWN}
    out = truth.copy()
    for it in items:
        poly = np.zeros(truth.shape, np.uint8)
        cv2.fillPoly(poly, [np.asarray(it["polygon"], np.int32)], 1)
        sel = poly.astype(bool)
        if "only" in it:
            sel &= truth == value[it["only"]]
        out[sel] = value[it["label"]]
    return out


def overlay(rgb, truth, items):
    import cv2

    over = rgb.astype(np.float32).copy()
    for val, col in ((TRUTH_FLOOR, (0, 200, 0)), (TRUTH_NOT_FLOOR, (220, 0, 0)), (TRUTH_UNKNOWN, (0, 80, 255))):
        m = truth == val
        over[m] = 0.55 * over[m] + 0.45 * np.array(col, np.float32)
    over = np.clip(over, 0, 255).astype(np.uint8)
    for it in items:
        cv2.polylines(over, [np.asarray(it["polygon"], np.int32)], True, (255, 255, 0), 1)
    h, w = truth.shape
    for x in range(0, w, 80):  # a coordinate grid to place polygons by eye
        over[:, x] = (255, 255, 255)
    for y in range(0, h, 80):
        over[y, :] = (255, 255, 255)
    side = np.concatenate([rgb, over], axis=1)
    return side


def agreement(truth, frozen) -> dict:
    """How far a recomputed truth is from the frozen one: fraction of pixels with the same label, and of the
    frozen floor / not-floor pixels that changed to another label."""
    same = truth == frozen.labels
    return {"same_label": float(same.mean()),
            "floor_changed": float((~same & frozen.floor).sum() / max(frozen.floor.sum(), 1)),
            "not_floor_changed": float((~same & (frozen.labels == TRUTH_NOT_FLOOR)).sum()
                                       / max((frozen.labels == TRUTH_NOT_FLOOR).sum(), 1))}


#: --smoke: one frame, fewer RANSAC hypotheses, written outside the repo; fails below these agreements
SMOKE_HYPS = 500
SMOKE_MIN_SAME = 0.99
SMOKE_MAX_ANGLE_DEG = 1.0


def main(argv=None) -> int:
    import os

    import _results
    import cv2
    from _floor_truth import load_truth, plane_error

    from floorjax.io import atomic_write_bytes, atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--only", nargs="*", default=list(ALL_DATASETS))
    ap.add_argument("--no-overlays", action="store_true")
    ap.add_argument("--out", default=None, help=f"truth folder (default {TRUTH_DIR.relative_to(ROOT)}; "
                                                "with --smoke <results dir>/truth_smoke)")
    ap.add_argument("--smoke", action="store_true",
                    help=f"one frame (five_people), {SMOKE_HYPS} RANSAC hypotheses, written to --out or "
                         f"<results dir>/truth_smoke (never {TRUTH_DIR.relative_to(ROOT)}); fails when the result differs from the "
                         f"frozen truth (< {SMOKE_MIN_SAME:.0%} same labels or > {SMOKE_MAX_ANGLE_DEG:g} deg)")
    args = ap.parse_args(argv)
    results_dir = Path(os.environ.get(_results.RESULTS_ENV) or _results.RESULTS)
    if args.smoke:
        out_root = Path(args.out) if args.out else results_dir / "truth_smoke"
        if out_root.resolve() == TRUTH_DIR.resolve():
            ap.error(f"--smoke never writes the frozen truth folder {TRUTH_DIR}; pass another --out")
        datasets, hyps = ("five_people",), SMOKE_HYPS
    else:
        out_root, datasets, hyps = Path(args.out) if args.out else TRUTH_DIR, tuple(args.only), 3000
    corr_path = TRUTH_DIR / "corrections.json"
    corrections = json.loads(corr_path.read_text()) if corr_path.is_file() else {}
    over_dir = results_dir / "truth_overlays"
    over_dir.mkdir(parents=True, exist_ok=True)
    frames = real_frames(args.data, datasets)
    if args.smoke:
        frames = frames[:1]
    rows, failed = [], []
    for fr in frames:
        try:  # the frozen truth this run replaces (or, with --smoke / --out, is compared against)
            frozen = load_truth(fr.dataset, fr.name)
        except FileNotFoundError:
            frozen = None
        truth, coeffs, info = rule_truth(fr.rgb, fr.depth, fr.intr, hyps=hyps)
        items = corrections.get(f"{fr.dataset}/{fr.name}", [])
        truth = apply_corrections(truth, items)
        out = out_root / fr.dataset
        out.mkdir(parents=True, exist_ok=True)
        ok, png = cv2.imencode(".png", truth, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        assert ok
        atomic_write_bytes(out / f"{fr.name}.png", png.tobytes())
        meta = {
            "dataset": fr.dataset, "frame": fr.name, "plane": [round(float(c), 6) for c in coeffs],
            "plane_convention": "a x + b y + c z + d = 0, camera frame (x right, y down, z forward), unit normal up "
                                "towards the camera, d = camera height (m)",
            "values": {"floor": TRUTH_FLOOR, "not_floor": TRUTH_NOT_FLOOR, "unknown": TRUTH_UNKNOWN},
            "counts": {k: int(np.sum(truth == v)) for k, v in (("floor", TRUTH_FLOOR), ("not_floor", TRUTH_NOT_FLOOR),
                                                                ("unknown", TRUTH_UNKNOWN))},
            "rule_version": RULE_VERSION, "fit_rms_m": round(info["rms"], 5),
            "corrections": [it.get("why", "") for it in items],
        }
        atomic_write_text(out / f"{fr.name}.json", json.dumps(meta, indent=1) + "\n")
        if not args.no_overlays:
            side = overlay(fr.rgb, truth, items)
            cv2.imwrite(str(over_dir / f"{fr.dataset}_{fr.name}.png"), side[..., ::-1])
        row = {"dataset": fr.dataset, "frame": fr.name, "counts": meta["counts"], "fit_rms_m": meta["fit_rms_m"],
               "hypotheses": hyps}
        if frozen is not None:
            ang, off = plane_error(coeffs, frozen.plane)
            row["vs_frozen"] = {**agreement(truth, frozen), "plane_angle_deg": ang, "plane_offset_cm": 100 * off}
            if args.smoke and (row["vs_frozen"]["same_label"] < SMOKE_MIN_SAME or ang > SMOKE_MAX_ANGLE_DEG):
                failed.append(f"{fr.dataset}/{fr.name}: {row['vs_frozen']}")
        elif args.smoke:
            failed.append(f"{fr.dataset}/{fr.name}: no frozen truth to compare with")
        rows.append(row)
        c = meta["counts"]
        tot = sum(c.values())
        vs = row.get("vs_frozen")
        print(f"{fr.dataset:13s} {fr.name:30s} plane {np.round(coeffs, 3)} floor {c['floor'] / tot:.3f} "
              f"not {c['not_floor'] / tot:.3f} unknown {c['unknown'] / tot:.3f} corrections {len(items)}"
              + (f" | vs frozen: same {vs['same_label']:.4f} angle {vs['plane_angle_deg']:.3f} deg" if vs else ""),
              flush=True)
    path = _results.write("make_floor_truth", {"smoke" if args.smoke else "frames": {"out": str(out_root),
                                                                                     "frames": rows}})
    print("wrote", out_root, "and", path)
    for f in failed:
        print("FAILED:", f, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
