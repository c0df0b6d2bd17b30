"""The demo's calibration section: camera height, pitch and roll (and the mount's yaw and offsets with the map cost)
recovered by optimistix from a start 5 cm / 5 deg off, against the renderer's exact mount."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.demo.context import Context, jit_once
from floorjax.demo.report import Report


def section_calibrate(rep: Report, ctx: Context) -> None:
    from floorjax import calibrate as C
    from floorjax import synth
    from floorjax.calibrate.sequence import calibrate_depth_sequence

    ext = ctx.extrinsics
    t = 6
    depth = ctx.path.depth[:t]
    truth = np.array([float(ext.height_m), float(ext.pitch_deg), float(ext.roll_deg)])
    init = C.CalibParams.from_degrees(truth[0] + 0.05, truth[1] + 5.0, truth[2] - 5.0)
    solve = jit_once("calibrate", calibrate_depth_sequence, static_argnames=("cost",))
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

