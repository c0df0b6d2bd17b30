"""RANSAC vs numpy references (exhaustive scoring, SVD least squares), PCL's sac_plane_test, properties, bad input."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from floorjax.core.geometry import Plane, PointCloud
from floorjax.depth import ransac as R

N = 256  # one capacity for the synthetic clouds: one compilation per config
CFG = R.RansacConfig(distance=0.02, num_hypotheses=200)
fit_jit = jax.jit(R.fit_plane)
from_hyp_jit = jax.jit(R.fit_plane_from_hypotheses)


def plane_cloud(rng, n=N, outliers=60, noise=0.004, normal=(0.1, -0.95, 0.2), offset=1.2):
    """Points on ``n . p + d = 0`` (metres) with Gaussian noise plus uniform outliers; returns (xyz, normal, d)."""
    nrm = np.asarray(normal, np.float64)
    nrm /= np.linalg.norm(nrm)
    u = np.cross(nrm, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    m = n - outliers
    ab = rng.uniform(-1.5, 1.5, size=(m, 2))
    pts = -offset * nrm + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, noise, (m, 1)) * nrm
    out = rng.uniform(-2, 2, size=(outliers, 3))
    xyz = np.concatenate([pts, out]).astype(np.float32)
    return xyz, nrm, offset


def numpy_tls(p):
    c = p.mean(0)
    _, _, vt = np.linalg.svd(p - c)
    n = vt[-1]
    d = -n @ c
    return (n, d) if d >= 0 else (-n, -d)


def angle_deg(n1, n2):
    return np.degrees(np.arccos(np.clip(abs(np.dot(n1, n2)), 0, 1)))


def test_sac_plane_test_pcl_expectation(shared_data):
    """PCL's test_sample_consensus: threshold 0.03 -> > 2000 inliers and (a/d, b/d, c/d) within 0.1."""
    from floorjax.io import load_pcd_cloud

    cloud = load_pcd_cloud(shared_data / "pcl" / "sac_plane_test.pcd")
    for select in ("count",):  # PCL's rule; the default "msac" is checked through the CLI in test_planes.py
        cfg = R.RansacConfig(distance=0.03, num_hypotheses=1000, select=select)
        fit = jax.jit(R.fit_plane)(jax.random.key(0), cloud, cfg)
        assert int(fit.status) == R.OK
        assert int(fit.num_inliers) > 2000
        c = np.asarray(fit.plane.coefficients())
        np.testing.assert_allclose(c[:3] / c[3], [-0.8964, -0.5868, -1.208], atol=0.1)


def test_refinement_is_least_squares_of_its_inliers(rng, getkey):
    xyz, nrm, d = plane_cloud(rng)
    cloud = PointCloud.from_numpy(xyz)
    fit = fit_jit(getkey(), cloud, CFG)
    inl = np.asarray(fit.inliers)
    n_ref, d_ref = numpy_tls(xyz[inl].astype(np.float64))
    # the refined plane is the TLS plane of the inliers of the previous round; after convergence, of its own
    # inliers: compare with the numpy TLS of the returned inlier set
    assert angle_deg(np.asarray(fit.plane.normal), n_ref) < 0.05
    assert abs(float(fit.plane.offset) - d_ref) < 1e-3
    assert angle_deg(np.asarray(fit.plane.normal), nrm) < 0.5 and abs(float(fit.plane.offset) - d) < 0.01
    # inliers are exactly the usable points within the threshold
    dist = np.abs(xyz @ np.asarray(fit.plane.normal) + float(fit.plane.offset))
    np.testing.assert_array_equal(inl, dist <= 0.02)
    assert int(fit.num_inliers) == inl.sum()


