"""Avoidance commands from hand-made filtered matrices (0 floor / 1 not floor, bottom row nearest)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from floorjax.pcam import avoidance

CFG = avoidance.AvoidanceConfig()
R, C = 10, 5


def _fm(blocks):
    """FM with obstacles: ``blocks`` = list of (row, col) obstacle cells."""
    fm = np.zeros((R, C), np.int8)
    for r, c in blocks:
        fm[r, c] = 1
    return fm


def _reference_free(fm):
    out = []
    for j in range(fm.shape[1]):
        n = 0
        for i in range(fm.shape[0] - 1, -1, -1):
            if fm[i, j]:
                break
            n += 1
        out.append(n)
    return np.array(out)


def test_free_distance_matches_loop(rng):
    for _ in range(5):
        fm = (rng.uniform(size=(R, C)) < 0.2).astype(np.int8)
        np.testing.assert_array_equal(np.asarray(avoidance.free_distance(fm)), _reference_free(fm))


def test_clear_floor_full_speed_straight():
    cmd = avoidance.command(_fm([]), CFG)
    np.testing.assert_array_equal(np.asarray(cmd.free_distance), [R] * C)
    assert int(cmd.target_column) == C // 2 and abs(float(cmd.steer_rad)) < 1e-6
    assert_close(cmd.speed_mps, 0.25)
    assert not bool(cmd.blocked)


def test_obstacle_ahead_steers_to_free_side_and_slows():
    # centre column blocked 3 cells ahead, left columns also blocked, right-most column free
    fm = _fm([(R - 4, 2), (R - 2, 0), (R - 3, 1), (R - 5, 3)])
    cmd = avoidance.command(fm, CFG)
    assert int(cmd.target_column) == 4
    assert float(cmd.steer_rad) < 0  # free space on the right: turn right (negative yaw)
    fov = float(CFG.fov_rad)
    assert_close(cmd.steer_rad, -np.arctan(2 * 0.4 * np.tan(fov / 2)))
    d = 3 / R
    want = 0.25 * np.clip((d - 0.15) / (0.6 - 0.15), 0, 1)
    assert_close(cmd.speed_mps, want)
    # mirror image: turn left
    assert float(avoidance.command(fm[:, ::-1], CFG).steer_rad) > 0


def test_blocked_stops_and_ties_prefer_centre():
    fm = _fm([(R - 1, 2), (R - 6, 0), (R - 6, 4), (R - 6, 1), (R - 6, 3)])
    cmd = avoidance.command(fm, CFG)
    assert bool(cmd.blocked) and float(cmd.speed_mps) == 0.0
    assert int(cmd.target_column) in (1, 3)  # the free columns nearest the centre
    # all obstacles: stop, go straight
    cmd = avoidance.command(np.ones((R, C), np.int8), CFG)
    assert float(cmd.speed_mps) == 0.0 and int(cmd.target_column) == 2


def test_corridor_width_and_speed_monotone():
    fm = _fm([(R - 3, 1)])
    narrow = avoidance.command(fm, CFG)
    wide = avoidance.command(fm, avoidance.AvoidanceConfig(corridor=1))
    assert float(narrow.speed_mps) == 0.25 and float(wide.speed_mps) < 0.25
    speeds = [float(avoidance.command(_fm([(R - k, 2)]), CFG).speed_mps) for k in range(1, R + 1)]
    assert np.all(np.diff(speeds) >= 0) and speeds[0] == 0.0 and speeds[-1] == 0.25


def test_jit_and_vmap(rng):
    fms = (rng.uniform(size=(6, R, C)) < 0.25).astype(np.int8)
    batched = jax.jit(jax.vmap(avoidance.command, in_axes=(0, None)))(jnp.asarray(fms), CFG)
    for k in range(len(fms)):
        one = avoidance.command(fms[k], CFG)
        for a, b in zip(one, batched):
            assert_close(np.asarray(a, np.float32), np.asarray(b[k], np.float32))


def test_bad_input():
    with pytest.raises(ValueError, match="rank"):
        avoidance.validate(np.zeros((3,), np.int8), CFG)
    with pytest.raises(ValueError, match="dtype"):
        avoidance.validate(np.zeros((3, 3), np.float32), CFG)
    with pytest.raises(ValueError, match="stop_fraction"):
        avoidance.validate(np.zeros((3, 3), np.int8), avoidance.AvoidanceConfig(stop_fraction=2.0))
