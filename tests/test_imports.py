"""Dependencies run one way: no import cycle among conseq's modules (docs/design.md).

Every import counts, at module level or inside a function: a function-level import only hides a
cycle until a refactor moves it. ``from package import name`` depends on ``package.name`` where
that is a module, else on the package; the top-level package itself (whose ``__init__`` every
submodule's import runs first) is left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

import conseq

ROOT = Path(conseq.__file__).parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target not in (name, "conseq"):
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    """conseq's modules -> the conseq modules each imports."""
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, edges = work[-1]
            nxt = next(edges, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.append(member)
                    if member == node:
                        break
                if len(group) > 1:
                    groups.append(sorted(group))
    return groups


def test_the_scanner_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_conseq():
    graph = import_graph()
    assert "conseq.errors" in graph and graph["conseq.errors"] == set()  # the leaf of the errors
    assert "conseq.run.storage" in graph["conseq.run.ownership"]  # the scanner sees real imports
    assert cycles(graph) == []


#: Each subpackage -> the conseq subpackages it may import (docs/design.md, "Parts"); the top-level
#: leaves (errors) and the compatibility modules (policy, sb3) are open to all.
LAYERS = {
    "env": {"env"},
    "approx": {"approx", "env", "run"},
    "learn": {"learn", "env", "approx"},
    "run": {"run", "env", "learn", "approx"},
    "deploy": {"deploy", "run", "env", "learn", "approx"},
}


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 else ""


def test_the_subpackages_import_downwards_only():
    graph = import_graph()
    assert {_package(m) for m in graph} >= set(LAYERS)
    wrong = sorted(
        f"{module} -> {target}"
        for module, targets in graph.items()
        if _package(module) in LAYERS
        for target in targets
        if _package(target) and _package(target) not in LAYERS[_package(module)]
    )
    assert wrong == []