def test_exhaustive_scoring_matches_numpy(rng):
    """All C(12, 3) triples as hypotheses: counts / MSAC equal numpy's, the best is numpy's argmin."""
    xyz, _, _ = plane_cloud(rng, n=12, outliers=4, noise=0.01)
    triples = np.array(list(itertools.combinations(range(12), 3)))
    coeffs, good = R.planes_from_samples(jnp.asarray(xyz[triples]), 1e-3)
    coeffs, good = np.asarray(coeffs), np.asarray(good)
    usable = np.ones(12, bool)
    cnt, cost = R.score_planes(jnp.asarray(coeffs), jnp.asarray(xyz), jnp.asarray(usable), 0.02, chunk=7)
    dist = np.abs(xyz.astype(np.float64) @ coeffs[:, :3].T.astype(np.float64) + coeffs[:, 3])  # (12, k)
    np.testing.assert_array_equal(np.asarray(cnt), (dist <= 0.02).sum(0))
    np.testing.assert_allclose(np.asarray(cost), np.minimum(dist**2, 0.02**2).sum(0), rtol=1e-4, atol=1e-8)
    cfg = R.RansacConfig(distance=0.02, num_hypotheses=len(triples), refine_iterations=0)
    fit = from_hyp_jit(jnp.asarray(coeffs), jnp.asarray(good), PointCloud.from_numpy(xyz), cfg)
    ref_best = np.argmin(np.where(good, np.minimum(dist**2, 0.02**2).sum(0), np.inf))
    assert int(fit.best_hypothesis) == ref_best
    # the hypothesis planes pass through their three points, normals unit, oriented towards the origin (d >= 0)
    ok = good
    res = np.einsum("kij,kj->ki", xyz[triples][ok], coeffs[ok, :3]) + coeffs[ok, 3:4]
    assert np.abs(res).max() < 1e-5
    np.testing.assert_allclose(np.linalg.norm(coeffs[ok, :3], axis=1), 1, atol=1e-6)
    assert (coeffs[ok, 3] >= 0).all()


def test_permuting_points_changes_nothing_for_a_fixed_sample_set(rng):
    xyz, _, _ = plane_cloud(rng)
    idx = rng.integers(0, N, size=(64, 3))
    coeffs, good = R.planes_from_samples(jnp.asarray(xyz[idx]), 1e-3)
    perm = rng.permutation(N)
    a = from_hyp_jit(coeffs, good, PointCloud.from_numpy(xyz), CFG)
    b = from_hyp_jit(coeffs, good, PointCloud.from_numpy(xyz[perm]), CFG)
    assert int(a.best_hypothesis) == int(b.best_hypothesis) and int(a.num_inliers) == int(b.num_inliers)
    np.testing.assert_allclose(np.asarray(a.plane.coefficients()), np.asarray(b.plane.coefficients()), atol=2e-5)
    np.testing.assert_array_equal(np.asarray(a.inliers)[perm], np.asarray(b.inliers))


@settings(deadline=None, max_examples=8)
@given(st.integers(0, 2**31 - 1))
def test_rigid_motion_moves_the_plane(seed):
    rng = np.random.default_rng(seed)
    xyz, _, _ = plane_cloud(rng)
    rot = Rotation.random(random_state=seed).as_matrix()
    t = rng.uniform(-1, 1, 3)
    moved = (xyz.astype(np.float64) @ rot.T + t).astype(np.float32)
    key = jax.random.key(seed)
    a = fit_jit(key, PointCloud.from_numpy(xyz), CFG)
    b = fit_jit(key, PointCloud.from_numpy(moved), CFG)  # same key: the same sample indices
    n_a = rot @ np.asarray(a.plane.normal, np.float64)
    d_a = float(a.plane.offset) - n_a @ t
    n_b = np.asarray(b.plane.normal, np.float64)
    if n_a @ n_b < 0:
        n_a, d_a = -n_a, -d_a
    assert angle_deg(n_a, n_b) < 0.05
    assert abs(d_a - float(b.plane.offset)) < 2e-3


def test_mask_restricts_the_fit_to_a_band(rng, getkey):
    """Two planes: the big one wins without a mask; a band around a prior of the small one finds the small one."""
    big, _, _ = plane_cloud(rng, n=170, outliers=0, normal=(0, -1, 0), offset=1.0)
    small, n2, d2 = plane_cloud(rng, n=N - 170, outliers=0, normal=(0.2, -0.1, -1), offset=3.0)
    xyz = np.concatenate([big, small])
    cloud = PointCloud.from_numpy(xyz)
    key = getkey()
    free = fit_jit(key, cloud, CFG)
    assert angle_deg(np.asarray(free.plane.normal), [0, 1, 0]) < 1
    prior = Plane.from_coefficients(jnp.asarray([*(n2 + 0.02), d2 + 0.05]))
    band = np.abs(np.asarray(prior.signed_distance(jnp.asarray(xyz)))) < 0.3
    fit = fit_jit(key, cloud, CFG, mask=jnp.asarray(band))
    assert angle_deg(np.asarray(fit.plane.normal), n2) < 1 and abs(float(fit.plane.offset) - d2) < 0.01
    assert not np.asarray(fit.inliers)[~band].any()
    assert int(fit.num_points) == band.sum()


