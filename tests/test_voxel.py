"""Voxel grid vs Open3D-independent numpy references (float64 ``np.unique``), on real and random clouds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core.geometry import PointCloud
from floorjax.depth import voxel as V

voxel_jit = jax.jit(V.voxel_down_sample)


def numpy_voxels(xyz, rgb, leaf, convention):
    """Reference: grid indices in float64 (Open3D) or float32 (PCL), ``np.unique``, centroids in float64."""
    ok = np.isfinite(xyz).all(1)
    p = xyz[ok].astype(np.float64)
    if convention == "open3d":
        vmin = p.min(0) - leaf * 0.5
        k = np.floor((p - vmin) / leaf).astype(np.int64)
    else:
        k = np.floor(xyz[ok].astype(np.float32) * (np.float32(1.0) / np.float32(leaf))).astype(np.int64)
    keys, inv, cnt = np.unique(k, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    cen = np.zeros((len(keys), 3))
    np.add.at(cen, inv, p)
    cen /= cnt[:, None]
    col = None
    if rgb is not None:
        col = np.zeros((len(keys), 3))
        np.add.at(col, inv, rgb[ok].astype(np.float64))
        col /= cnt[:, None]
    return keys, cnt, cen, col


def check_against_reference(grid, xyz, rgb, leaf, convention, tol=1e-5):
    keys, cnt, cen, col = numpy_voxels(xyz, rgb, leaf, convention)
    nv = int(grid.num_voxels)
    assert nv == len(keys)
    assert not bool(grid.overflow) and bool(grid.range_ok)
    vi = np.asarray(grid.voxel_index)[:nv]
    # row order differs (hash: first point; sort: lexicographic); compare in np.unique's lexicographic order
    o = np.lexsort(vi.T[::-1])
    np.testing.assert_array_equal(vi[o] - vi.min(0), keys - keys.min(0))
    np.testing.assert_array_equal(np.asarray(grid.counts)[:nv][o], cnt)
    np.testing.assert_allclose(np.asarray(grid.cloud.xyz)[:nv][o], cen, atol=tol, rtol=0)
    if col is not None:
        np.testing.assert_allclose(np.asarray(grid.cloud.rgb)[:nv][o], col, atol=1e-5)
    assert np.asarray(grid.cloud.valid)[:nv].all() and not np.asarray(grid.cloud.valid)[nv:].any()


@pytest.fixture(scope="module")
def real_clouds(shared_data):
    from floorjax.io import load_pcd_cloud

    return {name: load_pcd_cloud(shared_data / "pcl" / f"{name}.pcd") for name in ("five_people", "office1")}


@pytest.mark.parametrize("name", ["five_people", "office1"])
def test_open3d_convention_matches_exactly_on_real_clouds(real_clouds, name):
    cloud = real_clouds[name]
    grid = voxel_jit(cloud, V.VoxelConfig(0.03))
    xyz = np.asarray(cloud.xyz)
    xyz = np.where(np.asarray(cloud.valid)[:, None], xyz, np.nan)
    check_against_reference(grid, xyz, np.asarray(cloud.rgb), 0.03, "open3d")
    assert bool(grid.packed)  # real clouds take the fast path (packed keys, compacted probing)
    if name == "five_people":
        assert int(grid.num_voxels) == 26658  # the Open3D count


def test_pcl_convention_on_five_people(real_clouds):
    cloud = real_clouds["five_people"]
    grid = voxel_jit(cloud, V.VoxelConfig(0.03, convention="pcl"))
    xyz = np.where(np.asarray(cloud.valid)[:, None], np.asarray(cloud.xyz), np.nan)
    check_against_reference(grid, xyz, None, 0.03, "pcl")
    assert int(grid.num_voxels) == 26478  # the PCL VoxelGrid count


def test_point_voxel_maps_points_to_their_voxel(real_clouds):
    cloud = real_clouds["five_people"]
    grid = voxel_jit(cloud, V.VoxelConfig(0.03))
    pv = np.asarray(grid.point_voxel)
    valid = np.asarray(cloud.valid)
    assert (pv[~valid] == -1).all() and (pv[valid] >= 0).all()
    idx, _ = V.voxel_indices(cloud, V.VoxelConfig(0.03))
    np.testing.assert_array_equal(np.asarray(grid.voxel_index)[pv[valid]], np.asarray(idx)[valid])
    np.testing.assert_array_equal(np.bincount(pv[valid], minlength=grid.counts.shape[0]), np.asarray(grid.counts))


def _random_cloud(rng, n=300, bad=20):
    xyz = rng.uniform(-1.0, 2.0, size=(n, 3)).astype(np.float32)
    xyz[:40] = np.round(xyz[:40] * 100) / 100  # points on voxel faces (like millimetre Kinect depths)
    xyz[rng.choice(n, bad, replace=False)] = np.nan
    rgb = rng.uniform(0, 1, size=(n, 3)).astype(np.float32)
    return xyz, rgb


@pytest.mark.parametrize("convention,method", [("open3d", "hash"), ("pcl", "hash"), ("open3d", "sort")])
def test_random_cloud_reference_jit_eager(rng, convention, method):
    xyz, rgb = _random_cloud(rng)
    cloud = PointCloud.from_numpy(xyz, rgb)
    cfg = V.VoxelConfig(0.1, convention=convention, method=method)
    grid = voxel_jit(cloud, cfg)
    check_against_reference(grid, xyz, np.where(np.isfinite(xyz), rgb, 0), 0.1, convention)
    eager = V.voxel_down_sample(cloud, cfg)
    for a, b in zip(jax.tree_util.tree_leaves(grid), jax.tree_util.tree_leaves(eager)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)


def test_packed_key_path_and_its_fallbacks_give_the_reference_voxels(rng):
    """The packed int32 key is the fast path; a box too large for it (two clusters 500 m apart at 10 cm: 5e3^3
    cells) and a cloud with about as many voxels as points (too many left after the first hash round) take the
    index hash instead, flagged in ``packed``; all three give the numpy reference's voxels (same compiled shape)."""
    xyz, rgb = _random_cloud(rng)
    rgb = np.where(np.isfinite(xyz), rgb, 0)
    cfg = V.VoxelConfig(0.1)
    grid = voxel_jit(PointCloud.from_numpy(xyz, rgb), cfg)
    assert bool(grid.packed)
    far = xyz.copy()
    far[::2] += np.float32(500.0)
    grid = voxel_jit(PointCloud.from_numpy(far, rgb), cfg)
    assert not bool(grid.packed)
    check_against_reference(grid, far, rgb, 0.1, "open3d", tol=4e-5)  # float32 centroids at 500 m: half ulp 3e-5 m
    # 300 points in 300 random cells of a 40^3 box, one voxel each: in a 512-bucket table many home buckets collide
    cells = rng.choice(40**3, 300, replace=False)
    lattice = (np.stack(np.unravel_index(cells, (40, 40, 40)), 1) * 0.1 + 0.02).astype(np.float32)
    grid = voxel_jit(PointCloud.from_numpy(lattice, rgb), cfg)
    assert int(grid.num_voxels) == 300 and not bool(grid.packed)
    check_against_reference(grid, lattice, rgb, 0.1, "open3d")


