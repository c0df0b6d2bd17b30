"""``floorjax pcam IMAGE_OR_DIR_OR_BAG... [--size 300x535] [--grid 37x5] [--threshold T] [--rule algorithm|text]
[--overlay OUT_DIR] [--rgb-topic T] [--frames A:B] [--workers N] [--json]``: PCAM floor detection (paper 000)
over a sequence of colour images.

Images are read with OpenCV (BGR files; converted to RGB for floorjax). The files form one sequence in the order
given (directories expand to their image files, sorted by name): the adaptive threshold is carried from frame to
frame. The cell means of all frames are computed as stacks (grouped by image size, in chunks of ``--chunk``
frames), then one ``lax.scan`` carries the threshold. Unreadable or non-colour files named on the command line are
reported on stderr (naming the file) and the others are still processed; the exit status is then 1. Single-channel
images found inside a directory (e.g. the depth tiffs next to the colour ones) are skipped with a note. The JSON's
``skipped`` lists every input not processed, ``{"path", "reason", "error"}`` (``error`` False for the silent skips
inside a directory, True for the failures that make the exit status 1).

A ROS 1 / ROS 2 bag input (:func:`floorjax.io.is_bag`) contributes the images of its colour topic (``--rgb-topic``,
default the bag's one colour image topic), frames ``--frames START:STOP`` of it (default all), decoded lazily and
streamed through the cell means in chunks of ``--chunk`` frames, so a bag larger than memory is fine (a progress
bar on stderr when it is a terminal; ``--overlay`` walks the bag a second time). Its JSON records add ``frame``,
``topic`` and ``timestamp`` (seconds, the image's ``header.stamp``); ``path`` is the bag's.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

import numpy as np

from floorjax.cli._common import (
    add_bag_arguments,
    atomic_write_image,
    emit_json,
    flag_error,
    parse_range,
    parse_size,
)

NAME = "pcam"
HELP = "PCAM monocular floor detection with adaptive threshold and avoidance commands (paper 000)"

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".ppm", ".pgm", ".webp"}


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE_OR_DIR_OR_BAG",
                   help="colour image files or folders of them, or ROS bags")
    p.add_argument("--size", default="300x535", help="area-resize size ROWSxCOLS (default 300x535, the paper's)")
    p.add_argument("--grid", default="37x5", help="cells over the bottom half, ROWSxCOLS (default 37x5)")
    p.add_argument("--threshold", type=float, default=None,
                   help="initial threshold t in percent (default: 80 for the default method, 40 for --method paper)")
    p.add_argument("--rule", choices=["algorithm", "text", "fixed"], default="algorithm",
                   help="threshold update: Algorithm 1 (t *= 1.1 when var(FM) <= v), the text's +/-1, or fixed")
    p.add_argument("--method", choices=["default", "paper"], default="default",
                   help="default: grey+chroma PCAM with region growing; paper: the plain transcription")
    p.add_argument("--overlay", metavar="OUT_DIR", default=None,
                   help="write each image with its grid tinted (floor green, not floor red) to OUT_DIR")
    p.add_argument("--chunk", type=int, default=64, help="frames per stacked computation (bounds memory)")
    p.add_argument("--workers", type=int, default=None,
                   help="image decoding threads, overlapped with the device work (default: the CPU count, at most 8)")
    add_bag_arguments(p, depth=False)
    p.add_argument("--frames", default=None, metavar="START:STOP",
                   help="bag inputs: the frames START <= i < STOP of the colour topic (default all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while walking a bag")
    p.add_argument("--json", action="store_true", help="print one JSON object {frames: [...]}")


def _expand(inputs):
    """``[(path, explicit)]`` in order (``explicit`` is ``"bag"`` for a bag); raises nothing (missing paths are
    reported when read)."""
    from floorjax.io import is_bag

    out = []
    for s in inputs:
        p = Path(s)
        if is_bag(p) and p.exists():
            out.append((p, "bag"))
        elif p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_EXTS)
            out.extend((f, False) for f in files)
        else:
            out.append((p, True))
    return out


def _read_rgb(path: Path):
    """``(rgb uint8 (H, W, 3) or None, problem or None, skip_silently)``."""
    import cv2

    if not path.is_file():
        return None, "no such file", False
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        return None, "OpenCV could not read it as an image", False
    if img.ndim == 2 or img.shape[-1] not in (3, 4):
        return None, f"not a colour image (shape {img.shape}, dtype {img.dtype})", True
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        else:
            return None, f"unsupported image dtype {img.dtype}", False
    return np.ascontiguousarray(img[..., 2::-1]), None, False  # BGR(A) -> RGB


def _bag_frames(path, args, start, stop):
    """``(BagImages, frame indices)`` of a bag input (errors name the flags)."""
    from floorjax.io import load_bag_images

    try:
        seq = load_bag_images(path, getattr(args, "rgb_topic", None))
    except ValueError as e:
        raise flag_error(e) from None
    n = len(seq)
    stop = n if stop is None else stop
    if not 0 <= start < stop <= n:
        raise ValueError(f"--frames: expected 0 <= START < STOP <= {n} for {path} ({seq.topic}), got {start}:{stop}")
    return seq, np.arange(start, stop)


def _progress(it, total: int, desc: str, off: bool):
    """``it`` with a tqdm bar on stderr (only when stderr is a terminal, and not with ``--no-progress``)."""
    from tqdm.auto import tqdm

    return tqdm(it, total=total, desc=desc, unit="frame", disable=True if off else None, file=sys.stderr)


def _overlay(rgb, filtered, cfg):
    """The image (BGR for writing) with the bottom-half cells tinted: floor green, not floor red."""
    h, w = rgb.shape[:2]
    bgr = rgb[..., ::-1].astype(np.float32)
    from floorjax.pcam.detector import cell_edges

    size_r, size_c = cfg.size
    top = size_r // 2
    re = (top + cell_edges(size_r - top, cfg.grid[0])) * (h / size_r)
    ce = cell_edges(size_c, cfg.grid[1]) * (w / size_c)
    re = np.round(re).astype(int)
    ce = np.round(ce).astype(int)
    for i in range(cfg.grid[0]):
        for j in range(cfg.grid[1]):
            tint = np.array([0, 200, 0] if filtered[i, j] == 0 else [0, 0, 220], np.float32)
            sl = bgr[re[i] : re[i + 1], ce[j] : ce[j + 1]]
            sl[:] = 0.6 * sl + 0.4 * tint
    out = bgr.astype(np.uint8)
    for y in re:
        out[min(y, h - 1), :] = (out[min(y, h - 1), :] * 0.5).astype(np.uint8)
    for x in ce:
        out[re[0]:, min(x, w - 1)] = (out[re[0]:, min(x, w - 1)] * 0.5).astype(np.uint8)
    return out


@functools.cache
def _sequence_fn():
    """The jitted threshold scan and avoidance commands over a sequence's cell means, made once per process: a
    second run in the same process (a notebook, the tests) reuses its compiled program instead of tracing and
    compiling a new function."""
    import jax

    from floorjax.pcam import avoidance
    from floorjax.pcam import detector as pcam

    @jax.jit
    def sequence(cm, cfg, acfg):
        _, info = pcam.run_means(pcam.init(cfg), cm, cfg)
        return info, jax.vmap(avoidance.command, in_axes=(0, None))(info.filtered, acfg)

    return sequence


def run(args) -> int:
    import jax
    import jax.numpy as jnp

    from floorjax.pcam import avoidance
    from floorjax.pcam import detector as pcam

    size = parse_size(args.size, "--size")
    grid = parse_size(args.grid, "--grid")
    if args.chunk <= 0:
        raise ValueError(f"--chunk: expected a positive number of frames, got {args.chunk}")
    if args.workers is not None and args.workers <= 0:
        raise ValueError(f"--workers: expected a positive number of threads, got {args.workers}")
    kw = {"size": size, "grid": grid, "rule": args.rule}
    if args.threshold is not None:
        kw["threshold"] = args.threshold
    cfg = pcam.PcamConfig.paper(**kw) if args.method == "paper" else pcam.PcamConfig(**kw)
    pcam.validate(cfg)
    acfg = avoidance.AvoidanceConfig()

    start, stop = parse_range(args.frames, "--frames")
    items = _expand(args.inputs)
    if args.frames is not None and not any(kind == "bag" for _, kind in items):
        raise ValueError(f"--frames: selects frames of a bag input, and no input is a bag ({' '.join(args.inputs)})")

    # cell means in chunks of consecutive same-size images (one compile per size and chunk length), the files
    # decoded by --workers threads ahead of the device work (floorjax.io.image_stream); images are kept only for
    # --overlay of files (a bag is walked again for that)
    from floorjax.io.image_stream import StreamStats, decode_images, map_chunks

    means_fn = jax.jit(pcam.cell_inputs)  # colour means, plus the texture channels when cfg.texture
    records, kept = [], {}
    skipped = []  # [{"path", "reason", "error"}]: inputs not processed (in the JSON as well as on stderr)
    failed = 0
    bags = []
    stats = StreamStats()

    def frames():
        """``(record index, rgb)`` of every readable input image, in order (problems reported as they come)."""
        nonlocal failed
        k = 0
        while k < len(items):
            path, explicit = items[k]
            if explicit == "bag":
                seq, idx = _bag_frames(path, args, start, stop)
                bags.append((seq, idx, len(records)))
                for i, rgb in _progress(seq.images(idx), len(idx), f"pcam {path.name}", args.no_progress):
                    records.append({"path": str(path), "frame": int(i), "topic": seq.topic,
                                    "timestamp": float(seq.timestamps[i])})
                    yield len(records) - 1, rgb
                k += 1
                continue
            run_end = k
            while run_end < len(items) and items[run_end][1] != "bag":
                run_end += 1
            group = items[k:run_end]
            for j, path, res in decode_images([p for p, _ in group], _read_rgb, workers=args.workers,
                                              errors="return", stats=stats):
                explicit = group[j][1]
                rgb, problem, skip = (None, str(res), False) if isinstance(res, Exception) else res
                if rgb is None:
                    if skip and not explicit:
                        print(f"floorjax pcam: skipping {path}: {problem}", file=sys.stderr)
                        skipped.append({"path": str(path), "reason": problem, "error": False})
                        continue
                    print(f"floorjax pcam: error: {path}: {problem}", file=sys.stderr)
                    skipped.append({"path": str(path), "reason": problem, "error": True})
                    failed += 1
                    continue
                records.append({"path": str(path)})
                if args.overlay:
                    kept[len(records) - 1] = rgb
                yield len(records) - 1, rgb
            k = run_end

    means = []  # in record order: records are made in the order their frames are yielded
    t_wall = time.perf_counter()
    for _, m in map_chunks(lambda x: means_fn(x, cfg), frames(), chunk=args.chunk, stats=stats):
        means.extend(np.asarray(m))
    t_wall = time.perf_counter() - t_wall
    if not records:
        print("floorjax pcam: error: no readable colour images", file=sys.stderr)
        return 1

    info, cmd = _sequence_fn()(jnp.asarray(np.stack(means)), cfg, acfg)
    info = jax.tree_util.tree_map(np.asarray, info)
    cmd = jax.tree_util.tree_map(np.asarray, cmd)

    for i, rec in enumerate(records):
        rec.update({"threshold": float(info.threshold[i]), "filtered": info.filtered[i].astype(int).tolist(),
                    "sample_mean": float(info.sample_mean[i]), "steer_rad": float(cmd.steer_rad[i]),
                    "speed_mps": float(cmd.speed_mps[i])})
        if args.overlay and i in kept:
            out = Path(args.overlay) / f"{Path(rec['path']).stem}_pcam.png"
            atomic_write_image(out, _overlay(kept[i], info.filtered[i], cfg))
    if args.overlay:
        for seq, idx, r0 in bags:
            for j, (i, rgb) in enumerate(seq.images(idx)):
                out = Path(args.overlay) / f"{Path(seq.path).stem}_{i:06d}_pcam.png"
                atomic_write_image(out, _overlay(rgb, info.filtered[r0 + j], cfg))
    if args.json:
        emit_json({"frames": records, "skipped": skipped, "stream": {**stats.as_dict(), "wall_s": t_wall}})
    else:
        for rec, f in zip(records, info.filtered):
            where = rec["path"] + (f"#{rec['frame']}" if "frame" in rec else "")
            print(f"{where}: t={rec['threshold']:.1f} floor={np.mean(f == 0):.2f} "
                  f"s(A)={rec['sample_mean']:.1f} steer={rec['steer_rad']:+.3f} rad speed={rec['speed_mps']:.3f} m/s")
    return 1 if failed else 0
