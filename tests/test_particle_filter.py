"""Particle filter: resampling statistics, weights, motion model, estimate, convergence in a synthetic room,
run == step loop, jit == eager, chunked == unchunked, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

from floorjax.core.occupancy import OccupancyMap
from floorjax.core.pose import Pose2
from floorjax.localize import particle_filter as pf
from floorjax.localize.distance_field import DistanceField
from floorjax.localize.edges import EdgePoints

RES = 0.05


# ------------------------------------------------------------------------------------------- synthetic room
def _room():
    """8 x 6 m room, walls one cell thick, an L-shaped block and a pillar (breaks the symmetries)."""
    h, w = int(6 / RES), int(8 / RES)
    g = np.zeros((h, w), np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    g[int(3.5 / RES):int(3.6 / RES), int(4.5 / RES):int(6.5 / RES)] = 1
    g[int(2.0 / RES):int(3.6 / RES), int(6.4 / RES):int(6.5 / RES)] = 1
    g[int(1.0 / RES):int(1.3 / RES), int(2.0 / RES):int(2.3 / RES)] = 1
    return OccupancyMap(jnp.asarray(g), RES, (0.0, 0.0, 0.0))


def _raycast(grid, pose, capacity=64, half_fov=np.deg2rad(28.5), rmin=0.6, rmax=3.5):
    """numpy ray casting: first occupied cell along 1-degree beams, end points in the robot frame."""
    pts = []
    for a in np.arange(-half_fov, half_fov + 1e-9, np.deg2rad(1.0)):
        for r in np.arange(0.05, rmax + 1e-9, 0.01):
            x = pose[0] + r * np.cos(pose[2] + a)
            y = pose[1] + r * np.sin(pose[2] + a)
            ix, iy = int(x / RES), int(y / RES)
            if not (0 <= ix < grid.shape[1] and 0 <= iy < grid.shape[0]):
                break
            if grid[iy, ix] == 1:
                if r >= rmin:
                    pts.append([r * np.cos(a), r * np.sin(a)])
                break
    return EdgePoints.from_numpy(np.array(pts).reshape(-1, 2), capacity)


@pytest.fixture(scope="module")
def room():
    omap = _room()
    field = DistanceField.from_map(omap)
    # a trajectory through the room: 20 poses, 0.25 m and a few degrees per step
    t = np.arange(20)
    truth = np.stack([1.5 + 0.25 * t, 2.6 + 0.3 * np.sin(t / 4), 0.1 * np.cos(t / 5) - 0.05], -1)
    grid = np.asarray(omap.grid)
    obs = [_raycast(grid, p) for p in truth]
    edges = EdgePoints(jnp.stack([o.xy for o in obs]), jnp.stack([o.valid for o in obs]))
    d = truth[1:, :2] - truth[:-1, :2]
    c, s = np.cos(truth[:-1, 2]), np.sin(truth[:-1, 2])
    odom = np.zeros_like(truth)
    odom[1:] = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], truth[1:, 2] - truth[:-1, 2]], -1)
    return dict(omap=omap, field=field, truth=truth, edges=edges, odom=jnp.asarray(odom, jnp.float32))


def test_filter_converges_in_synthetic_room(room):
    """The paper's test generalised: uniform in 4 x 4 m and +-10 degrees around the truth, robot moving."""
    cfg = pf.PFConfig()
    run = jax.jit(jax.vmap(lambda k: pf.run(k, pf.init_uniform(jax.random.fold_in(k, 1), 2000, room["truth"][0], 2.0,
                                                                   np.deg2rad(10)), room["odom"], room["edges"],
                                            room["field"], cfg)[1]))
    info = run(jax.random.split(jax.random.key(4), 2))
    est = np.asarray(info.estimate[:, -1])
    pos_err = np.hypot(*(est[:, :2] - room["truth"][-1, :2]).T)
    head_err = np.abs((est[:, 2] - room["truth"][-1, 2] + np.pi) % (2 * np.pi) - np.pi)
    assert np.all(pos_err < 0.15), pos_err
    assert np.all(head_err < np.deg2rad(3)), head_err
    assert np.all(np.asarray(info.spread[:, -1]) < 0.3)
    empty = np.asarray(room["edges"].num_valid) == 0  # steps without an edge point only skip their update
    assert np.array_equal(np.asarray(info.status), np.broadcast_to(np.where(empty, pf.STATUS_NO_EDGES, 0), (2, 20)))
    # the paper's filter (1/cost weights) converges here too with the same budget
    paper = pf.PFConfig.paper()
    info = jax.jit(lambda k: pf.run(k, pf.init_uniform(jax.random.key(9), 3000, room["truth"][0], 2.0, np.deg2rad(10)),
                                    room["odom"], room["edges"], room["field"], paper)[1])(jax.random.key(5))
    assert float(np.hypot(*(np.asarray(info.estimate[-1, :2]) - room["truth"][-1, :2]))) < 0.3


