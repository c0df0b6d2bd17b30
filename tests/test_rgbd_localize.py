"""The whole RGB-D chain on a synthetic room: chessboard calibration -> band -> RANSAC -> ground edges -> particle
filter; the mount against the synthetic rig; vmap == loop."""

from __future__ import annotations

import _rgbd_synth as S
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from floorjax import synth
from floorjax.core.mount import ground_frame
from floorjax.core.odometry import noisy_odometry
from floorjax.localize import distance_field as dfm
from floorjax.localize import floorcal
from floorjax.localize import particle_filter as pf
from floorjax.localize import rgbd as rl

T = 20


def test_mount_matches_the_rig():
    """Ground-frame points mapped through the mount equal the rig's robot-frame points (x, y) for a camera with
    yaw and an x/y offset on the robot."""
    ex = synth.CameraExtrinsics(0.6, 20.0, 3.0, yaw_deg=12.0, x_m=0.2, y_m=-0.05)
    plane = synth.camera_extrinsics_to_floor_plane(ex.height_m, ex.pitch_deg, ex.roll_deg)
    fr = ground_frame(plane)
    pts = jnp.asarray(np.random.default_rng(0).normal(size=(30, 3)), jnp.float32)
    g = fr.cam_to_ground(pts)
    robot = synth.transform_points(synth.camera_to_robot(ex), pts)
    assert_close(rl.mount_from_extrinsics(ex).apply(g[:, :2]), robot[:, :2], atol=1e-5)
    assert_close(g[:, 2], robot[:, 2], atol=1e-5)  # heights above the floor agree too


@pytest.fixture(scope="module")
def sequence():
    """T frames along the room's path, camera vibrating (pitch 2 deg, roll 1 deg std), noisy odometry, and the
    floor calibrated from the chessboard frame at the start (robot still)."""
    sc = S.scene()
    poses = synth.path_poses(sc, T, step_m=0.12)
    jit = synth.jitter_extrinsics(jax.random.key(5), S.extrinsics(), synth.ExtrinsicsJitter(pitch_deg=2.0, roll_deg=1.0), T)
    pitch, roll = np.asarray(jit.pitch_deg), np.asarray(jit.roll_deg)
    frames = [S.frame(tuple(float(v) for v in np.asarray(poses.xyt[i])), float(pitch[i]), float(roll[i]), seed=i)
              for i in range(T)]
    odom = noisy_odometry(jax.random.key(6), poses, synth.ODOMETRY_ALPHAS)
    board = S.frame(S.start_pose())
    cal = floorcal.calibrate_floor(np.asarray(board.rgb), np.asarray(board.depth), S.intrinsics(),
                                   sc.chessboard.pattern_size, method="depth")
    assert cal.status == floorcal.STATUS_OK
    omap = S.omap()
    return dict(poses=np.asarray(poses.xyt), depths=jnp.stack([f.depth for f in frames]),
                floor=np.stack([np.asarray(f.floor_mask) for f in frames]), odoms=odom.increments.xyt,
                calib=cal.frame, field=dfm.DistanceField.from_map(omap, max_distance=1.0))


@pytest.fixture(scope="module")
def runner():
    intr = S.intrinsics()
    cfg = rl.FrontEndConfig()
    pcfg = pf.PFConfig()

    def go(key, state, depths, odoms, calib, field):
        return rl.run_sequence(key, state, depths, odoms, intr, calib, field, pcfg, cfg)

    return jax.jit(go)


@pytest.fixture(scope="module")
def tracked(sequence, runner):
    s = sequence
    st = pf.init_gaussian(jax.random.key(1), 2000, s["poses"][0], (0.1, 0.1, np.deg2rad(3.0)))
    return runner(jax.random.key(2), st, s["depths"], s["odoms"], s["calib"], s["field"])


def test_pipeline_tracks_and_converges(sequence, runner, tracked):
    s = sequence
    poses = s["poses"]
    # tracking: particles around the true start
    res = tracked
    fr = res.frames
    assert np.all(np.asarray(fr.status) == 0)
    floor = np.asarray(fr.floor)
    assert (floor & s["floor"]).sum() / s["floor"].sum() > 0.98  # floor recall under vibration
    n = np.asarray(fr.edges.valid)
    assert n.sum(1).min() >= 10
    d_true = np.asarray(jax.vmap(lambda p, xy: dfm.point_distances(s["field"], p, xy))(jnp.asarray(poses), fr.edges.xy))
    assert d_true[n].mean() < 0.05, d_true[n].mean()
    est = np.asarray(res.info.estimate)
    err = np.hypot(*(est[:, :2] - poses[:, :2]).T)
    assert np.sqrt(np.mean(err**2)) < 0.15 and err[-1] < 0.15, err
    # the paper's test with the robot moving: uniform in 4 x 4 m and +-10 degrees around the true start
    sb = pf.init_uniform(jax.random.key(3), 2000, poses[0], 2.0, np.deg2rad(10.0))
    rb = runner(jax.random.key(4), sb, s["depths"], s["odoms"], s["calib"], s["field"])
    eb = np.asarray(rb.info.estimate)
    assert np.hypot(*(eb[-1, :2] - poses[-1, :2])) < 0.3 and float(rb.info.spread[-1]) < 0.5


def test_sequence_edges_vmap_equals_loop(sequence, tracked):
    """run_sequence's vmapped front end equals frame_edges called frame by frame with the same keys."""
    s = sequence
    intr = S.intrinsics()
    cfg = rl.FrontEndConfig()
    k_front, _ = jax.random.split(jax.random.key(2))
    keys = jax.random.split(k_front, T)
    one = jax.jit(lambda k, d: rl.frame_edges(k, d, intr, s["calib"], cfg))
    batched = tracked.frames
    for i in (0, T - 1):
        r = one(keys[i], s["depths"][i])
        assert (np.asarray(r.edges.valid) == np.asarray(batched.edges.valid[i])).all()
        assert_close(r.edges.xy, batched.edges.xy[i], atol=1e-4)
        assert_close(r.plane.normal, batched.plane.normal[i], atol=1e-5)
    with pytest.raises(ValueError, match="depth"):
        rl.frame_edges(jax.random.key(0), jnp.zeros((5, 5)), intr, s["calib"], cfg)
