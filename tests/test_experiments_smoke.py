"""Every experiment runs on its smallest setting (issue 16): ``experiments/<name>.py --smoke`` exits 0 and writes
a results JSON, so an experiment cannot rot unnoticed.

Each public ``experiments/*.py`` (not ``_*.py``) is run as a subprocess with ``--smoke``, its working directory and
``FLOORJAX_RESULTS_DIR`` in a temporary folder (nothing is written into the repository), ``FLOORJAX_NO_CACHE=1``.
A new experiment is picked up by the glob. Experiments that read ``../shared/data`` skip when it is absent.
The runs go two at a time (``FLOORJAX_SMOKE_JOBS``); each test prints its experiment's wall time.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted(
    p for p in (ROOT / "experiments").glob("*.py") if not p.name.startswith("_")
)
DATA = ROOT.parent / "shared" / "data"  # the experiments' own default --data
TIMEOUT_S = 300  # one experiment; the smoke convention aims at < 10 s
SMOKE_JOBS = int(os.environ.get("FLOORJAX_SMOKE_JOBS", "2"))

# runs every experiment's --help in ONE interpreter (one jax import instead of one per experiment)
_HELP_PROBE = r"""
import contextlib, io, json, os, runpy, sys
out = {}
for path in sys.argv[1:]:
    buf = io.StringIO()
    sys.argv = [path, "--help"]
    saved = list(sys.path)
    sys.path.insert(0, os.path.dirname(path))  # as when the script is run: its folder first on the path
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            runpy.run_path(path, run_name="__main__")
        out[path] = {"exit": None, "text": buf.getvalue()}
    except SystemExit as e:
        out[path] = {"exit": e.code, "text": buf.getvalue()}
    except BaseException as e:  # an import error or a failure before argparse
        out[path] = {"exit": "error", "text": buf.getvalue() + f"\n{type(e).__name__}: {e}"}
    finally:
        sys.path[:] = saved
print("\n@@HELP@@" + json.dumps(out))
"""


def _needs_data(path: Path) -> bool:
    """The experiment reads the real data (its default ``--data`` or a loader of ``../shared``)."""
    text = path.read_text()
    return '"shared"' in text or "'shared'" in text or "_floor_truth" in text


def _env(results: Path) -> dict:
    env = dict(
        os.environ,
        FLOORJAX_RESULTS_DIR=str(results),
        FLOORJAX_NO_CACHE="1",
        JAX_PLATFORMS="cpu",
        PYTHONDONTWRITEBYTECODE="1",
        # a smoke run checks the code path, not its speed: LLVM's cheapest pipeline cuts ~20 % of the compile
        XLA_FLAGS=" ".join([os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]).strip(),
    )
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *filter(None, [env.get("PYTHONPATH")])]
    )
    return env


@pytest.fixture(scope="module")
def helps(tmp_path_factory) -> dict:
    """``{experiment path: {"exit": code, "text": --help output}}`` for every experiment, from one subprocess."""
    tmp = tmp_path_factory.mktemp("help")
    proc = subprocess.run(
        [sys.executable, "-c", _HELP_PROBE, *map(str, EXPERIMENTS)],
        cwd=tmp,
        env=_env(tmp / "r"),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert "@@HELP@@" in proc.stdout, (
        f"--help probe failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}"
    )
    return json.loads(proc.stdout.rsplit("@@HELP@@", 1)[1])


def test_every_experiment_offers_smoke(helps):
    """Module-level check: every experiment's ``--help`` mentions ``--smoke`` (the issue-16 convention)."""
    assert EXPERIMENTS, "no experiments/*.py found"
    missing = [p.name for p in EXPERIMENTS if "--smoke" not in helps[str(p)]["text"]]
    assert not missing, (
        f"experiments whose --help does not mention --smoke (add the flag: its smallest setting, "
        f"a few seconds, same code path; see issue 16): {missing}"
    )


def _snapshot(paths) -> dict:
    return {
        str(p): p.stat().st_mtime_ns
        for base in paths
        if base.exists()
        for p in ([base] if base.is_file() else base.rglob("*"))
        if p.is_file()
    }


def _selected(request) -> list[Path]:
    """The experiments whose smoke test this pytest session will run (so ``-k one`` launches only that one)."""
    chosen = {
        item.callspec.params["path"]
        for item in request.session.items
        if item.originalname == "test_experiment_smoke" and hasattr(item, "callspec")
    }
    return [p for p in EXPERIMENTS if p in chosen]


def _run_smoke(path: Path, tmp: Path) -> dict:
    """Run ``path --smoke`` in ``tmp``; what the test asserts on."""
    results, cwd = tmp / "results", tmp / "cwd"
    results.mkdir(parents=True)
    cwd.mkdir()
    # the repo files a careless smoke run would overwrite: its own figure and the frozen truth
    guarded = [ROOT / "results" / f"{path.stem}.json", ROOT / "tests" / "data" / "truth"]
    before = _snapshot(guarded)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, str(path), "--smoke"],
        cwd=cwd,
        env=_env(results),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        err += f"\n[smoke test] killed after {TIMEOUT_S} s"
    return {
        "returncode": proc.returncode,
        "stdout": out,
        "stderr": err,
        "wall_s": time.perf_counter() - t0,
        "results": results,
        "modified": _snapshot(guarded) != before,
        "guarded": guarded,
    }


@pytest.fixture(scope="module")
def smoke_runs(request, tmp_path_factory) -> dict:
    """``{path: Future}``: the selected experiments' smoke runs, ``SMOKE_JOBS`` at a time.

    Each run is one process that spends most of its time compiling, which XLA:CPU does on one thread, so two at
    once keep a 2-core machine busy and halve the wall time of this module.
    """
    paths = [p for p in _selected(request) if not (_needs_data(p) and not DATA.is_dir())]
    pool = ThreadPoolExecutor(max_workers=SMOKE_JOBS)
    runs = {p: pool.submit(_run_smoke, p, tmp_path_factory.mktemp(p.stem)) for p in paths}
    yield runs
    pool.shutdown(wait=True)


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[p.stem for p in EXPERIMENTS])
def test_experiment_smoke(path: Path, helps, smoke_runs):
    if "--smoke" not in helps[str(path)]["text"]:
        pytest.fail(
            f"{path.name} --help does not mention --smoke (exit {helps[str(path)]['exit']}):\n"
            f"{helps[str(path)]['text'][-2000:]}"
        )
    if _needs_data(path) and not DATA.is_dir():
        pytest.skip(f"{path.name} needs the real data folder {DATA}, which is absent")
    run = smoke_runs[path].result()
    print(f"{path.name} --smoke: {run['wall_s']:.1f} s wall")
    assert run["returncode"] == 0, (
        f"{path.name} --smoke exited {run['returncode']}; stderr tail:\n"
        f"{run['stderr'][-4000:]}\nstdout tail:\n{run['stdout'][-1500:]}"
    )
    written = sorted(run["results"].rglob("*.json"))
    assert written, (
        f"{path.name} --smoke wrote no results JSON into FLOORJAX_RESULTS_DIR (a smoke run must go "
        f"through experiments/_results.py write(...)); stdout tail:\n{run['stdout'][-1500:]}"
    )
    for j in written:
        json.loads(j.read_text())  # valid JSON
    assert not run["modified"], f"{path.name} --smoke modified files in the repository: {run['guarded']}"