def test_run_equals_step_loop_and_jit_equals_eager(room):
    cfg = pf.PFConfig(ess_frac=0.9)
    state = pf.init_gaussian(jax.random.key(2), 64, room["truth"][0], (0.2, 0.2, 0.1))
    key = jax.random.key(11)
    n = 5
    final, info = jax.jit(pf.run)(key, state, room["odom"][:n], EdgePoints(room["edges"].xy[:n], room["edges"].valid[:n]),
                                  room["field"], cfg)
    s = state
    step = jax.jit(pf.step)
    for i, k in enumerate(jax.random.split(key, n)):
        s, inf = step(k, s, room["odom"][i], EdgePoints(room["edges"].xy[i], room["edges"].valid[i]), room["field"], cfg)
        assert_close(info.estimate[i], inf.estimate, atol=1e-5)
        assert bool(info.resampled[i]) == bool(inf.resampled)
    assert_close(final.poses, s.poses, atol=1e-5)
    assert_close(final.log_w, s.log_w, atol=1e-5)
    # eager == jit for the stages of a step (predict, update)
    e = EdgePoints(room["edges"].xy[1], room["edges"].valid[1])
    pe, _ = pf.predict(key, state.poses, room["odom"][1], cfg)
    pj, _ = jax.jit(pf.predict)(key, state.poses, room["odom"][1], cfg)
    assert_close(pe, pj, atol=1e-5)
    assert_close(pf.update(room["field"], pe, state.log_w, e, cfg)[0],
                 jax.jit(pf.update)(room["field"], pe, state.log_w, e, cfg)[0], atol=1e-5)


def test_chunked_cost_equals_unchunked(room, rng):
    poses = jnp.asarray(np.c_[rng.uniform(0.5, 7.5, 1000), rng.uniform(0.5, 5.5, 1000), rng.uniform(-3, 3, 1000)],
                        jnp.float32)
    e = EdgePoints(room["edges"].xy[3], room["edges"].valid[3])
    for weight in pf.WEIGHTS:
        full = pf.log_likelihood(room["field"], poses, e, pf.PFConfig(weight=weight, chunk=4096))
        chunked = jax.jit(lambda p: pf.log_likelihood(room["field"], p, e, pf.PFConfig(weight=weight, chunk=300)))(poses)
        assert_close(chunked[0], full[0], atol=1e-4)
        assert_close(chunked[1], full[1], atol=1e-4)
    # the cost is eq. 2: the L1 sum of distance-field values of the valid points
    from floorjax.localize.distance_field import edge_cost
    assert_close(full[1][:5], [edge_cost(room["field"], p, e.xy, e.valid) for p in poses[:5]], atol=1e-4)


