"""The reversal hypothesis of :mod:`floorjax.localize.recovery` (issue 12): a share of the particles moves by the
reversed translation, checked against an independent numpy composition and against the plain filter step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core.occupancy import OccupancyMap
from floorjax.localize import particle_filter as pf
from floorjax.localize import recovery as rec
from floorjax.localize.distance_field import DistanceField
from floorjax.localize.edges import EdgePoints


def _box_field():
    g = np.zeros((40, 200), np.int8)  # 10 m x 2 m, walls on the border (end walls at x = 0.025 and 9.975)
    g[0, :] = g[-1, :] = 1
    g[:, 0] = g[:, -1] = 1
    return DistanceField.from_map(OccupancyMap(jnp.asarray(g), 0.05, np.zeros(3)))


_filter_step = jax.jit(rec.filter_step)
_pf_step = jax.jit(pf.step)
_rec_step = jax.jit(rec.step)
_constraint = jax.jit(rec.constraint_at)


def _compose_np(x, u):
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    th = (x[:, 2] + u[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.stack([x[:, 0] + c * u[:, 0] - s * u[:, 1], x[:, 1] + s * u[:, 0] + c * u[:, 1], th], -1)


def test_filter_step_is_pf_step_without_reversal_and_reverses_exactly():
    field = _box_field()
    st = pf.init_gaussian(jax.random.key(0), 64, jnp.asarray([5.0, 1.0, 0.3]), jnp.asarray([0.2, 0.2, 0.5]))
    edges = EdgePoints(jnp.stack([jnp.full(8, 0.9), jnp.linspace(-0.3, 0.3, 8)], -1), jnp.ones(8, bool))
    u = jnp.asarray([0.2, 0.03, 0.1])
    cfg = pf.PFConfig()
    a, ia = _pf_step(jax.random.key(1), st, u, edges, field, cfg)
    b, ib, kept = _filter_step(jax.random.key(1), st, u, edges, field, cfg, jnp.zeros(64, bool))
    assert not bool(kept)
    for x, y in zip(jax.tree.leaves((a, ia)), jax.tree.leaves((b, ib))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # noiseless motion, every other particle reversed: x (+) (-dx, -dy, dtheta) (numpy reference), weights as usual
    quiet = pf.PFConfig(alphas=(0.0, 0.0, 0.0, 0.0), predict_noise=(0.0, 0.0, 0.0), ess_frac=0.0)
    rev = jnp.arange(64) % 2 == 0
    c, _, kept = _filter_step(jax.random.key(2), st, u, edges, field, quiet, rev)  # min_bf 0: always kept
    assert bool(kept)
    x0, un = np.asarray(st.poses, np.float64), np.asarray(u, np.float64)
    want = np.where(np.asarray(rev)[:, None], _compose_np(x0, np.tile(un * [-1, -1, 1], (64, 1))),
                    _compose_np(x0, np.tile(un, (64, 1))))
    got = np.asarray(c.poses, np.float64)
    np.testing.assert_allclose(got[:, :2], want[:, :2], atol=2e-5)
    np.testing.assert_allclose(np.abs((got[:, 2] - want[:, 2] + np.pi) % (2 * np.pi) - np.pi), 0.0, atol=2e-5)


def test_reversed_branch_is_dropped_without_evidence():
    # a side wall only (a corridor): forward and reversed motion fit alike, the Bayes factor is ~1 < 10
    field = _box_field()
    st = pf.init_gaussian(jax.random.key(4), 400, jnp.asarray([5.0, 1.0, 0.0]), jnp.asarray([0.02, 0.02, 0.01]))
    side = EdgePoints(jnp.stack([jnp.linspace(-0.5, 0.5, 16), jnp.full(16, 0.955)], -1), jnp.ones(16, bool))
    rev = jnp.arange(400) % 10 == 0
    s, info, kept = _filter_step(jax.random.key(5), st, jnp.asarray([0.2, 0.0, 0.0]), side, field,
                                 pf.PFConfig(ess_frac=0.0), rev, 10.0)
    assert not bool(kept)
    w = np.exp(np.asarray(s.log_w))
    assert w[np.asarray(rev)].max() == 0.0 and abs(w.sum() - 1.0) < 1e-5
    # the estimate moved forward (the plain filter's answer), not half-way
    assert abs(float(info.estimate[0]) - 5.2) < 0.05


@pytest.mark.parametrize("frac, tracked", [(0.0, False), (0.1, True)])
def test_backing_up_logged_as_forward_is_tracked_with_the_reversal_hypothesis(frac, tracked):
    # the robot backs away from the end wall (x = 9.975) 0.15 m per step while the odometry says forward
    field = _box_field()
    cfg = pf.PFConfig(alphas=(0.05, 0.05, 0.05, 0.05))
    rc = rec.RecoveryConfig(reverse_frac=frac, max_inject=0.0)
    truth = np.array([8.6, 1.0, 0.0])
    st = rec.init(pf.init_gaussian(jax.random.key(3), 2000, jnp.asarray(truth), jnp.asarray([0.02, 0.02, 0.01])))
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    ys = np.linspace(-0.4, 0.4, 16)
    for k in range(6):
        truth = truth - [0.15, 0.0, 0.0]
        wall = np.stack([9.975 - truth[0] + 0 * ys, ys], -1)  # the end wall ahead, robot frame
        st, info = _rec_step(jax.random.key(10 + k), st, jnp.asarray([0.15, 0.0, 0.0]),
                             EdgePoints(jnp.asarray(wall, jnp.float32), jnp.ones(16, bool)), field, cfg, rc, free)
    err = float(np.hypot(*(np.asarray(info.pf.estimate)[:2] - truth[:2])))
    assert (err < 0.1) == tracked, err


def test_constraint_is_zero_on_one_wall_and_counts_points_at_a_corner():
    # analytic reference: unit wall normals, so sum g g^T = diag(#points on the end wall, #points on the side wall)
    field = _box_field()
    valid = jnp.ones(16, bool)
    side = jnp.stack([jnp.linspace(-0.5, 0.5, 16), jnp.full(16, 0.955)], -1)  # 0.02 m before the wall y = 1.975
    straight = float(_constraint(field, jnp.asarray([5.0, 1.0, 0.0]), EdgePoints(side, valid), 0.1))
    corner_pts = jnp.concatenate([jnp.stack([jnp.full(8, 0.955), jnp.linspace(-0.3, 0.3, 8)], -1),  # end wall
                                  jnp.stack([jnp.linspace(-0.5, 0.5, 8), jnp.full(8, 0.455)], -1)])  # side wall
    corner = float(_constraint(field, jnp.asarray([9.0, 1.5, 0.0]), EdgePoints(corner_pts, valid), 0.1))
    assert straight < 0.3 and abs(corner - 8.0) < 1.5, (straight, corner)
    # points off every wall (outside inlier_m) constrain nothing
    far = float(_constraint(field, jnp.asarray([5.0, 1.0, 0.0]), EdgePoints(side - jnp.asarray([0.0, 0.5]), valid),
                            0.1))
    assert far == 0.0


def test_odometry_scale_moves_each_particle_by_its_scale_and_follows_resampling():
    # noiseless motion: particle j moves by scale_j * u (numpy reference); scale 1 everywhere is the plain step
    field = _box_field()
    p = 64
    x0 = np.stack([2.0 + 0.05 * np.arange(p), np.full(p, 1.0), np.zeros(p)], -1).astype(np.float32)
    st = pf.PFState(jnp.asarray(x0), jnp.full(p, -np.log(p), jnp.float32))
    edges = EdgePoints(jnp.stack([jnp.full(8, 0.9), jnp.linspace(-0.3, 0.3, 8)], -1), jnp.ones(8, bool))
    u = jnp.asarray([0.2, 0.03, 0.1])
    cfg = pf.PFConfig()
    a, ia = _pf_step(jax.random.key(1), st, u, edges, field, cfg)
    b, ib, _, sb = _filter_step(jax.random.key(1), st, u, edges, field, cfg, jnp.zeros(p, bool), 0.0,
                                jnp.ones(p, jnp.float32))
    for x, y in zip(jax.tree.leaves((a, ia)), jax.tree.leaves((b, ib))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(sb), 1.0)
    quiet = pf.PFConfig(alphas=(0.0, 0.0, 0.0, 0.0), predict_noise=(0.0, 0.0, 0.0), ess_frac=0.0)
    scale = 0.8 + 0.4 * np.arange(p, dtype=np.float32) / p  # encodes each particle's identity
    c, _, _, sc = _filter_step(jax.random.key(2), st, u, edges, field, quiet, jnp.zeros(p, bool), 0.0,
                               jnp.asarray(scale))
    un = np.asarray(u, np.float64)
    want = _compose_np(x0.astype(np.float64), np.tile(un * [1, 1, 0], (p, 1)) * scale[:, None] + [0, 0, un[2]])
    np.testing.assert_allclose(np.asarray(c.poses)[:, :2], want[:, :2], atol=2e-5)
    np.testing.assert_array_equal(np.asarray(sc), scale)  # no resampling: unchanged
    # uneven weights, resampling (ess_frac 1): each surviving particle keeps its own scale
    always = pf.PFConfig(alphas=(0.0, 0.0, 0.0, 0.0), predict_noise=(0.0, 0.0, 0.0), ess_frac=1.0)
    uneven = st._replace(log_w=jax.nn.log_softmax(-jnp.arange(p, dtype=jnp.float32) / 8.0))
    d, _, _, sd = _filter_step(jax.random.key(3), uneven, u, edges, field, always, jnp.zeros(p, bool), 0.0,
                               jnp.asarray(scale))
    j = np.rint((np.asarray(sd) - 0.8) * p / 0.4).astype(int)  # the ancestor of each resampled particle
    assert len(np.unique(j)) < p  # resampling did change the set
    np.testing.assert_allclose(np.asarray(d.poses)[:, :2], want[j, :2], atol=2e-5)


def key_pred(key):
    """The predict key of ``filter_step`` (its first split)."""
    return jax.random.split(key)[0]


def test_wide_particles_are_predicted_with_the_wider_model():
    # every particle wide: the prediction is pf.predict with wide_mult x alphas under fold_in(key, 8); a mixed draw
    # spreads the wide particles' translation wide_mult times as much (predict noise off)
    field = _box_field()
    p = 4000
    st = pf.init_gaussian(jax.random.key(0), p, jnp.asarray([5.0, 1.0, 0.0]), jnp.zeros(3))
    edges = EdgePoints(jnp.zeros((8, 2)), jnp.zeros(8, bool))  # nothing seen: the update is skipped
    u = jnp.asarray([1.0, 0.0, 0.0])
    cfg = pf.PFConfig(alphas=(0.05, 0.05, 0.05, 0.05), predict_noise=(0.0, 0.0, 0.0), ess_frac=0.0)
    key = jax.random.key(4)
    s, _, _ = _filter_step(key, st, u, edges, field, cfg, jnp.zeros(p, bool), 0.0, None, jnp.ones(p, bool), 3.0)
    ref, _ = pf.predict(jax.random.fold_in(key, 8), st.poses, u,
                        pf.PFConfig(alphas=(0.15, 0.15, 0.15, 0.15), predict_noise=(0.0, 0.0, 0.0)))
    np.testing.assert_allclose(np.asarray(s.poses), np.asarray(ref), atol=1e-6)  # jitted vs eager: rounding
    half = jnp.arange(p) % 2 == 0
    m, _, _ = _filter_step(key, st, u, edges, field, cfg, jnp.zeros(p, bool), 0.0, None, half, 3.0)
    dx = np.asarray(m.poses)[:, 0] - 5.0
    ratio = dx[np.asarray(half)].std() / dx[~np.asarray(half)].std()
    assert abs(ratio - 3.0) < 0.25, ratio
    # none wide: the plain prediction (the wide one is skipped)
    b, _, _ = _filter_step(key, st, u, edges, field, cfg, jnp.zeros(p, bool), 0.0, None, jnp.zeros(p, bool), 3.0)
    np.testing.assert_allclose(np.asarray(b.poses), np.asarray(pf.predict(key_pred(key), st.poses, u, cfg)[0]),
                               atol=1e-6)


def test_recovery_step_with_odometry_scales():
    # off by default (init without a key: no scales); switched on, the particles' scales spread with the prior (3 %)
    # and their weighted mean is reported (filter_step's unit-scale equivalence is checked above)
    field = _box_field()
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    st = pf.init_gaussian(jax.random.key(3), 500, jnp.asarray([5.0, 1.0, 0.0]), jnp.asarray([0.05, 0.05, 0.02]))
    assert not rec.RecoveryConfig().odom_scale and not rec.RecoveryConfig().wide_motion
    assert rec.init(st).scale is None and np.all(np.asarray(rec.init(st, jax.random.key(9), 0.0).scale) == 1.0)
    c = rec.init(st, jax.random.key(9), 0.03)
    assert abs(float(np.std(np.asarray(c.scale))) - 0.03) < 0.006
    wall = EdgePoints(jnp.stack([jnp.linspace(-0.5, 0.5, 16), jnp.full(16, 0.955)], -1), jnp.ones(16, bool))
    c2, ic = _rec_step(jax.random.key(30), c, jnp.asarray([0.2, 0.0, 0.0]), wall, field, pf.PFConfig(),
                       rec.RecoveryConfig(odom_scale=True), free)
    w = np.exp(np.asarray(c2.pf.log_w, np.float64))
    assert float(ic.odom_scale) == pytest.approx(float(np.sum(w * np.asarray(c2.scale))), abs=2e-3)
    assert 0.9 < float(ic.odom_scale) < 1.1 and c2.scale.shape == (500,)


_anchor_update = jax.jit(rec._anchor_update)


def test_anchor_follows_confirmed_estimates_and_dead_reckons_between():
    # numpy reference: the anchor is the last estimate confirmed by a second localized step, composed with the
    # odometry since (a gap: no move, anchor_gap_m metres); unset (NaN) before the first confirmation
    rc = rec.RecoveryConfig()
    st = pf.PFState(jnp.zeros((4, 3)), jnp.full(4, -np.log(4.0), jnp.float32))
    s = rec.init(st)
    rng = np.random.default_rng(0)
    loc = [False, True, True, False, False, True, False, True, True, True]
    odoms = rng.normal(0.0, [0.8, 0.2, 0.3], (len(loc), 3)).astype(np.float32)
    odoms[6] = np.nan  # a gap
    ests = rng.normal(0.0, [3.0, 3.0, 1.0], (len(loc), 3)).astype(np.float32)
    anchor, dist, prev = np.full(3, np.nan), 0.0, np.full(3, np.nan)
    for t, ok in enumerate(loc):
        u = odoms[t] if np.all(np.isfinite(odoms[t])) else np.zeros(3)
        m = np.hypot(u[0], u[1]) if np.all(np.isfinite(odoms[t])) else float(rc.anchor_gap_m)
        if ok and np.all(np.isfinite(prev)):
            anchor, dist = _compose_np(prev[None], u[None])[0], m
        else:
            anchor, dist = _compose_np(anchor[None], u[None])[0], dist + m
        prev = ests[t] if ok else np.full(3, np.nan)
        a, d, pe = _anchor_update(s, jnp.asarray(odoms[t]), jnp.asarray(ests[t]), jnp.asarray(ok), rc)
        s = s._replace(anchor=a, anchor_dist=d, prev_est=pe)
        if t < 2:
            assert not np.any(np.isfinite(np.asarray(a))), t
        else:
            np.testing.assert_allclose(np.asarray(a)[:2], anchor[:2], atol=1e-4, err_msg=str(t))
            assert abs((float(a[2]) - anchor[2] + np.pi) % (2 * np.pi) - np.pi) < 1e-5, t
            assert float(d) == pytest.approx(dist, abs=1e-4), t
        np.testing.assert_array_equal(np.isfinite(np.asarray(pe)), ok)


#: robot-frame points of the corner seen from (8.6, 1.0, 0) in the box field: end wall x = 9.975, side wall y = 1.975
_CORNER = np.concatenate([np.stack([np.full(8, 1.375), np.linspace(-0.4, 0.4, 8)], -1),
                          np.stack([np.linspace(0.6, 1.2, 8), np.full(8, 0.975)], -1)])


def _lost_at_wrong_pose(p=2000):
    """Particles 5.6 m from the truth (8.6, 1.0, 0) facing a side wall, fit averages set so injection fires."""
    st = pf.init_gaussian(jax.random.key(3), p, jnp.asarray([3.0, 1.0, np.pi / 2]), jnp.asarray([0.02, 0.02, 0.01]))
    return rec.MCLState(st, jnp.float32(0.9), jnp.float32(0.9), jnp.float32(0.9))


def test_anchor_injection_recovers_a_filter_that_went_wrong():
    # the corner ahead of the truth (end wall 1.375 m ahead, side wall 0.975 m left; one straight wall alone fits
    # anywhere along any wall); the cloud sits at a wrong pose that local injection (0.5 m, 0.3 rad around the
    # estimate) cannot reach; with the anchor at the truth (dead-reckoned, 1 m travelled) the filter comes back,
    # without it (anchor_frac 0) or with the anchor unset it stays lost
    field = _box_field()
    cfg = pf.PFConfig(alphas=(0.02, 0.02, 0.02, 0.02))
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    wall = EdgePoints(jnp.asarray(_CORNER, jnp.float32), jnp.ones(16, bool))
    truth = np.array([8.6, 1.0, 0.0])
    res = {}
    for name, frac, anchored in (("anchor", 0.5, True), ("off", 0.0, True), ("unset", 0.5, False)):
        st = _lost_at_wrong_pose()
        if anchored:
            st = st._replace(anchor=jnp.asarray(truth, jnp.float32), anchor_dist=jnp.float32(1.0))
        rc = rec.RecoveryConfig(anchor_frac=frac)
        injected = []
        for k in range(8):
            st, info = _rec_step(jax.random.key(20 + k), st, jnp.zeros(3), wall, field, cfg, rc, free)
            injected.append(float(info.anchor_injected))
        res[name] = (float(np.hypot(*(np.asarray(info.pf.estimate)[:2] - truth[:2]))), max(injected))
    assert res["anchor"][0] < 0.2 and res["anchor"][1] > 0.0, res
    assert res["off"][0] > 2.0 and res["off"][1] == 0.0, res
    assert res["unset"][0] > 2.0 and res["unset"][1] == 0.0, res


def test_anchor_off_or_unset_is_the_plain_step():
    # anchor_frac 0, or no anchor yet: the same values as the step without the anchor (same keys, same draws)
    field = _box_field()
    cfg = pf.PFConfig()
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    wall = EdgePoints(jnp.asarray(_CORNER, jnp.float32), jnp.ones(16, bool))
    st = _lost_at_wrong_pose()
    off = rec.RecoveryConfig(anchor_frac=0.0)
    a, ia = _rec_step(jax.random.key(5), st, jnp.zeros(3), wall, field, cfg, off, free)
    b, ib = _rec_step(jax.random.key(5), st, jnp.zeros(3), wall, field, cfg, rec.RecoveryConfig(anchor_frac=1.0), free)
    assert float(ia.injected) > 0.0
    for x, y in zip(jax.tree.leaves((a.pf, ia)), jax.tree.leaves((b.pf, ib))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c, ic = _rec_step(jax.random.key(5), st._replace(anchor=jnp.asarray([8.6, 1.0, 0.0], jnp.float32)), jnp.zeros(3),
                      wall, field, cfg, off, free)
    np.testing.assert_array_equal(np.asarray(c.pf.poses), np.asarray(a.pf.poses))
    assert float(ic.anchor_dist) == 0.0 and np.isnan(float(ia.anchor_dist))


_noise_update = jax.jit(rec._noise_update)


def _noise_ref(ema, prev, est, u, loc, alphas, rc):
    """numpy reference of the noise adaptation's update (Thrun model, book noise angles: |rot1|, |rot2|)."""
    if not (loc and np.all(np.isfinite(prev)) and np.all(np.isfinite(u))):
        return ema
    w = lambda a: (a + np.pi) % (2 * np.pi) - np.pi
    c, s = np.cos(prev[2]), np.sin(prev[2])
    d = est[:2] - prev[:2]
    e = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], w(est[2] - prev[2])])
    dec = lambda v: (np.arctan2(v[1], v[0]), np.hypot(v[0], v[1]), w(v[2] - np.arctan2(v[1], v[0])))
    (r1e, te, r2e), (r1u, tu, r2u) = dec(e), dec(u)
    if tu <= rec.ADAPT_MIN_TRANS_M:
        return ema
    a1, a2, a3, a4 = alphas
    std = np.array([a1 * abs(r1u) + a2 * tu, a3 * tu + a4 * (abs(r1u) + abs(r2u)), a1 * abs(r2u) + a2 * tu])
    z2 = np.minimum((np.array([w(r1e - r1u), te - tu, w(r2e - r2u)]) / std) ** 2, float(rc.adapt_clip) ** 2)
    out = ema.copy()
    out[1] += float(rc.adapt_rate) * (z2[1] - ema[1])
    if te > rec.ADAPT_MIN_TRANS_M:
        out[0] += float(rc.adapt_rate) * (0.5 * (z2[0] + z2[2]) - ema[0])
    return out


