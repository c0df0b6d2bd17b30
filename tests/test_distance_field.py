"""Distance field: cv2 distance transform vs scipy EDT, bilinear lookup vs scipy map_coordinates, nearest lookup vs
numpy cell indexing, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from scipy import ndimage

from floorjax.core.occupancy import OccupancyMap
from floorjax.core.pose import Pose2
from floorjax.localize.distance_field import (
    DistanceField,
    edge_cost,
    lookup,
    lookup_nearest,
    point_distances,
)

RES = 0.1
ORIGIN = (-1.3, 0.7, 0.0)


def _random_map(rng, h=23, w=31, p=0.04):
    grid = np.where(rng.random((h, w)) < p, 1, 0).astype(np.int8)
    grid[rng.random((h, w)) < 0.1] = -1  # unknown cells count as not occupied
    grid[5, 7] = 1
    return OccupancyMap(jnp.asarray(grid), RES, ORIGIN)


@pytest.fixture(scope="module")
def field_and_map():
    omap = _random_map(np.random.default_rng(3))
    return DistanceField.from_map(omap), omap


def test_distance_transform_matches_scipy_edt(field_and_map):
    field, omap = field_and_map
    occ = np.asarray(omap.grid) == 1
    ref = ndimage.distance_transform_edt(~occ) * RES  # distance to the nearest occupied cell centre
    assert_close(field.distance, ref, atol=1e-4, rtol=1e-5)
    assert float(field.max_distance) == pytest.approx(ref.max(), abs=1e-5)
    assert bool(field.has_occupied)


def test_lookup_matches_scipy_map_coordinates(field_and_map, rng):
    field, omap = field_and_map
    h, w = field.shape
    # points over the whole map extent, border half-cells included (scipy mode="nearest" clamps like us)
    xy = np.stack([rng.uniform(ORIGIN[0], ORIGIN[0] + w * RES, 500), rng.uniform(ORIGIN[1], ORIGIN[1] + h * RES, 500)], -1)
    u = (xy[:, 0] - ORIGIN[0]) / RES - 0.5
    v = (xy[:, 1] - ORIGIN[1]) / RES - 0.5
    ref = ndimage.map_coordinates(np.asarray(field.distance, np.float64), [v, u], order=1, mode="nearest")
    got = lookup(field, jnp.asarray(xy, jnp.float32))
    assert_close(got, ref, atol=2e-5, rtol=1e-4)
    # cell centres return the grid values exactly
    iy, ix = rng.integers(0, h, 20), rng.integers(0, w, 20)
    centres = omap.cell_to_world(jnp.stack([ix, iy], -1))
    assert_close(lookup(field, centres), np.asarray(field.distance)[iy, ix], atol=1e-5)


def test_off_map_and_nonfinite_points_cost_max_distance(field_and_map):
    field, _ = field_and_map
    h, w = field.shape
    pts = jnp.array([[ORIGIN[0] - 0.06, ORIGIN[1] + 1.0], [ORIGIN[0] + w * RES + 0.01, ORIGIN[1] + 1.0],
                     [ORIGIN[0] + 1.0, ORIGIN[1] - 5.0], [1e9, 1e9], [jnp.nan, 0.0], [jnp.inf, 1.0]], jnp.float32)
    assert_close(lookup(field, pts), np.full(6, float(field.max_distance)))
    # an eq. 2 cost of points all off the map is n * max_distance; masked points cost nothing
    pose = jnp.array([100.0, 100.0, 0.3])
    xy = jnp.array([[1.0, 0.0], [2.0, 1.0], [0.5, -0.5]])
    assert_close(edge_cost(field, pose, xy, jnp.array([True, True, False])), 2 * float(field.max_distance))
    assert float(edge_cost(field, pose, xy, jnp.zeros(3, bool))) == 0.0


def test_map_without_occupied_cells():
    omap = OccupancyMap(jnp.zeros((6, 8), jnp.int8), 0.5, (0.0, 0.0, 0.0))
    f = DistanceField.from_map(omap)
    assert not bool(f.has_occupied)
    assert np.all(np.asarray(f.distance) == float(f.max_distance))
    assert float(f.max_distance) == pytest.approx(np.hypot(6, 8) * 0.5)
    assert np.isfinite(float(lookup(f, jnp.array([1.0, 1.0]))))


def test_max_distance_cap(field_and_map):
    _, omap = field_and_map
    f = DistanceField.from_map(omap, max_distance=0.25)
    assert float(np.asarray(f.distance).max()) <= 0.25 + 1e-7
    assert float(lookup(f, jnp.array([1e3, 0.0]))) == pytest.approx(0.25)


def test_bad_input():
    with pytest.raises(ValueError, match="2x2"):
        DistanceField.from_map(OccupancyMap(jnp.ones((1, 5), jnp.int8), 0.1, (0, 0, 0)))
    with pytest.raises(ValueError, match="theta"):
        DistanceField.from_map(OccupancyMap(jnp.ones((4, 5), jnp.int8), 0.1, (0, 0, 0.3)))
    with pytest.raises(ValueError, match="max_distance"):
        DistanceField.from_map(OccupancyMap(jnp.ones((4, 5), jnp.int8), 0.1, (0, 0, 0)), max_distance=-1.0)


def test_cost_gradient_matches_finite_differences(field_and_map, rng):
    """Eq. 2 is differentiable in the pose: jacfwd == jacrev == central differences (x64, off the cell kinks)."""
    field32, _ = field_and_map
    xy = rng.uniform(-1.0, 1.0, (12, 2))
    valid = np.ones(12, bool)
    valid[-2:] = False
    with jax.enable_x64(True):
        field = DistanceField(jnp.asarray(np.asarray(field32.distance), jnp.float64), jnp.asarray(RES, jnp.float64),
                              jnp.asarray(ORIGIN[:2], jnp.float64), jnp.asarray(float(field32.max_distance), jnp.float64),
                              field32.has_occupied)
        fn = lambda p: edge_cost(field, p, jnp.asarray(xy), jnp.asarray(valid))
        for pose in ([0.9, 1.6, 0.4], [1.4, 1.1, -2.0]):
            pose = jnp.asarray(pose, jnp.float64)
            g_rev = np.asarray(jax.grad(fn)(pose))
            g_fwd = np.asarray(jax.jacfwd(fn)(pose))
            eps = 1e-7
            fd = np.array([(fn(pose + eps * e) - fn(pose - eps * e)) / (2 * eps) for e in np.eye(3)])
            assert np.all(np.isfinite(g_rev)) and np.abs(g_rev).max() > 0
            np.testing.assert_allclose(g_rev, g_fwd, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(g_rev, fd, rtol=1e-5, atol=1e-6)
    # float32 gradients are finite even off the map and at NaN-free degenerate points
    g = jax.grad(lambda p: edge_cost(field32, p, jnp.asarray(xy, jnp.float32), jnp.asarray(valid)))
    assert np.all(np.isfinite(np.asarray(g(jnp.array([1e4, 0.0, 0.0])))))


def test_jit_eager_and_vmap_loop(field_and_map, rng):
    field, _ = field_and_map
    poses = jnp.asarray(np.c_[rng.uniform(0, 2, 7), rng.uniform(1, 3, 7), rng.uniform(-3, 3, 7)], jnp.float32)
    xy = jnp.asarray(rng.uniform(-1, 1, (9, 2)), jnp.float32)
    eager = point_distances(field, poses, xy)
    assert_close(jax.jit(point_distances)(field, poses, xy), eager, atol=1e-6)
    loop = np.stack([np.asarray(point_distances(field, poses[i], xy)) for i in range(7)])
    assert_close(jax.vmap(point_distances, (None, 0, None))(field, poses, xy), loop, atol=1e-6)
    # the world points (Pose2.apply_many) agree with a numpy rotation + translation
    c, s = np.cos(np.asarray(poses[:, 2])), np.sin(np.asarray(poses[:, 2]))
    ref = np.stack([c[:, None] * xy[:, 0] - s[:, None] * xy[:, 1] + poses[:, :1],
                    s[:, None] * xy[:, 0] + c[:, None] * xy[:, 1] + poses[:, 1:2]], -1)
    assert_close(Pose2(poses).apply_many(xy), ref, atol=1e-5)


def test_nearest_lookup_reads_the_containing_cell(field_and_map, rng):
    """``lookup_nearest`` == numpy ``distance[floor(v), floor(u)]`` of the cell containing the point; off-map and
    non-finite points cost max_distance; at cell centres it equals the bilinear lookup; its gradient is 0."""
    field, omap = field_and_map
    h, w = field.shape
    d = np.asarray(field.distance)
    xy = np.stack([rng.uniform(ORIGIN[0] - 0.3, ORIGIN[0] + w * RES + 0.3, 400),
                   rng.uniform(ORIGIN[1] - 0.3, ORIGIN[1] + h * RES + 0.3, 400)], -1)
    ix = np.floor((xy[:, 0] - ORIGIN[0]) / RES).astype(int)
    iy = np.floor((xy[:, 1] - ORIGIN[1]) / RES).astype(int)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    assert 0 < inside.sum() < len(xy)  # both cases exercised
    ref = np.where(inside, d[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)], float(field.max_distance))
    # keep the points away from cell boundaries (float32 rounding may pick either cell there)
    frac = np.stack([(xy[:, 0] - ORIGIN[0]) / RES % 1, (xy[:, 1] - ORIGIN[1]) / RES % 1], -1)
    ok = np.all((frac > 1e-3) & (frac < 1 - 1e-3), axis=1)
    got = np.asarray(lookup_nearest(field, jnp.asarray(xy, jnp.float32)))
    np.testing.assert_array_equal(got[ok], ref[ok].astype(np.float32))
    bad = jnp.array([[jnp.nan, 0.0], [jnp.inf, 1.0]], jnp.float32)
    assert_close(lookup_nearest(field, bad), np.full(2, float(field.max_distance)))
    iy, ix = rng.integers(0, h, 20), rng.integers(0, w, 20)
    centres = omap.cell_to_world(jnp.stack([ix, iy], -1))
    assert_close(lookup_nearest(field, centres), lookup(field, centres), atol=1e-5)
    g = jax.grad(lambda p: jnp.sum(lookup_nearest(field, p)))(jnp.asarray(xy[:5], jnp.float32))
    assert np.all(np.asarray(g) == 0.0)
    # within the 1-Lipschitz bound of the bilinear value
    both = np.abs(got - np.asarray(lookup(field, jnp.asarray(xy, jnp.float32))))[inside]
    assert both.max() <= RES * np.sqrt(2) + 1e-5
    # through point_distances
    pose = jnp.array([0.4, 1.2, 0.3])
    pts = jnp.asarray(rng.uniform(-0.5, 0.5, (6, 2)), jnp.float32)
    assert_close(point_distances(field, pose, pts, interpolation="nearest"),
                 lookup_nearest(field, Pose2(pose).apply_many(pts)))
    with pytest.raises(ValueError, match="interpolation"):
        point_distances(field, pose, pts, interpolation="cubic")


def test_row_pairs_layout_follows_the_field_and_lookup_is_four_corner_bilinear(field_and_map, rng):
    """Issue 14: ``pairs`` holds each cell and its right neighbour (the last column pairs with itself), is rebuilt
    whenever the field is (``dataclasses.replace`` too), and the two-gather lookup equals a numpy four-corner
    bilinear interpolation of ``distance`` exactly (float32, same formula) at random interior points."""
    import dataclasses

    field, _ = field_and_map
    d = np.asarray(field.distance)
    pairs = np.asarray(field.pairs)
    assert pairs.dtype == np.complex64 and pairs.shape == d.shape
    np.testing.assert_array_equal(pairs.real, d)
    np.testing.assert_array_equal(pairs.imag, np.concatenate([d[:, 1:], d[:, -1:]], 1))
    other = dataclasses.replace(field, distance=jnp.asarray(d[::-1].copy()))
    np.testing.assert_array_equal(np.asarray(other.pairs).real, d[::-1])
    h, w = d.shape
    u = rng.uniform(0, w - 1.001, 300).astype(np.float32)  # continuous cell coordinates (centres at integers)
    v = rng.uniform(0, h - 1.001, 300).astype(np.float32)
    xy = np.stack([(u + 0.5) * RES + ORIGIN[0], (v + 0.5) * RES + ORIGIN[1]], -1).astype(np.float32)
    uu = ((xy[:, 0] - np.float32(ORIGIN[0])) / np.float32(RES) - np.float32(0.5)).astype(np.float32)
    vv = ((xy[:, 1] - np.float32(ORIGIN[1])) / np.float32(RES) - np.float32(0.5)).astype(np.float32)
    iu, iv = np.clip(np.floor(uu), 0, w - 2).astype(int), np.clip(np.floor(vv), 0, h - 2).astype(int)
    fu, fv = uu - iu, vv - iv
    ref = ((d[iv, iu] * (1 - fu) + d[iv, iu + 1] * fu) * (1 - fv)
           + (d[iv + 1, iu] * (1 - fu) + d[iv + 1, iu + 1] * fu) * fv)
    assert_close(lookup(field, jnp.asarray(xy)), ref, atol=2e-6)


def _four_corner_lookup(field, xy):
    """The bilinear lookup written as four scalar gathers of ``distance`` (the formula before issue 14's complex
    row interpolation), for the bit-for-bit check below."""
    h, w = field.distance.shape
    u = (xy[..., 0] - field.origin[0]) / field.resolution - 0.5
    v = (xy[..., 1] - field.origin[1]) / field.resolution - 0.5
    inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    u, v = jnp.where(inside, u, 0.0), jnp.where(inside, v, 0.0)
    iu, iv = jnp.clip(jnp.floor(u), 0, w - 2), jnp.clip(jnp.floor(v), 0, h - 2)
    fu, fv = jnp.clip(u - iu, 0.0, 1.0), jnp.clip(v - iv, 0.0, 1.0)
    i = iv.astype(jnp.int32) * w + iu.astype(jnp.int32)
    f = field.distance.reshape(-1)
    top = f[i] * (1 - fu) + f[i + 1] * fu
    bot = f[i + w] * (1 - fu) + f[i + w + 1] * fu
    return jnp.where(inside, top * (1 - fv) + bot * fv, field.max_distance)


_lookup_jit = jax.jit(lookup)
_four_corner_jit = jax.jit(_four_corner_lookup)


def test_complex_row_interpolation_equals_four_corner_formula_bit_for_bit(field_and_map, rng):
    """Issue 14: the row interpolation as one complex product ``real(pair * (1 - fu - i fu))`` gives the same float32
    values as the four-gather formula, bit for bit under jit (the particle filter's resampling indices depend on
    them), off-map and edge points included; its gradient in the points equals the formula's."""
    field, _ = field_and_map
    h, w = field.shape
    xy = np.stack([rng.uniform(ORIGIN[0] - 0.3, ORIGIN[0] + w * RES + 0.3, 4000),
                   rng.uniform(ORIGIN[1] - 0.3, ORIGIN[1] + h * RES + 0.3, 4000)], -1).astype(np.float32)
    xy[:5] = [[ORIGIN[0], ORIGIN[1]], [ORIGIN[0] + w * RES, ORIGIN[1] + h * RES], [np.nan, 0.0],
              [ORIGIN[0] + 0.5 * RES, ORIGIN[1] + 0.5 * RES], [ORIGIN[0] + (w - 0.5) * RES, ORIGIN[1] + 1.0]]
    np.testing.assert_array_equal(np.asarray(_lookup_jit(field, jnp.asarray(xy))),
                                  np.asarray(_four_corner_jit(field, jnp.asarray(xy))))
    pts = jnp.asarray(xy[5:200])
    g = jax.grad(lambda p: jnp.sum(lookup(field, p)))(pts)
    g_ref = jax.grad(lambda p: jnp.sum(_four_corner_lookup(field, p)))(pts)
    assert_close(g, g_ref, atol=1e-5)
