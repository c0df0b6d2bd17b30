"""Dynamic threshold band + in-band RANSAC: floor kept under a simulated tilt (camera vibration), band vs a numpy
transcription, jit / vmap, degenerate input."""

from __future__ import annotations

import _rgbd_synth as S
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from floorjax import synth
from floorjax.core.camera import depth_to_points
from floorjax.core.geometry import Plane, PointCloud
from floorjax.core.mount import ground_frame
from floorjax.localize import band


@pytest.fixture(scope="module")
def calib():
    """The calibrated (nominal) floor: the rig at rest."""
    return ground_frame(synth.camera_extrinsics_to_floor_plane(S.HEIGHT_M, S.PITCH_DEG, 0.0))


def _cloud(f):
    xyz, valid = depth_to_points(f.depth, S.intrinsics())
    return PointCloud(xyz.reshape(-1, 3), valid.reshape(-1)), np.asarray((f.floor_mask & valid).reshape(-1))


@pytest.mark.parametrize("d_pitch,roll", [(3.0, 0.0), (-3.0, 2.0), (4.0, -2.0)])
def test_band_keeps_floor_under_tilt(calib, d_pitch, roll):
    """The camera vibrates (pitch off by 3-4 degrees, roll by 2) against the calibration: the dynamic band still
    holds the whole floor, the in-band RANSAC recovers the frame's true plane and the floor pixels; a fixed
    band (k = 0) would lose most of the floor."""
    f = S.frame(S.start_pose(), S.PITCH_DEG + d_pitch, roll)
    cloud, truth = _cloud(f)
    fn = jax.jit(band.true_ground_plane)
    res = fn(jax.random.key(0), cloud, calib, band.BandConfig())
    assert int(res.status) == band.STATUS_OK
    b, fl = np.asarray(res.band), np.asarray(res.floor)
    assert (b & truth).sum() / truth.sum() > 0.99  # measured 1.000
    assert (fl & truth).sum() / truth.sum() > 0.99  # measured 1.000
    assert (fl & truth).sum() / fl.sum() > 0.97  # measured 0.985 (wall feet within 2 cm of the floor)
    ang = np.degrees(np.arccos(min(1.0, abs(float(res.plane.normal @ f.floor_plane.normal)))))
    assert ang < 0.3 and abs(float(res.plane.offset - f.floor_plane.offset)) < 0.005
    assert abs(float(res.tilt_deg) - float(calib.plane.angle_to(f.floor_plane)) * 180 / np.pi) < 0.3
    fixed = fn(jax.random.key(0), cloud, calib, band.BandConfig(k=0.0))
    assert (np.asarray(fixed.band) & truth).sum() / truth.sum() < 0.5  # measured 0.22-0.43


def test_band_mask_matches_numpy(calib, rng):
    pts = rng.uniform([-3, -1, 0.3], [3, 1.5, 6], size=(500, 3)).astype(np.float32)
    valid = rng.random(500) > 0.1
    cfg = band.BandConfig(t0_m=0.05, k=0.08, max_range_m=4.0)
    got, r = jax.jit(band.band_mask)(jnp.asarray(pts), jnp.asarray(valid), calib, cfg)
    # numpy transcription: distance to the calibrated plane, horizontal range in the ground frame
    n, d = np.asarray(calib.plane.normal, np.float64), float(calib.plane.offset)
    s = pts @ n + d
    foot = -d * n
    rot = np.asarray(calib.rotation, np.float64)
    g = (pts - foot) @ rot.T
    rr = np.hypot(g[:, 0], g[:, 1])
    expect = valid & (np.abs(s) < 0.05 + 0.08 * rr) & (rr <= 4.0)
    assert_close(r, rr, atol=1e-5)
    assert (np.asarray(got) != expect).sum() <= 1  # float32 ties at the boundary
    assert expect.sum() > 20 and (~expect).sum() > 20


def test_true_ground_plane_jit_vmap(calib):
    frames = [S.frame(S.start_pose(), S.PITCH_DEG + dp, r) for dp, r in ((3.0, 0.0), (-3.0, 2.0))]
    clouds = [_cloud(f)[0] for f in frames]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *clouds)
    keys = jax.random.split(jax.random.key(1), 2)
    cfg = band.BandConfig()
    fn = jax.jit(band.true_ground_plane)
    batched = jax.jit(jax.vmap(band.true_ground_plane, in_axes=(0, 0, None, None)))(keys, stacked, calib, cfg)
    for i in range(2):
        one = fn(keys[i], clouds[i], calib, cfg)
        assert_close(batched.plane.normal[i], one.plane.normal, atol=1e-5)
        assert int(jnp.sum(batched.floor[i] != one.floor)) <= 2


def test_empty_and_invalid_input(calib):
    fn = jax.jit(band.true_ground_plane)
    n = S.H * S.W  # the frames' cloud size: the compiled program of the tilt test is reused
    empty = PointCloud(jnp.zeros((n, 3)), jnp.zeros(n, bool))
    res = fn(jax.random.key(0), empty, calib, band.BandConfig())
    assert int(res.status) == band.STATUS_FEW_BAND_POINTS
    assert_close(res.plane.normal, calib.plane.normal)
    assert int(res.num_floor) == 0 and np.isfinite(float(res.tilt_deg))
    # NaN rows marked valid are not usable
    nan = PointCloud(jnp.full((n, 3), jnp.nan), jnp.ones(n, bool))
    res = fn(jax.random.key(0), nan, calib, band.BandConfig())
    assert int(res.num_band) == 0 and np.all(np.isfinite(np.asarray(res.plane.normal)))
    with pytest.raises(ValueError, match="max_tilt_deg"):
        band.validate(band.BandConfig(max_tilt_deg=0.0))
    # a wall-only cloud (vertical plane) has no admissible hypothesis
    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n), np.full(n, 2.0)].astype(np.float32)
    res = fn(jax.random.key(0), PointCloud(jnp.asarray(wall), jnp.ones(n, bool)),
             ground_frame(Plane(jnp.array([0.0, -1.0, 0.0]), jnp.array(0.5))), band.BandConfig(k=1.0, t0_m=3.0))
    assert int(res.status) == band.STATUS_NO_HYPOTHESIS