def test_noise_update_matches_numpy_reference_on_confirmed_steps_only():
    rc = rec.RecoveryConfig(adapt_noise=True, adapt_rate=0.3)
    alphas = (0.2, 0.05, 0.04, 0.1)
    cfg = pf.PFConfig(alphas=alphas, motion_noise="book")
    rng = np.random.default_rng(1)
    st = rec.init(pf.PFState(jnp.zeros((4, 3)), jnp.full(4, -np.log(4.0), jnp.float32)))
    ema = np.ones(2)
    loc = [True, True, False, True, True, True, True, True]
    for t, ok in enumerate(loc):
        prev = np.asarray(st.prev_est, np.float64)
        u = np.array([rng.uniform(0.3, 2.0), rng.normal(0, 0.1), rng.normal(0, 0.3)])
        if t == 5:
            u[:] = np.nan  # unknown motion: no update
        if t == 6:
            u = np.array([0.01, 0.0, 0.2])  # too short to read: no update
        base = prev if np.all(np.isfinite(prev)) else np.zeros(3)
        c, s = np.cos(base[2]), np.sin(base[2])
        ut = np.nan_to_num(u) * (1 + rng.normal(0, [0.1, 0.1, 0.2])) if t != 7 else np.array([1.0, 0.0, 1.5])
        est = np.array([base[0] + c * ut[0] - s * ut[1], base[1] + s * ut[0] + c * ut[1], base[2] + ut[2]])
        est[2] = (est[2] + np.pi) % (2 * np.pi) - np.pi  # t = 7: a residual far beyond the clip
        want = _noise_ref(ema, prev, est, u, ok, alphas, rc)
        got = np.asarray(_noise_update(st, jnp.asarray(u, jnp.float32), jnp.asarray(est, jnp.float32),
                                       jnp.asarray(ok), cfg, rc))
        np.testing.assert_allclose(got, want, rtol=2e-4, err_msg=str(t))
        if t in (0, 2, 3, 5, 6):  # no previous localized estimate, not localized, or motion unusable
            np.testing.assert_array_equal(got, np.asarray(st.noise_ema), err_msg=str(t))
        else:
            assert not np.allclose(got, ema), t
        ema = want
        st = st._replace(prev_est=jnp.asarray(est if ok else np.full(3, np.nan), jnp.float32),
                         noise_ema=jnp.asarray(got))


