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


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Free every compiled program after each test module. Each XLA:CPU executable holds about 6 memory maps; the
    whole suite in one process compiles thousands, and near the kernel's limit (``vm.max_map_count``, 65530 here)
    an mmap inside LLVM fails and XLA crashes in the middle of a compile (seen as a segfault or an abort late in the
    run, at whichever test compiled next)."""
    yield
    import gc
    import sys

    engine = sys.modules.get("floorjax.sweep.engine")
    if engine is not None:
        engine._COMPILED.clear()  # the sweep engine's own cache of compiled chunks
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
