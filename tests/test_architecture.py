"""The package's import graph keeps its layout honest: read with ``ast`` from the sources (every import, lazy ones
inside functions included), never by importing the package.

Rules (README, "Layout"):
* nothing outside ``cli/`` and ``demo/`` imports ``floorjax.cli`` or ``floorjax.demo`` (the library never
  needs its front ends);
* no cycle between modules;
* ``core/`` imports no other floorjax subpackage;
* ``calibrate/`` and ``localize/`` do not import ``synth/`` (synthetic scenes are test data, not a dependency).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "floorjax"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """floorjax modules that ``name`` imports: ``from a.b import c`` is an edge to ``a.b.c`` when that is a module,
    else to ``a.b``; relative imports are resolved against the module's package."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            if t == "floorjax" or t.startswith("floorjax."):
                while t not in known and "." in t:  # ``import floorjax.x.y`` of a name: its module
                    t = t.rpartition(".")[0]
                out.add(t)
    out.discard(name)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def _subpackage(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_graph_is_read(graph):
    # a broken reader would make every rule below pass vacuously
    assert len(graph) > 60
    assert "floorjax.core.camera" in graph["floorjax.depth.planes"]
    assert "floorjax.io.synth_folder" in graph["floorjax.synth.folder"]


def test_library_never_imports_the_front_ends(graph):
    bad = sorted((m, t) for m, ts in graph.items() if _subpackage(m) not in ("cli", "demo")
                 for t in ts if _subpackage(t) in ("cli", "demo"))
    assert not bad, f"library modules importing floorjax.cli / floorjax.demo: {bad}"


def test_core_imports_no_other_subpackage(graph):
    bad = sorted((m, t) for m, ts in graph.items() if _subpackage(m) == "core"
                 for t in ts if _subpackage(t) != "core")
    assert not bad, f"floorjax.core must stand alone: {bad}"


def test_calibrate_and_localize_do_not_import_synth(graph):
    bad = sorted((m, t) for m, ts in graph.items() if _subpackage(m) in ("calibrate", "localize")
                 for t in ts if _subpackage(t) == "synth")
    assert not bad, f"synthetic scenes are not a dependency of calibration or localization: {bad}"


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles(graph):
    cycles = _cycles(graph)
    assert not cycles, f"import cycles: {cycles}"


def _top_level_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    return {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}


def test_functions_do_not_share_names_with_modules():
    """``floorjax.x.y.y`` or a function named like a subpackage (``segment.sweep`` beside ``floorjax.sweep``)
    reads as one thing and is another."""
    mods = _modules()
    subpackages = {m.split(".")[1] for m in mods if m.count(".") >= 1}
    bad = sorted((m, name) for m, p in mods.items() for name in _top_level_names(p)
                 if name == m.rpartition(".")[2] or name in subpackages)
    assert not bad, f"functions/classes named like a floorjax module: {bad}"


#: which subpackages each may import (the README's layout section draws the same arrows)
ALLOWED = {
    "core": set(),
    "io": {"core"},
    "depth": {"core"},
    "pcam": {"core"},
    "colour": {"core", "depth"},
    "localize": {"core", "depth", "io"},
    "calibrate": {"core", "depth", "localize"},
    "synth": {"core", "io"},
    "sweep": {"core", "io", "depth", "pcam", "colour", "localize"},
}


def test_subpackages_depend_only_as_drawn(graph):
    bad = sorted((m, t) for m, ts in graph.items() if _subpackage(m) in ALLOWED for t in ts
                 if _subpackage(t) not in ALLOWED[_subpackage(m)] | {_subpackage(m)} and t != "floorjax")
    assert not bad, f"imports against the layout's arrows: {bad}"
