"""Ground edges: boundary vs shapely's concave hull, closing/boundary vs scipy.ndimage, FOV lines vs projection,
true-pose edges of a rendered room against the distance field, selection, jit / vmap."""

from __future__ import annotations

import _rgbd_synth as S
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi
import shapely
from helpers import assert_close

from floorjax import synth
from floorjax.core.camera import depth_to_points, project
from floorjax.core.mount import ground_frame
from floorjax.core.pose import Pose2
from floorjax.localize import distance_field as dfm
from floorjax.localize import ground_edges as ge


def _open_cfg(**kw):
    """No FOV / range / occlusion filtering: every boundary cell is an edge point."""
    base = dict(fov_margin_m=0.0, range_margin_m=0.0, min_depth_m=0.0, max_depth_m=1e3, drop_occluded=False,
                capacity=1024)
    return ge.EdgeConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def nominal_frame():
    return ground_frame(synth.camera_extrinsics_to_floor_plane(S.HEIGHT_M, S.PITCH_DEG, 0.0))


def test_boundary_matches_shapely_concave_hull(nominal_frame):
    """Dense points filling an L-shaped (concave) floor region: the grid boundary lies on shapely's concave hull
    and covers it."""
    rng = np.random.default_rng(3)
    poly = shapely.Polygon([(0.5, -1.5), (3.5, -1.5), (3.5, 0.0), (2.0, 0.0), (2.0, 1.5), (0.5, 1.5)])
    pts = rng.uniform([0.5, -1.5], [3.5, 1.5], size=(40000, 2))
    pts = pts[shapely.contains_xy(poly, pts[:, 0], pts[:, 1])]
    xyz = np.c_[pts, np.zeros(len(pts))].astype(np.float32)
    cfg = _open_cfg(splat="points")
    # eager: a jitted lambda closing over the frame here made the next test's jit of ground_edges fail with
    # "Execution supplied 14 arguments but compiled program expected 26" (jax 0.10 CPU; not reduced further)
    out = ge.extract_ground_edges(jnp.asarray(xyz), jnp.ones(len(xyz), bool), nominal_frame, S.intrinsics(), cfg)
    assert not bool(out.overflow)
    xy = np.asarray(out.edges.xy)[np.asarray(out.edges.valid)]
    hull = shapely.concave_hull(shapely.MultiPoint(pts), ratio=0.03)  # smaller ratios dig into sampling gaps
    ring = hull.exterior
    d_to_hull = shapely.distance(shapely.points(xy), ring)
    assert np.percentile(d_to_hull, 95) < 0.02 and d_to_hull.max() < 0.04, (np.percentile(d_to_hull, 95), d_to_hull.max())
    # and the other way: every hull vertex has an edge point near it (the boundary is closed, no gaps)
    hv = np.asarray(ring.coords)
    d_back = np.min(np.linalg.norm(hv[:, None] - xy[None], axis=-1), axis=1)
    assert d_back.max() < 0.05, d_back.max()
    # both against the true polygon's outline
    assert np.percentile(shapely.distance(shapely.points(xy), poly.exterior), 95) < 0.04


def test_closing_and_boundary_match_scipy(rng):
    g = ndi.binary_opening(rng.random((40, 50)) > 0.35, iterations=1)
    cfg = ge.EdgeConfig(grid_x=50, grid_y=40)
    s = np.ones((3, 3), bool)
    for iters in (1, 2):
        got = np.asarray(jax.jit(ge.close, static_argnums=1)(jnp.asarray(g), iters))
        ref = ndi.binary_erosion(ndi.binary_dilation(g, s, iterations=iters), s, iterations=iters, border_value=1)
        assert (got == ref).all()
    b, outward = ge.boundary_cells(jnp.asarray(g))
    cross = ndi.generate_binary_structure(2, 1)
    ref_b = g & ~ndi.binary_erosion(g, cross, border_value=0)
    assert (np.asarray(b) == ref_b).all()
    # the outward normal of a cell whose +x neighbour is empty (and the others full) points to +x
    sq = np.zeros((9, 9), bool)
    sq[2:7, 2:7] = True
    _, o = ge.boundary_cells(jnp.asarray(sq))
    assert_close(o[4, 6], jnp.array([1.0, 0.0]))
    assert_close(o[6, 4], jnp.array([0.0, 1.0]))
    del cfg


def test_select_is_an_even_subsample():
    mask = np.zeros(200, bool)
    mask[np.random.default_rng(1).choice(200, 37, replace=False)] = True
    xy = np.stack([np.arange(200), -np.arange(200)], 1).astype(np.float32)
    for cap in (64, 10):
        sel, valid, count = ge._select(jnp.asarray(mask), jnp.asarray(xy), cap)
        kept = np.flatnonzero(mask)
        take = kept if len(kept) <= cap else kept[(np.arange(cap) * len(kept) / cap).astype(int)]
        assert int(count) == 37 and int(valid.sum()) == min(37, cap)
        assert_close(np.asarray(sel)[np.asarray(valid)], xy[take])
        assert np.all(np.asarray(sel)[~np.asarray(valid)] == 0)


