"""Real (re-anchored) CARMEN odometry, the even-odd split, the alpha fit and recovery (issue 12)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from floorjax.core import odometry
from floorjax.core.pose import Pose2
from floorjax.io import read_carmen
from floorjax.localize import carmen
from floorjax.localize import particle_filter as pf
from floorjax.localize import recovery as rec
from floorjax.localize.distance_field import DistanceField
from floorjax.localize.edges import EdgePoints


def _flaser(pose, ts=0.0, n=4):
    return f"FLASER {n} " + " ".join(["1.5"] * n) + " {0} {1} {2} {0} {1} {2} {3} h {3}\n".format(*pose, ts)


def _odom(pose, ts=0.0):
    return "ODOM {} {} {} 0 0 0 {} h {}\n".format(*pose, ts, ts)


def _rel(a, b):
    """Independent float64 transcription of a^-1 (+) b."""
    c, s = np.cos(a[2]), np.sin(a[2])
    d = np.subtract(b[:2], a[:2])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi])


def test_reanchored_increments_of_a_tiny_log(tmp_path):
    P = [(0.0, 0.0, 0.0), (1.0, 0.2, 0.3), (1.5, 1.0, 1.2), (1.0, 2.0, 2.0), (0.0, 2.5, 3.0)]
    # odometry after each reset (file order; timestamps all zero): drifting poses about the reset
    O = [(1.1, 0.1, 0.25), (1.4, 1.1, 1.1), None, (0.1, 2.4, 2.9), (0.0, 2.6, 3.1)]
    text = "ODOM 9 9 9 0 0 0 0 h 0\n"  # before any scan: ignored
    for k in range(5):
        text += _flaser(P[k]) + _odom(P[k])  # the reset
        if O[k] is not None:
            text += _odom(tuple(0.5 * (np.add(P[k], O[k]))))  # an intermediate reading: only the last counts
            text += _odom(O[k])
    f = tmp_path / "tiny.log"
    f.write_text(text)
    log = read_carmen(f)
    assert log.odom_count.tolist() == [3, 3, 1, 3, 3]
    lo = carmen.log_odometry(log)
    assert lo.known.tolist() == [True, True, True, False, True]  # segment 2 has only the reset: a gap
    assert np.array_equal(lo.increments[0], np.zeros(3))
    for k in (1, 2, 4):
        assert_close(lo.increments[k], _rel(P[k - 1], O[k - 1]), atol=1e-5)
    assert np.all(np.isnan(lo.increments[3]))
    # the subsequence of odd scans composes rows 2..3 (gap: unknown); all scans: identical rows
    sub = np.asarray(odometry.subsequence_increments(Pose2(jnp.asarray(lo.increments)), [1, 3]).xyt)
    assert np.array_equal(sub[0], np.zeros(3)) and np.all(np.isnan(sub[1]))
    sub = np.asarray(odometry.subsequence_increments(Pose2(jnp.asarray(lo.increments)), [0, 2]).xyt)
    u1, u2 = _rel(P[0], O[0]), _rel(P[1], O[1])
    c, s = np.cos(u1[2]), np.sin(u1[2])
    ref = [u1[0] + c * u2[0] - s * u2[1], u1[1] + s * u2[0] + c * u2[1], u1[2] + u2[2]]
    assert_close(sub[1], ref, atol=1e-5)
    # the even-odd split: map scans 0, 2, 4; localization on 1, 3 with the gap flagged
    seq = carmen.prepare(log, split="even-odd")
    assert seq.scan_index.tolist() == [1, 3] and np.asarray(seq.odom_known).tolist() == [True, False]
    assert_close(seq.truth, np.asarray(P)[[1, 3]], atol=1e-6)
    assert np.array_equal(seq.timestamps, [0.0, 1.0])  # constant timestamps -> file order


def test_log_without_odometry_is_refused(tmp_path):
    P = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (3.0, 0.0, 0.0)]
    (tmp_path / "resets.log").write_text("".join(_flaser(p) + _odom(p) for p in P))
    log = read_carmen(tmp_path / "resets.log")
    with pytest.raises(ValueError, match="odometry: 'log'.*100%.*no odometry"):
        carmen.prepare(log)
    seq = carmen.prepare(log, odom_key=jax.random.key(0))  # the simulation still runs
    assert seq.odometry == "simulated" and seq.split == "none"
    with pytest.raises(ValueError, match="split"):
        carmen.prepare(log, odom_key=jax.random.key(0), split="halves")


def test_real_log_odometry_drifts_like_dead_reckoning(shared_data):
    log = read_carmen(shared_data / "carmen" / "aces-corrected.log.gz")
    lo = carmen.log_odometry(log)
    assert lo.known.all()
    P = log.poses
    # taken at face value the last ODOM pose of each segment sits on the next corrected pose (the SLAM leak) ...
    face = np.hypot(*(log.odom_last[:-1, :2] - P[1:, :2]).T)
    assert np.median(face) < 0.1
    # ... chained correctly it drifts by metres (numpy float64 chain of the library's increments)
    pose = P[0].copy()
    err = []
    for k in range(1, len(P)):
        u = lo.increments[k].astype(np.float64)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        pose = np.array([pose[0] + c * u[0] - s * u[1], pose[1] + s * u[0] + c * u[1], pose[2] + u[2]])
        err.append(np.hypot(*(pose[:2] - P[k, :2])))
    assert max(err) > 5.0
    # each increment is close to the true motion: median translation error a few cm (measured 5.1 cm) against a
    # median true step of more than 0.5 m (so reading the reset, i.e. zero motion, or a wrong frame would fail)
    true = np.stack([_rel(P[k - 1], P[k]) for k in range(1, len(P))])
    assert np.median(np.hypot(*true[:, :2].T)) > 0.5
    assert np.median(np.hypot(*(lo.increments[1:, :2] - true[:, :2]).T)) < 0.1
    # orebro's ODOM lines are resets only
    with pytest.raises(ValueError, match="no odometry"):
        carmen.prepare(read_carmen(shared_data / "carmen" / "orebro-corrected.log.gz"))


def test_fit_odometry_alphas_recovers_the_model():
    rng = np.random.default_rng(0)
    n = 3000
    trans = rng.uniform(0.2, 1.5, n)
    rot1 = rng.uniform(-0.6, 0.6, n)
    rot2 = rng.uniform(-0.6, 0.6, n)
    meas = np.stack([trans * np.cos(rot1), trans * np.sin(rot1), rot1 + rot2], -1).astype(np.float32)
    alphas = np.array([0.1, 0.05, 0.04, 0.08])
    true = np.asarray(odometry.sample_motion(jax.random.key(1), jnp.asarray(meas), alphas))
    fit, kept = carmen.fit_odometry_alphas(meas, true)
    assert kept > 0.99
    assert_close(fit, alphas, rtol=0.15)


def _corridor_field():
    from floorjax.core.occupancy import OccupancyMap

    g = np.zeros((40, 200), np.int8)
    g[0, :] = g[-1, :] = 1
    g[:, 0] = g[:, -1] = 1
    return DistanceField.from_map(OccupancyMap(jnp.asarray(g), 0.05, np.zeros(3)))


@jax.jit
def _rec_step(key, state, odom, edges, field, cfg, rc, free_xy):
    return rec.step(key, state, odom, edges, field, cfg, rc, free_xy)


def test_injection_and_self_assessment():
    field = _corridor_field()  # 10 m x 2 m box, walls at y = 0.025 and 1.975
    cfg = pf.PFConfig()
    rc = rec.RecoveryConfig(max_inject=0.1)
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    pose = jnp.asarray([5.0, 1.0, 0.0])
    wall = jnp.stack([jnp.linspace(-0.5, 0.5, 16), jnp.full(16, 0.975)], -1)  # the left wall, seen from `pose`
    off = wall + jnp.asarray([0.0, -0.5])  # points in free space: nothing fits
    st = pf.init_gaussian(jax.random.key(0), 4000, pose, jnp.asarray([0.02, 0.02, 0.01]))
    valid = jnp.ones(16, bool)
    # steady fit 0.9 on the averages; an observation that fits nowhere halves w_fast: inject min(0.1, 1 - 0.5)
    s0 = rec.MCLState(st, jnp.float32(0.9), jnp.float32(0.9), jnp.float32(0.9))
    s1, info = _rec_step(jax.random.key(1), s0, jnp.zeros(3), EdgePoints(off, valid), field, cfg, rc, free)
    assert float(info.fit) == 0.0 and bool(info.seen)
    assert abs(float(info.injected) - 0.1) < 4 * np.sqrt(0.1 * 0.9 / 4000)
    assert float(s1.w_fast) == pytest.approx(0.45) and float(s1.w_slow) == pytest.approx(0.9 - 0.05 * 0.9)
    assert_close(jax.scipy.special.logsumexp(s1.pf.log_w), 0.0, atol=1e-5)
    # a good fit: no injection, and after a few steps the filter says it is localized (fit_ema 1 - 0.7^5 = 0.83)
    s = rec.init(st)
    for k in range(5):
        s, info = _rec_step(jax.random.key(10 + k), s, jnp.zeros(3), EdgePoints(wall, valid), field, cfg, rc, free)
    assert float(info.fit) == 1.0 and float(info.injected) == 0.0 and bool(info.localized)
    # seeing nothing: the recent fit decays and the filter stops claiming it is localized
    claims = []
    for k in range(6):
        s, info = _rec_step(jax.random.key(20 + k), s, jnp.zeros(3), EdgePoints(wall, jnp.zeros(16, bool)), field, cfg,
                            rc, free)
        claims.append(bool(info.localized))
        assert not bool(info.seen) and float(info.injected) == 0.0
    assert not claims[-1]
