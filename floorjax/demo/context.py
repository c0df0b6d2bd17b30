"""What the demo's sections share: the context (frames, real data, measured numbers), timing, figures and
one compiled function per name."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np


@dataclass
class Context:
    """What the sections share: the synthetic frames, optional real frames, and measured numbers.

    ``approach``: stacked SynthFrame ``(ta, ...)`` of the robot driving straight at the room's middle obstacle;
    ``path``: stacked SynthFrame ``(tp, ...)`` along the room's loop with true poses ``path_poses (tp, 3)``;
    ``real``: ``[(name, RGBDFrame)]`` (320x240); ``real_planes``/``real_truth``: their FramePlanes and depth floor
    masks (computed once, on first use)."""

    out: Path
    data_dir: Path | None
    seed: int
    quick: bool
    scene: object = None
    intr: object = None
    extrinsics: object = None
    approach: object = None
    approach_poses: np.ndarray | None = None
    path: object = None
    path_poses: np.ndarray | None = None
    real: list = field(default_factory=list)
    real_planes: list | None = None
    real_truth: list | None = None
    summary: dict = field(default_factory=dict)


def timed(fn, *args, repeat: int = 3):
    """Median wall time (s) of ``fn(*args)`` after one warm-up call; returns (time, result)."""
    out = jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def frame_at(stack, i):
    return jax.tree_util.tree_map(lambda a: a[i], stack)


_COMPILED: dict = {}


def jit_once(name, fn, **kw):
    """One compiled function per name for the whole demo (sections share compilations)."""
    if name not in _COMPILED:
        _COMPILED[name] = jax.jit(fn, **kw)
    return _COMPILED[name]


def planes_of_real_frames(ctx: Context):
    """FramePlanes and depth floor masks of the real frames (the floor truth of PCAM and colour segmentation)."""
    if ctx.real_planes is None:
        from floorjax.depth import planes as P

        det = jit_once("detect_planes", P.detect_planes)
        ctx.real_planes, ctx.real_truth = [], []
        for i, (_, f) in enumerate(ctx.real):
            fp = det(jax.random.fold_in(jax.random.key(ctx.seed), i), f)
            ctx.real_planes.append(fp)
            ctx.real_truth.append(np.asarray(P.floor_mask(f.depth, f.intrinsics, fp.floor) & fp.floor_ok))
    return ctx.real_planes, ctx.real_truth


def halve(frame):
    """A 640x480 frame halved to 320x240: colour area-averaged, depth every second pixel, intrinsics scaled."""
    import cv2

    from floorjax.core.camera import Intrinsics, frame_from_numpy

    rgb = np.asarray(frame.rgb)
    h, w = rgb.shape[:2]
    if (h, w) == (240, 320):
        return frame
    s = 320 / w
    i = frame.intrinsics
    intr = Intrinsics(float(i.fx) * s, float(i.fy) * s, float(i.cx) * s, float(i.cy) * s, 320, 240)
    depth = np.asarray(frame.depth)[:: h // 240, :: w // 320][:240, :320]
    return frame_from_numpy(cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA), depth, intr)


def load_real_frames(data_dir: Path) -> list:
    from floorjax import io

    out = []
    pcl = data_dir / "pcl"
    if pcl.is_dir():
        for p in io.list_pcl_frames(pcl):
            out.append((p.stem.replace("frame_", "")[-13:], halve(io.load_pcl_frame(p.rgb, p.depth))))
        for name in ("office1", "five_people"):
            pcd = pcl / f"{name}.pcd"
            try:
                f = io.load_pcd_frame(pcd)
            except (ValueError, OSError):
                continue  # unorganized clouds have no image
            if np.asarray(f.rgb).shape[:2] == (480, 640):
                out.append((name, halve(f)))
    return out

