"""Shared fixtures. Must not import floorjax at module import time before jax is configured."""

from __future__ import annotations

import os
from pathlib import Path

# CLI calls in tests compile afresh: the persistent cache has its own test (tests/test_compile_cache.py)
os.environ.setdefault("FLOORJAX_NO_CACHE", "1")

import jax
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FLOORJAX_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"


#: free the compiled programs after a module once the process holds more than this share of ``vm.max_map_count``
#: memory maps or this much resident memory (``FLOORJAX_TEST_FREE_EVERY_MODULE=1``: after every module)
MAP_SHARE, RSS_MAX_BYTES = 0.25, 3 * 2**30
FREE_EVERY_MODULE = os.environ.get("FLOORJAX_TEST_FREE_EVERY_MODULE", "") not in ("", "0")


def _over_budget() -> bool:
    """True when this process holds more than ``MAP_SHARE`` of the kernel's map limit or ``RSS_MAX_BYTES`` resident
    (and where ``/proc`` cannot tell)."""
    try:
        with open("/proc/self/maps") as f:
            maps = sum(1 for _ in f)
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
        with open("/proc/self/statm") as f:
            rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return True
    return maps > MAP_SHARE * limit or rss > RSS_MAX_BYTES


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Free the compiled programs after a test module when the process nears a budget (:func:`_over_budget`). Each
    XLA:CPU executable holds about 6 memory maps; the whole suite in one process compiles thousands, and near the
    kernel's limit (``vm.max_map_count``, 65530 here) an mmap inside LLVM fails and XLA crashes in the middle of a
    compile (seen as a segfault or an abort late in the run, at whichever test compiled next). Below the budget the
    programs stay, so a later module that compiles the same program (the same function, shapes and static config:
    the CLI commands on the PCL frames, ``segment_frame``, ``detect_planes``) gets it from memory. The sweep
    engine's own cache of compiled chunks is emptied after every module (its tests count its compiles)."""
    yield
    import gc
    import sys

    engine = sys.modules.get("floorjax.sweep.engine")
    if engine is not None:
        engine._COMPILED.clear()  # the sweep engine's own cache of compiled chunks
    if FREE_EVERY_MODULE or _over_budget():
        jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; tests that need it skip with a reason when it is absent."""
    if not DATA.is_dir():
        pytest.skip(f"real data folder {DATA} is absent (set FLOORJAX_SHARED or place ../shared beside the repo)")
    return DATA


@pytest.fixture
def getkey():
    """Fresh, deterministic PRNG keys: ``getkey()`` returns a new key each call."""
    base = jax.random.key(0)
    counter = iter(range(10**6))
    return lambda: jax.random.fold_in(base, next(counter))


@pytest.fixture
def rng():
    return np.random.default_rng(0)