def test_jit_equals_eager_and_vmap_equals_loop(rng):
    xyz, _, _ = plane_cloud(rng)
    cloud = PointCloud.from_numpy(xyz)
    keys = jax.random.split(jax.random.key(3), 3)
    batched = jax.jit(jax.vmap(R.fit_plane, in_axes=(0, None, None)))(keys, cloud, CFG)
    for i in range(3):
        single = fit_jit(keys[i], cloud, CFG)
        np.testing.assert_allclose(np.asarray(batched.plane.coefficients()[i]), np.asarray(single.plane.coefficients()),
                                   atol=1e-5)
        assert int(batched.num_inliers[i]) == int(single.num_inliers)
    # eager == jit for the vectorised pieces (a whole eager fit dispatches thousands of small ops)
    idx = np.random.default_rng(1).integers(0, N, size=(16, 3))
    trip = jnp.asarray(xyz[idx])
    for eager_out, jit_out in [
        (R.planes_from_samples(trip, 1e-3), jax.jit(R.planes_from_samples)(trip, 1e-3)),
    ]:
        for a, b in zip(eager_out, jit_out):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    coeffs, _ = R.planes_from_samples(trip, 1e-3)
    usable = jnp.ones((N,), bool)
    e = R.score_planes(coeffs, jnp.asarray(xyz), usable, 0.02, chunk=8)
    j = jax.jit(lambda c, x: R.score_planes(c, x, usable, 0.02, chunk=8))(coeffs, jnp.asarray(xyz))
    np.testing.assert_array_equal(np.asarray(e[0]), np.asarray(j[0]))
    np.testing.assert_allclose(np.asarray(e[1]), np.asarray(j[1]), rtol=1e-5)


def test_range_aware_threshold_matches_its_formula(rng, getkey):
    xyz, _, _ = plane_cloud(rng)
    xyz[:, 2] += 3.0  # in front of the camera
    cfg = R.RansacConfig(distance=0.02, num_hypotheses=200, range_aware=True)
    cloud = PointCloud.from_numpy(xyz)
    fit = fit_jit(getkey(), cloud, cfg)
    n, d = np.asarray(fit.plane.normal), float(fit.plane.offset)
    sp = xyz @ n
    thr = 0.02 + 1.425e-3 * xyz[:, 2] * np.abs(sp)
    np.testing.assert_array_equal(np.asarray(fit.inliers), np.abs(sp + d) <= thr)


def test_bad_input_gives_status_not_nan(getkey):
    def finite(fit):
        return all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(fit))

    few = np.full((N, 3), np.nan, np.float32)
    few[:2] = [[0, 0, 1], [1, 0, 1]]
    collinear = np.full((N, 3), np.nan, np.float32)
    collinear[:50] = np.linspace(0, 1, 50)[:, None] * np.array([1.0, 2.0, 3.0])
    inf_rows = np.full((N, 3), np.inf, np.float32)
    for xyz, status in [(few, R.TOO_FEW_POINTS), (collinear, R.DEGENERATE), (inf_rows, R.TOO_FEW_POINTS)]:
        cloud = PointCloud(jnp.asarray(np.nan_to_num(xyz, nan=0.0, posinf=0.0)), jnp.asarray(np.isfinite(xyz).all(1)))
        if xyz is inf_rows:  # rows marked valid but holding inf coordinates are ignored too
            cloud = PointCloud(jnp.asarray(xyz), jnp.ones((N,), bool))
        fit = fit_jit(getkey(), cloud, CFG)
        assert int(fit.status) == status, R.STATUS.describe(fit.status)
        assert R.STATUS.names(fit.status) == R.STATUS.names(status)
        assert finite(fit) and not bool(fit.plane.is_valid()) and int(fit.num_inliers) == 0
    cloud = PointCloud.from_numpy(np.zeros((N, 3), np.float32))
    with pytest.raises(ValueError, match="num_hypotheses"):
        R.fit_plane_checked(getkey(), cloud, R.RansacConfig(num_hypotheses=0))
    with pytest.raises(ValueError, match="distance"):
        R.fit_plane_checked(getkey(), cloud, R.RansacConfig(distance=-1.0))
    with pytest.raises(ValueError, match="select"):
        R.fit_plane_checked(getkey(), cloud, R.RansacConfig(select="best"))
    with pytest.raises(ValueError, match="mask"):
        R.fit_plane_checked(getkey(), cloud, CFG, mask=jnp.ones((N + 1,), bool))


