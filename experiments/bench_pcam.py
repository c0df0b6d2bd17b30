"""PCAM throughput: 256 real 640x480 BGR frames through the whole pipeline (grey, INTER_AREA resize, grid means,
PCAM, FM, threshold update), floorjax against an OpenCV per-frame loop doing the same work, for both methods.

Frames: the five real colour images of ``../shared/data/pcl`` (three tiffs, five_people, office1), tiled to 256 and
jittered (a random shift of up to 8 pixels and a brightness offset of up to +-10 grey levels per frame).

Each row divides by the peer doing the same work:

* the paper's method (``PcamConfig.paper()``), peer ``opencv_loop``: per frame ``cv2.cvtColor(BGR2GRAY)`` +
  ``cv2.resize(INTER_AREA)`` to 535x300 + numpy cell means over the bottom half (``np.add.reduceat``) + PCAM + FM +
  Algorithm 1's update, in Python.
* the default method (``PcamConfig()``: grey + chroma PCAM, consensus sample, region growing), peer
  ``opencv_default_loop``: the same method written here from ``floorjax/pcam/detector.py``'s docstring — per frame
  ``cv2.resize(INTER_AREA)`` of the colour image, numpy colour cell means, chromaticity, the consensus sample
  (pairwise PCAM of the bottom candidate cells), combined PCAM, region growing (a breadth-first fill over the
  cells with the neighbour links) and Algorithm 1's update.
* floorjax: the stack in chunks of ``--chunk`` frames (bounded memory), one jitted call (``pcam.run_chunked``: an
  outer scan over chunks computes each chunk's fused resize + cell means, an inner ``lax.scan`` carries the
  threshold); frames are passed as BGR (``order="bgr"``, no channel copy). Three inputs per method: the stack as
  a jax array made once (``device-resident``), the numpy stack (``from numpy``: the numpy -> device copy a user
  pays is inside the timing), the numpy stack handed over by ``jnp.from_dlpack`` and the same stack in a
  64-byte-aligned buffer passed through ``jax.device_put`` (zero-copy on CPU: what a reader that decodes into an
  aligned buffer gets).
* two library paths for a numpy stack (``floorjax.io.image_stream``): ``device_frames`` (the stack copied once
  into a fresh 64-byte-aligned buffer, which ``jax.device_put`` then aliases; an aligned stack is not copied at
  all) before the same jitted call, and ``map_stack`` (chunks of ``--chunk`` frames copied into two reusable
  aligned buffers, each chunk's jitted cell means + threshold scan dispatched without waiting, so the copy of chunk
  ``i + 1`` overlaps the device work on chunk ``i``). numpy's large arrays start 16 bytes past a 64-byte boundary,
  so a user's stack is normally misaligned and ``jnp.asarray`` / a jitted call copies it through XLA's slower path.
* the numpy -> device copy alone is a row of its own (``jnp.asarray`` of the stack), against ``np.copy`` of the
  same bytes (the memory-bandwidth reference), beside ``device_frames`` of the same stack.

Outputs compared before timing: the fraction of FM cells and the largest threshold difference between floorjax
and each peer, each carrying its own threshold (the OpenCV pipelines round to uint8 after the resize, floorjax does
not, so one frame whose FM variance lands on the other side of ``ref_variance`` makes the thresholds part for the
rest of the stack: ``first_frame_threshold_differs``), and the FM agreement with the peer run at floorjax's
threshold on every frame (``fm_cell_agreement_same_threshold``: the detectors themselves). The ``device_frames``
path must give floorjax's result exactly and ``map_stack`` its filtered matrices exactly (else the run exits 1).

    .venv/bin/python experiments/bench_pcam.py [--json] [--chunk 64] [--frames 256] [--smoke]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cv2
import jax
from _bench import Row, block, parser, peak_rss_mb, report, start_row, timeit

from floorjax.io.image_stream import device_frames, map_stack, run_chunks
from floorjax.pcam import detector as pcam

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "pcl"


def real_bgr_images():
    from _floor_truth import PCL_DATASETS, real_frames

    return [np.ascontiguousarray(f.rgb[..., ::-1]) for f in real_frames(DATA.parent, PCL_DATASETS)]


def make_stack(n=256, seed=0):
    base = real_bgr_images()
    rng = np.random.default_rng(seed)
    out = np.empty((n, 480, 640, 3), np.uint8)
    for k in range(n):
        img = base[k % len(base)]
        dy, dx = rng.integers(-8, 9, 2)
        shifted = np.roll(img, (int(dy), int(dx)), axis=(0, 1)).astype(np.int16) + int(rng.integers(-10, 11))
        out[k] = np.clip(shifted, 0, 255).astype(np.uint8)
    return out


def opencv_loop(frames_bgr, cfg: pcam.PcamConfig, forced_t=None):
    size, grid = cfg.size, cfg.grid
    t, v = float(cfg.threshold), float(cfg.ref_variance)
    top = size[0] // 2
    e0 = pcam.cell_edges(size[0] - top, grid[0])
    e1 = pcam.cell_edges(size[1], grid[1])
    n0, n1 = np.diff(e0).astype(np.float64), np.diff(e1).astype(np.float64)
    sr, sc = grid[0] - 1, grid[1] // 2
    out = np.empty((len(frames_bgr),) + tuple(grid), np.int8)
    ts = np.empty(len(frames_bgr))
    for k, f in enumerate(frames_bgr):
        if forced_t is not None:  # the output check: each frame at floorjax's threshold
            t = float(forced_t[k])
        g = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
        r = cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_AREA)[top:].astype(np.float64)
        sums = np.add.reduceat(np.add.reduceat(r, e0[:-1], axis=0), e1[:-1], axis=1)
        a = sums / n0[:, None] / n1[None, :]
        s = max(a[sr, sc], 1.0)
        p = np.abs(a - a[sr, sc]) / s * 100.0
        fm = (~(t > p)).astype(np.int8)
        out[k] = fm
        ts[k] = t
        if fm.var() <= v:
            t = min(max(t * 1.1, float(cfg.t_min)), float(cfg.t_max))
    return out, ts


NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _rel(a, s, floor):
    return np.abs(a - s) / np.maximum(s, floor) * 100.0


def opencv_default_loop(frames_bgr, cfg: pcam.PcamConfig, forced_t=None):
    """The default (improved) method per frame in OpenCV + numpy, from the detector's docstring: colour cell means of
    the INTER_AREA-resized bottom half, grey = OpenCV weights of the colour means, chromaticity ``(R, G) / (R+G+B)``,
    the sample value: the fixed sample block's mean (median) grey and chromaticity, or with
    ``sample_mode="consensus"`` the consensus sample (the bottom ``sample_rows`` rows of cells: the candidate
    matched by the most others, less ``centre_penalty`` per column off the middle, ties nearest the bottom middle;
    its matching cells are the sample group, their mean the sample value; fewer than ``min_support`` -> nothing is
    floor); the combined PCAM
    ``max(p_grey, chroma_weight * clip(min(g, g_ref) / chroma_dark, 0, 1) * p_chroma)``, ``t > p``, region
    growing from the block's / group's floor cells (a cell joins from a floor neighbour it matches within
    ``local_threshold``, or from any floor neighbour when its PCAM is below ``core_fraction * t``; with
    ``core_chroma`` its grey PCAM, and its weighted chroma term under ``local_threshold``; core cells are floor
    cells), the link test's grey denominator at least ``max(min_sample, link_min)``, a cell entered through a link
    either floor or (``link_gate``) grey PCAM under ``link_gate * t`` with its chroma term under ``t``, FM = not
    floor, the edge cue when ``cfg.edge_stride`` (stride-``s`` edge energies per cell, their anisotropy against the
    group's median, faded above ``edge_dark``; the ``edge_link`` barrier; ``seed_mode``), Algorithm 1's update.
    ``forced_t`` ``(T,)``: each frame's threshold given (the output check) instead of
    carried."""
    size, (rows, cols) = cfg.size, cfg.cell_grid()  # the detector compares sub-column cells
    ks = cfg.subcols
    t, v = float(cfg.threshold), float(cfg.ref_variance)
    growth, t_min, t_max = float(cfg.growth), float(cfg.t_min), float(cfg.t_max)
    w_c, ms, lt = float(cfg.chroma_weight), float(cfg.min_sample), float(cfg.local_threshold)
    core_f, agree_t = float(cfg.core_fraction), float(cfg.agree_threshold)
    min_support, penalty = float(cfg.min_support), float(cfg.centre_penalty)
    consensus = cfg.sample_mode == "consensus"
    k = min(cfg.sample_rows, rows)
    r0, r1, c0, c1 = cfg.sample_block()
    reduce = np.median if cfg.sample_reduce == "median" else np.mean
    top = size[0] // 2
    e0 = pcam.cell_edges(size[0] - top, rows)
    e1 = pcam.cell_edges(size[1], cols)
    area = np.outer(np.diff(e0), np.diff(e1)).astype(np.float64)[..., None]
    gw = np.array(pcam.GRAY_WEIGHTS)
    rr, cc = np.meshgrid(np.arange(rows - k, rows), np.arange(cols), indexing="ij")
    off = np.abs(cc - (cols - 1) / 2.0).reshape(-1) / ks  # in output cell columns
    tie = (off + (rows - 1 - rr).reshape(-1)) * 1e-3

    dark = float(cfg.chroma_dark)  # the chroma term fades linearly under this grey level (0: full weight)
    # the texture link guard (cfg.texture with texture_link > 0, weights of the texture cell test 0): a growing link
    # also needs texture_link * |g - g_n| / max(g, g_n, texture_min) * 100 < local_threshold, g the cell's mean
    # grey gradient |dY/dx| + |dY/dy| (forward differences at the input resolution, 0 past the last column / row)
    if cfg.texture and (float(cfg.texture_weight) > 0 or float(cfg.spread_weight) > 0):
        raise ValueError("opencv_default_loop: only the texture link guard is transcribed (texture_weight and "
                         "spread_weight must be 0)")
    if float(cfg.link_smooth) > 0:
        raise ValueError("opencv_default_loop: link_smooth is not transcribed (must be 0)")
    tex_link = float(cfg.texture_link) if cfg.texture else 0.0
    # the edge cue (cfg.edge_stride s > 0): per cell the mean |Y(u + s) - Y(u)| along rows (E_v) and columns (E_h)
    # (the last s columns / image rows backward), anisotropy a = (E_v - E_h) / max(E_v + E_h, 1) blended with its
    # 3-cell vertical mean (edge_smooth), the sample's a the group's (lower) median; the cell term edge_weight *
    # max(a - a_s, 0) * 100 * (1 - clip(min(g, g_s) / edge_dark, 0, 1)) joins the chroma term; the barrier: no
    # entry where edge_link * max(a - a_from, 0) * 100 >= local_threshold; seeds by cfg.seed_mode
    es = cfg.edge_stride if cfg.texture else 0
    e_w, e_dark, e_sm, e_link = (float(getattr(cfg, k)) for k in ("edge_weight", "edge_dark", "edge_smooth",
                                                                    "edge_link"))
    seed_mode = cfg.seed_mode
    gate, ms_link = float(cfg.link_gate), max(ms, float(cfg.link_min))
    tex_min = float(cfg.texture_min)
    gw_bgr = gw[::-1]

    def parts(g, gs, ch, cs, floor_den=ms):  # (grey PCAM, weighted chroma term)
        trust = np.clip(np.minimum(g, gs) / dark, 0.0, 1.0) if dark > 0 else 1.0
        return _rel(g, gs, floor_den), (w_c * trust * _rel(ch, cs, 1e-3).max(-1) if w_c > 0 else 0.0 * g)

    def combined(g, gs, ch, cs, floor_den=ms):
        return np.maximum(*parts(g, gs, ch, cs, floor_den))

    out = np.empty((len(frames_bgr),) + tuple(cfg.grid), np.int8)
    ts = np.empty(len(frames_bgr))
    for n, f in enumerate(frames_bgr):
        if forced_t is not None:
            t = float(forced_t[n])
        r = cv2.resize(f, (size[1], size[0]), interpolation=cv2.INTER_AREA)[top:].astype(np.float64)
        sums = np.add.reduceat(np.add.reduceat(r, e0[:-1], axis=0), e1[:-1], axis=1)
        rgb = (sums / area)[..., ::-1]
        gray = rgb @ gw
        tot = rgb.sum(-1, keepdims=True)
        chroma = np.where(tot > 1e-3, rgb[..., :2] / np.maximum(tot, 1e-3), 1.0 / 3.0)
        if tex_link > 0:  # gradient energy per cell; only input rows that feed the bottom half are computed
            h_in = f.shape[0]
            r_top = max(0, int(top * h_in / size[0]) - 2)
            y = f[r_top:].astype(np.float64) @ gw_bgr
            g = np.zeros((h_in, f.shape[1]))
            g[r_top:, :-1] = np.abs(np.diff(y, axis=1))
            g[r_top:-1] += np.abs(np.diff(y, axis=0))
            gr = cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_AREA)[top:]
            tex_g = np.add.reduceat(np.add.reduceat(gr, e0[:-1], axis=0), e1[:-1], axis=1) / area[..., 0]
        if es:
            h_in = f.shape[0]
            r_top = max(0, int(top * h_in / size[0]) - 2)
            y = f[r_top:].astype(np.float64) @ gw_bgr
            edge_cells = []
            for axis in (1, 0):  # E_v: differences along a row; E_h: along a column
                n_ax = y.shape[axis]
                fwd = np.abs(np.take(y, np.arange(es, n_ax), axis) - np.take(y, np.arange(n_ax - es), axis))
                d = np.concatenate([fwd, np.take(fwd, np.arange(n_ax - 2 * es, n_ax - es), axis)], axis=axis)
                full = np.zeros((h_in, f.shape[1]))
                full[r_top:] = d
                er = cv2.resize(full, (size[1], size[0]), interpolation=cv2.INTER_AREA)[top:]
                edge_cells.append(np.add.reduceat(np.add.reduceat(er, e0[:-1], axis=0), e1[:-1], axis=1)
                                  / area[..., 0])
            ev, eh = edge_cells
            aniso = (ev - eh) / np.maximum(ev + eh, 1.0)
            if e_sm > 0:
                ap = np.pad(aniso, ((1, 1), (0, 0)), mode="edge")
                aniso = (1.0 - e_sm) * aniso + e_sm * (ap[:-2] + ap[1:-1] + ap[2:]) / 3.0
        group = np.zeros((rows, cols), bool)
        chosen = np.zeros((rows, cols), bool)
        if consensus:  # consensus sample over the bottom k rows
            g, ch = gray[rows - k:].reshape(-1), chroma[rows - k:].reshape(-1, 2)
            agree = combined(g[None, :], g[:, None], ch[None, :, :], ch[:, None, :]) < agree_t
            best = int(np.argmax(agree.sum(1) - penalty * off - tie))
            sel = agree[best]
            group[rows - k:] = sel.reshape(k, cols)
            chosen[rows - k + best // cols, best % cols] = True
            s_gray, s_chroma = g[sel].mean(), ch[sel].mean(0)
            sample_ok = sel.sum() >= min_support * ks
            if es:
                a_sel = np.sort(aniso[rows - k:].reshape(-1)[sel])
                a_ref = a_sel[(len(a_sel) - 1) // 2] if len(a_sel) else 0.0
        else:  # the fixed sample block
            group[r0:r1, c0:c1] = True
            chosen = group.copy()
            if es:
                a_ref = reduce(aniso[r0:r1, c0:c1])
            s_gray = reduce(gray[r0:r1, c0:c1])
            s_chroma = reduce(chroma[r0:r1, c0:c1].reshape(-1, 2), axis=0)
            sample_ok = True
        p_gray, p_other = parts(gray, s_gray, chroma, s_chroma)
        if es:  # the edge-orientation term joins the chroma term
            fade = 1.0 - np.clip(np.minimum(gray, s_gray) / e_dark, 0.0, 1.0) if e_dark > 0 else 1.0
            p_other = np.maximum(p_other, e_w * np.maximum(aniso - a_ref, 0.0) * 100.0 * fade)
        p = np.maximum(p_gray, p_other)
        floor = t > p
        enter = floor | ((t * gate > p_gray) & (t > p_other))  # the cells a link may enter
        core = t * core_f > p
        if cfg.core_chroma:  # core: grey near the sample and the weighted chroma term within the neighbour threshold
            trust = np.clip(np.minimum(gray, s_gray) / dark, 0.0, 1.0) if dark > 0 else 1.0
            chroma_ok = w_c * trust * _rel(chroma, s_chroma, 1e-3).max(-1) < lt if w_c > 0 else True
            core = (t * core_f > _rel(gray, s_gray, ms)) & chroma_ok
        core = core & floor
        # region growing (cfg.connect): breadth-first from the block's / group's floor cells
        grown = group & floor if cfg.connect else floor.copy()
        if cfg.connect and seed_mode == "best":
            grown = chosen & floor
        elif cfg.connect and seed_mode == "component":  # group cells connected to the chosen one through floor
            comp, todo = chosen & floor, list(zip(*np.nonzero(chosen & floor)))
            while todo:
                i, j = todo.pop()
                for di, dj in NEIGHBOURS:
                    a, b = i - di, j - dj
                    if 0 <= a < rows and 0 <= b < cols and floor[a, b] and not comp[a, b]:
                        comp[a, b] = True
                        todo.append((a, b))
            grown = grown & comp
        queue = list(zip(*np.nonzero(grown))) if cfg.connect else []
        while queue:
            i, j = queue.pop()
            for di, dj in NEIGHBOURS:  # cell (a, b) enters from (i, j) = (a + di, b + dj)
                a, b = i - di, j - dj
                if (0 <= a < rows and 0 <= b < cols and enter[a, b] and not grown[a, b]
                        and (not es or e_link * max(aniso[a, b] - aniso[i, j], 0.0) * 100.0 < lt)
                        and (core[a, b] or (combined(gray[a, b], gray[i, j], chroma[a, b], chroma[i, j], ms_link) < lt
                                            and (tex_link == 0 or tex_link * abs(tex_g[a, b] - tex_g[i, j])
                                                 / max(tex_g[a, b], tex_g[i, j], tex_min) * 100.0 < lt)))):
                    grown[a, b] = True
                    queue.append((a, b))
        if not sample_ok:
            grown[:] = False
        # an output cell is floor when at least `vote` of its sub-columns are
        fm = (~(grown.reshape(rows, cfg.grid[1], ks).mean(-1) >= float(cfg.vote))).astype(np.int8)
        out[n] = fm
        ts[n] = t
        if fm.var() <= v:
            t = t * (1.0 + growth)
        t = min(max(t, t_min), t_max)
    return out, ts


def aligned_copy(a: np.ndarray, align: int = 64) -> np.ndarray:
    """``a`` copied into a ``align``-byte-aligned buffer (where ``jax.device_put`` / ``from_dlpack`` alias on CPU)."""
    buf = np.empty(a.nbytes + align, np.uint8)
    start = (-buf.ctypes.data) % align
    out = buf[start:start + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def make_floorjax(cfg, chunk):
    """The whole stack in one jitted call: an outer scan over chunks (bounded intermediates), inner threshold scan."""
    fn = jax.jit(lambda s, f: pcam.run_chunked(s, f, cfg, chunk=chunk, order="bgr"))

    def run_all(frames_bgr):
        _, info = fn(pcam.init(cfg), frames_bgr)
        return block((info.filtered, info.threshold))

    return run_all


def make_streamed(cfg, chunk):
    """The numpy stack through ``map_stack``: per chunk one jitted call (cell means + threshold scan), the threshold
    carried from chunk to chunk, chunks copied into reusable aligned buffers overlapped with the device work."""
    step = jax.jit(lambda s, x: pcam.run_means(s, pcam.cell_inputs(x, cfg, order="bgr"), cfg))

    def run_all(frames_bgr):
        _, outs = run_chunks(map_stack(step, frames_bgr, chunk=chunk, state=pcam.init(cfg)))
        return block((jax.numpy.concatenate([o.filtered for _, o in outs]),
                      jax.numpy.concatenate([o.threshold for _, o in outs])))

    return run_all


def main(argv=None):
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--smoke", action="store_true", help="16 frames in chunks of 8, the paper method, fewer timed runs")
    args = ap.parse_args(argv)
    if args.smoke:
        args.frames, args.chunk = 16, 8
    rep_fj, rep_peer = (2, 1) if args.smoke else (5, 3)
    frames = make_stack(args.frames)
    rss_input = peak_rss_mb()

    frames_dev = jax.device_put(frames)  # the stack as a jax array (host memory on CPU), made once
    frames_aligned = aligned_copy(frames)  # the same stack where a reader put it into an aligned buffer
    is_al = frames.ctypes.data % 64 == 0
    n = len(frames)
    rows, failures = [], []
    methods = (
        ("paper", pcam.PcamConfig.paper(), "opencv_loop (paper method)", opencv_loop),
        ("default", pcam.PcamConfig(), "opencv_default_loop (default method)", opencv_default_loop),
    )
    for method, cfg, peer_name, peer_fn in methods[:1] if args.smoke else methods:
        fj = make_floorjax(cfg, args.chunk)
        # same output first (the transcriptions must agree before their times mean anything)
        ref_fm, ref_t = peer_fn(frames, cfg)
        fms, ts = fj(frames_dev)
        fms, ts = np.asarray(fms), np.asarray(ts)
        forced_fm, _ = peer_fn(frames, cfg, forced_t=ts)
        t_diff = np.abs(ts - ref_t)
        diverged = np.nonzero(t_diff > 1e-3 * np.maximum(np.abs(ref_t), 1.0))[0]
        check = {"fm_cell_agreement": float(np.mean(fms == ref_fm)),
                 "threshold_max_diff": float(np.max(t_diff)),
                 "first_frame_threshold_differs": int(diverged[0]) if len(diverged) else None,
                 "fm_cell_agreement_same_threshold": float(np.mean(fms == forced_fm)),
                 "frames_identical_same_threshold": float(np.mean(np.all(fms == forced_fm, axis=(1, 2)))),
                 "chunk": args.chunk}
        streamed = make_streamed(cfg, args.chunk)
        via_df = [np.asarray(a) for a in fj(device_frames(frames))]
        via_st = [np.asarray(a) for a in streamed(frames)]
        check["device_frames_identical"] = bool(np.array_equal(via_df[0], fms) and np.array_equal(via_df[1], ts))
        check["map_stack_filtered_identical"] = bool(np.array_equal(via_st[0], fms))
        check["map_stack_threshold_max_diff"] = float(np.max(np.abs(via_st[1] - ts)))
        for key in ("device_frames_identical", "map_stack_filtered_identical"):
            if not check[key]:
                failures.append(f"{method}: {key} is False")
        start_row()
        t_peer = timeit(peer_fn, frames, cfg, repeat=rep_peer)
        t_fj = timeit(fj, frames_dev, repeat=rep_fj)
        rows.append(Row(f"pcam {method} {n} frames 640x480, device-resident", t_fj, peer_name, t_peer,
                        {"frames_per_s": n / t_fj, "peer_frames_per_s": n / t_peer, **check}))
        start_row()
        t_np = timeit(fj, frames, repeat=rep_fj)  # the numpy -> device copy of the stack inside the timing
        rows.append(Row(f"pcam {method} {n} frames 640x480, from numpy (copy incl.)", t_np, peer_name, t_peer,
                        {"frames_per_s": n / t_np}))
        start_row()
        t_dl = timeit(lambda f, fj=fj: fj(jax.numpy.from_dlpack(f)), frames, repeat=rep_fj)  # no copy if aligned
        rows.append(Row(f"pcam {method} {n} frames 640x480, from numpy (dlpack)", t_dl, peer_name, t_peer,
                        {"frames_per_s": n / t_dl}))
        start_row()
        t_al = timeit(lambda f, fj=fj: fj(jax.device_put(f)), frames_aligned, repeat=rep_fj)
        rows.append(Row(f"pcam {method} {n} frames 640x480, from 64-byte-aligned numpy (device_put)", t_al,
                        peer_name, t_peer, {"frames_per_s": n / t_al}))
        start_row()
        t_df = timeit(lambda f, fj=fj: fj(device_frames(f)), frames, repeat=rep_fj)
        rows.append(Row(f"pcam {method} {n} frames 640x480, from numpy (device_frames: one aligned copy)", t_df,
                        peer_name, t_peer, {"frames_per_s": n / t_df, "input_aligned_64": is_al}))
        start_row()
        t_st = timeit(streamed, frames, repeat=rep_fj)
        rows.append(Row(f"pcam {method} {n} frames 640x480, from numpy (map_stack: aligned chunk buffers)", t_st,
                        peer_name, t_peer, {"frames_per_s": n / t_st, "input_aligned_64": is_al}))
    start_row()
    t_copy = timeit(lambda f: jax.numpy.asarray(f), frames, repeat=rep_fj)
    t_npcopy = timeit(lambda f: f.copy(), frames, repeat=rep_fj)
    rows.append(Row(f"numpy -> device copy of the {frames.nbytes / 2**20:.0f} MiB stack (jnp.asarray)", t_copy,
                    "np.copy (same bytes)", t_npcopy,
                    {"aligned_64": is_al, "GB_per_s": frames.nbytes / t_copy / 1e9}))
    t_dfc = timeit(device_frames, frames, repeat=rep_fj)
    rows.append(Row(f"numpy -> device of the {frames.nbytes / 2**20:.0f} MiB stack (io.image_stream.device_frames)",
                    t_dfc, "np.copy (same bytes)", t_npcopy,
                    {"aligned_64": is_al, "GB_per_s": frames.nbytes / t_dfc / 1e9}))
    t_put = timeit(lambda f: jax.device_put(f), frames_aligned, repeat=rep_fj)
    rows.append(Row("numpy -> device of the 64-byte-aligned stack (jax.device_put: zero-copy on CPU)", t_put,
                    "np.copy (same bytes)", t_npcopy))
    report(rows, as_json=args.json, extra={"input_stack_mb": frames.nbytes / 2**20, "rss_after_input_mb": rss_input,
                                           "failures": failures, "smoke": args.smoke})
    for f in failures:
        print(f"FAILED: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
