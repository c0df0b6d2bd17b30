"""The README's Python blocks run as written (from the repository root, the shared data beside it)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def test_readme_has_a_tour():
    blocks = _blocks()
    assert blocks and "import jax" in blocks[0]


def test_readme_python_blocks_run(shared_data, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    namespace: dict = {"__name__": "readme"}
    for code in _blocks():
        code = code.replace("../shared/data", str(shared_data))  # FLOORJAX_SHARED may point elsewhere
        exec(compile(code, "README.md", "exec"), namespace)
    out = capsys.readouterr().out
    assert "(8, 37, 5)" in out and "final error (m):" in out
    assert float(out.split("final error (m):")[1].split()[0]) < 0.5  # a tracking filter, not a lost one
