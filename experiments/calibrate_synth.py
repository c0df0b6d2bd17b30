"""Calibration accuracy on synthetic sequences (issue 7): camera height 0.3-1.2 m, pitch 10-40 degrees, random
roll / yaw / x-y offset, starting 5 cm and 5 degrees off (signs random) in height, pitch and roll (yaw, x, y start
at 0).

Each case renders a short sequence with ``floorjax.synth`` (default 160x120, 6 frames 0.3 m apart along the
scene's path, Kinect-like depth noise) and runs ``calibrate_depth_sequence`` with the plane cost and with the map
cost (signed distance field of the scene's exact 5 cm occupancy map, recorded robot poses). Nothing but depth,
intrinsics, poses and the map is used.

    .venv/bin/python experiments/calibrate_synth.py [--size 160x120] [--frames 6] [--json]
    .venv/bin/python experiments/calibrate_synth.py --smoke   # one case (0.6 m, 25 deg), 3 frames

Writes ``results/calibrate_synth.json`` (``--smoke``: under the key ``smoke``). Fails (exit 1) when an estimate is
not finite.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from floorjax import calibrate as C
from floorjax.calibrate.sequence import calibrate_depth_sequence
from floorjax.synth import (
    CameraExtrinsics,
    kinect_intrinsics,
    make_scene,
    occupancy_map,
)
from floorjax.synth.sequence import make_sequence


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--step", type=float, default=0.3)
    ap.add_argument("--heights", default="0.3,0.6,0.9,1.2")
    ap.add_argument("--pitches", default="10,25,40")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="smallest setting: one case (0.6 m, 25 deg), 3 frames")
    args = ap.parse_args(argv)
    if args.smoke:
        args.frames, args.heights, args.pitches = 3, "0.6", "25"
    w, h = (int(v) for v in args.size.split("x"))
    intr = kinect_intrinsics(w, h)
    rng = np.random.default_rng(args.seed)
    solve = jax.jit(calibrate_depth_sequence, static_argnames=("cost",))
    rows = []
    cases = list(itertools.product([float(v) for v in args.heights.split(",")], [float(v) for v in args.pitches.split(",")]))
    for i, (hh, pp) in enumerate(cases):
        roll, yaw = rng.uniform(-3, 3), rng.uniform(-5, 5)
        xo, yo = rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)
        kind = ("room", "corridor")[i % 2]
        scene = make_scene(kind, 100 + i)
        ext = CameraExtrinsics(hh, pp, roll, yaw, xo, yo)
        t0 = time.perf_counter()
        seq = make_sequence(jax.random.key(i), scene, args.frames, intrinsics=intr, extrinsics=ext, step_m=args.step)
        t_render = time.perf_counter() - t0
        field = C.signed_distance_field(occupancy_map(scene, 0.05))
        s = rng.choice([-1.0, 1.0], 3)
        init = C.CalibParams.from_degrees(hh + 0.05 * s[0], pp + 5 * s[1], roll + 5 * s[2])
        truth = np.array([hh, pp, roll, yaw, xo, yo])
        row = {"case": i, "scene": kind, "truth": truth.round(4).tolist(), "start": np.asarray(jnp.stack(init.degrees())).round(4).tolist(),
               "render_s": round(t_render, 2)}
        for cost in ("plane", "map"):
            t0 = time.perf_counter()
            out = solve(jax.random.key(7), seq.frames.depth, intr, init, seq.poses.xyt, field, cost=cost)
            out = jax.block_until_ready(out)
            dt = time.perf_counter() - t0
            got = np.asarray(jnp.stack(out.result.params.degrees()), np.float64)
            err = got - truth
            row[cost] = {"estimate": got.round(4).tolist(), "err_height_cm": 100 * err[0], "err_pitch_deg": err[1],
                         "err_roll_deg": err[2], "err_yaw_deg": err[3], "err_x_cm": 100 * err[4], "err_y_cm": 100 * err[5],
                         "converged": bool(out.result.converged), "iterations": int(out.result.iterations),
                         "seconds": round(dt, 2)}
        rows.append(row)
        if not args.json:
            p, m = row["plane"], row["map"]
            print(f"case {i:2d} {kind:8s} h {hh:.2f} pitch {pp:4.1f} roll {roll:5.2f} yaw {yaw:5.2f} x {xo:+.3f} y {yo:+.3f} | "
                  f"plane dh {p['err_height_cm']:+.2f} cm dp {p['err_pitch_deg']:+.3f} dr {p['err_roll_deg']:+.3f} conv {p['converged']} | "
                  f"map dh {m['err_height_cm']:+.2f} dp {m['err_pitch_deg']:+.3f} dr {m['err_roll_deg']:+.3f} "
                  f"dyaw {m['err_yaw_deg']:+.3f} dx {m['err_x_cm']:+.2f} cm dy {m['err_y_cm']:+.2f} cm conv {m['converged']}", flush=True)

    def worst(cost, key):
        return float(max(abs(r[cost][key]) for r in rows))

    summary = {cost: {k: worst(cost, k) for k in ("err_height_cm", "err_pitch_deg", "err_roll_deg", "err_yaw_deg", "err_x_cm", "err_y_cm")}
               for cost in ("plane", "map")}
    for cost in ("plane", "map"):
        summary[cost]["all_converged"] = all(r[cost]["converged"] for r in rows)
        summary[cost]["within_1cm_half_deg"] = int(sum(abs(r[cost]["err_height_cm"]) < 1 and abs(r[cost]["err_pitch_deg"]) < 0.5
                                                  and abs(r[cost]["err_roll_deg"]) < 0.5 for r in rows))
    summary["cases"] = len(rows)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _results import write

    figures = {"worst": summary, "cases": rows}
    write("calibrate_synth", {"smoke": figures} if args.smoke else figures)
    if args.json:
        print(json.dumps({"cases": rows, "worst": summary}))
    else:
        print("worst |error| over cases:", json.dumps(summary, indent=1))
    bad = [f"case {r['case']} {cost}" for r in rows for cost in ("plane", "map")
           if not np.all(np.isfinite(r[cost]["estimate"]))]
    if bad:
        print(f"non-finite estimates: {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