def test_noise_factor_estimates_the_odometry_error_scale():
    # residuals drawn at 0.3x and 2x the fitted model's standard deviations: the factor learns those scales
    rc = rec.RecoveryConfig(adapt_noise=True)
    alphas = np.array([0.2, 0.05, 0.04, 0.1])
    cfg = pf.PFConfig(alphas=alphas, motion_noise="book")
    steps = jax.jit(jax.vmap(lambda s, u, e: rec._noise_update(s, u, e, jnp.bool_(True), cfg, rc),
                             in_axes=(None, 0, 0)))
    u = np.array([1.5, 0.0, 0.0], np.float32)  # straight: std rot1 = rot2 = a2 * 1.5, std trans = a3 * 1.5
    rng = np.random.default_rng(2)
    for k in (0.3, 2.0):
        st = rec.init(pf.PFState(jnp.zeros((4, 3)), jnp.full(4, -np.log(4.0), jnp.float32)))
        st = st._replace(prev_est=jnp.zeros(3, jnp.float32))
        for _ in range(400):
            r = rng.normal(0.0, k, 3) * np.array([alphas[1] * 1.5, alphas[2] * 1.5, alphas[1] * 1.5])
            # an estimate whose (rot1, trans, rot2) differ from the odometry's by r
            est = np.array([(1.5 + r[1]) * np.cos(r[0]), (1.5 + r[1]) * np.sin(r[0]), r[0] + r[2]], np.float32)
            ema = steps(st, jnp.asarray(u)[None], jnp.asarray(est)[None])[0]
            st = st._replace(noise_ema=ema)
        f = np.asarray(rec.noise_factor(st.noise_ema, rc))
        np.testing.assert_allclose(f, [k, k], rtol=0.3, err_msg=str(k))


