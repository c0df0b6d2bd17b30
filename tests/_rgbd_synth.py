"""Synthetic RGB-D frames shared by the RGB-D front-end tests (floorcal, band, ground edges, rgbd_localize).

One scene, one image size (160x120) and one jitted renderer, so the whole set compiles the ray caster once per
session; frames are cached by their arguments. The chessboard's squares are 12 cm so that OpenCV finds its
corners at this small size.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from floorjax import synth
from floorjax.core.pose import Pose2

W, H = 160, 120
HEIGHT_M, PITCH_DEG = 0.55, 25.0
SQUARE_M = 0.12


@functools.lru_cache(maxsize=None)
def scene():
    return synth.make_scene("room", 0, chessboard=True, square_m=SQUARE_M, board_distance_m=1.2)


@functools.lru_cache(maxsize=None)
def intrinsics():
    return synth.kinect_intrinsics(W, H)


@functools.lru_cache(maxsize=None)
def _render():
    return jax.jit(synth.render_frame)


@functools.lru_cache(maxsize=None)
def omap():
    return synth.occupancy_map(scene(), 0.05)


def path_poses(frames: int, stride: int, start: int = 0) -> np.ndarray:
    """``(t, 3)`` poses along the scene's path (heading along the path)."""
    path = np.asarray(scene().path, float)
    k = (start + np.arange(frames) * stride) % len(path)
    nxt = path[(k + 1) % len(path)] - path[k]
    return np.concatenate([path[k], np.arctan2(nxt[:, 1], nxt[:, 0])[:, None]], 1).astype(np.float32)


@functools.lru_cache(maxsize=None)
def frame(pose: tuple, pitch: float = PITCH_DEG, roll: float = 0.0, seed: int = 0, noise_free: bool = False):
    """A rendered :class:`~floorjax.synth.SynthFrame` (numpy-friendly: pose is a tuple)."""
    cfg = synth.RenderConfig.noise_free() if noise_free else synth.RenderConfig()
    ex = synth.CameraExtrinsics(HEIGHT_M, pitch, roll)
    return _render()(jax.random.key(seed), scene(), Pose2(jnp.asarray(pose, jnp.float32)), ex, intrinsics(), cfg)


def start_pose() -> tuple:
    return tuple(float(v) for v in path_poses(1, 1)[0])


def extrinsics(pitch: float = PITCH_DEG, roll: float = 0.0):
    return synth.CameraExtrinsics(HEIGHT_M, pitch, roll)
