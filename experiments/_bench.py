"""The benchmark harness every ``experiments/bench_*.py`` uses.

``timeit(fn)`` warms up (compiles) first, then times repeated calls, each ending in ``block_until_ready`` on the
result, and returns the median in seconds. ``report(rows)`` prints a table with the floorjax/peer ratio
(peer_s / floorjax_s: > 1 means floorjax is faster) or, with ``--json``, one object
``{"benchmarks": [{"name", "floorjax_s", "peer", "peer_s", "ratio", ...}]}``.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from dataclasses import dataclass, field

import jax


def block(x):
    """Wait for every array in a pytree (no-op for numpy results)."""
    return jax.block_until_ready(x)


def timeit(fn, *args, repeat: int = 5, warmup: int = 1, min_time: float = 0.0) -> float:
    """Median wall time (s) of ``fn(*args)`` after ``warmup`` calls (which include compilation)."""
    for _ in range(warmup):
        block(fn(*args))
    times = []
    t_start = time.perf_counter()
    while len(times) < repeat or (time.perf_counter() - t_start) < min_time:
        t0 = time.perf_counter()
        block(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass
class Row:
    name: str
    floorjax_s: float
    peer: str
    peer_s: float | None
    extra: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        return None if self.peer_s is None or self.floorjax_s <= 0 else self.peer_s / self.floorjax_s

    def as_dict(self) -> dict:
        return {"name": self.name, "floorjax_s": self.floorjax_s, "peer": self.peer, "peer_s": self.peer_s,
                "ratio": self.ratio, **self.extra}


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def report(rows: list[Row], *, as_json: bool, extra: dict | None = None) -> None:
    if as_json:
        out = {"benchmarks": [r.as_dict() for r in rows], "peak_rss_mb": peak_rss_mb(),
               "device": str(jax.devices()[0]), **(extra or {})}
        sys.stdout.write(json.dumps(out) + "\n")
        return
    print(f"{'benchmark':<44} {'floorjax_s':>11} {'peer':<24} {'peer_s':>10} {'ratio':>8}")
    for r in rows:
        ps = "-" if r.peer_s is None else f"{r.peer_s:10.5f}"
        ratio = "-" if r.ratio is None else f"{r.ratio:7.2f}x"
        print(f"{r.name:<44} {r.floorjax_s:11.5f} {r.peer:<24} {ps:>10} {ratio:>8}")
        for k, v in r.extra.items():
            print(f"    {k}: {v}")
    print(f"peak RSS: {peak_rss_mb():.0f} MiB on {jax.devices()[0]}")
    for k, v in (extra or {}).items():
        print(f"{k}: {v}")
