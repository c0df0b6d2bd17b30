"""Throughput of a large sweep: 1,000 PCAM configs x 45 frames (640 x 480), engine vs the strong hand-written peers.

floorjax: ``floorjax.sweep.run_sweep`` with the PCAM stage (sequential: the adaptive threshold carried over the
45 frames), grid = 50 initial thresholds x 20 chroma weights, frames from ``../shared/data`` (the five real colour
frames, repeated to 45; random frames when the data is absent), the tidy table written to a temporary CSV (so the
engine's time includes formatting and writing 360,000 rows; the peers only fetch their arrays).

Peers, in the same process, on the same frames and configs, computing the same 8 metrics per (config, frame):
  * ``vmap``: ``jax.jit(jax.vmap(one_config))`` over all configs at once, where ``one_config`` is the jitted
    pipeline (``lax.scan`` over frames of the stage's own step) on the cell means **precomputed once** (the
    config-independent work hoisted by hand): the most obvious strong peer;
  * ``loop``: a Python loop over all configs calling ``jax.jit(one_config)`` on the same precomputed features,
    each result fetched to the host (what one writes without the engine).
Every figure is timed over all configs (nothing extrapolated), wall and CPU (process) time, with the load average.
The engine computes the features itself (once per frame, outside the vmapped body) in every run; the issue's peers
get them for free, so each peer is reported twice: features free, and features computed once and counted (end to
end, the same work as the engine).

Compilation: the first engine run compiles; a second in-process run reuses the compiled chunk. The persistent
compilation cache (``floorjax.core.compile_cache``, here in a fresh temporary folder) is measured by clearing every
in-memory cache (``jax.clear_caches()`` and the engine's) and sweeping again: its ``compile_s`` is what a re-run in
a new process costs.

    .venv/bin/python experiments/bench_sweep.py [--json] [--configs 1000] [--frames 45] [--budget 2e9]
        [--vmap-block 8,8] [--repeat 3]
"""

from __future__ import annotations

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


