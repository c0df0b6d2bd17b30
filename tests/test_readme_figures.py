"""Every figure in the README's "Measured" table names the experiment or benchmark that writes it
(`experiments/<name>.py` -> `key` in `results/<name>.json`); the file must exist and write that key."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE = re.compile(r"`(experiments/\w+\.py)` → `([\w.<>-]+)`")
#: where the shared writers put keys every benchmark / experiment has
SHARED = ("experiments/_bench.py", "experiments/_results.py")


def _rows() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Measured", 1)[1].split("\n## ", 1)[0]
    return [ln for ln in section.splitlines() if ln.startswith("|") and not set(ln) <= set("|-: ")][1:]


def test_every_figure_names_its_source_and_key():
    rows = _rows()
    assert len(rows) >= 5, "the Measured table is missing or empty"
    for row in rows:
        pairs = SOURCE.findall(row)
        assert pairs, f"README figure without a source `experiments/x.py` → `key`: {row}"
        for path, key in pairs:
            src = ROOT / path
            assert src.is_file(), f"{path} (cited by the README) does not exist"
            text = src.read_text() + "".join((ROOT / p).read_text() for p in SHARED)
            for part in key.split("."):
                if part.startswith("<"):  # a data-derived level (a log's or a row's name)
                    continue
                assert f'"{part}"' in text or f"'{part}'" in text or f"{part}=" in text, f"{path} never writes the key {part!r} ({row})"


def test_the_figures_command_runs_the_cited_experiments():
    make = (ROOT / "Makefile").read_text()
    figures = set(re.search(r"^FIGURES\s*:=\s*(.*)$", make, re.M).group(1).split())
    cited = {Path(p).stem for row in _rows() for p, _ in SOURCE.findall(row)}
    missing = {c for c in cited if not c.startswith("bench_")} - figures
    assert not missing, f"cited by the README but not run by 'make figures': {sorted(missing)}"
    for name in figures:
        assert (ROOT / "experiments" / f"{name}.py").is_file(), name
