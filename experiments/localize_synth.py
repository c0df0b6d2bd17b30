"""A synthetic RGB-D room sequence through the whole ground-edge pipeline (paper 002, issue 6).

calibration (chessboard on the floor, robot still) -> per frame: dynamic band + RANSAC (camera vibrating:
pitch / roll perturbed every frame) -> ground edges -> particle filter against the room's distance field.

Reports: calibration error (angle, height) for the depth and PnP routes; band recall / precision of the floor
pixels against the renderer's floor labels; the eq.-2 cost of the edges at the true poses (mean distance per
edge point); tracking ATE RMSE; box-init convergence (uniform in 4 x 4 m and +-10 degrees around the true start
pose, the paper's test, with the robot moving) over several seeds.

    .venv/bin/python experiments/localize_synth.py [--size 320x240] [--frames 60] [--particles 5000] [--json]
    .venv/bin/python experiments/localize_synth.py --smoke   # 8 frames, 500 particles, 1 box start

Writes ``results/localize_synth.json`` (``--smoke``: under the key ``smoke``). Fails (exit 1) when the chessboard
calibration fails or a reported figure is not finite.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from floorjax import synth
from floorjax.core.odometry import noisy_odometry
from floorjax.core.pose import Pose2
from floorjax.localize import distance_field, floorcal, ground_edges
from floorjax.localize import particle_filter as pf
from floorjax.localize import rgbd as rgbd_localize


def ate(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--step", type=float, default=0.12, help="path distance between frames (m)")
    ap.add_argument("--particles", type=int, default=5000)
    ap.add_argument("--starts", type=int, default=10, help="box-init runs (seeds)")
    ap.add_argument("--scene-seed", type=int, default=0)
    ap.add_argument("--pitch-jitter", type=float, default=2.0, help="std of the per-frame pitch vibration (deg)")
    ap.add_argument("--roll-jitter", type=float, default=1.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="smallest setting: 8 frames, 500 particles, 1 box start")
    a = ap.parse_args(argv)
    if a.smoke:
        a.frames, a.particles, a.starts = 8, 500, 1
    w, h = (int(v) for v in a.size.lower().split("x"))
    t0 = time.time()
    intr = synth.kinect_intrinsics(w, h)
    scene = synth.make_scene("room", a.scene_seed, chessboard=True)
    omap = synth.occupancy_map(scene, 0.05)
    field = distance_field.DistanceField.from_map(omap, max_distance=1.0)
    poses = np.asarray(synth.path_poses(scene, a.frames, step_m=a.step).xyt)
    nominal = synth.CameraExtrinsics(0.55, 25.0, 0.0)
    render = jax.jit(synth.render_frame)
    rcfg = synth.RenderConfig()

    # calibration at the start pose (robot still, board in view)
    f0 = render(jax.random.key(1000), scene, Pose2(poses[0]), nominal, intr, rcfg)
    truth = f0.floor_plane
    cal = {}
    for method in ("depth", "pnp"):
        c = floorcal.calibrate_floor(np.asarray(f0.rgb), np.asarray(f0.depth), intr, scene.chessboard.pattern_size,
                                     square_m=float(scene.chessboard.square_m), method=method)
        ang = math.degrees(float(np.arccos(np.clip(abs(float(c.frame.plane.normal @ truth.normal)), 0, 1))))
        cal[method] = dict(status=c.status, angle_deg=ang, height_err_m=float(c.frame.plane.offset - truth.offset))
        if method == "depth":
            calib = c.frame
            if c.status != floorcal.STATUS_OK:
                print(f"calibration failed (status {c.status}); try a larger --size", file=sys.stderr)
                return 1

    # the sequence, camera vibrating
    jit = synth.jitter_extrinsics(jax.random.key(7), nominal,
                                  synth.ExtrinsicsJitter(pitch_deg=a.pitch_jitter, roll_deg=a.roll_jitter), a.frames)
    pitch, roll = np.asarray(jit.pitch_deg), np.asarray(jit.roll_deg)
    frames = [render(jax.random.key(i), scene, Pose2(poses[i]), synth.CameraExtrinsics(0.55, pitch[i], roll[i]), intr, rcfg)
              for i in range(a.frames)]
    depths = jnp.stack([f.depth for f in frames])
    floor_true = np.stack([np.asarray(f.floor_mask) & np.isfinite(np.asarray(f.depth)) for f in frames])
    t_render = time.time() - t0

    cfg = rgbd_localize.FrontEndConfig(edges=ground_edges.EdgeConfig(grid_x=100, grid_y=100, capacity=128))
    mount = rgbd_localize.mount_from_extrinsics(nominal)
    t1 = time.time()
    fe = jax.jit(lambda k, d: rgbd_localize.sequence_edges(k, d, intr, calib, cfg, mount=mount))(jax.random.key(3), depths)
    jax.block_until_ready(fe)
    t_front = time.time() - t1
    floor = np.asarray(fe.floor)
    recall = float((floor & floor_true).sum() / max(floor_true.sum(), 1))
    precision = float((floor & floor_true).sum() / max(floor.sum(), 1))
    true_tilt = np.degrees(np.arccos(np.clip(np.abs(np.sum(np.asarray(fe.plane.normal) * np.stack([np.asarray(f.floor_plane.normal) for f in frames]), -1)), 0, 1)))
    d_true = np.asarray(jax.vmap(lambda p, xy: distance_field.point_distances(field, p, xy))(jnp.asarray(poses), fe.edges.xy))
    valid = np.asarray(fe.edges.valid)
    edge_cost = float(d_true[valid].mean())

    odoms = noisy_odometry(jax.random.key(8), Pose2(jnp.asarray(poses)), synth.ODOMETRY_ALPHAS).increments.xyt
    odoms = np.asarray(odoms)
    pcfg = pf.PFConfig()
    run = jax.jit(lambda k, s: pf.run(k, s, jnp.asarray(odoms), fe.edges, field, pcfg))
    # tracking: particles around the true start
    s0 = pf.init_gaussian(jax.random.key(10), a.particles, poses[0], (0.1, 0.1, np.deg2rad(3)))
    _, info = run(jax.random.key(11), s0)
    est = np.asarray(info.estimate)
    track_ate = ate(est, poses)
    # box init, robot moving
    conv, final_err, box_ates = [], [], []
    for s in range(a.starts):
        sb = pf.init_uniform(jax.random.key(100 + s), a.particles, poses[0], 2.0, np.deg2rad(10))
        _, inf = run(jax.random.key(200 + s), sb)
        e = np.asarray(inf.estimate)
        err = float(np.hypot(*(e[-1, :2] - poses[-1, :2])))
        herr = abs(float((e[-1, 2] - poses[-1, 2] + np.pi) % (2 * np.pi) - np.pi))
        conv.append(err < 0.3 and np.degrees(herr) < 5 and float(inf.spread[-1]) < 0.5)
        final_err.append(err)
        box_ates.append(ate(e[len(e) // 2:], poses[len(e) // 2:]))
    out = dict(
        image=f"{w}x{h}", frames=a.frames, particles=a.particles, calibration=cal,
        band_recall=recall, band_precision=precision,
        plane_error_deg_mean=float(true_tilt.mean()), plane_error_deg_max=float(true_tilt.max()),
        vibration_tilt_deg_max=float(np.max(np.asarray(fe.tilt_deg))),
        edges_per_frame=float(valid.sum(1).mean()), edge_cost_true_pose_mean_m=edge_cost,
        edge_cost_true_pose_p90_m=float(np.percentile(d_true[valid], 90)),
        tracking_ate_m=track_ate, box_converged=float(np.mean(conv)), box_final_error_m=float(np.median(final_err)),
        box_ate_second_half_m=float(np.median(box_ates)),
        render_s=t_render, front_end_s=t_front, total_s=time.time() - t0,
    )
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    _results.write("localize_synth", {"smoke": out} if a.smoke else out)
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v}")
    bad = [k for k, v in out.items() if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        print(f"non-finite figures: {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