# ----------------------------------------------------------------------------------------------- resampling
def test_systematic_resampling_keeps_weighted_distribution():
    """blackjax-style: over many keys, resampled mean/std match the weighted expectation; counts are
    floor/ceil of n * w (the systematic scheme's guarantee); zero-weight particles are never drawn."""
    rng = np.random.default_rng(0)
    n = 1000
    x = rng.standard_normal(n).astype(np.float32)
    w = rng.random(n).astype(np.float32) ** 3
    w[:50] = 0.0
    w = w / w.sum()
    keys = jax.random.split(jax.random.key(0), 200)
    idx = np.asarray(jax.jit(jax.vmap(pf.systematic_resampling, (0, None, None)), static_argnums=2)(keys, jnp.asarray(w), n))
    assert idx.shape == (200, n) and idx.min() >= 0 and idx.max() < n
    mean_ref = np.sum(w * x)
    std_ref = np.sqrt(np.sum(w * (x - mean_ref) ** 2))
    np.testing.assert_allclose(x[idx].mean(axis=1).mean(), mean_ref, atol=1e-2)
    np.testing.assert_allclose(x[idx].std(axis=1).mean(), std_ref, atol=1e-2)
    counts = np.stack([np.bincount(i, minlength=n) for i in idx[:20]])
    assert np.all(counts >= np.floor(n * w - 1e-3)) and np.all(counts <= np.ceil(n * w + 1e-3))
    assert not np.isin(np.arange(50), idx).any()
    # eager == jit, unnormalised weights are accepted
    k = jax.random.key(3)
    assert np.array_equal(pf.systematic_resampling(k, jnp.asarray(w * 7.0), n), idx[0] * 0 + np.asarray(
        jax.jit(pf.systematic_resampling, static_argnums=2)(k, jnp.asarray(w), n)))


def _update_inputs(room, rng, p=50):
    poses = np.c_[rng.uniform(-2, 10, p), rng.uniform(-2, 8, p), rng.uniform(-3, 3, p)].astype(np.float32)
    return jnp.asarray(poses), EdgePoints(room["edges"].xy[5], room["edges"].valid[5])


@settings(deadline=None, max_examples=15)
@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([1e-6, 1.0, 1e3]))
def test_weights_finite_and_normalised(room, seed, scale):
    rng = np.random.default_rng(seed)
    poses, e = _update_inputs(room, rng)
    log_w = jnp.asarray(rng.standard_normal(50) * 30.0, jnp.float32)
    for cfg in (pf.PFConfig(weight="inverse", inverse_eps=scale * 1e-3), pf.PFConfig(weight="likelihood", sigma=scale * 0.05),
                pf.PFConfig(sigma=scale * 0.05)):
        new, best, status = pf.update(room["field"], poses, log_w, e, cfg)
        assert np.all(np.isfinite(np.asarray(new)))
        assert float(jnp.sum(jnp.exp(new))) == pytest.approx(1.0, abs=1e-4)
        assert int(status) == 0 and float(best) >= 0
        ess = float(pf.effective_sample_size(new))
        assert 1.0 - 1e-3 <= ess <= 50 + 1e-3


def test_collapse_and_empty_observation(room, rng):
    poses, e = _update_inputs(room, rng)
    # every prior weight zero (log -inf): recovery to uniform weights, flagged
    new, _, status = pf.update(room["field"], poses, jnp.full(50, -jnp.inf), e, pf.PFConfig())
    assert_close(np.exp(np.asarray(new)), np.full(50, 1 / 50))
    assert int(status) & pf.STATUS_COLLAPSED
    # an empty observation leaves the weights alone and is flagged
    log_w = jax.nn.log_softmax(jnp.asarray(rng.standard_normal(50), jnp.float32))
    empty = EdgePoints.empty(64)
    new, best, status = pf.update(room["field"], poses, log_w, empty, pf.PFConfig())
    assert_close(new, log_w, atol=1e-6)
    assert int(status) == pf.STATUS_NO_EDGES and float(best) == 0.0
    # in a full step: no resampling is forced by an empty update, NaN odometry is flagged and harmless
    state = pf.PFState(poses, log_w)
    s2, info = jax.jit(pf.step)(jax.random.key(0), state, jnp.array([jnp.nan, 0.0, 0.0]), empty, room["field"],
                                pf.PFConfig(ess_frac=0.0))
    assert int(info.status) == pf.STATUS_NO_EDGES | pf.STATUS_BAD_ODOMETRY
    assert np.all(np.isfinite(np.asarray(s2.poses))) and not bool(info.resampled)
    assert_close(s2.log_w, log_w, atol=1e-6)


