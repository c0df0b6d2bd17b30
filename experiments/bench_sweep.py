"""Throughput of large sweeps, engine vs the strong hand-written peers: 1,000 PCAM configs x 45 frames (640 x 480),
and a colour sweep (thresholds x colour spaces x k).

floorjax: ``floorjax.sweep.run_sweep``, the tidy table written to a temporary CSV (so the engine's time includes
formatting and writing every row; the peers only fetch their arrays). On the PCAM grid the engine takes its shared
path (``stats["shared_block"]``, written as ``pcam_shared_block``): the configs of one chroma weight differ only in
the initial threshold, so the region fill runs once per frame and chroma weight as a bottleneck map
(``floorjax.pcam.bottleneck``) and each config's mask is one comparison, bit-identical to the detector's fill.
The peers run the public single-config pipeline (``detect_means`` with its fill) unchanged.

* PCAM: the PCAM stage (sequential: the adaptive threshold carried over the 45 frames), grid = 50 initial
  thresholds x 20 chroma weights, frames from ``../shared/data`` (the five real colour frames, repeated to 45;
  random frames when the data is absent).
* colour: the colour stage (paper 001), grid = every space of ``rgb, hsv, lab`` with its paper threshold range
  (``--colour-thresholds`` steps) x ``k`` in ``2, 3`` (six static groups), on the five real RGB-D frames
  (``floorjax.sweep.datasets.colour_dataset``: truth from the depth floor), every ``--colour-stride`` th pixel
  (320 x 240 by default), repeated to ``--colour-frames`` (each position fits its own model from its own key).

Peers, in the same process, on the same frames and configs, computing the same metrics per (config, frame):
  * ``vmap``: ``jax.jit(jax.vmap(one_config))`` over all configs at once (per static group for colour), where
    ``one_config`` is the jitted pipeline (PCAM: ``lax.scan`` over frames of the stage's own step; colour: the
    threshold comparison and scores over frames) on the features **precomputed once** (the config-independent
    work hoisted by hand: PCAM's cell means, colour's fitted model and distance image per frame and group);
  * ``loop``: a Python loop over all configs calling ``jax.jit(one_config)`` on the same precomputed features,
    each result fetched to the host (what one writes without the engine);
  * colour only, the single-config pipeline from the frames (fit, distance and scores: nothing hoisted by hand),
    what one writes without the engine or a hand-made split: ``jax.jit(jax.vmap(pipeline))`` over each group's
    thresholds (vmap leaves the threshold-independent fit unbatched, so it runs once per group: the strong peer),
    and a loop over configs of ``jax.jit(pipeline)`` (a fit per config and frame; ``--no-pipeline-loop`` skips it,
    the slowest row).
The engine computes the features itself (once per frame and static group) in every run; the hoisted peers get
them for free, so each is also reported with the features computed once and counted (end to end, the same work
as the engine). Every figure is timed over all configs (nothing extrapolated), after compilation, the median of
``--repeat`` runs, wall and CPU (process) time, with the load average; the CPU ratio is the headline (the machine
is shared).

Compilation: the first engine run compiles; a second in-process run reuses the compiled chunk. The persistent
compilation cache (``floorjax.core.compile_cache``, here in a fresh temporary folder) is measured by clearing every
in-memory cache (``jax.clear_caches()`` and the engine's) and sweeping again: its ``compile_s`` is what a re-run in
a new process costs.

Checks (exit status 1 when one fails): the engine's table equals the vmap peer's values (every metric, every
config and frame, to 1e-6 relative; NaN where the peer has NaN).

    .venv/bin/python experiments/bench_sweep.py [--json] [--configs 1000] [--frames 45] [--budget 2e9]
        [--vmap-block C,F] [--repeat 3] [--colour-frames 5] [--colour-stride 2] [--colour-thresholds 20]
        [--pipeline-loop] [--skip-colour] [--skip-pcam] [--pcam-subcols 1]
    .venv/bin/python experiments/bench_sweep.py --smoke   # tiny frames and grids, one timed run each
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _bench import Row, Seconds, block, load_1m, parser, peak_rss_mb, report  # noqa: E402

from floorjax import sweep  # noqa: E402
from floorjax.core import compile_cache  # noqa: E402
from floorjax.pcam import avoidance  # noqa: E402
from floorjax.pcam import detector as pcam  # noqa: E402
from floorjax.sweep import engine, stages  # noqa: E402


def load_frames(n: int, data: Path, *, smoke: bool = False) -> tuple[list[np.ndarray], str]:
    rgbs = []
    if data.is_dir() and not smoke:
        try:
            import cv2

            for p in sorted((data / "pcl").glob("frame_*_rgb.tiff")):
                rgbs.append(cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB))
            from floorjax import io as fio

            for name in ("five_people.pcd", "office1.pcd"):
                fr = fio.load_pcd_frame(data / "pcl" / name)
                rgbs.append(np.asarray(fr.rgb))
        except Exception as e:  # noqa: BLE001 - fall back to random frames, say so
            print(f"(real frames unavailable: {e}; using random frames)", file=sys.stderr)
            rgbs = []
    src = "real (../shared/data/pcl, repeated)"
    if not rgbs:
        rng = np.random.default_rng(0)
        shape = (96, 128, 3) if smoke else (480, 640, 3)
        rgbs = [rng.integers(0, 255, shape, dtype=np.uint8) for _ in range(5)]
        src = f"random {shape[0]}x{shape[1]}"
    return [rgbs[i % len(rgbs)] for i in range(n)], src


def timed(fn, repeat: int) -> tuple[Seconds, object]:
    """Median wall and CPU time of ``repeat`` calls of ``fn()`` (already warm), and the last result."""
    walls, cpus = [], []
    out = None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = block(fn())
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return Seconds(statistics.median(walls), statistics.median(cpus), load_1m()), out


def once(fn) -> tuple[Seconds, object]:
    c0, t0 = time.process_time(), time.perf_counter()
    out = block(fn())
    return Seconds(time.perf_counter() - t0, time.process_time() - c0, load_1m()), out


def plus(a: Seconds, b: Seconds) -> Seconds:
    return Seconds(float(a) + float(b), a.cpu + b.cpu, max(a.load, b.load))


def engine_kw(args) -> dict:
    kw = {"memory_budget": args.budget, "progress": False}
    if args.vmap_block:
        kw["vmap_block"] = tuple(int(v) for v in args.vmap_block.split(","))
    return kw


def compare(table, peer: dict, configs: list[int], frame_ids: list[str], failures: list, what: str) -> float:
    """Max relative difference engine vs peer over ``peer[metric] (configs, frames)``; records a failure."""
    eng = {}
    for r in table.rows:
        eng[(r[0], r[1], r[-2])] = r[-1]
    worst = 0.0
    for m, arr in peer.items():
        arr = np.asarray(arr, np.float64)
        for a, ci in enumerate(configs):
            for f, fid in enumerate(frame_ids):
                e, p = float(eng[(ci, fid, m)]), arr[a, f]
                if np.isnan(p) or np.isnan(e):
                    if np.isnan(p) != np.isnan(e):
                        failures.append(f"{what}: {m} config {ci} frame {fid}: engine {e} vs peer {p}")
                        return float("inf")
                    continue
                d = abs(e - p) / max(abs(p), 1e-6)
                worst = max(worst, d)
    if worst > 1e-6:
        failures.append(f"{what}: engine and vmap peer differ by {worst:.3g} (relative)")
    return worst


# ------------------------------------------------------------------------------------------------------- PCAM


def pcam_bench(args, cache_dir: Path, failures: list) -> tuple[list[Row], dict]:
    n_frames = 4 if args.smoke else args.frames
    rgbs, src = load_frames(n_frames, args.data, smoke=args.smoke)
    frames = [stages.pcam_frame(x) for x in rgbs]
    ids = [f"{i:03d}" for i in range(len(frames))]
    ds = sweep.Dataset(ids, lambda i: frames[i])
    n_t = 5 if args.smoke else 50
    n_c = 4 if args.smoke else max(1, args.configs // n_t)
    grid = {"threshold": sweep.linspace_values(10.0, 120.0, n_t), "chroma_weight": sweep.linspace_values(0.0, 9.5, n_c)}
    n_cfg = n_t * n_c
    items = n_cfg * len(frames)
    base = pcam.PcamConfig(size=(60, 80), grid=(10, 5)) if args.smoke else pcam.PcamConfig()
    if args.pcam_subcols is not None:  # e.g. 1: the paper's cells (the detector's default splits them)
        base = dataclasses.replace(base, subcols=args.pcam_subcols)
    stage = stages.pcam_stage(base)
    rss0 = peak_rss_mb()
    repeat = 1 if args.smoke else args.repeat

    with tempfile.TemporaryDirectory() as tmp:
        def run_engine():
            return sweep.run_sweep(stage, ds, grid, out=Path(tmp) / "bench.csv", **engine_kw(args))

        t_first, first = once(run_engine)
        t_sweep, res = timed(run_engine, repeat)
        table = res.table
        # the persistent cache: forget every in-memory compilation, sweep again
        jax.clear_caches()
        engine._COMPILED.clear()
        engine._INITS.clear()
        t_cached, cached = once(run_engine)
    rss_sweep = peak_rss_mb()

    # peers: the same stage functions, config-independent work hoisted by hand (features once per frame)
    stack = {k: jax.device_put(np.stack([f[k] for f in frames])) for k in frames[0]}
    avoid = avoidance.AvoidanceConfig()
    prepare = jax.jit(jax.vmap(lambda fr: stages._pcam_prepare(fr, base)))
    block(prepare(stack))  # compile
    t_prepare, feats = timed(lambda: prepare(stack), repeat)

    def one_config(tv, feats, avoid):
        cfg = sweep.grid.with_traced(base, tv)
        _, mets = jax.lax.scan(lambda st, fe: stages._pcam_step(st, fe, cfg, avoid), stages._pcam_init(cfg), feats)
        return mets  # {metric: (F,)}

    pts = res.grid.points
    tvs = {k: jnp.asarray([pt[k] for pt in pts], jnp.float32) for k in grid}
    vmapped = jax.jit(jax.vmap(one_config, in_axes=(0, None, None)))
    looped = jax.jit(one_config)
    host_tvs = [{k: np.float32(pt[k]) for k in grid} for pt in pts]

    def run_vmap():
        return jax.tree_util.tree_map(np.asarray, vmapped(tvs, feats, avoid))

    def run_loop():
        return [jax.tree_util.tree_map(np.asarray, looped(tv, feats, avoid)) for tv in host_tvs]

    block(run_vmap())  # compile
    block(looped(host_tvs[0], feats, avoid))
    t_vmap, vm = timed(run_vmap, repeat)
    t_loop, _ = timed(run_loop, max(1, min(repeat, 2)))

    diff = compare(table, vm, list(range(n_cfg)), ids, failures, "pcam")
    name = f"pcam sweep {n_cfg} cfg x {len(frames)} frames"
    extra = {"pcam_configs": n_cfg, "pcam_frames": len(frames), "pcam_cell_grid": list(base.cell_grid()),
             "pcam_shared_block": res.stats["shared_block"], "pcam_frame_source": src, "pcam_table_rows": len(table),
             "pcam_items": items, "pcam_items_per_s_sweep": items / t_sweep,
             "pcam_engine_first_run_s": float(t_first), "pcam_engine_first_run_cpu_s": t_first.cpu,
             "pcam_engine_first_run_compile_s": first.stats["compile_s"],
             "pcam_engine_first_run_trace_s": first.stats["trace_s"],
             "pcam_engine_rerun_compile_s_in_process": res.stats["compile_s"],
             "pcam_engine_persistent_cache_run_s": float(t_cached),
             "pcam_engine_persistent_cache_compile_s": cached.stats["compile_s"],
             "pcam_engine_persistent_cache_trace_s": cached.stats["trace_s"],
             "pcam_peers_prepare_s": float(t_prepare), "pcam_peers_prepare_cpu_s": t_prepare.cpu,
             "pcam_max_rel_diff_engine_vs_vmap": diff,
             "pcam_configs_per_chunk": res.stats["configs_per_chunk"],
             "pcam_frames_per_chunk": res.stats["frames_per_chunk"], "pcam_vmap_block": res.stats.get("vmap_block"),
             "pcam_chunk_bytes_per_device_xla": res.stats["chunk_bytes"], "memory_budget": args.budget,
             "pcam_peak_rss_mb_before_sweep": rss0, "pcam_peak_rss_mb_after_sweep": rss_sweep,
             "devices": res.stats["devices"], "pcam_sweep_device_wait_s": res.stats["device_wait_s"]}
    rows = [
        Row(name, t_sweep, "jit(vmap(one_config)) on precomputed features (features free)", t_vmap,
            {"items_per_s": items / t_sweep, "peer_items_per_s": items / t_vmap}),
        Row(name, t_sweep, "loop over configs of jit(one_config) on precomputed features (features free)", t_loop,
            {"peer_items_per_s": items / t_loop}),
        Row(name, t_sweep, "features once + jit(vmap(one_config)) (end to end, as the engine)",
            plus(t_prepare, t_vmap)),
        Row(name, t_sweep, "features once + loop of jit(one_config) (end to end, as the engine)",
            plus(t_prepare, t_loop)),
    ]
    return rows, extra


# ----------------------------------------------------------------------------------------------------- colour


def colour_frames(args) -> tuple[list[dict], str]:
    from floorjax.colour import segment as S
    from floorjax.sweep import datasets

    n = 2 if args.smoke else args.colour_frames
    pcl = args.data / "pcl"
    if pcl.is_dir() and not args.smoke:
        inputs = sorted(str(p) for p in pcl.glob("frame_*_rgb.tiff")) + [str(pcl / nm) for nm in
                                                                         ("five_people.pcd", "office1.pcd")]
        cds = datasets.colour_dataset(inputs, S.SegmentConfig(), key=jax.random.key(0))
        st = args.colour_stride
        base = [{k: v[::st, ::st] for k, v in cds.load(i).items()} for i in range(len(cds))]
        src = f"real (../shared/data/pcl, depth floor as truth, every {st}th pixel, repeated)"
    else:  # a floor below a random upper half (tests/test_sweep.py's colour frames)
        rng = np.random.default_rng(5)
        h, w = (24, 32) if args.smoke else (240, 320)
        base = []
        for i in range(3):
            rgb = rng.integers(0, 255, (h, w, 3)).astype(np.uint8)
            rgb[h // 2:] = (rng.normal(0, 6, (h - h // 2, w, 3)) + [90, 110, 70 + 10 * i]).clip(0, 255)
            truth = np.zeros((h, w), bool)
            truth[h // 2:] = True
            base.append(stages.colour_frame(S.SweepInputs(rgb, truth & (rng.random((h, w)) < 0.7),
                                                          np.ones((h, w), bool), truth,
                                                          rng.random((h, w)) < 0.9, np.zeros((h, w), bool))))
        src = f"synthetic {h}x{w}"
    return [base[i % len(base)] for i in range(n)], src


def colour_bench(args, failures: list) -> tuple[list[Row], dict]:
    from floorjax.colour import segment as S
    from floorjax.sweep.grid import with_static, with_traced

    frames, src = colour_frames(args)
    ids = [f"{i:03d}" for i in range(len(frames))]
    ds = sweep.Dataset(ids, lambda i: frames[i])
    spaces = ("rgb",) if args.smoke else ("rgb", "hsv", "lab")
    ks = (2,) if args.smoke else (2, 3)
    n_thr = 4 if args.smoke else args.colour_thresholds
    cfg = S.SegmentConfig(stride=4, obstacle_k=0) if args.smoke else S.SegmentConfig()
    points = [dict(p, k=k) for k in ks for p in stages.colour_grid(spaces, steps=n_thr)]
    key = jax.random.key(1)
    stage = stages.colour_stage(cfg)
    repeat = 1 if args.smoke else args.repeat
    n_cfg, items = len(points), len(points) * len(frames)

    with tempfile.TemporaryDirectory() as tmp:
        def run_engine():
            return sweep.run_sweep(stage, ds, points, out=Path(tmp) / "colour.csv", key=key, **engine_kw(args))

        t_first, first = once(run_engine)
        t_sweep, res = timed(run_engine, repeat)
        table = res.table

    # peers, per static group (space, k): features (fitted model -> distance image) once per frame, by hand
    stack = {k: jax.device_put(np.stack([f[k] for f in frames])) for k in frames[0]}
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(len(frames)))
    groups = {}
    for ci, p in enumerate(points):
        groups.setdefault((p["space"], p["k"]), []).append(ci)

    def one_config(t, feats, cfg_g):
        c = with_traced(cfg_g, {"threshold": t})
        return jax.vmap(lambda fe: stages._colour_evaluate(fe, c))(feats)  # {metric: (F,)}

    def pipeline(t, stack, keys, cfg_g):  # nothing hoisted: fit + distance + scores for one config
        feats = jax.vmap(lambda fr, k: stages._colour_prepare(fr, cfg_g, k))(stack, keys)
        return one_config(t, feats, cfg_g)

    prepare = jax.jit(lambda stack, keys, cfg_g: jax.vmap(lambda fr, k: stages._colour_prepare(fr, cfg_g, k))(
        stack, keys))
    vmapped = jax.jit(jax.vmap(one_config, in_axes=(0, None, None)))
    looped = jax.jit(one_config)
    piped = jax.jit(pipeline)
    piped_vmap = jax.jit(jax.vmap(pipeline, in_axes=(0, None, None, None)))
    cfgs = {g: with_static(cfg, {"space": g[0], "k": g[1]}) for g in groups}
    thr = {g: np.asarray([points[ci]["threshold"] for ci in idx], np.float32) for g, idx in groups.items()}
    for g in groups:  # compile everything first
        fe = block(prepare(stack, keys, cfgs[g]))
        block(vmapped(jnp.asarray(thr[g]), fe, cfgs[g]))
        block(looped(thr[g][0], fe, cfgs[g]))
        block(piped_vmap(jnp.asarray(thr[g]), stack, keys, cfgs[g]))
        if args.pipeline_loop:
            block(piped(thr[g][0], stack, keys, cfgs[g]))
    t_prepare, feats = timed(lambda: {g: prepare(stack, keys, cfgs[g]) for g in groups}, repeat)

    def run_vmap():
        return {g: jax.tree_util.tree_map(np.asarray, vmapped(jnp.asarray(thr[g]), feats[g], cfgs[g])) for g in groups}

    def run_loop():
        return [jax.tree_util.tree_map(np.asarray, looped(t, feats[g], cfgs[g])) for g in groups for t in thr[g]]

    def run_pipeline_vmap():
        return {g: jax.tree_util.tree_map(np.asarray, piped_vmap(jnp.asarray(thr[g]), stack, keys, cfgs[g]))
                for g in groups}

    def run_pipeline_loop():
        return [jax.tree_util.tree_map(np.asarray, piped(t, stack, keys, cfgs[g])) for g in groups for t in thr[g]]

    t_vmap, vm = timed(run_vmap, repeat)
    t_loop, _ = timed(run_loop, repeat)
    t_pipe_vmap, pvm = timed(run_pipeline_vmap, repeat)
    t_pipe = once(run_pipeline_loop)[0] if args.pipeline_loop else None
    diff = 0.0
    for g, idx in groups.items():
        diff = max(diff, compare(table, vm[g], idx, ids, failures, f"colour {g}"))
        diff = max(diff, compare(table, pvm[g], idx, ids, failures, f"colour {g} (pipeline vmap)"))

    name = f"colour sweep {n_cfg} cfg ({len(spaces)} spaces x k {list(ks)} x {n_thr} thr) x {len(frames)} frames"
    extra = {"colour_configs": n_cfg, "colour_frames": len(frames), "colour_frame_source": src,
             "colour_groups": len(groups), "colour_table_rows": len(table), "colour_items": items,
             "colour_engine_first_run_s": float(t_first), "colour_engine_first_run_cpu_s": t_first.cpu,
             "colour_engine_first_run_compile_s": first.stats["compile_s"],
             "colour_peers_prepare_s": float(t_prepare), "colour_peers_prepare_cpu_s": t_prepare.cpu,
             "colour_max_rel_diff_engine_vs_vmap": diff, "colour_configs_per_chunk": res.stats["configs_per_chunk"]}
    rows = [
        Row(name, t_sweep, "jit(vmap(one_config)) per group on precomputed features (features free)", t_vmap),
        Row(name, t_sweep, "loop over configs of jit(one_config) on precomputed features (features free)", t_loop),
        Row(name, t_sweep, "features once + jit(vmap(one_config)) per group (end to end, as the engine)",
            plus(t_prepare, t_vmap)),
        Row(name, t_sweep, "features once + loop of jit(one_config) (end to end, as the engine)",
            plus(t_prepare, t_loop)),
    ]
    rows.append(Row(name, t_sweep, "jit(vmap(pipeline)) per group from the frames (nothing hoisted by hand; the "
                    "fit runs once per group, unbatched)", t_pipe_vmap))
    if t_pipe is not None:
        rows.append(Row(name, t_sweep, "loop over configs of jit(pipeline) from the frames (fit + scores per "
                        "config)", t_pipe))
    return rows, extra


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--configs", type=int, default=1000)
    p.add_argument("--frames", type=int, default=45)
    p.add_argument("--budget", type=float, default=2e9)
    p.add_argument("--vmap-block", default=None, help="the engine's (configs, frames) micro-batch (default: the "
                                                      "engine's)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--pcam-subcols", type=int, default=None, help="override the PCAM base config's subcols (1: the "
                   "paper's 37 x 5 cells; default: the detector's default config)")
    p.add_argument("--colour-frames", type=int, default=5)
    p.add_argument("--colour-stride", type=int, default=2, help="keep every n-th pixel of the real colour frames")
    p.add_argument("--pipeline-loop", action=argparse.BooleanOptionalAction, default=True, help="colour: time "
                   "the loop of the whole single-config pipeline (a model fit per config and frame: slow)")
    p.add_argument("--colour-thresholds", type=int, default=20, help="thresholds per colour space")
    p.add_argument("--skip-colour", action="store_true")
    p.add_argument("--skip-pcam", action="store_true")
    p.add_argument("--smoke", action="store_true", help="tiny frames and grids, one timed run each (writes "
                                                         "results/bench_sweep_smoke.json)")
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = p.parse_args(argv)
    cache_dir = Path(tempfile.mkdtemp(prefix="floorjax-bench-cache-"))
    compile_cache.enable(cache_dir, min_compile_seconds=0.0)
    failures: list[str] = []
    rows, extra = [], {"cpu_count": os.cpu_count(), "smoke": args.smoke}
    if not args.skip_pcam:
        r, e = pcam_bench(args, cache_dir, failures)
        rows += r
        extra.update(e)
    if not args.skip_colour:
        r, e = colour_bench(args, failures)
        rows += r
        extra.update(e)
    extra["failures"] = failures
    report(rows, as_json=args.json, extra=extra, name="bench_sweep_smoke" if args.smoke else None)
    if failures:
        print("FAILED: " + "; ".join(failures), file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
