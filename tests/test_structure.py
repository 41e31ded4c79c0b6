"""The house rules, checked on the source: no import cycle among the modules of ``psychic``,
``psychic.control`` and ``psychic.sim`` (imports inside functions count too), no file over the
400-line guide, no private name imported across modules, no reference to documents the
repository does not contain."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"psychic": ROOT / "psychic", "psychic.control": ROOT / "control", "psychic.sim": ROOT / "sim"}
MAX_LINES = 400


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in PACKAGES.items():
        for path in sorted(folder.glob("*.py")):
            name = pkg if path.stem == "__init__" else f"{pkg}.{path.stem}"
            out[name] = path
    return out


def _resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, target] if target else base)


def _imports(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, list[str]]]:
    """(imported module, names taken from it) for every import of the file, at any depth."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.stem == "__init__"
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = _resolve(name, is_package, node.level, node.module) if node.level else (node.module or "")
            names = [a.name for a in node.names]
            for n in names:  # `from . import x` may import a submodule
                if f"{base}.{n}" in known:
                    found.append((f"{base}.{n}", []))
            if base in known:
                found.append((base, names))
        elif isinstance(node, ast.Import):
            found.extend((a.name, []) for a in node.names if a.name in known)
    return found


def _graph() -> dict[str, set[str]]:
    known = _modules()
    graph = {m: set() for m in known}
    for name, path in known.items():
        for target, _ in _imports(name, path, known):
            if target != name:
                graph[name].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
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

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    graph = _graph()
    # The package's __init__ re-exports its modules; a module importing its package's
    # __init__ (e.g. for __version__) is not a design cycle, so those edges are left out.
    for m in graph:
        graph[m] = {t for t in graph[m] if t not in PACKAGES}
    assert _cycles(graph) == []


def test_dependency_direction():
    """The core never imports control or sim; control never imports sim."""
    graph = _graph()
    for m, targets in graph.items():
        if m.startswith("psychic.control") or m.startswith("psychic.sim"):
            continue
        assert not {t for t in targets if t.startswith(("psychic.control", "psychic.sim"))}, m
    for m, targets in graph.items():
        if m.startswith("psychic.control"):
            assert not {t for t in targets if t.startswith("psychic.sim")}, m


@pytest.mark.parametrize("name", sorted(_modules()))
def test_file_within_the_size_guide(name):
    n = len(_modules()[name].read_text().splitlines())
    assert n <= MAX_LINES, f"{name}: {n} lines (guide: {MAX_LINES})"


def test_no_private_names_imported_across_modules():
    known = _modules()
    offenders = []
    for name, path in known.items():
        for target, names in _imports(name, path, known):
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private and target != name:
                offenders.append(f"{name} imports {private} from {target}")
    assert offenders == []


def test_no_reference_to_documents_outside_the_repository():
    pattern = re.compile(r"DESIGN ?§|STYLE[ ]habit|DESIGN\.md|STYLE\.md")
    files = [
        p
        for folder in ("psychic", "control", "sim", "tests", "examples", "benchmarks")
        for p in (ROOT / folder).rglob("*.py")
    ] + [ROOT / "README.md"]
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in files
        if p.exists()
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line) and p.name != "test_structure.py"
    ]
    assert hits == []
