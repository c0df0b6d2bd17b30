"""The same sweep sharded over 4 (forced host) CPU devices returns exactly the single-device table.

The 4-device runs happen in a subprocess because ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` must be
set before jax is imported; the 1-device reference runs here, in the test process (whatever it has). Tiny stages
and frames, so it takes seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from floorjax import sweep

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
import test_sweep as T  # noqa: E402  (the tiny stages)

ADAPT_GRID = {"threshold": [0.2, 0.5, 0.35], "rate": [1.05, 1.2, 1.5], "target": [0.4]}

CHILD = """
import json, sys
sys.path.insert(0, {here!r})
import jax
import test_sweep as T
from floorjax import sweep
assert len(jax.devices()) == 4, jax.devices()
frames = T.tiny_frames(n=11)
out = {{}}
r4 = sweep.run_sweep(T.threshold_stage(), frames, T.GRID2, out={a!r}, devices=4, vmap_block=(2, 2),
                     configs_per_chunk=8, frames_per_chunk=4, progress=False)
r1 = sweep.run_sweep(T.threshold_stage(), frames, T.GRID2, out={b!r}, devices=1, vmap_block=(2, 2),
                     configs_per_chunk=8, frames_per_chunk=4, progress=False)
s4 = sweep.run_sweep(T.adapt_stage(), frames, {adapt!r}, out={c!r}, devices=4, vmap_block=(2, 2),
                     frames_per_chunk=4, progress=False)
# the config axis really is split over the 4 devices
out["devices"] = [r4.stats["devices"], r1.stats["devices"], s4.stats["devices"]]
out["configs_per_chunk"] = r4.stats["configs_per_chunk"]
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def four_device_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("multidev")
    paths = {k: d / f"{k}.csv" for k in ("a", "b", "c")}
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    code = CHILD.format(here=str(HERE), a=str(paths["a"]), b=str(paths["b"]), c=str(paths["c"]),
                        adapt=ADAPT_GRID)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    return paths, info


def test_four_devices_equal_one_device_in_the_same_process(four_device_run):
    paths, info = four_device_run
    assert info["devices"] == [4, 1, 4]
    assert all(c % 4 == 0 for c in info["configs_per_chunk"])
    assert paths["a"].read_bytes() == paths["b"].read_bytes()


def test_four_devices_equal_the_single_device_process(four_device_run, tmp_path):
    paths, _ = four_device_run
    frames = T.tiny_frames(n=11)
    ref = tmp_path / "ref.csv"
    # other chunking on purpose: the table depends on vmap_block only
    sweep.run_sweep(T.threshold_stage(), frames, T.GRID2, out=ref, devices=1, vmap_block=(2, 2),
                    configs_per_chunk=2, frames_per_chunk=6, progress=False)
    assert paths["a"].read_bytes() == ref.read_bytes()
    seq = tmp_path / "seq.csv"
    sweep.run_sweep(T.adapt_stage(), frames, ADAPT_GRID, out=seq, devices=1, vmap_block=(2, 2),
                    frames_per_chunk=4, progress=False)
    assert paths["c"].read_bytes() == seq.read_bytes()