# ------------------------------------------------------------------------------- noise model and refinement
def test_plane_tolerance_is_the_projected_kinect_sigma(rng):
    """``base + s sigma_z(z) |n . r|`` with sigma_z = 1.425e-3 z^2 and r = p / z (numpy, the docstring's form)."""
    from floorjax.depth import noise

    xyz = rng.uniform([-2, -1, 0.5], [2, 1, 6], size=(40, 3)).astype(np.float32)
    n = np.array([0.1, -0.95, 0.2]) / np.linalg.norm([0.1, -0.95, 0.2])
    ref = 0.02 + 3.0 * 1.425e-3 * xyz[:, 2] ** 2 * np.abs((xyz / xyz[:, 2:]) @ n)
    np.testing.assert_allclose(np.asarray(noise.plane_tolerance(jnp.asarray(xyz), jnp.asarray(n), 0.02, 3.0)), ref,
                               rtol=1e-5)
    np.testing.assert_allclose(np.asarray(noise.depth_sigma(jnp.asarray([1.0, 4.0]))), [1.425e-3, 16 * 1.425e-3],
                               rtol=1e-6)
    pl = Plane(jnp.asarray(n, jnp.float32), jnp.asarray(1.0, jnp.float32))
    valid = np.arange(40) % 4 != 0
    on = noise.on_plane(jnp.asarray(xyz), jnp.asarray(valid), pl, 0.02, 3.0)
    np.testing.assert_array_equal(np.asarray(on), valid & (np.abs(xyz @ n + 1.0) <= ref))
    bad = noise.on_plane(jnp.asarray(xyz), jnp.asarray(valid), Plane(jnp.zeros(3), jnp.zeros(())), 10.0, 3.0)
    assert not bool(jnp.any(bad))  # an invalid plane holds no point


def test_refine_plane_is_tls_on_the_points_within_the_threshold(rng):
    """Each round is numpy TLS (SVD) on the points within the threshold of the previous plane; a plane 1 degree
    and 2 cm off is pulled back onto the points; an invalid plane stays invalid."""
    xyz, nrm, off = plane_cloud(rng, noise=0.002)
    cloud = PointCloud.from_numpy(xyz)
    a = np.radians(1.0)
    n0 = np.array([0.0, np.sin(a), 0.0]) + nrm
    n0 /= np.linalg.norm(n0)
    start = Plane(jnp.asarray(n0, jnp.float32), jnp.asarray(off + 0.02, jnp.float32))
    cfg = R.RansacConfig(distance=0.03)
    ref_n, ref_d = n0, off + 0.02
    for _ in range(2):
        inl = np.abs(xyz @ ref_n + ref_d) <= 0.03
        ref_n, ref_d = numpy_tls(xyz[inl].astype(np.float64))
    out = jax.jit(lambda p, c: R.refine_plane(p, c, cfg, iterations=2))(start, cloud)
    np.testing.assert_allclose(np.abs(np.asarray(out.normal) @ ref_n), 1.0, atol=1e-6)
    assert abs(float(out.offset) - ref_d) < 1e-4
    assert np.degrees(np.arccos(min(1.0, abs(float(np.asarray(out.normal) @ nrm))))) < 0.2
    assert abs(float(out.offset) - off) < 3e-3
    inv = R.refine_plane(Plane(jnp.zeros(3), jnp.zeros(())), cloud, cfg)
    assert not bool(inv.is_valid())
