"""The demo's localization section (paper 002): the RGB-D front end (chessboard calibration, band, RANSAC, ground
edges) and the particle filter on the synthetic loop, and a CARMEN log when the real data is given."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.demo.context import Context, frame_at, jit_once, pyplot, timed
from floorjax.demo.report import Report


def _map_axes(ax, omap, title):
    grid = np.asarray(omap.grid)
    img = np.where(grid == 1, 0.0, np.where(grid == 0, 1.0, 0.75))
    r = float(omap.resolution)
    ox, oy = float(np.asarray(omap.origin)[0]), float(np.asarray(omap.origin)[1])
    ax.imshow(img, origin="lower", cmap="gray", vmin=0, vmax=1,
              extent=(ox, ox + grid.shape[1] * r, oy, oy + grid.shape[0] * r))
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")


def section_localize(rep: Report, ctx: Context) -> None:
    from floorjax import synth
    from floorjax.core.mount import ground_frame
    from floorjax.core.odometry import noisy_odometry
    from floorjax.core.pose import Pose2
    from floorjax.depth import planes as P
    from floorjax.localize import carmen, distance_field, ground_edges
    from floorjax.localize import particle_filter as pf
    from floorjax.localize import rgbd as rgbd_localize

    n_part = 2000 if ctx.quick else 4000
    poses = ctx.path_poses
    omap = synth.occupancy_map(ctx.scene, 0.05)
    fld = distance_field.DistanceField.from_map(omap, max_distance=1.0)
    det = jit_once("detect_planes", P.detect_planes)
    fr0 = frame_at(ctx.path, 0).rgbd(ctx.intr)
    fp = det(jax.random.key(ctx.seed + 5), fr0)
    calib = ground_frame(fp.floor)  # the ground frame of the RANSAC floor of the first frame
    cfg = rgbd_localize.FrontEndConfig(edges=ground_edges.EdgeConfig(grid_x=100, grid_y=100, capacity=128))
    mount = rgbd_localize.mount_from_extrinsics(ctx.extrinsics)
    odoms = noisy_odometry(jax.random.key(ctx.seed + 7), Pose2(jnp.asarray(poses)), synth.ODOMETRY_ALPHAS)
    odoms = odoms.increments.xyt
    pcfg = pf.PFConfig()
    intr = ctx.intr
    run = jit_once("rgbd_run", lambda k, s, d, o, c, f: rgbd_localize.run_sequence(k, s, d, o, intr, c, f, pcfg, cfg,
                                                                                mount=mount))
    depths = ctx.path.depth
    s0 = pf.init_gaussian(jax.random.key(10), n_part, poses[0], (0.1, 0.1, np.deg2rad(3)))
    t0 = time.perf_counter()
    res = jax.block_until_ready(run(jax.random.key(11), s0, depths, jnp.asarray(odoms), calib, fld))
    t_first = time.perf_counter() - t0
    t_run, res = timed(lambda s: run(jax.random.key(11), s, depths, jnp.asarray(odoms), calib, fld), s0, repeat=1)
    est = np.asarray(res.info.estimate)
    err = carmen.trajectory_errors(est, poses)
    ate = float(np.sqrt(np.mean(err.position ** 2)))
    boxes = []
    for s in range(1 if ctx.quick else 3):
        sb = pf.init_uniform(jax.random.key(100 + s), n_part, poses[0], 2.0, np.deg2rad(10))
        rb = run(jax.random.key(200 + s), sb, depths, jnp.asarray(odoms), calib, fld)
        eb = np.asarray(rb.info.estimate)
        e = carmen.trajectory_errors(eb[-1:], poses[-1:])
        boxes.append((eb, bool(carmen.converged(e.position, e.heading, np.asarray(rb.info.spread)[-1:])[0]),
                      float(e.position[0])))
    edges_n = float(np.asarray(res.frames.edges.valid).sum(1).mean())
    rep.section("Ground-edge localization with the particle filter (paper 002)",
                f"The room's loop frames (depth only) through the whole pipeline (`floorjax.localize.rgbd.run_sequence`): "
                "per frame the floor band and RANSAC floor, the floor/wall edge points in the ground frame (the ground "
                "frame calibrated once from the first frame's RANSAC floor), then the particle filter against the "
                f"room map's distance field with noisy odometry; {n_part} particles, {len(poses)} frames, "
                f"{edges_n:.0f} edge points per frame on average.")
    rows = [["tracking (Gaussian start 0.1 m, 3 deg)", ate, float(err.position[-1]), "", t_run, len(poses) / t_run]]
    conv = float(np.mean([b[1] for b in boxes]))
    rows.append([f"box start (4 x 4 m, +-10 deg), {len(boxes)} seeds", "", float(np.median([b[2] for b in boxes])),
                 f"{conv:.2f}", "", ""])
    rep.table(["run", "ATE RMSE (m)", "final position error (m)", "converged fraction", "s (jit)", "frames/s"], rows)
    rep.text(f"First call (compilation included): {t_first:.1f} s.")
    plt = pyplot()
    real = ctx.data_dir is not None and (ctx.data_dir / "carmen" / "intel-corrected.log.gz").is_file()
    fig, ax = plt.subplots(1, 2 if real else 1, figsize=(12 if real else 6, 5), squeeze=False)
    a = ax[0, 0]
    _map_axes(a, omap, f"synthetic room: ATE {ate:.3f} m")
    a.plot(poses[:, 0], poses[:, 1], "g.-", label="truth")
    a.plot(est[:, 0], est[:, 1], "r.-", label="tracking")
    for j, (eb, c, _) in enumerate(boxes[:2]):
        a.plot(eb[:, 0], eb[:, 1], "--", color=("m", "c")[j], lw=1, label=f"box start {j} ({'converged' if c else 'not'})")
    a.legend(fontsize=7)
    ctx.summary["localize_synth_ate_m"] = ate
    ctx.summary["localize_synth_box_converged"] = conv
    ctx.summary["localize_synth_frames_per_s"] = len(poses) / t_run
    if real:
        from floorjax.io import read_carmen

        t0 = time.perf_counter()
        log = read_carmen(ctx.data_dir / "carmen" / "intel-corrected.log.gz")
        seq = carmen.prepare(log, odometry="log", split="none")  # explicit: real odometry, in-sample map
        t_prep = time.perf_counter() - t0
        T = int(min(log.num_scans, 150 if ctx.quick else 400))
        ccfg = carmen.filter_config("robust", "log")  # the motion model fitted on real odometry
        tr = jit_once("carmen_track", lambda k, q, c: carmen.localize_window(k, 0, q, c, num_particles=n_part,
                                                                         num_updates=T, init="track")[1])
        t_track, info = timed(lambda q: tr(jax.random.key(ctx.seed), q, ccfg), seq.device(), repeat=1)
        cest = np.asarray(info.estimate, np.float64)
        truth = np.asarray(seq.truth)[:T]
        cerr = carmen.trajectory_errors(cest, truth)
        upd = 30
        starts = np.linspace(0, T - upd, 4).astype(np.int32)
        win = jit_once("carmen_box", jax.vmap(lambda k, st, q, c: jax.tree_util.tree_map(
            lambda x: x[-1], carmen.localize_window(k, st, q, c, num_particles=n_part, num_updates=upd, init="box")[1]),
            in_axes=(0, 0, None, None)))
        binf = win(jax.random.split(jax.random.key(ctx.seed + 1), len(starts)), jnp.asarray(starts), seq.device(), ccfg)
        be = carmen.trajectory_errors(np.asarray(binf.estimate), np.asarray(seq.truth)[starts + upd - 1])
        bconv = float(np.mean(carmen.converged(be.position, be.heading, np.asarray(binf.spread))))
        rep.text(f"Real laser data, CARMEN `intel` log ({log.num_scans} scans; map built from the scans at their "
                 f"corrected poses, 0.05 m, {t_prep:.1f} s; edge points = laser end points within the camera's field "
                 f"of view and floor range; the log's real wheel odometry, re-anchored increments; the map comes from "
                 f"the same scans here, no even-odd split: `experiments/localize_carmen.py` runs the held-out "
                 f"protocol): tracking over the first {T} "
                 f"scans with {n_part} particles, and {len(starts)} box starts (4 x 4 m, +-10 degrees, {upd} updates).")
        rep.table(["run", "ATE RMSE (m)", "max error (m)", "within 0.5 m", "converged fraction", "s (jit)", "scans/s"], [
            ["tracking", float(cerr.ate_rmse if hasattr(cerr, "ate_rmse") else np.sqrt(np.mean(cerr.position ** 2))),
             float(cerr.position.max()), float(np.mean(cerr.position < 0.5)), "", t_track, T / t_track],
            ["box starts", "", float(be.position.max()), "", bconv, "", ""]])
        a = ax[0, 1]
        _map_axes(a, seq.omap, f"intel: first {T} scans")
        a.plot(truth[:, 0], truth[:, 1], "g-", lw=3, alpha=0.6, label="corrected poses (truth)")
        a.plot(cest[:, 0], cest[:, 1], "r-", lw=1, label="particle filter")
        pad = 2.0
        a.set_xlim(truth[:, 0].min() - pad, truth[:, 0].max() + pad)
        a.set_ylim(truth[:, 1].min() - pad, truth[:, 1].max() + pad)
        a.legend(fontsize=7)
        ctx.summary["localize_intel_ate_m"] = float(np.sqrt(np.mean(cerr.position ** 2)))
        ctx.summary["localize_intel_box_converged"] = bconv
        ctx.summary["localize_intel_scans_per_s"] = T / t_track
    rep.figure("localization", fig, "Particle-filter trajectories over the maps (truth green, estimate red).")