@pytest.mark.parametrize("pitch,roll", [(25.0, 0.0), (30.0, 4.0)])
def test_fov_lines_are_the_image_borders_on_the_ground(pitch, roll):
    plane = synth.camera_extrinsics_to_floor_plane(0.5, pitch, roll)
    fr = ground_frame(plane)
    intr = synth.kinect_intrinsics(160, 120)
    cfg = ge.EdgeConfig(border_px=0.0, min_depth_m=0.5, max_depth_m=4.0)
    lines = np.asarray(ge.fov_ground_lines(fr, intr, cfg), np.float64)
    for i, line in enumerate(lines):
        a, b, c = line
        # two points on the line a x + b y + c = 0, ahead of the camera
        xs = np.array([1.0, 2.5]) if abs(b) > abs(a) else None
        if xs is not None:
            pts = np.c_[xs, -(a * xs + c) / b]
        else:
            ys = np.array([-0.5, 0.5])
            pts = np.c_[-(b * ys + c) / a, ys]
        cam = np.asarray(fr.ground_to_cam(jnp.asarray(np.c_[pts, np.zeros(2)], jnp.float32)))
        uv, _ = project(jnp.asarray(cam), intr)
        uv = np.asarray(uv)
        expect = {0: ("u", -0.5), 1: ("u", 159.5), 2: ("v", -0.5), 3: ("v", 119.5)}
        if i < 4:
            ax, val = expect[i]
            col = 0 if ax == "u" else 1
            if np.all(cam[:, 2] > 0):  # the top border's line may lie behind the camera (above the horizon)
                assert_close(uv[:, col], np.full(2, val), atol=1e-2)
        else:
            assert_close(cam[:, 2], np.full(2, 0.5 if i == 4 else 4.0), atol=1e-4)


@pytest.fixture(scope="module")
def field():
    return dfm.DistanceField.from_map(S.omap(), max_distance=1.0)


def _truth_edges(depth, floor_mask, plane, cfg, mount):
    intr = S.intrinsics()
    xyz, valid = depth_to_points(depth, intr)
    fr = ground_frame(plane)
    out = ge.extract_ground_edges(fr.cam_to_ground(xyz), valid & floor_mask, fr, intr, cfg, depth=depth, mount=mount)
    return out, fr


_truth_edges_jit = jax.jit(_truth_edges)
_IDENTITY = Pose2(jnp.zeros(3))


def test_true_pose_edges_lie_on_the_map(field):
    """Edges of rendered frames (true floor pixels, true plane) at the true pose sit on walls / obstacle feet:
    eq.-2 cost per point near zero, and clearly higher at a wrong pose; FOV edges removed."""
    cfg = ge.EdgeConfig()
    fn = _truth_edges_jit
    poses = S.path_poses(3, 60)
    for p in poses:
        f = S.frame(tuple(float(v) for v in p))
        out, fr = fn(f.depth, f.floor_mask, f.floor_plane, cfg, _IDENTITY)
        v = np.asarray(out.edges.valid)
        assert v.sum() >= 20
        assert int(out.num_boundary) > int(out.num_kept)  # FOV / range edges were dropped
        d = np.asarray(dfm.point_distances(field, jnp.asarray(p), out.edges.xy))[v]
        # a point on a wall face costs half a cell (0.025 m): distances are to occupied cell centres
        assert d.mean() < 0.05 and np.percentile(d, 90) < 0.1, (d.mean(), np.percentile(d, 90))
        wrong = np.asarray(dfm.point_distances(field, jnp.asarray(p + np.array([0.3, -0.2, 0.08])), out.edges.xy))[v]
        assert wrong.mean() > 3 * d.mean() + 0.05
        # kept points are away from the FOV lines (robot frame = ground frame here: no mount offset)
        dist = np.asarray(ge._line_distance(ge.fov_ground_lines(fr, S.intrinsics(), cfg), out.edges.xy[None]))[0][v]
        assert dist[:, :4].min() >= float(cfg.fov_margin_m) - 1e-5


def test_mount_jit_vmap():
    cfg = ge.EdgeConfig()
    frames = [S.frame(tuple(float(v) for v in p)) for p in S.path_poses(2, 60)]
    mount = Pose2(jnp.array([0.2, -0.1, 0.3]))
    stack = lambda *a: jnp.stack(a)  # noqa: E731
    depths = stack(*[f.depth for f in frames])
    masks = stack(*[f.floor_mask for f in frames])
    planes = jax.tree_util.tree_map(stack, *[f.floor_plane for f in frames])
    batched, _ = jax.jit(jax.vmap(_truth_edges, in_axes=(0, 0, 0, None, None)))(depths, masks, planes, cfg, mount)
    for i, f in enumerate(frames):
        single, _ = _truth_edges_jit(f.depth, f.floor_mask, f.floor_plane, cfg, mount)
        assert (np.asarray(single.edges.valid) == np.asarray(batched.edges.valid[i])).all()
        assert_close(single.edges.xy, batched.edges.xy[i], atol=1e-5)
        plain, _ = _truth_edges_jit(f.depth, f.floor_mask, f.floor_plane, cfg, _IDENTITY)
        assert_close(mount.apply(plain.edges.xy) * plain.edges.valid[:, None], single.edges.xy, atol=1e-5)


def test_empty_floor_and_bad_input(nominal_frame):
    cfg = ge.EdgeConfig(capacity=16, grid_x=8, grid_y=8)
    out = jax.jit(lambda p, m: ge.extract_ground_edges(p, m, nominal_frame, S.intrinsics(), cfg))(
        jnp.zeros((12, 16, 3)), jnp.zeros((12, 16), bool))
    assert int(out.edges.num_valid) == 0 and np.all(np.asarray(out.edges.xy) == 0)
    with pytest.raises(ValueError, match="points_g"):
        ge.extract_ground_edges(jnp.zeros((12, 2)), jnp.zeros(12, bool), nominal_frame, S.intrinsics(), cfg)
    with pytest.raises(ValueError, match="mask"):
        ge.extract_ground_edges(jnp.zeros((12, 3)), jnp.zeros(11, bool), nominal_frame, S.intrinsics(), cfg)
    with pytest.raises(ValueError, match="splat"):
        ge.validate(ge.EdgeConfig(splat="hull"))
