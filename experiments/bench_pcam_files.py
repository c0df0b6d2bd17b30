"""PCAM from images on disk to filtered matrices: floorjax's streamed pipeline against a plain ``cv2.imread`` +
OpenCV/numpy loop, both methods, on two input sets.

Input sets:

* ``corridor``: the 84 JPEGs of ``../shared/data/mono/corridor`` (512x384; the setting of paper 000), in file-name
  order;
* ``png640``: ``--pngs`` 640x480 PNGs generated into a temporary folder from the five real colour frames of
  ``../shared/data/pcl`` (``bench_pcam.make_stack``: tiled, a random shift of up to 8 pixels and a brightness offset
  of up to +-10 grey levels per frame; ``cv2.imwrite`` defaults).

The two sides do the same work, files to filtered matrices, with the adaptive threshold carried over the sequence:

* peer: ``cv2.imread`` of every file, one after the other, then the OpenCV/numpy PCAM loop of
  ``experiments/bench_pcam.py`` (``opencv_loop`` for the paper's method, ``opencv_default_loop`` for the default
  method; the same peers as the in-memory benchmark);
* floorjax: :func:`floorjax.io.image_stream.decode_images` (``cv2.imread`` in ``--workers`` threads, default the
  CPU count, a bounded number of files ahead) feeding :func:`floorjax.io.image_stream.map_chunks` (chunks of
  ``--chunk`` frames in reusable 64-byte-aligned buffers, each chunk's jitted cell means + threshold scan dispatched
  without waiting, so decoding the next chunk overlaps the device work); frames stay BGR (``order="bgr"``).

Outputs are compared before timing: the streamed result against the plain floorjax path (all files read first,
``np.stack``, the same jitted chunk function; must be identical, else the run fails), and against the peer as in
``bench_pcam.py`` (FM cell agreement with each side carrying its own threshold, and at floorjax's threshold on
every frame). Times: median wall and CPU (``time.process_time``: every thread of the process) of ``--repeat`` runs
after one warm-up run (compilation, page cache), peer in the same process. The target here is the **wall** ratio
(the user's wait; >= 2x on 2 cores); CPU ratios are printed beside it (this machine is shared: other jobs inflate
wall time, so a wall ratio is only as good as the load column next to it).

    .venv/bin/python experiments/bench_pcam_files.py [--json] [--pngs 96] [--chunk 32] [--workers N] [--smoke]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cv2
import jax
from _bench import Row, parser, peak_rss_mb, report, start_row, timeit
from bench_pcam import make_stack, opencv_default_loop, opencv_loop

from floorjax.io._files import bad_file
from floorjax.io.image_stream import (
    StreamStats,
    decode_images,
    default_workers,
    map_chunks,
    run_chunks,
)
from floorjax.pcam import detector as pcam

ROOT = Path(__file__).resolve().parents[1]
CORRIDOR = ROOT.parent / "shared" / "data" / "mono" / "corridor"


def read_bgr(path) -> np.ndarray:
    """``cv2.imread(path, IMREAD_COLOR)`` (BGR uint8), a ``ValueError`` naming the file when it cannot."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise bad_file(path, "OpenCV could not read it as an image")
    return img


def corridor_files() -> list[Path]:
    files = sorted(CORRIDOR.glob("*.jpg"), key=lambda p: int(p.stem) if p.stem.isdigit() else p.stem)
    if not files:
        raise SystemExit(f"no corridor images in {CORRIDOR}")
    return files


def write_pngs(folder: Path, n: int) -> list[Path]:
    paths = []
    for k, img in enumerate(make_stack(n, seed=1)):
        p = folder / f"{k:05d}.png"
        if not cv2.imwrite(str(p), img):
            raise SystemExit(f"could not write {p}")
        paths.append(p)
    return paths


def make_chunk_fn(cfg):
    """One chunk ``(n, H, W, 3)`` BGR uint8 -> (state, Info): fused cell means, then the threshold scan."""
    return jax.jit(lambda s, x: pcam.run_means(s, pcam.cell_inputs(x, cfg, order="bgr"), cfg))


def floorjax_files(paths, cfg, fn, *, workers, chunk, stats=None):
    """Files -> ``(filtered (T, R, C) int8, threshold (T,))``, streamed (decode threads overlapped with device)."""
    stats = StreamStats() if stats is None else stats
    items = ((i, img) for i, _, img in decode_images(paths, read_bgr, workers=workers, stats=stats))
    _, outs = run_chunks(map_chunks(fn, items, chunk=chunk, state=pcam.init(cfg), stats=stats))
    fm = np.concatenate([np.asarray(o.filtered) for _, o in outs])
    ts = np.concatenate([np.asarray(o.threshold) for _, o in outs])
    return fm, ts