# ----------------------------------------------------------------------------------- motion model / estimate
def test_predict_without_noise_composes_odometry(rng):
    cfg = pf.PFConfig(alphas=(0, 0, 0, 0), predict_noise=(0, 0, 0))
    poses = jnp.asarray(np.c_[rng.uniform(-5, 5, 20), rng.uniform(-5, 5, 20), rng.uniform(-3, 3, 20)], jnp.float32)
    for odom in ([0.5, 0.1, 0.2], [0.0, 0.0, 0.3], [-0.2, 0.4, -1.0]):
        out, ok = pf.predict(jax.random.key(0), poses, jnp.asarray(odom), cfg)
        assert bool(ok)
        ref = Pose2(poses).compose(Pose2(jnp.broadcast_to(jnp.asarray(odom, jnp.float32), (20, 3)))).xyt
        assert_close(out, ref, atol=2e-5)


def test_predict_noise_statistics():
    """Odometry model with alphas as standard deviations: straight motion of 1 m -> std(trans) = a3,
    std(rot1) = std(rot2) = a2; fixed noise adds in quadrature (robot frame)."""
    a = (0.0, 0.05, 0.1, 0.0)
    cfg = pf.PFConfig(alphas=a, predict_noise=(0.02, 0.03, 0.0))
    out, _ = jax.jit(pf.predict)(jax.random.key(1), jnp.zeros((40000, 3)), jnp.array([1.0, 0.0, 0.0]), cfg)
    out = np.asarray(out)
    assert out[:, 0].mean() == pytest.approx(1.0, abs=3e-3)
    assert out[:, 0].std() == pytest.approx(np.hypot(0.1, 0.02), rel=0.03)
    assert out[:, 1].std() == pytest.approx(np.hypot(0.05, 0.03), rel=0.03)  # trans * sin(rot1), rot1 ~ N(0, a2)
    assert out[:, 2].std() == pytest.approx(np.sqrt(2) * 0.05, rel=0.03)  # rot1 + rot2


def test_estimate_circular_mean_and_covariance(rng):
    th = np.pi - 0.05 + 0.1 * rng.random(200)  # straddles +-pi
    poses = np.c_[rng.normal(1, 0.3, 200), rng.normal(-2, 0.1, 200), (th + np.pi) % (2 * np.pi) - np.pi]
    w = rng.random(200)
    w /= w.sum()
    mean, cov, spread = pf.estimate(pf.PFState(jnp.asarray(poses, jnp.float32), jnp.asarray(np.log(w), jnp.float32)))
    ref_th = np.arctan2(np.sum(w * np.sin(poses[:, 2])), np.sum(w * np.cos(poses[:, 2])))
    assert abs(((float(mean[2]) - ref_th + np.pi) % (2 * np.pi)) - np.pi) < 1e-4
    assert abs(abs(float(mean[2])) - np.pi) < 0.05
    unwrapped = np.c_[poses[:, :2], ref_th + ((poses[:, 2] - ref_th + np.pi) % (2 * np.pi) - np.pi)]
    ref_cov = np.cov(unwrapped.T, aweights=w, bias=True)
    assert_close(cov, ref_cov, atol=1e-5)
    assert float(spread) == pytest.approx(np.sqrt(ref_cov[0, 0] + ref_cov[1, 1]), rel=1e-4)


