"""CARMEN protocol helpers on the real logs (orebro, the smallest; csail for 0.5-degree beams)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from floorjax.core import odometry
from floorjax.core.pose import Pose2
from floorjax.localize import carmen
from floorjax.localize import particle_filter as pf
from floorjax.localize.distance_field import lookup


@pytest.fixture(scope="module")
def orebro(shared_data):
    from floorjax.io import read_carmen

    log = read_carmen(shared_data / "carmen" / "orebro-corrected.log.gz")
    return log, carmen.prepare(log, odom_key=jax.random.key(3))


def test_map_from_scans(orebro):
    log, seq = orebro
    omap, field = seq.omap, seq.field
    assert float(omap.resolution) == pytest.approx(0.05)
    g = np.asarray(omap.grid)
    # every real return within 20 m lands on an occupied cell (numpy re-derivation of the end points)
    ep = log.endpoints()
    hit = log.hits & (log.ranges <= 20.0)
    c = np.floor((ep[hit] - np.asarray(omap.origin[:2])) / 0.05).astype(int)
    # (the map origin is stored in float32, so a point on a cell border may fall in the neighbour here)
    assert np.mean(g[c[:, 1], c[:, 0]] == 1) > 0.999
    # the robot stands on free cells, and the beams' end points are at distance ~0 in the field
    pc = np.floor((log.poses[:, :2] - np.asarray(omap.origin[:2])) / 0.05).astype(int)
    assert np.mean(g[pc[:, 1], pc[:, 0]] == 0) > 0.95
    d = np.asarray(lookup(field, jnp.asarray(ep[hit][::50], jnp.float32)))
    assert np.percentile(d, 99) < 0.04


def test_edge_observations_follow_the_window(orebro, shared_data):
    log, seq = orebro
    xy, valid = np.asarray(seq.edges.xy), np.asarray(seq.edges.valid)
    assert xy.shape == (log.num_scans, 64, 2)
    r = np.hypot(xy[..., 0], xy[..., 1])[valid]
    a = np.arctan2(xy[..., 1], xy[..., 0])[valid]
    assert r.min() >= 0.6 - 1e-5 and r.max() <= 3.5 + 1e-5 and np.abs(a).max() <= np.deg2rad(28.5) + 1e-5
    assert np.all(xy[~valid] == 0)
    # per-scan count = numpy count of beams in the window (1-degree beams: at most 57 < 64)
    ok = (log.ranges < log.max_range) & (log.ranges >= 0.6) & (log.ranges <= 3.5) & (np.abs(log.angles) <= np.deg2rad(28.5) + 1e-9)
    assert np.array_equal(valid.sum(1), ok.sum(1))
    # world positions of the edge points match the laser end points
    t = int(np.argmax(valid.sum(1)))
    world = np.asarray(Pose2(jnp.asarray(log.poses[t], jnp.float32)).apply_many(jnp.asarray(xy[t][valid[t]])))
    assert_close(np.sort(world, axis=0), np.sort(log.endpoints()[t][ok[t]], axis=0), atol=2e-3)
    # 0.5-degree beams (csail): more than 64 candidates are subsampled to the capacity
    from floorjax.io import read_carmen

    cs = read_carmen(shared_data / "carmen" / "csail-corrected.log.gz")
    e = carmen.scan_edges(cs)
    assert int(np.asarray(e.num_valid).max()) == 64


def test_odometry_composes_back_to_the_trajectory(orebro):
    log, seq = orebro
    poses = Pose2(jnp.asarray(log.poses, jnp.float32))
    u = np.asarray(odometry.increments(poses).xyt)
    # the increments are the float64 numpy relative motion p[t-1]^-1 p[t] (independent transcription)
    p = np.asarray(log.poses, np.float64)
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    d = p[1:, :2] - p[:-1, :2]
    ref = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                    (p[1:, 2] - p[:-1, 2] + np.pi) % (2 * np.pi) - np.pi], -1)
    assert np.array_equal(u[0], np.zeros(3))
    assert_close(u[1:], ref, atol=2e-4)  # float32 absolute poses of a ~50 m map
    # chain with the library's SE(2) compose (float32) from the first pose
    pose = Pose2(jnp.asarray(log.poses[0], jnp.float32))
    for k in range(1, 40):
        pose = pose.compose(Pose2(u[k]))
    assert_close(pose.xyt[:2], log.poses[39, :2], atol=1e-3)
    # zero alphas reproduce the true motion; the noise comes from the caller's key
    noisy = jax.jit(odometry.noisy_odometry)
    assert_close(noisy(jax.random.key(0), poses, jnp.zeros(4)).increments.xyt, u, atol=1e-5)
    alphas = jnp.asarray(carmen.ODOM_ALPHAS)
    a = np.asarray(noisy(jax.random.key(5), poses, alphas).increments.xyt)
    assert np.array_equal(a, np.asarray(noisy(jax.random.key(5), poses, alphas).increments.xyt))
    assert not np.array_equal(a, np.asarray(noisy(jax.random.key(6), poses, alphas).increments.xyt))
    # prepare() uses the same model: its odometry is that of its key
    ref3 = noisy(jax.random.key(3), poses, alphas).increments.xyt
    assert_close(seq.odom, ref3, atol=1e-6)
    # translation residuals over the model's std(trans) = a3 trans + a4 (|rot1| + |rot2|) are standard normal
    std = np.asarray(odometry.motion_std(jnp.asarray(u[1:]), alphas))[:, 1]
    trans = np.hypot(u[1:, 0], u[1:, 1])
    ok = std > 1e-3
    z = (np.hypot(a[1:, 0], a[1:, 1]) - trans)[ok] / std[ok]
    n = int(ok.sum())
    assert n > 200
    assert abs(z.mean()) < 4.0 / np.sqrt(n) and abs(z.std() - 1.0) < 4.0 / np.sqrt(2 * n)


def test_errors_and_convergence_criterion():
    e = carmen.trajectory_errors(np.array([[0.0, 0.0, 3.1], [1.0, 1.0, 0.0]]), np.array([[0.3, 0.4, -3.1], [1.0, 1.0, 0.1]]))
    assert_close(e.position, [0.5, 0.0])
    assert_close(e.heading, [2 * np.pi - 6.2, 0.1], atol=1e-9)
    assert e.ate_rmse == pytest.approx(np.sqrt(0.125))
    assert carmen.converged(0.29, np.deg2rad(4.9), 0.49) and not carmen.converged(0.29, np.deg2rad(4.9), 0.51)
    assert not carmen.converged(0.31, 0.0, 0.1) and not carmen.converged(0.1, np.deg2rad(5.1), 0.1)
    with pytest.raises(ValueError, match="estimate/truth"):
        carmen.trajectory_errors(np.zeros((3, 3)), np.zeros((4, 3)))


def test_short_tracking_run_on_real_log(orebro):
    """A small real-data run: 1000 particles, 60 scans of orebro, tracked: median error < 0.15 m and at least 85 %
    of the scans within 0.5 m. Not "within 0.5 m throughout": scans 27-32 jump 2-3 m each, where the 0.05 alphas
    give 0.1-0.15 rad of heading noise per step, and in most odometry draws (measured over 10 keys, and 3 of 6 seeds
    of the earlier numpy RNG) the estimate leaves the truth by 0.5-3 m for one to five scans and comes back."""
    _, seq = orebro
    fn = jax.jit(lambda k, s, c: carmen.localize_window(k, 20, s, c, num_particles=1000, num_updates=60, init="track")[1])
    info = fn(jax.random.key(0), seq.device(), pf.PFConfig())
    err = carmen.trajectory_errors(np.asarray(info.estimate), np.asarray(seq.truth[20:80]))
    assert np.median(err.position) < 0.15, err.position
    assert np.mean(err.position < 0.5) >= 0.85, err.position
    with pytest.raises(ValueError, match="init"):
        carmen.localize_window(jax.random.key(0), 0, seq, pf.PFConfig(), num_particles=10, num_updates=2, init="x")


def test_localize_cli_json_and_trajectory(shared_data, tmp_path, capsys):
    import json

    from floorjax.cli import main
    from floorjax.io import read_tum_trajectory

    log = str(shared_data / "carmen" / "orebro-corrected.log.gz")
    traj = tmp_path / "est.txt"
    # orebro has no wheel odometry: the default --odometry log is refused, the simulation runs
    assert main(["localize", log, "--updates", "3"]) == 2
    assert "no odometry" in capsys.readouterr().err
    rc = main(["localize", log, "--particles", "300", "--init", "box", "--start", "10", "--updates", "6", "--seed", "4",
               "--odometry", "simulated", "--motion-model", "frame", "--trajectory", str(traj), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"ate_rmse_m", "max_error_m", "final_error_m", "final_heading_error_deg", "final_spread_m",
                        "converged", "updates", "particles", "odometry", "split", "within_0_5m", "lost",
                        "localized_fraction", "false_confidence", "odometry_gaps", "recovery", "odom_skipped",
                        "scans_dropped", "reverse_frac", "reversed_steps", "anchor_frac", "anchor_steps", "motion_noise",
                        "adapt_noise", "noise_factor_final"}
    assert out["adapt_noise"] is True and len(out["noise_factor_final"]) == 2
    assert all(0.1 - 1e-6 <= f <= 3.0 + 1e-6 for f in out["noise_factor_final"])
    assert out["odometry"] == "simulated" and out["split"] == "even-odd" and out["recovery"] is True
    assert out["motion_noise"] == "book"  # the simulation's own model, whatever --motion-model says
    assert out["reverse_frac"] == pytest.approx(0.05) and 0 <= out["reversed_steps"] <= 6
    assert out["anchor_frac"] == pytest.approx(0.5) and 0 <= out["anchor_steps"] <= 6
    assert 0 <= out["false_confidence"] <= out["localized_fraction"] <= 1 and isinstance(out["lost"], bool)
    assert out["updates"] == 6 and out["particles"] == 300 and isinstance(out["converged"], bool)
    assert out["max_error_m"] >= out["ate_rmse_m"] >= 0
    assert len(read_tum_trajectory(traj)) == 6
    # the figures, recomputed from the written trajectory and the raw log (even-odd split: step k is scan 2k + 1)
    from floorjax.io import read_carmen

    truth = read_carmen(log).poses[2 * np.arange(10, 16) + 1]
    est = np.asarray(read_tum_trajectory(traj).xyt(), np.float64)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    assert abs(np.sqrt(np.mean(err**2)) - out["ate_rmse_m"]) < 1e-4, (err, out)
    assert abs(err[-1] - out["final_error_m"]) < 1e-4 and abs(err.max() - out["max_error_m"]) < 1e-4
    assert out["within_0_5m"] == float(np.mean(err < 0.5)) and out["lost"] == bool(err[-1] > 1.0)
    # the same run through the library on the same inputs (issue 16): the CLI's seeds, protocol and config
    from floorjax.localize import recovery

    k_filter, k_odom = jax.random.split(jax.random.key(4))
    seq = carmen.prepare(read_carmen(log), odom_key=k_odom, odometry="simulated", split="even-odd")
    _, info = carmen.localize_window(k_filter, 10, seq.device(), carmen.filter_config("robust", "simulated"),
                                     num_particles=300, num_updates=6, init="box",
                                     recovery=recovery.RecoveryConfig())
    lib_est = np.asarray(info.pf.estimate, np.float64)
    assert_close(est, lib_est, atol=1e-5)  # (the TUM file's precision)
    lib_err = carmen.trajectory_errors(lib_est, truth)
    assert out["final_spread_m"] == pytest.approx(float(info.pf.spread[-1]), abs=1e-6)
    assert out["final_heading_error_deg"] == pytest.approx(float(np.rad2deg(lib_err.heading[-1])), abs=1e-3)
    assert out["converged"] == bool(carmen.converged(lib_err.position[-1], lib_err.heading[-1], info.pf.spread[-1]))
    assert out["anchor_steps"] == int(np.sum(np.asarray(info.anchor_injected) > 0))
    loc = np.asarray(info.localized)
    assert out["localized_fraction"] == pytest.approx(float(loc.mean()))
    assert out["false_confidence"] == pytest.approx(float(np.mean(loc & (lib_err.position > 1.0))))
    # bad input: one clear line and exit status 2
    assert main(["localize", log, "--odometry", "simulated", "--start", "100000"]) == 2
    assert main(["localize", log, "--odometry", "simulated", "--updates", "0"]) == 2
    bad = tmp_path / "bad.log"
    bad.write_text("not a carmen log\n")
    assert main(["localize", str(bad)]) == 2
    assert "bad.log" in capsys.readouterr().err


def test_filter_config_per_odometry():
    from floorjax.localize import particle_filter as pf

    assert carmen.filter_config("robust", "log").motion_noise == carmen.MOTION_NOISE[carmen.LOG_MOTION_MODEL]
    real = carmen.filter_config("robust", "log", "thrun")
    np.testing.assert_allclose(np.asarray(real.alphas), np.multiply(carmen.LOG_ODOM_ALPHAS, carmen.LOG_ODOM_ALPHA_SCALE),
                               rtol=1e-6)
    assert real.motion_noise == "amcl" and real.weight == "robust"
    sim = carmen.filter_config("inverse", "simulated")
    assert sim.weight == "inverse" and sim.motion_noise == pf.PFConfig.for_weight("inverse").motion_noise
    np.testing.assert_allclose(np.asarray(sim.alphas), np.asarray(pf.PFConfig.for_weight("inverse").alphas))
    with pytest.raises(ValueError, match="odometry"):
        carmen.filter_config("robust", "wheels")


def test_filter_alphas_and_assess():
    from floorjax.localize import recovery

    a = carmen.filter_alphas([0.4, 0.2, 0.1, 0.3])
    np.testing.assert_allclose(a, np.array([0.4, 0.2, 0.1, 0.3]) * np.array(carmen.LOG_ODOM_ALPHA_SCALE))
    with pytest.raises(ValueError, match="fitted"):
        carmen.filter_alphas([0.1, 0.2])
    # the verdict: all three conditions, strict on spread, inclusive on the ESS fraction and the fit
    spread = np.array([0.1, 0.5, 0.1, 0.1, 0.5])
    ess = np.array([0.5, 0.5, 0.001, 0.5, 0.01])
    fit = np.array([0.9, 0.9, 0.9, 0.7, 0.8])
    assert recovery.assess(spread, ess, fit, 0.5, 0.01, 0.8).tolist() == [True, False, False, False, False]
    assert recovery.assess(spread, ess, fit, 0.6, 0.01, 0.8).tolist() == [True, True, False, False, True]
