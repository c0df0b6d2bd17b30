"""The demo's first section: the synthetic RGB-D scenes (an approach to an obstacle and a loop) with exact truth."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from floorjax.demo.context import Context, frame_at, jit_once, pyplot
from floorjax.demo.report import Report


def _approach_poses(scene, n: int, near: float = 0.7, far: float = 2.7) -> np.ndarray:
    """``(n, 3)`` poses driving straight at the room's middle box (the first box) from ``far`` to ``near`` metres in
    front of it (from its centre less its largest half size), along the world axis with the most room behind."""
    c = np.asarray(scene.boxes.center[0], float)
    half = float(np.max(np.asarray(scene.boxes.half_size[0])))
    lo, hi = np.asarray(scene.room_min, float), np.asarray(scene.room_max, float)
    room = [c[0] - lo[0], hi[0] - c[0], c[1] - lo[1], hi[1] - c[1]]  # space towards -x, +x, -y, +y
    j = int(np.argmax(room))
    u = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])[j]  # from the box towards the robot
    far = min(far, room[j] - 0.5 - half)
    dist = np.linspace(far, near, n) + half
    xy = c[None] + dist[:, None] * u[None]
    heading = np.arctan2(-u[1], -u[0])
    return np.concatenate([xy, np.full((n, 1), heading)], 1).astype(np.float32)


def section_synth(rep: Report, ctx: Context) -> None:
    from floorjax import synth
    from floorjax.core.pose import Pose2

    na, npth = (6, 12) if ctx.quick else (8, 30)
    w, h = (160, 120) if ctx.quick else (320, 240)
    intr = synth.kinect_intrinsics(w, h)
    scene = synth.make_scene("room", 1 + ctx.seed)
    ext = synth.CameraExtrinsics(0.55, 25.0, 0.0)
    approach = _approach_poses(scene, na)
    path = np.asarray(synth.path_poses(scene, npth, step_m=0.25).xyt)
    poses = np.concatenate([approach, path]).astype(np.float32)
    render = jit_once("render", synth.render_frames)
    t0 = time.perf_counter()
    frames = jax.block_until_ready(render(jax.random.key(ctx.seed), scene, Pose2(jnp.asarray(poses)), ext, intr,
                                          synth.RenderConfig()))
    dt = time.perf_counter() - t0
    ctx.scene, ctx.intr, ctx.extrinsics = scene, intr, ext
    ctx.approach = jax.tree_util.tree_map(lambda a: a[:na], frames)
    ctx.path = jax.tree_util.tree_map(lambda a: a[na:], frames)
    ctx.approach_poses, ctx.path_poses = approach, path
    floor = np.asarray(frames.floor_mask)
    depth = np.asarray(frames.depth)
    from floorjax.core.camera import depth_to_points

    f0 = frame_at(ctx.approach, 0)
    xyz, valid = depth_to_points(f0.depth_true, intr)
    dist = np.abs(np.asarray(f0.floor_plane.signed_distance(xyz)))[floor[0] & np.asarray(valid)]
    rep.section("Synthetic RGB-D scenes",
                f"A room (`floorjax.synth.make_scene('room', {1 + ctx.seed})`) rendered by the JAX ray caster at "
                f"{w}x{h}: {na} frames driving straight at the middle box (to 0.7 m in front of it: closer, the box would cover the sample cell PCAM takes as floor) and "
                f"{npth} frames 0.25 m apart along the room's loop, {len(poses)} frames in {dt:.1f} s including "
                "compilation. Carpet with a tiled corner, walls with skirting, boxes, bins and people, light "
                "falloff and contact shadows, Kinect-like depth noise growing with range and no reading beyond "
                "about 4 m. Camera 0.55 m high, 25 degrees down. Every frame has an exact floor mask, floor "
                "plane, robot pose and the room's map.")
    rep.table(["quantity", "value"], [
        ["frames (approach + loop)", f"{na} + {npth}"],
        ["floor pixel fraction (mean)", float(floor.mean())],
        ["valid depth fraction", float(np.isfinite(depth).mean())],
        ["max abs distance of exact floor pixels to the floor plane (m)", float(dist.max()) if dist.size else float("nan")],
    ])
    plt = pyplot()
    fig, ax = plt.subplots(2, 3, figsize=(11, 5.5))
    for r, k in enumerate((0, na - 1)):
        ax[r, 0].imshow(np.asarray(ctx.approach.rgb[k])); ax[r, 0].set_title(f"approach frame {k}: rgb")
        im = ax[r, 1].imshow(depth[k], cmap="viridis"); ax[r, 1].set_title("depth (m), NaN = none")
        fig.colorbar(im, ax=ax[r, 1], fraction=0.046)
        ax[r, 2].imshow(floor[k], cmap="gray"); ax[r, 2].set_title("exact floor")
    for a in ax.ravel():
        a.axis("off")
    rep.figure("synth_frames", fig, "First and last approach frames with their ground truth.")
    ctx.summary["synth_frames"] = len(poses)
    ctx.summary["synth_render_s"] = dt

