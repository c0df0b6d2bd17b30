"""The native voxel-grid kernel (``floorjax/depth/native/voxel_grid.cc``, an XLA FFI custom call) against the
pure-XLA hash path it replaces on CPU: every integer / boolean output identical (memberships, rows, counts, indices,
``num_voxels``, ``overflow``, ``packed``), colours bit-identical, centroids within 2 ulp (XLA:CPU contracts some of
its ``corner = origin + index * leaf`` products into fused multiply-adds, lane by lane, which portable C++ cannot
reproduce; measured: at most 1 ulp, 2.4e-7 m, on the real clouds); the build's fallbacks, visible in
:func:`floorjax.depth.voxel.backend`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core.geometry import PointCloud
from floorjax.depth import native as N
from floorjax.depth import voxel as V

voxel_jit = jax.jit(V.voxel_down_sample)
BACKEND, WHY = V.backend()
needs_native = pytest.mark.skipif(BACKEND != "native", reason=f"native voxel kernel unavailable: {WHY}")


def xla_cfg(cfg: V.VoxelConfig) -> V.VoxelConfig:
    return V.VoxelConfig(cfg.leaf, convention=cfg.convention, capacity=cfg.capacity, leaf_lo=cfg.leaf_lo,
                         backend="xla")


def assert_same(a: V.VoxelGrid, b: V.VoxelGrid, scale: float = 2.0):
    """``a`` (native) equals ``b`` (XLA): exact but for the centroids, within 2 float32 ulp at the cloud's scale
    ``scale`` (m, its largest coordinate magnitude: the corner ``origin + index * leaf`` is rounded there)."""
    for name in ("counts", "voxel_index", "point_voxel", "num_voxels", "overflow", "range_ok", "packed"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)
    np.testing.assert_array_equal(np.asarray(a.cloud.valid), np.asarray(b.cloud.valid))
    assert (a.cloud.rgb is None) == (b.cloud.rgb is None)
    if a.cloud.rgb is not None:
        np.testing.assert_array_equal(np.asarray(a.cloud.rgb), np.asarray(b.cloud.rgb))
    x, y = np.asarray(a.cloud.xyz), np.asarray(b.cloud.xyz)
    assert x.shape == y.shape and np.isfinite(x).all()
    assert np.abs(x - y).max(initial=0.0) <= 2 * np.spacing(np.float32(scale)), np.abs(x - y).max()


def both(cloud, cfg):
    return voxel_jit(cloud, cfg), voxel_jit(cloud, xla_cfg(cfg))


def kinect_like(rng, n=600, rgb=True):
    """Whole-millimetre coordinates (many points exactly on 3 cm / 1 cm faces), some invalid and non-finite rows."""
    xyz = (rng.integers(-600, 1500, (n, 3)) / 1000.0).astype(np.float32)
    xyz[: n // 3] = (rng.integers(0, 8, (n // 3, 3)) * 0.03).astype(np.float32)  # points on the faces
    valid = rng.uniform(size=n) > 0.1
    xyz[rng.choice(n, 7, replace=False), rng.integers(0, 3, 7)] = np.nan
    xyz[rng.choice(n, 3, replace=False), 1] = np.inf
    col = rng.uniform(0, 1, (n, 3)).astype(np.float32) if rgb else None
    return PointCloud(jnp.asarray(xyz), jnp.asarray(valid), None if col is None else jnp.asarray(col))


def test_native_builds_where_a_compiler_exists():
    """On this image (g++ present) the kernel must build: a silent fallback would hide a broken build."""
    if N.disabled_by_env() or N._compiler() is None or jax.default_backend() != "cpu":
        pytest.skip(f"native kernel not expected here: {WHY}")
    assert BACKEND == "native", WHY


@needs_native
@pytest.mark.parametrize("name", ["five_people", "office1"])
def test_real_clouds_identical_to_xla(shared_data, name):
    from floorjax.io import load_pcd_cloud

    cloud = load_pcd_cloud(shared_data / "pcl" / f"{name}.pcd")
    scale = float(np.abs(cloud.to_numpy()).max())
    cfgs = [V.VoxelConfig(0.03)]
    if name == "five_people":
        cfgs.append(V.VoxelConfig(0.03, convention="pcl", capacity=20000))
    for cfg in cfgs:
        a, b = both(cloud, cfg)
        assert_same(a, b, scale)
        assert bool(a.packed) and (bool(a.overflow) == (cfg.capacity is not None))
    if name == "five_people":
        assert int(a.num_voxels) == 20000 and int(both(cloud, cfgs[0])[0].num_voxels) == 26658
    # the lowered program holds the custom call and none of the XLA path's scatters (platform_dependent lowers the
    # CPU branch only)
    hlo = voxel_jit.lower(cloud, V.VoxelConfig(0.03)).as_text()
    assert N.VOXEL_TARGET in hlo and "scatter" not in hlo


@needs_native
def test_synthetic_faces_invalid_overflow_odd():
    rng = np.random.default_rng(3)
    cloud = kinect_like(rng, n=601)  # odd: the XLA path pads it
    # (the leaf is traced: one compilation per convention / capacity and backend; colourless clouds: see below)
    for convention, leaf, cap in (("open3d", 0.03, None), ("open3d", 0.01, None), ("open3d", 0.03, 40),
                                  ("pcl", 0.01, 40), ("pcl", 0.03, 40)):
        a, b = both(cloud, V.VoxelConfig(leaf, convention=convention, capacity=cap))
        assert_same(a, b)
        assert bool(a.overflow) == (cap is not None) and int(a.num_voxels) == (cap or int(a.num_voxels))


@needs_native
def test_degenerate_inputs_and_the_packed_flag():
    rng = np.random.default_rng(4)
    cloud = kinect_like(rng, n=200)
    empty = PointCloud(cloud.xyz, jnp.zeros(200, bool), cloud.rgb)
    a, b = both(empty, V.VoxelConfig(0.03))
    assert_same(a, b)
    assert int(a.num_voxels) == 0 and not np.asarray(a.cloud.valid).any() and (np.asarray(a.point_voxel) == -1).all()
    for leaf in (0.0, -1.0, float("nan"), float("inf")):
        a, b = both(cloud, V.VoxelConfig(leaf))
        assert_same(a, b)
        assert int(a.num_voxels) == 0
    # a box too large for the packed key (two clusters 500 m apart at 1 cm) and a cloud with one voxel per point
    # (the XLA table's first round leaves too many points): ``packed`` False on both backends, same voxels
    far = np.asarray(cloud.xyz).copy()
    far[::2] += np.float32(500.0)
    a, b = both(PointCloud(jnp.asarray(far), cloud.valid, cloud.rgb), V.VoxelConfig(0.01))
    assert_same(a, b)
    assert not bool(a.packed)
    cells = rng.choice(40**3, 300, replace=False)
    lattice = (np.stack(np.unravel_index(cells, (40, 40, 40)), 1) * 0.1 + 0.02).astype(np.float32)
    a, b = both(PointCloud.from_numpy(lattice), V.VoxelConfig(0.1))  # (no colours)
    assert_same(a, b)
    assert int(a.num_voxels) == 300 and not bool(a.packed)


@needs_native
def test_vmap_over_clouds_and_leaves():
    rng = np.random.default_rng(5)
    clouds = [kinect_like(rng, n=300) for _ in range(3)]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *clouds)
    leaves = jnp.asarray([0.03, 0.05, 0.1], jnp.float32)

    def run(backend):
        def one(c, leaf):
            return V.voxel_down_sample(c, V.VoxelConfig(leaf, backend=backend))

        return jax.jit(jax.vmap(one))(batch, leaves)

    a, b = run("auto"), run("xla")
    for i in range(3):
        ai, bi = (jax.tree_util.tree_map(lambda x, i=i: x[i], g) for g in (a, b))
        assert_same(ai, bi)
        assert_same(ai, voxel_jit(clouds[i], V.VoxelConfig(leaves[i])))


@needs_native
def test_gradient_through_centroids_matches_xla():
    rng = np.random.default_rng(6)
    cloud = kinect_like(rng, n=200)
    xyz = jnp.where(jnp.isfinite(cloud.xyz), cloud.xyz, 0.0)
    w = jnp.asarray(rng.normal(size=(200, 3)), jnp.float32)

    def loss(x, backend):
        g = V.voxel_down_sample(PointCloud(x, cloud.valid, cloud.rgb), V.VoxelConfig(0.05, backend=backend))
        return jnp.sum(g.cloud.xyz * w) + jnp.sum(g.cloud.rgb * w)

    ga = jax.jit(jax.grad(lambda x: loss(x, "auto")))(xyz)
    gb = jax.jit(jax.grad(lambda x: loss(x, "xla")))(xyz)
    np.testing.assert_allclose(np.asarray(ga), np.asarray(gb), rtol=1e-5, atol=1e-6)
    assert np.abs(np.asarray(ga)).sum() > 0


def test_backend_config_is_validated():
    with pytest.raises(ValueError, match="backend"):
        V.validate(V.VoxelConfig(0.03, backend="gpu"))
    V.validate(V.VoxelConfig(0.03, backend="xla"))


_CHILD = textwrap.dedent("""
    import json
    import numpy as np
    from floorjax.depth import voxel as V
    from floorjax.core.geometry import PointCloud
    xyz = (np.random.default_rng(0).integers(-500, 1500, (300, 3)) / 1000.0).astype(np.float32)
    import jax
    g = jax.jit(V.voxel_down_sample)(PointCloud.from_numpy(xyz), V.VoxelConfig(0.03))
    print(json.dumps({"backend": V.backend(), "pv": np.asarray(g.point_voxel).tolist(),
                      "xyz": np.asarray(g.cloud.xyz).tolist()}))