def load_frames(n: int, data: Path) -> tuple[list[np.ndarray], str]:
    rgbs = []
    if data.is_dir():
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
        rgbs = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(5)]
        src = "random"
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


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--configs", type=int, default=1000)
    p.add_argument("--frames", type=int, default=45)
    p.add_argument("--budget", type=float, default=2e9)
    p.add_argument("--vmap-block", default="8,8", help="the engine's (configs, frames) micro-batch")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = p.parse_args(argv)
    vb = tuple(int(v) for v in args.vmap_block.split(","))
    cache_dir = Path(tempfile.mkdtemp(prefix="floorjax-bench-cache-"))
    compile_cache.enable(cache_dir, min_compile_seconds=0.0)

    rgbs, src = load_frames(args.frames, args.data)
    frames = [stages.pcam_frame(x) for x in rgbs]
    ds = sweep.Dataset([f"{i:03d}" for i in range(len(frames))], lambda i: frames[i])
    n_t = 50
    n_c = max(1, args.configs // n_t)
    grid = {"threshold": sweep.linspace_values(10.0, 120.0, n_t), "chroma_weight": sweep.linspace_values(0.0, 9.5, n_c)}
    n_cfg = n_t * n_c
    items = n_cfg * len(frames)
    base = pcam.PcamConfig()
    stage = stages.pcam_stage(base)
    rss0 = peak_rss_mb()

    with tempfile.TemporaryDirectory() as tmp:
        def run_engine():
            return sweep.run_sweep(stage, ds, grid, out=Path(tmp) / "bench.csv", memory_budget=args.budget,
                                   progress=False, vmap_block=vb)

        c0, t0 = time.process_time(), time.perf_counter()
        first = run_engine()
        t_first = Seconds(time.perf_counter() - t0, time.process_time() - c0, load_1m())
        t_sweep, res = timed(run_engine, args.repeat)
        rows = len(res.table)
        # the persistent cache: forget every in-memory compilation, sweep again
        jax.clear_caches()
        engine._COMPILED.clear()
        engine._INITS.clear()
        c0, t0 = time.process_time(), time.perf_counter()
        cached = run_engine()
        t_cached = Seconds(time.perf_counter() - t0, time.process_time() - c0, load_1m())
    rss_sweep = peak_rss_mb()

    # peers: the same stage functions, config-independent work hoisted by hand (features once per frame)
    stack = {k: jax.device_put(np.stack([f[k] for f in frames])) for k in frames[0]}
    avoid = avoidance.AvoidanceConfig()
    prepare = jax.jit(jax.vmap(lambda fr: stages._pcam_prepare(fr, base)))
    block(prepare(stack))  # compile
    t_prepare, feats = timed(lambda: prepare(stack), args.repeat)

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
    t_vmap, vm = timed(run_vmap, args.repeat)
    t_loop, _ = timed(run_loop, max(1, min(args.repeat, 2)))

    # the engine and the vmap peer agree (same metrics, same configs)
    eng = {(r[0], r[1]): r[-1] for r in res.table.where(metric="floor_fraction").rows}
    diffs = [abs(eng[(ci, f"{f:03d}")] - float(vm["floor_fraction"][ci, f]))
             for ci in range(0, n_cfg, max(1, n_cfg // 50)) for f in range(len(frames))]
    extra = {"configs": n_cfg, "frames": len(frames), "frame_source": src, "table_rows": rows, "vmap_block": list(vb),
             "items": items, "items_per_s_sweep": items / t_sweep, "cpu_count": os.cpu_count(),
             "engine_first_run_s": float(t_first), "engine_first_run_cpu_s": t_first.cpu,
             "engine_first_run_compile_s": first.stats["compile_s"], "engine_first_run_trace_s":
                 first.stats["trace_s"],
             "engine_rerun_compile_s_in_process": res.stats["compile_s"],
             "engine_persistent_cache_run_s": float(t_cached), "engine_persistent_cache_compile_s":
                 cached.stats["compile_s"], "engine_persistent_cache_trace_s": cached.stats["trace_s"],
             "peers_prepare_s": float(t_prepare), "peers_prepare_cpu_s": t_prepare.cpu,
             "max_abs_diff_engine_vs_vmap_floor_fraction": max(diffs) if diffs else None,
             "configs_per_chunk": res.stats["configs_per_chunk"], "frames_per_chunk": res.stats["frames_per_chunk"],
             "chunk_bytes_per_device_xla": res.stats["chunk_bytes"], "memory_budget": args.budget,
             "peak_rss_mb_before_sweep": rss0, "peak_rss_mb_after_sweep": rss_sweep,
             "devices": res.stats["devices"], "sweep_device_wait_s": res.stats["device_wait_s"],
             "sweep_host_s (formatting, journal, table write)": float(t_sweep) - res.stats["device_wait_s"]}
    name = f"pcam sweep {n_cfg} cfg x {len(frames)} frames"
    def plus(a: Seconds, b: Seconds) -> Seconds:
        return Seconds(float(a) + float(b), a.cpu + b.cpu, max(a.load, b.load))

    rows_out = [
        Row(name, t_sweep, "jit(vmap(one_config)) on precomputed features (features free)", t_vmap,
            {"items_per_s": items / t_sweep, "peer_items_per_s": items / t_vmap}),
        Row(name, t_sweep, "loop over configs of jit(one_config) on precomputed features (features free)", t_loop,
            {"peer_items_per_s": items / t_loop}),
        Row(name, t_sweep, "features once + jit(vmap(one_config)) (end to end, as the engine)",
            plus(t_prepare, t_vmap)),
        Row(name, t_sweep, "features once + loop of jit(one_config) (end to end, as the engine)",
            plus(t_prepare, t_loop)),
    ]
    report(rows_out, as_json=args.json, extra=extra)


if __name__ == "__main__":
    main()