def test_bounded_accumulation_rows_and_their_fallback_agree(rng, monkeypatch):
    """The hash path accumulates into ``min(capacity, _fast_capacity(n))`` rows when the voxels fit (zero-padded)
    and into ``capacity`` rows otherwise: with the bound forced to 64 rows (fresh compilations), a cloud of ~27
    voxels takes the bounded rows, one of ~270 the fallback, one with capacity 128 the fallback with overflow;
    each gives the numpy reference's voxels and exactly the outputs of the unforced path."""
    xyz, rgb = _random_cloud(rng)
    rgb = np.where(np.isfinite(xyz), rgb, 0)
    cloud = PointCloud.from_numpy(xyz, rgb)
    cfgs = [V.VoxelConfig(1.5), V.VoxelConfig(0.1), V.VoxelConfig(0.1, capacity=128)]
    base = [voxel_jit(cloud, cfg) for cfg in cfgs]  # 300 rows: the bound (4096) is the capacity itself
    monkeypatch.setattr(V, "_fast_capacity", lambda n: 64)
    forced = jax.jit(lambda c, k: V.voxel_down_sample(c, k))
    nv = []
    for cfg, b in zip(cfgs, base):
        g = forced(cloud, cfg)
        nv.append(int(g.num_voxels))
        for x, y in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert nv[0] <= 64 < nv[1] and nv[2] == 128 and bool(base[2].overflow)
    check_against_reference(forced(cloud, cfgs[0]), xyz, rgb, 1.5, "open3d")
    check_against_reference(forced(cloud, cfgs[1]), xyz, rgb, 0.1, "open3d")


@pytest.mark.parametrize("m", [1, 64, 65, 4096 + 3, 70_000])
def test_cumsum_matches_numpy(rng, m):
    x = (rng.uniform(size=m) < 0.3).astype(np.int32)
    np.testing.assert_array_equal(np.asarray(jax.jit(V._cumsum_i32)(jnp.asarray(x))), np.cumsum(x))


