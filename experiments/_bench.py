"""The benchmark harness every ``experiments/bench_*.py`` uses.

``timeit(fn)`` warms up (compiles) first, then times repeated calls, each ending in ``block_until_ready`` on the
result, and returns the median wall time in seconds as a :class:`Seconds` (a float) that also carries the median
CPU time of the same calls (``.cpu``: process time, every thread of this process: XLA's, OpenCV's, Open3D's) and
the 1-minute load average when the timing ended (``.load``).

The target of every benchmark is the **CPU-time ratio** ``peer_cpu_s / floorjax_cpu_s`` (> 1: floorjax does the
work with less CPU): this machine is shared, and wall time counts the other jobs' time slices. The wall ratio
``peer_s / floorjax_s`` is printed beside it.

``report(rows)`` prints a table (both ratios, the load average with each row, the process's peak RSS) or, with
``--json``, one object ``{"benchmarks": [{"name", "floorjax_s", "floorjax_cpu_s", "peer", "peer_s", "peer_cpu_s",
"ratio", "cpu_ratio", "load_1m", "peak_rss_mb", ...}], "target": "cpu_ratio", ...}``; either way the same object is
written to ``results/<bench name>.json`` with ``experiments/_results.py`` (the bench name is the script's stem).

Peak memory: ``Row.peak_rss_mb`` is the process's peak RSS since the last :func:`reset_peak_rss` (called by
:func:`start_row`, where Linux allows it: ``/proc/self/clear_refs``), so each row can report its own peak;
``peak_rss_mb`` in the summary is the whole run's.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax

TARGET = "cpu_ratio"
_RUN_PEAK_MB = [0.0]  # the run's peak across resets


class Seconds(float):
    """A median wall time (s) carrying ``cpu`` (median process time of the same calls, s) and ``load``."""

    cpu: float | None
    load: float | None

    def __new__(cls, wall: float, cpu: float | None = None, load: float | None = None):
        obj = super().__new__(cls, wall)
        obj.cpu = cpu
        obj.load = load
        return obj


def block(x):
    """Wait for every array in a pytree (no-op for numpy results)."""
    return jax.block_until_ready(x)


def load_1m() -> float:
    """The 1-minute load average (other jobs on this shared machine)."""
    return os.getloadavg()[0]


def timeit(fn, *args, repeat: int = 5, warmup: int = 1, min_time: float = 0.0) -> Seconds:
    """Median wall time (s) of ``fn(*args)`` after ``warmup`` calls (which include compilation), with the median
    CPU time of the same calls as ``.cpu`` and the load average as ``.load``."""
    for _ in range(warmup):
        block(fn(*args))
    walls, cpus = [], []
    t_start = time.perf_counter()
    while len(walls) < repeat or (time.perf_counter() - t_start) < min_time:
        c0, t0 = time.process_time(), time.perf_counter()
        block(fn(*args))
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return Seconds(statistics.median(walls), statistics.median(cpus), load_1m())


def timeit_pair(fn_a, fn_b, *, args_a=(), args_b=(), repeat: int = 5, warmup: int = 1) -> tuple[Seconds, Seconds]:
    """Median wall and CPU times of ``fn_a(*args_a)`` and ``fn_b(*args_b)`` timed **interleaved**: after ``warmup``
    calls of each, ``repeat`` rounds of one ``fn_a`` call then one ``fn_b`` call (each ending in
    ``block_until_ready``), so both sides see the same machine state (load, caches, frequency) and a drift moves
    both medians, not their ratio. Returns ``(a, b)`` as :class:`Seconds` (``.cpu``: process time, ``.load``)."""
    for _ in range(warmup):
        block(fn_a(*args_a))
        block(fn_b(*args_b))
    times = ([], [], [], [])  # wall a, cpu a, wall b, cpu b
    for _ in range(repeat):
        for fn, args, w, c in ((fn_a, args_a, times[0], times[1]), (fn_b, args_b, times[2], times[3])):
            c0, t0 = time.process_time(), time.perf_counter()
            block(fn(*args))
            w.append(time.perf_counter() - t0)
            c.append(time.process_time() - c0)
    load = load_1m()
    med = [statistics.median(x) for x in times]
    return Seconds(med[0], med[1], load), Seconds(med[2], med[3], load)


def _vm_hwm_mb() -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def peak_rss_mb() -> float:
    """Peak resident memory of this process (MiB) since the last :func:`reset_peak_rss` (else since start)."""
    hwm = _vm_hwm_mb()
    cur = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0 if hwm is None else hwm
    _RUN_PEAK_MB[0] = max(_RUN_PEAK_MB[0], cur)
    return cur


def run_peak_rss_mb() -> float:
    """Peak resident memory of the whole run so far (MiB), across :func:`reset_peak_rss` calls."""
    peak_rss_mb()
    return _RUN_PEAK_MB[0]


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark to the current RSS (Linux ``clear_refs``); False where not possible."""
    peak_rss_mb()  # keep the run's peak
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def start_row() -> None:
    """Call before a benchmark's work so its row reports its own peak RSS."""
    reset_peak_rss()


