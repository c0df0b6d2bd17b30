"""Floor planes of floorjax against the frozen, independent floor truth of every real RGB-D frame.

Protocol:
  * frames: every real RGB-D frame (``_floor_truth.real_frames``: pcl_seq 3, five_people, office1, home 5,
    tum_fr2_desk 2, nyu_basement 1);
  * truth: the frozen plane of each frame (``tests/data/truth/<dataset>/<frame>.json``, a numpy RANSAC + TLS fit with
    its own rules, see that folder's README), never floorjax's RANSAC;
  * floorjax, no prior on the camera, nothing tuned on these frames:
      - ``frame``: :func:`floorjax.depth.planes.detect_planes` (RANSAC on every 4th pixel, floor refined on all
        pixels: what colour segmentation uses);
      - ``cloud``: :func:`floorjax.depth.planes.detect_cloud_planes` with the CLI's defaults (what ``floorjax planes``
        prints: 3 cm voxels, range-aware RANSAC, planes refined on the full cloud);
  * error: the angle between the normals (degrees) and the offset between the planes at the camera and at the
    truth floor's centroid (cm).

    .venv/bin/python experiments/planes_accuracy.py [--data ../shared/data] [--smoke]

Writes ``results/planes_accuracy.json`` (``experiments/_results.py``): per frame and the max / mean per pipeline.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import _results  # noqa: E402
from _floor_truth import ALL_DATASETS, load_truth, plane_error, real_frames  # noqa: E402


def _centroid(depth, intr, floor_mask):
    v, u = np.nonzero(floor_mask & np.isfinite(depth))
    z = depth[v, u].astype(np.float64)
    x = (u - float(intr.cx)) / float(intr.fx) * z
    y = (v - float(intr.cy)) / float(intr.fy) * z
    return np.array([x.mean(), y.mean(), z.mean()])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--smoke", action="store_true", help="one frame per dataset of the PCL data only (a quick check)")
    args = ap.parse_args(argv)

    import jax

    from floorjax.core.camera import frame_from_numpy
    from floorjax.depth import planes as P

    datasets = ("five_people",) if args.smoke else ALL_DATASETS
    detect = jax.jit(P.detect_planes)
    rows = []
    for i, fr in enumerate(real_frames(args.data, datasets)):
        truth = load_truth(fr.dataset, fr.name)
        centre = _centroid(fr.depth, fr.intr, truth.floor)
        frame = frame_from_numpy(fr.rgb, fr.depth, fr.intr)
        key = jax.random.fold_in(jax.random.key(0), i)
        got = {}
        fp = detect(key, frame)
        got["frame"] = np.asarray(fp.floor.coefficients()) if bool(fp.floor_ok) else None
        cp = P.detect_cloud_planes(key, frame.to_cloud(), capacity=65536)  # one compilation for every frame
        cl = cp.result.classes
        got["cloud"] = np.asarray(cl.floor.coefficients()) if int(cl.floor_index) >= 0 else None
        row = {"dataset": fr.dataset, "frame": fr.name}
        for name, coeffs in got.items():
            if coeffs is None:
                row[name] = {"found": False}
                continue
            ang, off_cam = plane_error(coeffs, truth.plane)
            _, off_mid = plane_error(coeffs, truth.plane, centre)
            row[name] = {"found": True, "angle_deg": ang, "offset_camera_cm": 100 * off_cam,
                         "offset_centroid_cm": 100 * off_mid}
        rows.append(row)
        print(f"{fr.dataset:13s} {fr.name:30s} " + "  ".join(
            f"{k}: " + (f"{row[k]['angle_deg']:.2f} deg {row[k]['offset_camera_cm']:.2f} cm" if row[k]["found"]
                        else "no floor") for k in got))
    summary = {}
    for name in ("frame", "cloud"):
        ok = [r[name] for r in rows if r[name]["found"]]
        summary[name] = {
            "frames": len(rows), "found": len(ok),
            "max_angle_deg": max((r["angle_deg"] for r in ok), default=None),
            "mean_angle_deg": float(np.mean([r["angle_deg"] for r in ok])) if ok else None,
            "max_offset_camera_cm": max((r["offset_camera_cm"] for r in ok), default=None),
            "max_offset_centroid_cm": max((r["offset_centroid_cm"] for r in ok), default=None),
        }
        print(name, summary[name])
    path = _results.write("planes_accuracy", {"smoke" if args.smoke else "all": {"summary": summary, "frames": rows}})
    print("wrote", path)
    missing = [r for r in rows for k in ("frame", "cloud") if not r[k]["found"]]
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