def test_cumsum_of_all_ones_fills_the_int8_blocks():
    """Every 64-wide block total is 64, the largest value the int8 second level takes."""
    x = np.ones(3 * 4096 + 5, np.int32)
    np.testing.assert_array_equal(np.asarray(jax.jit(V._cumsum_i32)(jnp.asarray(x))), np.cumsum(x))


@pytest.mark.parametrize("dims", [(165, 168, 268), (1290, 1290, 1290), (1, 1, 2**31 - 2**11 - 1),
                                  (2**31 - 2**11 - 1, 1, 1), (46340, 1, 46340)])
def test_decode_inverts_the_packed_key(rng, dims):
    """Each voxel's index is decoded from its packed key in float64: exact against ``np.unravel_index`` up to the
    largest box the key takes (2^31 - 2^11 cells), on random keys and on keys at every radix boundary."""
    total = int(np.prod(dims))
    assert total < V._KEY_LIMIT
    radix = [dims[1] * dims[2], dims[2], 1]
    edges = [k for r in radix for m in (1, 2, 7, dims[0] - 1) for k in (m * r - 1, m * r, m * r + 1)]
    keys = np.concatenate([rng.integers(0, total, 2000), [0, total - 1], edges])
    keys = keys[(keys >= 0) & (keys < total)].astype(np.int32)
    lo = np.array([3, -2, 5], np.int32)
    got = jax.jit(V._decode)(jnp.asarray(keys), jnp.asarray(lo), jnp.asarray(dims, jnp.int32))
    np.testing.assert_array_equal(np.asarray(got), np.stack(np.unravel_index(keys, dims), 1) + lo)


def test_unresolved_probing_falls_back_to_the_index_hash(monkeypatch):
    """The packed table's compacted rounds stop at the round tag's limit; a cloud left unresolved there takes the
    index hash instead (``packed`` False), with the reference's voxels: forced by capping the rounds at one (none
    after the first), on a cloud whose 43 collided points fit the compacted slots (``packed`` True uncapped)."""
    xyz, rgb = _random_cloud(np.random.default_rng(0))
    rgb = np.where(np.isfinite(xyz), rgb, 0)
    cloud = PointCloud.from_numpy(xyz, rgb)
    cfg = V.VoxelConfig(0.3)
    assert bool(voxel_jit(cloud, cfg).packed)
    monkeypatch.setattr(V, "_MAX_ROUNDS", 1)
    grid = jax.jit(lambda c, k: V.voxel_down_sample(c, k))(cloud, cfg)  # a fresh trace reads the cap
    assert not bool(grid.packed)
    check_against_reference(grid, xyz, rgb, 0.3, "open3d")


def test_odd_capacity_is_padded_to_an_even_one_with_the_same_outputs(rng):
    """A cloud with an odd number of rows is run padded with one invalid row (faster on XLA:CPU): its outputs keep
    the input's row counts and equal both the reference and the explicitly padded cloud's (outputs cut to n)."""
    xyz, rgb = _random_cloud(rng, n=301)
    rgb = np.where(np.isfinite(xyz), rgb, 0)
    cfg = V.VoxelConfig(0.1)
    grid = voxel_jit(PointCloud.from_numpy(xyz, rgb), cfg)
    assert grid.cloud.capacity == 301 and grid.point_voxel.shape == (301,) and bool(grid.packed)
    check_against_reference(grid, xyz, rgb, 0.1, "open3d")
    pad = voxel_jit(PointCloud.from_numpy(np.concatenate([xyz, np.full((1, 3), np.nan, np.float32)]),
                                          np.concatenate([rgb, np.zeros((1, 3), np.float32)])), cfg)
    np.testing.assert_array_equal(np.asarray(grid.point_voxel), np.asarray(pad.point_voxel)[:301])
    for a, b in zip(jax.tree_util.tree_leaves(grid.cloud) + [grid.counts, grid.voxel_index, grid.num_voxels],
                    jax.tree_util.tree_leaves(pad.cloud) + [pad.counts, pad.voxel_index, pad.num_voxels]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:301] if np.ndim(b) else np.asarray(b))


def test_vmap_equals_loop(rng):
    clouds = [PointCloud.from_numpy(*_random_cloud(rng)) for _ in range(3)]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *clouds)
    cfg = V.VoxelConfig(0.1)
    batched = jax.jit(jax.vmap(V.voxel_down_sample, in_axes=(0, None)))(stacked, cfg)
    for i, c in enumerate(clouds):
        single = voxel_jit(c, cfg)
        np.testing.assert_array_equal(np.asarray(batched.num_voxels[i]), np.asarray(single.num_voxels))
        np.testing.assert_allclose(np.asarray(batched.cloud.xyz[i]), np.asarray(single.cloud.xyz), atol=1e-6)