def test_adapt_noise_predicts_with_the_scaled_alphas_and_off_is_unchanged():
    # with noise_ema = (0.25, 4) the step is the step of alphas * (0.5, 0.5, 2, 2) (same keys, same draws); off, the
    # averages stay and the factor is 1; on is the library default
    field = _box_field()
    free = jnp.asarray([[5.0, 1.0]], jnp.float32)
    wall = EdgePoints(jnp.asarray(_CORNER, jnp.float32), jnp.ones(16, bool))
    st = rec.init(pf.init_gaussian(jax.random.key(4), 256, jnp.asarray([8.6, 1.0, 0.0]), jnp.asarray([0.1, 0.1, 0.05])))
    st = st._replace(noise_ema=jnp.asarray([0.25, 4.0], jnp.float32))
    u = jnp.asarray([0.4, 0.02, 0.3])
    cfg = pf.PFConfig(alphas=(0.1, 0.05, 0.05, 0.1))
    on = rec.RecoveryConfig(adapt_noise=True, anchor_frac=0.0)
    off = rec.RecoveryConfig(adapt_noise=False, anchor_frac=0.0)
    a, ia = _rec_step(jax.random.key(7), st, u, wall, field, cfg, on, free)
    scaled = pf.PFConfig(alphas=np.asarray(cfg.alphas) * np.array([0.5, 0.5, 2.0, 2.0], np.float32))
    b, ib = _rec_step(jax.random.key(7), st, u, wall, field, scaled, off, free)
    np.testing.assert_array_equal(np.asarray(a.pf.poses), np.asarray(b.pf.poses))
    np.testing.assert_allclose(np.asarray(ia.noise_factor), [0.5, 2.0], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(ib.noise_factor), [1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(b.noise_ema), [0.25, 4.0])
    # clipped to [adapt_min, adapt_max]
    np.testing.assert_allclose(np.asarray(rec.noise_factor(jnp.asarray([1e-6, 100.0]), on)), [0.1, 3.0], rtol=1e-6)
    assert rec.RecoveryConfig().adapt_noise
