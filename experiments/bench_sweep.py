"""Throughput of a large sweep: 1,000 PCAM configs x 45 frames (640 x 480) under a 2 GB memory budget.

floorjax: ``floorjax.sweep.run_sweep`` with the PCAM stage (sequential: the adaptive threshold carried over the
45 frames), grid = 50 initial thresholds x 20 chroma weights, frames from ``../shared/data`` (the five real colour
frames, repeated to 45; random frames when the data is absent), table written to a temporary CSV.

Peers, in the same process, on the same frames and configs:
  * ``loop(run)``: a plain Python loop over configs calling the jitted single-config function
    ``jax.jit(lambda c: pcam.run(pcam.init(c), frames, c))`` (what one writes without the engine);
  * ``loop(run_means)``: the same loop with the cell means precomputed once (the engine's ``prepare`` done by
    hand): the fair "smart loop".
The peers are timed on a subset of the configs (``--peer-configs``) and scaled per config x frame.

    .venv/bin/python experiments/bench_sweep.py [--json] [--configs 1000] [--frames 45] [--budget 2e9]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _bench import Row, block, parser, peak_rss_mb, report  # noqa: E402

from floorjax import sweep  # noqa: E402
from floorjax.pcam import detector as pcam
from floorjax.sweep import stages  # noqa: E402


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


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--configs", type=int, default=1000)
    p.add_argument("--frames", type=int, default=45)
    p.add_argument("--budget", type=float, default=2e9)
    p.add_argument("--peer-configs", type=int, default=40)
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = p.parse_args(argv)

    rgbs, src = load_frames(args.frames, args.data)
    frames = [stages.pcam_frame(x) for x in rgbs]
    ds = sweep.Dataset([f"{i:03d}" for i in range(len(frames))], lambda i: frames[i])
    n_t = 50
    n_c = max(1, args.configs // n_t)
    thresholds = sweep.linspace_values(10.0, 120.0, n_t)
    chroma = sweep.linspace_values(0.0, 9.5, n_c)
    grid = {"threshold": thresholds, "chroma_weight": chroma}
    n_cfg = n_t * n_c
    items = n_cfg * len(frames)
    base = pcam.PcamConfig()
    stage = stages.pcam_stage(base)
    rss0 = peak_rss_mb()

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = sweep.run_sweep(stage, ds, grid, out=Path(tmp) / "bench.csv", memory_budget=args.budget,
                              progress=False)
        t_first = time.perf_counter() - t0  # includes compilation (cached for the second run)
        t0 = time.perf_counter()
        res = sweep.run_sweep(stage, ds, grid, out=Path(tmp) / "bench2.csv", memory_budget=args.budget,
                              progress=False)
        t_sweep = time.perf_counter() - t0
        rows = len(res.table)
    rss_sweep = peak_rss_mb()

    # peers: a Python loop over configs of the jitted single-config function
    # data passed as arguments (a closed-over array would be constant-folded by XLA at compile time)
    stack = jax.device_put(np.stack(rgbs))
    run_jit = jax.jit(lambda c, x: pcam.run(pcam.init(c), x, c)[1].filtered)
    means = jax.jit(lambda s: pcam.colour_grid_means(s, base))(stack)
    run_means_jit = jax.jit(lambda c, m: pcam.run_means(pcam.init(c), m, c)[1].filtered)

    def run_one(c):
        return run_jit(c, stack)

    def run_means(c):
        return run_means_jit(c, means)
    pts = res.grid.points
    sub = [pts[i] for i in np.linspace(0, len(pts) - 1, min(args.peer_configs, len(pts))).astype(int)]
    cfgs = [sweep.grid.with_traced(base, p) for p in sub]

    def loop(fn):
        for c in cfgs:
            out = fn(c)
            np.asarray(out)  # the loop needs each result on the host, as the sweep does
        return out

    block(loop(run_one))  # compile
    block(loop(run_means))
    t0 = time.perf_counter()
    block(loop(run_one))
    t_peer_run = (time.perf_counter() - t0) / len(cfgs) * n_cfg
    t0 = time.perf_counter()
    block(loop(run_means))
    t_peer_means = (time.perf_counter() - t0) / len(cfgs) * n_cfg

    extra = {"configs": n_cfg, "frames": len(frames), "frame_source": src, "table_rows": rows,
             "items_per_s_sweep": items / t_sweep, "items_per_s_first_run_with_compile": items / t_first,
             "configs_per_chunk": res.stats["configs_per_chunk"], "frames_per_chunk": res.stats["frames_per_chunk"],
             "chunk_bytes_per_device_xla": res.stats["chunk_bytes"], "memory_budget": args.budget,
             "peak_rss_mb_before_sweep": rss0, "peak_rss_mb_after_sweep": rss_sweep,
             "devices": res.stats["devices"],
             "sweep_device_wait_s": res.stats["device_wait_s"],
             "sweep_host_s (formatting, journal, table write)": t_sweep - res.stats["device_wait_s"]}
    name = f"pcam sweep {n_cfg} cfg x {len(frames)} frames"
    rows_out = [
        Row(name, t_sweep, "loop(jit run)", t_peer_run,
            {"items_per_s": items / t_sweep, "peer_items_per_s": items / t_peer_run}),
        Row(name, t_sweep, "loop(jit run_means)", t_peer_means,
            {"peer_items_per_s": items / t_peer_means}),
    ]
    report(rows_out, as_json=args.json, extra=extra)


if __name__ == "__main__":
    main()
