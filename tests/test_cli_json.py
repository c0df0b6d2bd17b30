"""Every command's ``--json`` output against its pin (``tests/data/cli_json``, written before the restructure by
``tests/cli_json_cases.py``): same keys, same strings and integers, floats within 1e-5 relative (XLA may fuse a
moved function differently). Timings are compared by presence only."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from cli_json_cases import CASES, fill

from floorjax.cli import main

PINS = Path(__file__).resolve().parent / "data" / "cli_json"


def _diff(got, want, path="") -> list[str]:
    if isinstance(want, dict):
        if not isinstance(got, dict):
            return [f"{path}: expected an object, got {type(got).__name__}"]
        out = [f"{path}.{k}: missing" for k in want if k not in got]
        out += [f"{path}.{k}: unexpected key" for k in got if k not in want]
        for k in want:
            if k in got:
                out += _diff(got[k], want[k], f"{path}.{k}")
        return out
    if isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            return [f"{path}: expected a list of {len(want)}, got {got!r:.80}"]
        return [d for i, (g, w) in enumerate(zip(got, want)) for d in _diff(g, w, f"{path}[{i}]")]
    if isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
        if math.isnan(want) and math.isnan(got):
            return []
        return [] if math.isclose(got, want, rel_tol=1e-5, abs_tol=1e-6) else [f"{path}: {got!r} != {want!r}"]
    return [] if got == want and type(got) is type(want) else [f"{path}: {got!r} != {want!r}"]


def test_diff_reports_what_differs():
    assert _diff({"a": 1.0, "b": [1, "x"]}, {"a": 1.0 + 1e-9, "b": [1, "x"]}) == []
    assert _diff({"a": 1.1}, {"a": 1.0}) == [".a: 1.1 != 1.0"]
    assert _diff({"a": 1}, {"a": 1, "b": 2}) == [".b: missing"]
    assert _diff({"a": [1]}, {"a": [1, 2]}) and _diff({"a": True}, {"a": 1})


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("cli_json")


def _portable(obj, data, tmp):
    """Paths under the shared data folder and the scratch folder written as ``{data}`` / ``{tmp}``, so a pin
    does not depend on where the repository and ../shared sit."""
    if isinstance(obj, dict):
        return {k: _portable(v, data, tmp) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_portable(v, data, tmp) for v in obj]
    if isinstance(obj, str):
        return obj.replace(str(data), "{data}").replace(str(tmp), "{tmp}")
    return obj


def _run(argv, capsys) -> dict:
    capsys.readouterr()
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.mark.parametrize("name", list(CASES))
def test_json_matches_pin(name, shared_data, scratch, capsys):
    case = CASES[name]
    if "after" in case and not (scratch / f".{case['after']}.done").exists():
        _run(fill(CASES[case["after"]]["argv"], shared_data, scratch), capsys)
        (scratch / f".{case['after']}.done").touch()
    got = _portable(_run(fill(case["argv"], shared_data, scratch), capsys), shared_data, scratch)
    if name in [c.get("after") for c in CASES.values()]:
        (scratch / f".{name}.done").touch()
    want = json.loads((PINS / f"{name}.json").read_text())
    for key in case.get("volatile", []):
        assert key in got, f"{name}: key {key!r} missing"
        got[key], want[key] = None, None
    problems = _diff(got, want)
    assert not problems, f"{name}: " + "; ".join(problems[:10])
