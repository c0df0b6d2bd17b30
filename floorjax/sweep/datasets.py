"""Datasets for the sweep stages from files (host side): frames are loaded lazily, one per index.

* :func:`pcam_dataset`: plain images (no truth) and RGB-D inputs (``.pcd``, PCL ``*_rgb.tiff``), whose floor
  truth comes from depth (planes -> floor plane -> on-floor pixels);
* :func:`colour_dataset`: RGB-D inputs (anything :func:`floorjax.io.load_rgbd` reads) -> planes from depth ->
  :class:`floorjax.colour.segment.SweepInputs`.

Keys come from the caller: the plane detection of frame ``i`` uses ``fold_in(key, i)`` (PCAM) or ``fold_in(key,
2 i)`` (colour; the odd fold-ins stay free for the caller, e.g. ``fold_in(key, 1)`` as the sweep's key), so frames
never share random numbers.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from floorjax.colour import segment as S
from floorjax.depth import planes as P
from floorjax.io import is_bag, load_rgbd
from floorjax.sweep.engine import Dataset
from floorjax.sweep.stages import colour_frame, pcam_frame

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")

_detect_planes = jax.jit(P.detect_planes)
_sweep_inputs = jax.jit(S.sweep_inputs)


def expand_images(inputs) -> list[Path]:
    """Files as given; a folder becomes its images (sorted; ``*_depth*`` files left out); a ROS bag (a ROS 2 bag
    is a folder too) stays one input (its frame ``frame`` is used)."""
    out = []
    for s in inputs:
        p = Path(s)
        if p.is_dir() and not is_bag(p):
            imgs = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_EXT and "_depth" not in q.stem)
            if not imgs:
                raise ValueError(f"{p}: no images ({', '.join(IMAGE_EXT)}) in this folder")
            out.extend(imgs)
        else:
            out.append(p)
    return out


def frame_ids(paths) -> list[str]:
    """File stems (folder names for folders), made unique with ``#i`` when two coincide."""
    names = [Path(p).stem if Path(p).is_file() or Path(p).suffix else Path(p).name for p in paths]
    if len(set(names)) != len(names):
        names = [f"{n}#{i}" for i, n in enumerate(names)]
    return names


def depth_truth(frame, key):
    """``(FramePlanes, truth (h, w) bool numpy)``: the floor plane by RANSAC and the pixels on it."""
    fp = _detect_planes(key, frame)
    truth = P.floor_mask(frame.depth, frame.intrinsics, fp.floor) & fp.floor_ok
    return fp, jax.device_get(truth)


def pcam_dataset(inputs, *, key, frame: int = 0) -> Dataset:
    """PCAM frames from image files / folders and RGB-D inputs (truth from depth for the latter, planes from
    ``fold_in(key, i)``); ``frame`` picks the frame of a synthetic / TUM folder."""
    import cv2

    paths = expand_images(inputs)

    def load(i):
        p = paths[i]
        if not p.exists():
            raise FileNotFoundError(f"{p}: no such file")
        is_rgbd = (p.suffix.lower() == ".pcd" or p.name.endswith("_rgb.tiff") or p.name.endswith("_rgb.tif")
                   or is_bag(p))
        if is_rgbd:
            fr, _ = load_rgbd(p, frame=frame)
            _, truth = depth_truth(fr, jax.random.fold_in(key, i))
            return pcam_frame(np.asarray(fr.rgb), np.asarray(truth), np.asarray(fr.depth))
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{p}: OpenCV cannot read this image")
        return pcam_frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))

    return Dataset(frame_ids(paths), load)


def colour_dataset(inputs, cfg, *, key, frame: int = 0) -> Dataset:
    """Colour frames from RGB-D inputs (anything :func:`floorjax.io.load_rgbd` reads; ``frame`` picks the frame of
    a synthetic / TUM folder): each input's planes from depth (``fold_in(key, 2 i)``), its depth floor as truth,
    :func:`floorjax.colour.segment.sweep_inputs` with ``cfg`` (training pixels, ROI, obstacle pixels)."""

    def load(i):
        fr, _ = load_rgbd(inputs[i], frame=frame)
        fp, truth = depth_truth(fr, jax.random.fold_in(key, 2 * i))
        return colour_frame(jax.device_get(_sweep_inputs(fr, fp.floor, fp.walls, truth, cfg, floor_ok=fp.floor_ok)))

    return Dataset(frame_ids(inputs), load)


def carmen_name(path) -> str:
    """A CARMEN log's short name: ``intel`` for ``.../intel-corrected.log.gz``."""
    name = Path(path).name
    for suffix in (".gz", ".log", "-corrected"):
        name = name.removesuffix(suffix)
    return name


def carmen_dataset(path, *, odometry: str = "log", split: str = "even-odd", odom_key=None, steps: int | None = None,
                   resolution: float = 0.05):
    """``(Dataset, CarmenSequence)``: the first ``steps`` localization steps of a CARMEN log as sweep frames
    (:func:`floorjax.sweep.stages.localize_frame`: odometry, ground-edge points, corrected pose as truth), from
    :func:`floorjax.localize.carmen.prepare`: by default the log's real wheel odometry with the even-odd split (map
    from the even scans, localization on the odd ones); ``odometry="simulated"`` (with ``odom_key``) is the
    simulation. Frame ids are ``<log>:<step>`` in the localization sequence; frame 0 applies no motion (the filter
    starts at step 0)."""
    from floorjax.io import read_carmen
    from floorjax.localize import carmen
    from floorjax.sweep.stages import localize_frame

    log = read_carmen(path)
    seq = carmen.prepare(log, odometry=odometry, split=split, odom_key=odom_key, resolution=resolution)
    n = int(np.shape(seq.truth)[0])
    T = n if steps is None else int(steps)
    if not 1 <= T <= n:
        raise ValueError(f"steps: expected 1..{n} (localization steps in {Path(path).name}, split {split}), got {steps}")
    odom = np.array(seq.odom, np.float32)
    odom[0] = 0.0
    xy, valid, truth = (np.asarray(a) for a in (seq.edges.xy, seq.edges.valid, seq.truth))
    frames = [localize_frame(odom[t], xy[t], valid[t], truth[t]) for t in range(T)]
    name = carmen_name(path)
    return Dataset([f"{name}:{t:05d}" for t in range(T)], lambda i: frames[i]), seq