def test_init_distributions(room):
    k = jax.random.key(0)
    s = pf.init_uniform(k, 5000, [1.0, 2.0, 3.0], 2.0, 0.2)
    p = np.asarray(s.poses)
    assert np.all(np.abs(p[:, 0] - 1) <= 2) and np.all(np.abs(p[:, 1] - 2) <= 2)
    d = (p[:, 2] - 3.0 + np.pi) % (2 * np.pi) - np.pi  # wrapped across +pi
    assert np.all(np.abs(d) <= 0.2 + 1e-5) and np.all(p[:, 2] < np.pi)
    assert float(jax.scipy.special.logsumexp(s.log_w)) == pytest.approx(0.0, abs=1e-5)
    g = np.asarray(pf.init_gaussian(k, 5000, [1.0, 2.0, 0.0], [0.1, 0.2, 0.05]).poses)
    np.testing.assert_allclose(g.std(axis=0), [0.1, 0.2, 0.05], rtol=0.05)
    glob = np.asarray(pf.init_global(k, 3000, room["omap"]).poses)
    ix, iy = (glob[:, 0] / RES).astype(int), (glob[:, 1] / RES).astype(int)
    assert np.all(np.asarray(room["omap"].grid)[iy, ix] == 0)  # only free cells


def test_bad_input(room):
    st0 = pf.init_gaussian(jax.random.key(0), 8, [1.0, 1.0, 0.0], 0.1)
    e = EdgePoints(room["edges"].xy[0], room["edges"].valid[0])
    with pytest.raises(ValueError, match="odom"):
        pf.step(jax.random.key(0), st0, jnp.zeros(2), e, room["field"], pf.PFConfig())
    with pytest.raises(ValueError, match="edges.xy"):
        pf.step(jax.random.key(0), st0, jnp.zeros(3), EdgePoints(jnp.zeros((4, 3)), jnp.ones(4, bool)), room["field"],
                pf.PFConfig())
    with pytest.raises(ValueError, match="edges.xy"):
        pf.run(jax.random.key(0), st0, jnp.zeros((3, 3)), EdgePoints(room["edges"].xy[:2], room["edges"].valid[:2]),
               room["field"], pf.PFConfig())
    with pytest.raises(ValueError, match="num_particles"):
        pf.init_uniform(jax.random.key(0), 0, [0.0, 0.0, 0.0], 1.0, 0.1)
    with pytest.raises(ValueError, match="cfg.weight"):
        pf.validate(pf.PFConfig(weight="cosine"))
    with pytest.raises(ValueError, match="cfg.outlier_prob"):
        pf.validate(pf.PFConfig(outlier_prob=1.5))
    with pytest.raises(ValueError, match="cfg.sigma"):
        pf.validate(pf.PFConfig(sigma=0.0))
    with pytest.raises(ValueError, match="xy"):
        EdgePoints.create(jnp.zeros((5, 3)))
    pf.validate(pf.PFConfig.paper())


@pytest.mark.parametrize("weight, want", [
    # d = (0.01, 0.2, 0.5) m, the last point invalid: n = 2 valid points, eq.-2 cost C = 0.21 m
    # robust: clip = sigma (ln(1 - eps) - ln eps) = 0.05 (ln 0.9 - ln 0.1) = 0.109861 m;
    #         ll = -gain / (n sigma) * (0.01 + min(0.2, clip)) = -8 / 0.1 * 0.119861 = -9.58889
    ("robust", -9.58889),
    # likelihood: ll = -C / (n sigma) = -0.21 / 0.1
    ("likelihood", -2.1),
    # inverse (the paper's 1 / C weight): ll = -ln(C + eps) = -ln(0.211)
    ("inverse", 1.555897),
])
def test_weights_match_their_formulas_on_a_hand_computed_case(weight, want):
    cfg = pf.PFConfig(weight=weight, sigma=0.05, outlier_prob=0.1, gain=8.0, inverse_eps=1e-3)
    d = jnp.array([[0.01, 0.2, 0.5]], jnp.float32)
    valid = jnp.array([True, True, False])
    ll, cost = pf._loglik_from_distances(d, valid, cfg)
    assert abs(float(cost[0]) - 0.21) < 1e-6
    assert abs(float(ll[0]) - want) < 1e-4, (weight, float(ll[0]), want)
    # a point farther than the clip costs the robust weight no more than the clip: outliers are bounded
    far = pf._loglik_from_distances(jnp.array([[0.01, 5.0, 0.5]], jnp.float32), valid, cfg)[0]
    assert (abs(float(far[0]) - want) < 1e-4) == (weight == "robust")