def test_capacity_overflow_and_degenerate_inputs(rng):
    xyz, rgb = _random_cloud(rng)
    cloud = PointCloud.from_numpy(xyz, rgb)
    small = voxel_jit(cloud, V.VoxelConfig(0.1, capacity=16))
    assert bool(small.overflow) and int(small.num_voxels) == 16 and small.cloud.capacity == 16
    assert np.isfinite(np.asarray(small.cloud.xyz)).all()
    # zero / NaN leaf and an all-invalid cloud: empty grid, nothing NaN
    for cfg, c in [(V.VoxelConfig(0.0), cloud), (V.VoxelConfig(float("nan")), cloud),
                   (V.VoxelConfig(0.1), PointCloud.from_numpy(np.full((300, 3), np.nan, np.float32), rgb))]:
        g = voxel_jit(c, cfg)
        assert int(g.num_voxels) == 0 and not np.asarray(g.cloud.valid).any()
        assert np.isfinite(np.asarray(g.cloud.xyz)).all() and np.isfinite(np.asarray(g.cloud.rgb)).all()
        assert (np.asarray(g.point_voxel) == -1).all()


def test_boundary_validation():
    cloud = PointCloud.from_numpy(np.zeros((5, 3), np.float32))
    with pytest.raises(ValueError, match="convention"):
        V.voxel_down_sample_checked(cloud, V.VoxelConfig(0.1, convention="octree"))
    with pytest.raises(ValueError, match="leaf"):
        V.voxel_down_sample_checked(cloud, V.VoxelConfig(0.0))
    with pytest.raises(ValueError, match="capacity"):
        V.voxel_down_sample_checked(cloud, V.VoxelConfig(0.1, capacity=0))
    with pytest.raises(ValueError, match="method"):
        V.voxel_down_sample_checked(cloud, V.VoxelConfig(0.1, method="octree"))
    with pytest.raises(ValueError, match="cloud"):
        V.voxel_down_sample_checked(np.zeros((5, 3)), V.VoxelConfig(0.1))
    assert V.round_capacity(1) == 4096 and V.round_capacity(4097) == 8192


def _open3d():
    try:
        import open3d as o3d
    except Exception as e:  # noqa: BLE001 - not installed (the bench extra) or libusb missing
        pytest.skip(f"open3d unavailable: {e}")
    return o3d


@pytest.mark.parametrize("name", ["five_people", "office1"])
def test_counts_and_centroids_match_open3d(real_clouds, name):
    """The Open3D convention against Open3D itself (a real peer, skipped without the bench extra): the same voxels
    (``voxel_down_sample_and_trace`` gives each voxel's points, so its count), centroids and colours."""
    o3d = _open3d()
    cloud = real_clouds[name]
    grid = voxel_jit(cloud, V.VoxelConfig(0.03))
    valid = np.asarray(cloud.valid)
    pts = np.asarray(cloud.xyz)[valid].astype(np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(np.asarray(cloud.rgb)[valid].astype(np.float64))
    # the traced variant takes the grid's corner itself: Open3D's voxel_down_sample uses min_bound - leaf / 2
    down, _, members = pc.voxel_down_sample_and_trace(0.03, pc.get_min_bound() - 0.015, pc.get_max_bound() + 0.015)
    assert len(down.points) == len(pc.voxel_down_sample(0.03).points)
    nv = int(grid.num_voxels)
    assert nv == len(down.points)
    vmin = pts.min(0) - 0.015

    def keyed(c):
        return np.floor((np.asarray(c, np.float64) - vmin) / 0.03).astype(np.int64)

    def order(k):
        return np.lexsort(k.T[::-1])

    k_fj, k_o3 = keyed(np.asarray(grid.cloud.xyz)[:nv]), keyed(down.points)
    a, b = order(k_fj), order(k_o3)
    np.testing.assert_array_equal(k_fj[a], k_o3[b])
    np.testing.assert_array_equal(np.asarray(grid.counts)[:nv][a], np.array([len(m) for m in members])[b])
    np.testing.assert_allclose(np.asarray(grid.cloud.xyz)[:nv][a], np.asarray(down.points)[b], atol=1e-5, rtol=0)
    np.testing.assert_allclose(np.asarray(grid.cloud.rgb)[:nv][a], np.asarray(down.colors)[b], atol=1e-5)
