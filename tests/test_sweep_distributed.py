"""Multi-host sweeps on jax.distributed: 2 local processes x 2 CPU devices (gloo collectives, coordinator on
127.0.0.1) write the byte-identical table of a one-process run, for a sequential stage (configs split over the 4
devices, the CLI's --coordinator/--num-processes/--process-id, which re-executes itself to join the job) and a
stateless one (frames split over the 2 processes, an unreadable frame on process 1). Both processes are killed if
anything hangs. About 30 s on an idle 2-core machine."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from floorjax import sweep

HERE = Path(__file__).parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
import test_sweep as T  # noqa: E402

PCAM_GRID = ["--grid", "threshold=20:40:3", "--grid", "rule=algorithm,text", "--grid", "size=20x30",
             "--grid", "grid=10x5"]
N_TINY = 11

# job 2: joins the job itself before importing floorjax (the Python route), then a stateless sweep
CHILD = """
import json, sys, warnings
import jax
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(coordinator_address={coord!r}, num_processes=2, process_id=int(sys.argv[1]))
assert (len(jax.local_devices()), len(jax.devices())) == (2, 4), jax.devices()
sys.path.insert(0, {here!r})
from floorjax import sweep
import test_sweep as T
frames = T.tiny_frames(n={n_tiny})
def load(i):
    if i == 7:
        raise OSError("frame 7 is unreadable")
    return {{k: v[i] for k, v in frames.items()}}
ds = sweep.Dataset([f"{{i:06d}}" for i in range({n_tiny})], load)
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    res = sweep.run_sweep(T.threshold_stage(), ds, T.GRID2, out={tiny!r} if jax.process_index() == 0 else None,
                          vmap_block=(2, 2), frames_per_chunk=2, progress=False)
print(json.dumps({{"stats": {{k: res.stats[k] for k in ("devices", "processes")}},
                  "skipped": res.skipped_frames}}))
"""


def _job(cmds, timeout=150):
    """Run one 2-process job (one command line per process); kill both if anything fails or hangs."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", FLOORJAX_NO_CACHE="1",
               XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip())
    env.pop("FLOORJAX_DIST_INIT", None)
    procs = [subprocess.Popen(c, env=env, cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    outs = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=timeout)
            outs.append((p.returncode, stdout, stderr))
    finally:
        for p in procs:  # never leave a process waiting on its peer
            if p.poll() is None:
                p.kill()
                p.wait()
    for rc, _, err in outs:
        assert rc in (0, 1), err[-3000:]
    return outs


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _images(folder: Path) -> list[Path]:
    import cv2

    rng = np.random.default_rng(0)
    folder.mkdir()
    for i in range(4):
        im = np.full((40, 60, 3), 120, np.uint8)
        im[20:] = rng.integers(90, 130, (20, 60, 3))
        im[20:26, 12 * i: 12 * i + 15] = 250
        cv2.imwrite(str(folder / f"f{i}.png"), im)
    return sorted(folder.glob("*.png"))


@pytest.fixture(scope="module")
def jobs(tmp_path_factory):
    d = tmp_path_factory.mktemp("dist")
    imgs = _images(d / "imgs")
    out = {"seq": d / "seq.csv", "tiny": d / "tiny.csv"}
    seq_argv = ["sweep", "--stage", "pcam", str(d / "imgs"), *PCAM_GRID, "--out", str(out["seq"]), "--json",
                "--no-progress"]
    coord = f"127.0.0.1:{_free_port()}"
    # job 1: the command line itself (floorjax sweep ... --coordinator ...), a sequential stage
    job1 = _job([[sys.executable, "-m", "floorjax.cli", *seq_argv, "--coordinator", coord, "--num-processes", "2",
                  "--process-id", str(i)] for i in range(2)])
    coord = f"127.0.0.1:{_free_port()}"
    code = CHILD.format(here=str(HERE), coord=coord, tiny=str(out["tiny"]), n_tiny=N_TINY)
    job2 = _job([[sys.executable, "-c", code, str(i)] for i in range(2)])
    return d, imgs, out, seq_argv, job1, job2


def test_cli_two_processes_write_the_one_process_table(jobs, tmp_path):
    from floorjax.cli import main

    d, imgs, out, seq_argv, job1, _ = jobs
    (rc0, stdout0, _), (rc1, stdout1, _) = job1
    assert (rc0, rc1) == (0, 0)
    summary = json.loads(stdout0.strip().splitlines()[-1])
    assert summary["stats"]["devices"] == 4 and summary["stats"]["processes"] == 2
    # (gloo itself prints "[Gloo] Rank i is connected ..." lines on stdout)
    assert not [ln for ln in stdout1.splitlines() if not ln.startswith("[Gloo]")], "only process 0 prints"
    ref = tmp_path / "seq.csv"
    assert main([a if a != str(out["seq"]) else str(ref) for a in seq_argv]) == 0
    assert out["seq"].read_bytes() == ref.read_bytes()
    assert len(sweep.Table.read_csv(ref)) == 6 * len(imgs) * 8
    assert not list(d.glob(".*.parts")), "the journal's parts are gone: the table is complete"


def test_frame_split_stage_with_an_unreadable_frame(jobs, tmp_path):
    _, _, out, _, _, job2 = jobs
    res = [json.loads(o.strip().splitlines()[-1]) for _, o, _ in job2]
    assert [r["stats"] for r in res] == [{"devices": 4, "processes": 2}] * 2
    # frame 7 lies in process 1's share (frames 6..10): process 0 reports it too
    assert [s[0] for s in res[0]["skipped"]] == ["000007"] and [s[0] for s in res[1]["skipped"]] == ["000007"]
    frames = T.tiny_frames(n=N_TINY)
    keep = [i for i in range(N_TINY) if i != 7]
    ds = sweep.Dataset([f"{i:06d}" for i in keep], lambda j: {k: v[keep[j]] for k, v in frames.items()})
    ref = tmp_path / "tiny.csv"
    sweep.run_sweep(T.threshold_stage(), ds, T.GRID2, out=ref, vmap_block=(2, 2), frames_per_chunk=4,
                    progress=False)
    assert out["tiny"].read_bytes() == ref.read_bytes()