def _hand_field():
    """A 4 x 5 field (0.1 m cells, origin (0, 0)) with hand-set values; ``max_distance`` 1.0 m."""
    d = np.full((4, 5), 0.5, np.float32)
    d[1, 1], d[2, 3], d[0, 2], d[0, 3] = 0.02, 0.3, 0.04, 0.08
    return DistanceField(jnp.asarray(d), jnp.asarray(0.1, jnp.float32), jnp.zeros(2, jnp.float32),
                         jnp.asarray(1.0, jnp.float32), jnp.asarray(True))


# world points: the centre of cell (ix 1, iy 1) -> 0.02; the centre of (3, 2) -> 0.3; a quarter of the way from the
# centre of (2, 0) to the centre of (3, 0) -> bilinear 0.75 * 0.04 + 0.25 * 0.08 = 0.05 (nearest: cell (2, 0),
# 0.04); off the map -> max_distance 1.0; an invalid point (not counted). n = 4 valid points.
_HAND_WORLD = np.array([[0.15, 0.15], [0.35, 0.25], [0.275, 0.05], [0.7, 0.2], [0.15, 0.15]], np.float32)
_HAND_VALID = np.array([True, True, True, True, False])


@pytest.mark.parametrize("interpolation, weight, want", [
    # bilinear: C = 0.02 + 0.3 + 0.05 + 1.0 = 1.37 m
    # robust: clip = 0.05 (ln 0.9 - ln 0.1) = 0.1098612 m; ll = -8 / (4 * 0.05) * (0.02 + clip + 0.05 + clip)
    ("bilinear", "robust", -11.5888983),
    ("bilinear", "likelihood", -1.37 / 0.2),  # -C / (n sigma)
    ("bilinear", "inverse", -np.log(1.371)),  # -ln(C + eps)
    # nearest: the third point reads 0.04: C = 1.36 m
    ("nearest", "robust", -40 * (0.02 + 0.1098612 + 0.04 + 0.1098612)),
    ("nearest", "likelihood", -1.36 / 0.2),
    ("nearest", "inverse", -np.log(1.361)),
])
def test_log_likelihood_matches_its_formula_through_the_field(interpolation, weight, want):
    """Issue 16: the weights of a whole ``log_likelihood`` call (pose -> world points -> field lookup -> weight)
    against hand-computed values, for a rotated pose (robot-frame points chosen to land on the world points)."""
    field = _hand_field()
    pose = np.array([0.25, 0.15, np.pi / 2], np.float32)  # world = (x0 - py, y0 + px)
    local = np.stack([_HAND_WORLD[:, 1] - pose[1], pose[0] - _HAND_WORLD[:, 0]], -1)
    edges = EdgePoints(jnp.asarray(local), jnp.asarray(_HAND_VALID))
    cfg = pf.PFConfig(weight=weight, interpolation=interpolation, sigma=0.05, outlier_prob=0.1, gain=8.0,
                      inverse_eps=1e-3)
    ll, cost = pf.log_likelihood(field, jnp.asarray(pose[None]), edges, cfg)
    assert abs(float(cost[0]) - (1.37 if interpolation == "bilinear" else 1.36)) < 1e-5
    assert abs(float(ll[0]) - want) < 1e-4, (interpolation, weight, float(ll[0]), want)


