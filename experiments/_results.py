"""Where experiments and benchmarks put their figures: ``results/<name>.json`` (git-ignored), written atomically.

Every figure the README quotes is a key of one of these files; ``tests/test_readme_figures.py`` checks that the
cited experiment exists and writes that key. ``write(name, figures)`` merges into the existing file, so a partial
run (``--quick``) updates only what it measured and records how it was run.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "results"
# the smoke test (tests/test_experiments_smoke.py) points this elsewhere so a smoke run never overwrites a figure
RESULTS_ENV = "FLOORJAX_RESULTS_DIR"


def write(name: str, figures: dict, *, out_dir: Path | None = None) -> Path:
    """Merge ``figures`` (JSON-ready) into ``results/<name>.json`` with the command line and date; returns the path."""
    from floorjax.io import atomic_write_text

    path = Path(out_dir or os.environ.get(RESULTS_ENV) or RESULTS) / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(path.read_text()) if path.is_file() else {}
    old.update(figures)
    old["_run"] = {"argv": sys.argv, "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
    atomic_write_text(path, json.dumps(old, indent=1, sort_keys=True, default=float) + "\n")
    return path