""")


def test_no_native_env_gives_the_xla_backend_and_the_same_result():
    """``FLOORJAX_NO_NATIVE=1`` (in a child process: the choice is made once per process) selects the XLA path,
    says so, and gives this process's (native) voxels."""
    env = {**os.environ, "FLOORJAX_NO_NATIVE": "1"}
    out = subprocess.run([sys.executable, "-c", _CHILD], check=False, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["backend"] == ["xla", "FLOORJAX_NO_NATIVE is set"]
    xyz = (np.random.default_rng(0).integers(-500, 1500, (300, 3)) / 1000.0).astype(np.float32)
    g = voxel_jit(PointCloud.from_numpy(xyz), V.VoxelConfig(0.03))
    assert got["pv"] == np.asarray(g.point_voxel).tolist()
    np.testing.assert_allclose(np.asarray(got["xyz"], np.float32), np.asarray(g.cloud.xyz), rtol=0, atol=5e-7)


def test_broken_compiler_falls_back_visibly(tmp_path, monkeypatch):
    """A compiler that fails (``CXX=false``) on an empty cache: no library, the reason names the failed build."""
    monkeypatch.setenv("FLOORJAX_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CXX", "false")
    monkeypatch.delenv("FLOORJAX_NO_NATIVE", raising=False)
    ok, why = N.try_load(register=False)
    assert not ok and "build failed" in why, why
    assert not list(tmp_path.rglob("*.so"))
    monkeypatch.setenv("FLOORJAX_NO_NATIVE", "1")
    assert N.try_load(register=False) == (False, "FLOORJAX_NO_NATIVE is set")


def test_fresh_build_is_atomic_and_loads(tmp_path, monkeypatch):
    """A build into an empty cache leaves exactly the keyed library (the temporary was renamed onto it)."""
    if N._compiler() is None:
        pytest.skip("no C++ compiler")
    monkeypatch.setenv("FLOORJAX_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("FLOORJAX_NO_NATIVE", raising=False)
    ok, path = N.try_load(register=False)
    assert ok, path
    assert [p.name for p in (tmp_path / "native").iterdir()] == [N.library_path().name]
    assert path == str(N.library_path()) and N.library_path().parent == tmp_path / "native"


def test_planes_json_names_the_voxel_backend(shared_data, capsys, monkeypatch):
    """``floorjax planes --json`` carries ``voxel_backend`` with a voxel grid (the pin has ``"native"``), and on the
    fallback also its reason (forced here by making :func:`~floorjax.depth.voxel.backend` report it)."""
    from floorjax.cli import main

    argv = ["planes", str(shared_data / "pcl" / "sac_plane_test.pcd"), "--voxel", "0.05", "--max-planes", "1",
            "--distance", "0.03", "--json"]
    monkeypatch.setattr(V, "backend", lambda: ("xla", "FLOORJAX_NO_NATIVE is set"))
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["voxel_backend"] == "xla" and out["voxel_backend_reason"] == "FLOORJAX_NO_NATIVE is set"
    assert main(argv[:3] + ["0"] + argv[4:]) == 0  # no voxel grid: no key
    assert "voxel_backend" not in json.loads(capsys.readouterr().out)