def floorjax_plain(paths, cfg, fn, *, chunk):
    """The same without streaming: read every file first, ``np.stack`` each chunk, the same jitted function."""
    frames = [read_bgr(p) for p in paths]
    s, fms, ts = pcam.init(cfg), [], []
    for i in range(0, len(frames), chunk):
        s, info = fn(s, np.stack(frames[i : i + chunk]))
        fms.append(np.asarray(info.filtered))
        ts.append(np.asarray(info.threshold))
    return np.concatenate(fms), np.concatenate(ts)


def peer_files(paths, cfg, peer_fn, forced_t=None):
    """``cv2.imread`` one file after the other, then the OpenCV/numpy PCAM loop over the frames."""
    frames = [read_bgr(p) for p in paths]
    return peer_fn(frames, cfg, forced_t)


def main(argv=None):
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--pngs", type=int, default=96, help="generated 640x480 PNGs")
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--workers", type=int, default=None, help="decoder threads (default: the CPU count, <= 8)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="16 files per set, 2 timed runs, the paper method only")
    args = ap.parse_args(argv)
    if args.smoke:
        args.pngs, args.repeat, args.chunk = 16, 2, 8
    workers = default_workers() if args.workers is None else args.workers
    methods = [("paper", pcam.PcamConfig.paper(), opencv_loop), ("default", pcam.PcamConfig(), opencv_default_loop)]
    if args.smoke:
        methods = methods[:1]

    rows, failures = [], []
    with tempfile.TemporaryDirectory(prefix="bench_pcam_files_") as tmp:
        sets = {"corridor": corridor_files()[: 16 if args.smoke else None],
                "png640": write_pngs(Path(tmp), args.pngs)}
        for set_name, paths in sets.items():
            n = len(paths)
            shape = read_bgr(paths[0]).shape
            mb = sum(p.stat().st_size for p in paths) / 2**20
            for method, cfg, peer_fn in methods:
                fn = make_chunk_fn(cfg)
                stats = StreamStats()
                fm, ts = floorjax_files(paths, cfg, fn, workers=workers, chunk=args.chunk, stats=stats)
                pfm, pts = floorjax_plain(paths, cfg, fn, chunk=args.chunk)
                identical = bool(np.array_equal(fm, pfm) and np.array_equal(ts, pts))
                if not identical:
                    failures.append(f"{set_name} {method}: streamed result differs from the plain floorjax path")
                ref_fm, ref_t = peer_files(paths, cfg, peer_fn)
                forced_fm, _ = peer_files(paths, cfg, peer_fn, forced_t=ts)
                check = {"streamed_identical_to_plain": identical,
                         "fm_cell_agreement": float(np.mean(fm == ref_fm)),
                         "threshold_max_diff": float(np.max(np.abs(ts - ref_t))),
                         "fm_cell_agreement_same_threshold": float(np.mean(fm == forced_fm)),
                         "frames_identical_same_threshold": float(np.mean(np.all(fm == forced_fm, axis=(1, 2))))}
                start_row()
                t_peer = timeit(peer_files, paths, cfg, peer_fn, repeat=args.repeat)
                start_row()
                last = StreamStats()

                def streamed(paths=paths, cfg=cfg, fn=fn, w=workers, last=last):
                    s = StreamStats()
                    out = floorjax_files(paths, cfg, fn, workers=w, chunk=args.chunk, stats=s)
                    last.__dict__.update(s.__dict__)
                    return out

                t_fj = timeit(streamed, repeat=args.repeat)
                rows.append(Row(f"pcam files {method} {set_name} {n} x {shape[1]}x{shape[0]}, {workers} workers", t_fj,
                                f"cv2.imread + {peer_fn.__name__}", t_peer,
                                {"set": set_name, "method": method, "files": n, "files_mb": mb, "workers": workers,
                                 "chunk": args.chunk, "files_per_s": n / t_fj, "peer_files_per_s": n / t_peer,
                                 "stream": last.as_dict(), **check}))
                if method == "default" or args.smoke:  # the overlap alone: one decoder thread
                    start_row()
                    t_one = timeit(lambda paths=paths, cfg=cfg, fn=fn: floorjax_files(
                        paths, cfg, fn, workers=1, chunk=args.chunk), repeat=args.repeat)
                    rows.append(Row(f"pcam files {method} {set_name} {n} files, 1 worker", t_one,
                                    f"cv2.imread + {peer_fn.__name__}", t_peer,
                                    {"set": set_name, "method": method, "files": n, "workers": 1}))
    report(rows, as_json=args.json, extra={"workers": workers, "rss_end_mb": peak_rss_mb(), "failures": failures,
                                           "smoke": args.smoke})
    for f in failures:
        print(f"FAILED: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
