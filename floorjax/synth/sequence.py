"""Sequences of synthetic frames along a trajectory, with ground-truth poses and noisy odometry.

Poses follow the scene's closed ``path`` (world frame) at a constant spacing; headings are the path's tangent.
Odometry is :func:`floorjax.core.odometry.noisy_odometry` (the standard odometry motion model, rot1 - trans - rot2,
with standard-deviation coefficients ``alphas``; the model is written in :mod:`floorjax.core.odometry`) applied to
consecutive true poses. Frames are rendered with ``lax.map`` over the poses (one frame at a time, rays chunked
inside), so memory stays bounded for long sequences."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from floorjax.core.camera import Intrinsics
from floorjax.core.mount import CameraExtrinsics
from floorjax.core.odometry import Odometry, noisy_odometry
from floorjax.core.pose import Pose2
from floorjax.synth.render import RenderConfig, SynthFrame, render_frame
from floorjax.synth.scene import Scene

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731


#: default odometry noise of synthetic sequences, ``(a1, a2, a3, a4)`` of :mod:`floorjax.core.odometry`
#: (rad/rad, rad/m, m/m, m/rad, standard-deviation coefficients)
ODOMETRY_ALPHAS = (0.05, 0.02, 0.05, 0.01)


class ExtrinsicsJitter(eqx.Module):
    """Per-frame vibration of the camera mount (Gaussian standard deviations, array leaves):
    ``height_m`` (m), ``pitch_deg``, ``roll_deg`` (degrees). Zero = a rigid mount."""

    height_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    pitch_deg: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    roll_deg: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)


def path_poses(scene: Scene, n_frames: int, *, step_m: float = 0.1, start_m: float = 0.0) -> Pose2:
    """``n_frames`` robot poses along the scene's closed path, ``step_m`` apart (arc length), from ``start_m``.

    The path wraps around (longer sequences loop). Heading = direction of the path's central difference over
    +-5 cm. ``n_frames`` is static; ``step_m``/``start_m`` may be traced. Returns ``Pose2`` with ``xyt (t, 3)``.
    """
    path = scene.path
    nxt = jnp.roll(path, -1, axis=0)
    seg = jnp.linalg.norm(nxt - path, axis=1)
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    total = cum[-1]

    def point(s):
        s = jnp.mod(s, total)
        i = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, path.shape[0] - 1)
        f = (s - cum[i]) / jnp.where(seg[i] > 0, seg[i], 1.0)
        return path[i] + f * (nxt[i] - path[i])

    s = start_m + step_m * jnp.arange(n_frames, dtype=jnp.float32)
    p = jax.vmap(point)(s)
    ahead = jax.vmap(point)(s + 0.05)
    behind = jax.vmap(point)(s - 0.05)
    th = jnp.arctan2(ahead[:, 1] - behind[:, 1], ahead[:, 0] - behind[:, 0])
    return Pose2(jnp.concatenate([p, th[:, None]], axis=1))


def jitter_extrinsics(key, extrinsics: CameraExtrinsics, jitter: ExtrinsicsJitter, n_frames: int) -> CameraExtrinsics:
    """Per-frame extrinsics ``(t,)`` leaves: the nominal mount plus Gaussian vibration (``n_frames`` static)."""
    e = jax.random.normal(key, (n_frames, 3))
    b = lambda v: jnp.broadcast_to(v, (n_frames,))  # noqa: E731
    return CameraExtrinsics(
        height_m=extrinsics.height_m + jitter.height_m * e[:, 0],
        pitch_deg=extrinsics.pitch_deg + jitter.pitch_deg * e[:, 1],
        roll_deg=extrinsics.roll_deg + jitter.roll_deg * e[:, 2],
        yaw_deg=b(extrinsics.yaw_deg), x_m=b(extrinsics.x_m), y_m=b(extrinsics.y_m),
    )


def render_frames(
    key, scene: Scene, poses: Pose2, extrinsics: CameraExtrinsics, intr: Intrinsics, cfg: RenderConfig
) -> SynthFrame:
    """Render ``t`` frames (``lax.map`` over poses; pure, wrap in ``jax.jit``).

    Args:
      key: PRNG key, split into one key per frame (frame ``k`` uses ``jax.random.split(key, t)[k]``).
      poses: ``Pose2 (t, 3)``.
      extrinsics: per-frame ``(t,)`` leaves, or unbatched (the same mount for every frame).
    Returns:
      stacked :class:`SynthFrame` (leading axis ``t``).
    """
    t = poses.xyt.shape[0]
    keys = jax.random.split(key, t)
    ex = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (t,)), extrinsics)
    return jax.lax.map(lambda a: render_frame(a[0], scene, Pose2(a[1]), a[2], intr, cfg), (keys, poses.xyt, ex))


class SynthSequence(eqx.Module):
    """A rendered sequence with ground truth.

    Fields:
      frames: stacked :class:`SynthFrame` ``(t, ...)``.
      poses: true robot poses ``Pose2 (t, 3)`` (world).
      odometry: :class:`~floorjax.core.odometry.Odometry` (noisy increments and dead-reckoned poses).
      timestamps: ``(t,)`` float32 seconds.
      extrinsics: per-frame camera mount ``(t,)`` (the nominal one plus any jitter).
      nominal_extrinsics: the mount without jitter.
      scene, intrinsics, render_config: what was rendered and how.
      scene_kind, seed: provenance (static metadata).
    """

    frames: SynthFrame
    poses: Pose2
    odometry: Odometry
    timestamps: Float[Array, " t"]
    extrinsics: CameraExtrinsics
    nominal_extrinsics: CameraExtrinsics
    scene: Scene
    intrinsics: Intrinsics
    render_config: RenderConfig
    scene_kind: str = eqx.field(static=True, default="custom")
    seed: int = eqx.field(static=True, default=0)

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])


_render_frames_jit = jax.jit(render_frames)
_odometry_jit = jax.jit(noisy_odometry)
_path_poses_jit = jax.jit(path_poses, static_argnums=(1,))


def make_sequence(
    key,
    scene: Scene,
    n_frames: int,
    *,
    intrinsics: Intrinsics,
    extrinsics: CameraExtrinsics | None = None,
    cfg: RenderConfig | None = None,
    step_m: float = 0.1,
    dt_s: float = 0.2,
    start_m: float = 0.0,
    odometry_alphas=ODOMETRY_ALPHAS,
    jitter: ExtrinsicsJitter | None = None,
    scene_kind: str = "custom",
    seed: int = 0,
) -> SynthSequence:
    """Render ``n_frames`` along the scene's path (host-level convenience; compiles the renderer once per image
    size and scene structure).

    Args:
      key: PRNG key; split into keys for rendering noise, odometry noise and mount jitter.
      scene: from :func:`~floorjax.synth.make_scene` or :func:`~floorjax.synth.build_scene`.
      n_frames: number of frames (>= 1).
      intrinsics: the camera (``width x height`` image).
      extrinsics: camera mount (default :class:`CameraExtrinsics` (): 0.5 m high, 20 degrees down).
      cfg: :class:`RenderConfig` (default sensor noise).
      step_m: path spacing between frames (m); ``dt_s``: time between frames (s), timestamps ``k * dt_s``.
      start_m: arc length of the first pose along the path.
      odometry_alphas: ``(4,)`` odometry-noise coefficients of :mod:`floorjax.core.odometry` (default
        :data:`ODOMETRY_ALPHAS`); ``jitter``: :class:`ExtrinsicsJitter` (default none).
      scene_kind, seed: recorded in the result (and in ``meta.json`` by the writer).
    """
    if n_frames < 1:
        raise ValueError(f"n_frames: expected >= 1, got {n_frames}")
    if not dt_s > 0:
        raise ValueError(f"dt_s: expected > 0, got {dt_s}")
    extrinsics = CameraExtrinsics() if extrinsics is None else extrinsics
    cfg = RenderConfig() if cfg is None else cfg
    jitter = ExtrinsicsJitter() if jitter is None else jitter
    k_render, k_odom, k_jit = jax.random.split(key, 3)
    poses = _path_poses_jit(scene, int(n_frames), step_m=step_m, start_m=start_m)
    ex = jax.jit(jitter_extrinsics, static_argnums=(3,))(k_jit, extrinsics, jitter, int(n_frames))
    frames = _render_frames_jit(k_render, scene, poses, ex, intrinsics, cfg)
    odom = _odometry_jit(k_odom, poses, jnp.asarray(odometry_alphas, jnp.float32))
    ts = jnp.arange(n_frames, dtype=jnp.float32) * jnp.float32(dt_s)
    return SynthSequence(frames, poses, odom, ts, ex, extrinsics, scene, intrinsics, cfg, scene_kind, int(seed))