@dataclass
class Row:
    """One benchmark: floorjax and its peer doing the same work. ``floorjax_s`` / ``peer_s`` are wall medians; the
    CPU medians come from :class:`Seconds` (``timeit``'s result) unless given."""

    name: str
    floorjax_s: float
    peer: str
    peer_s: float | None
    extra: dict = field(default_factory=dict)
    floorjax_cpu_s: float | None = None
    peer_cpu_s: float | None = None
    load_1m: float | None = None
    peak_rss_mb: float | None = None

    def __post_init__(self):
        if self.floorjax_cpu_s is None:
            self.floorjax_cpu_s = getattr(self.floorjax_s, "cpu", None)
        if self.peer_cpu_s is None and self.peer_s is not None:
            self.peer_cpu_s = getattr(self.peer_s, "cpu", None)
        if self.load_1m is None:
            loads = [x for x in (getattr(self.floorjax_s, "load", None), getattr(self.peer_s, "load", None))
                     if x is not None]
            self.load_1m = max(loads) if loads else load_1m()
        if self.peak_rss_mb is None:
            self.peak_rss_mb = peak_rss_mb()

    @property
    def ratio(self) -> float | None:
        """Wall ratio peer / floorjax."""
        return None if self.peer_s is None or self.floorjax_s <= 0 else float(self.peer_s) / float(self.floorjax_s)

    @property
    def cpu_ratio(self) -> float | None:
        """CPU-time ratio peer / floorjax (the target)."""
        if self.peer_cpu_s is None or not self.floorjax_cpu_s:
            return None
        return self.peer_cpu_s / self.floorjax_cpu_s

    def as_dict(self) -> dict:
        def f(x):
            return None if x is None else float(x)

        return {"name": self.name, "floorjax_s": f(self.floorjax_s), "floorjax_cpu_s": f(self.floorjax_cpu_s),
                "peer": self.peer, "peer_s": f(self.peer_s), "peer_cpu_s": f(self.peer_cpu_s),
                "ratio": self.ratio, "cpu_ratio": self.cpu_ratio, "load_1m": f(self.load_1m),
                "peak_rss_mb": f(self.peak_rss_mb), **self.extra}


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def bench_name() -> str:
    """The running benchmark's name: the script's stem (``bench_planes``)."""
    return Path(sys.argv[0]).stem or "bench"


def summary(rows: list[Row], extra: dict | None = None) -> dict:
    return {"benchmarks": [r.as_dict() for r in rows], "target": TARGET,
            "target_note": "CPU-time ratio peer_cpu_s / floorjax_cpu_s (> 1: floorjax faster); wall ratio for reference",
            "peak_rss_mb": run_peak_rss_mb(), "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
            "load_1m_end": load_1m(), **(extra or {})}


def report(rows: list[Row], *, as_json: bool, extra: dict | None = None, name: str | None = None,
           write: bool = True) -> dict:
    """Print the rows (table or one JSON line) and write the same object to ``results/<name>.json``."""
    out = summary(rows, extra)
    if write:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _results import write as write_results

        write_results(name or bench_name(), out)
    if as_json:
        sys.stdout.write(json.dumps(out, default=float) + "\n")
        return out

    def num(x, w, fmt):
        return f"{'-':>{w}}" if x is None else f"{x:{w}{fmt}}"

    print("target: CPU-time ratio (peer CPU s / floorjax CPU s; > 1 = floorjax faster); wall ratio beside it")
    print(f"{'benchmark':<52} {'fj wall':>9} {'fj cpu':>9} {'peer':<28} {'peer wall':>9} {'peer cpu':>9} "
          f"{'cpu x':>7} {'wall x':>7} {'load':>5} {'rss MiB':>8}")
    for r in rows:
        print(f"{r.name:<52} {num(r.floorjax_s, 9, '.5f')} {num(r.floorjax_cpu_s, 9, '.5f')} {r.peer:<28} "
              f"{num(r.peer_s, 9, '.5f')} {num(r.peer_cpu_s, 9, '.5f')} {num(r.cpu_ratio, 6, '.2f')}x "
              f"{num(r.ratio, 6, '.2f')}x {num(r.load_1m, 5, '.2f')} {num(r.peak_rss_mb, 8, '.0f')}")
        for k, v in r.extra.items():
            print(f"    {k}: {v}")
    print(f"peak RSS (run): {out['peak_rss_mb']:.0f} MiB on {out['device']}, load {out['load_1m_end']:.2f}")
    for k, v in (extra or {}).items():
        print(f"{k}: {v}")
    return out
