"""The command line's persistent compilation cache: the second identical run compiles nothing new."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np


def _pcam(tmp_path, cache, *extra):
    img = tmp_path / "f_rgb.png"
    env = {k: v for k, v in os.environ.items() if k != "FLOORJAX_NO_CACHE"}
    env["FLOORJAX_CACHE_DIR"] = str(cache)
    # store every program: with the default 0.2 s floor, a program that compiled just under it in the first run and
    # just over it in the second (a loaded machine) would be written then and look like a miss
    env["FLOORJAX_CACHE_MIN_COMPILE_S"] = "0"
    cmd = [sys.executable, "-m", "floorjax.cli", "pcam", str(img), "--json", *extra]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_second_run_is_served_from_the_cache(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "f_rgb.png"), rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
    cache = tmp_path / "cache"
    first = _pcam(tmp_path, cache)
    entries = sorted(p.name for p in cache.rglob("*") if p.is_file())
    assert entries, "the first run wrote nothing into the cache"
    second = _pcam(tmp_path, cache)
    assert json.loads(second)["frames"] == json.loads(first)["frames"]  # ("stream" holds this run's timings)
    assert sorted(p.name for p in cache.rglob("*") if p.is_file()) == entries  # every program was a cache hit
    # --no-cache leaves the folder alone
    other = tmp_path / "other"
    _pcam(tmp_path, other, "--no-cache")
    assert not other.exists() or not any(other.rglob("*"))
