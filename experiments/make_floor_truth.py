"""Make the frozen per-pixel floor truth of every real RGB-D frame (run once; the files are committed).

    .venv/bin/python experiments/make_floor_truth.py [--data ../shared/data] [--only home] [--no-overlays]

Writes ``tests/data/truth/<dataset>/<frame>.png`` (uint8, one channel, the frame's size: 255 floor, 0 not floor,
128 unknown) and ``<frame>.json`` beside it (the floor plane ``a b c d`` in the camera frame, unit normal pointing up
towards the camera so ``d`` is the camera height in metres; pixel counts; the corrections applied), and overlays
``results/truth_overlays/<dataset>_<frame>.png`` (green floor, red not floor, blue unknown, yellow correction
polygons) to look at.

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

from _floor_truth import (  # noqa: E402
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


def rule_truth(rgb, depth, intr):
    """``(truth (H, W) uint8, coeffs (4,), info)`` by the depth-only rule of the module docstring (steps 1-4)."""
    from scipy import ndimage

    coeffs, mask, info = compute_floor_truth(rgb, depth, intr, below_max=BELOW_MAX)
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


def main(argv=None):
    import cv2

    from floorjax.io import atomic_write_bytes, atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--only", nargs="*", default=list(ALL_DATASETS))
    ap.add_argument("--no-overlays", action="store_true")
    args = ap.parse_args(argv)
    corr_path = TRUTH_DIR / "corrections.json"
    corrections = json.loads(corr_path.read_text()) if corr_path.is_file() else {}
    over_dir = ROOT / "results" / "truth_overlays"
    over_dir.mkdir(parents=True, exist_ok=True)
    for fr in real_frames(args.data, tuple(args.only)):
        truth, coeffs, info = rule_truth(fr.rgb, fr.depth, fr.intr)
        items = corrections.get(f"{fr.dataset}/{fr.name}", [])
        truth = apply_corrections(truth, items)
        out = TRUTH_DIR / fr.dataset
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
        c = meta["counts"]
        tot = sum(c.values())
        print(f"{fr.dataset:13s} {fr.name:30s} plane {np.round(coeffs, 3)} floor {c['floor'] / tot:.3f} "
              f"not {c['not_floor'] / tot:.3f} unknown {c['unknown'] / tot:.3f} corrections {len(items)}", flush=True)


if __name__ == "__main__":
    main()