def test_balanced_chunk_bounds_memory_and_padding():
    for num, chunk, want in [(10000, 8192, 5000), (100000, 8192, 7693), (8192, 8192, 8192), (5, 8192, 5),
                             (1000, 300, 250), (1001, 1000, 501)]:
        got = pf.balanced_chunk(num, chunk)
        assert got == want and got <= chunk
        assert -(-num // got) == -(-num // chunk)  # as many chunks as the bound needs
    with pytest.raises(ValueError, match="cfg.interpolation"):
        pf.validate(pf.PFConfig(interpolation="cubic"))


def test_robust_weight_with_a_negative_clip_ignores_masked_points():
    """``outlier_prob >= 0.5`` makes the robust clip negative (every valid point costs the clip); masked points
    must still add nothing (the reduction reads the masked distances, 0, and takes ``min(0, clip)`` back out).
    eps = 0.7: clip = 0.05 (ln 0.3 - ln 0.7) = -0.04236489 m; ll = -8 / (2 * 0.05) * 2 * clip = 6.778383."""
    cfg = pf.PFConfig(weight="robust", sigma=0.05, outlier_prob=0.7, gain=8.0)
    d = jnp.array([[0.01, 0.2, 0.5, 0.3]], jnp.float32)
    valid = jnp.array([True, False, True, False])
    ll, cost = pf._loglik_from_distances(d, valid, cfg)
    assert abs(float(cost[0]) - 0.51) < 1e-6
    assert abs(float(ll[0]) - 6.778383) < 1e-4, float(ll[0])


def _stacked_predict(key, poses, odom, cfg):
    """The predict step as written before issue 14 (``compose`` of the stacked motion + noise), for the bit-for-bit
    check below."""
    from floorjax.core.odometry import sample_motion

    odom_ok = jnp.all(jnp.isfinite(odom))
    odom = jnp.where(odom_ok, odom, 0.0)
    k_model, k_fixed = jax.random.split(key)
    p = poses.shape[0]
    local = sample_motion(k_model, odom, cfg.alphas, (p,), amcl=cfg.motion_noise == "amcl")
    local = local + cfg.predict_noise * jax.random.normal(k_fixed, (p, 3), jnp.float32)
    return Pose2(poses).compose(Pose2(local)).xyt, odom_ok


_predict_jit = jax.jit(pf.predict)
_stacked_jit = jax.jit(_stacked_predict)


def test_predict_by_columns_equals_the_stacked_compose_bit_for_bit():
    """Issue 14: predict (the draws composed column by column, :meth:`Pose2.compose_columns`) returns the stacked
    ``compose`` formula's poses bit for bit under jit: the same draws, hence the same resampling indices downstream
    (a reformulation that lets XLA contract other multiply-adds moves poses by an ulp)."""
    cfg = pf.PFConfig(motion_noise="amcl", alphas=(0.1, 0.05, 0.08, 0.02))
    rng = np.random.default_rng(7)
    poses = jnp.asarray(np.c_[rng.uniform(-20, 20, 3000), rng.uniform(-20, 20, 3000), rng.uniform(-3.1, 3.1, 3000)],
                        jnp.float32)
    for odom in ([0.8, 0.3, 0.4], [0.002, 0.0, -0.3], [np.nan, 0.0, 0.0]):
        key = jax.random.key(11)
        out, ok = _predict_jit(key, poses, jnp.asarray(odom, jnp.float32), cfg)
        ref, ok_ref = _stacked_jit(key, poses, jnp.asarray(odom, jnp.float32), cfg)
        assert bool(ok) == bool(ok_ref) == bool(np.all(np.isfinite(odom)))
        np.testing.assert_array_equal(np.asarray(out), np.asarray(ref))
    # compose_columns is compose (eager, any batch shape)
    other = jnp.asarray(np.c_[rng.normal(0, 1, (4, 5, 2)).reshape(20, 2), rng.normal(0, 2, 20)], jnp.float32)
    got = Pose2(poses[:20]).compose_columns(other[:, 0], other[:, 1], other[:, 2])
    np.testing.assert_array_equal(np.asarray(got), np.asarray(Pose2(poses[:20]).compose(Pose2(other)).xyt))
