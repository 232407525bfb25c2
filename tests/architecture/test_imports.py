"""The dependency rules of docs/architecture.md ("Dependencies point down"), checked on the source: no import
cycle between files; no import from a lower top-level folder to a higher one (engine < client < server <
worker: the REST client speaks to a service through its API alone); and neither the engine nor the client
imports the service (server/, worker/) by name either."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# the top-level folders, lowest first: each may import those before it
PACKAGES = ("engine", "client", "server", "worker")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}


def _imported(path: Path, name: str, known: dict[str, Path]) -> set[str]:
    """Modules of this project that a file imports, at module level or inside functions."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # `from a import b`: the module a.b where it is one, else the module a (b is a name in it)
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _graph() -> dict[str, set[str]]:
    known = _modules()
    return {name: _imported(path, name, known) for name, path in known.items()}


def _cycle_from(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle, as a list of modules that ends where it starts; None when the graph has none."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def test_no_import_cycle_between_files():
    cycle = _cycle_from(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle_from({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle_from({"a": {"b"}, "b": set()}) is None


def _upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """The imports from a lower top-level folder to a higher one (PACKAGES order), as (importer, imported)."""
    layer = {package: i for i, package in enumerate(PACKAGES)}
    return sorted(
        (src, dst) for src, dsts in graph.items() for dst in dsts if layer[dst.split(".")[0]] > layer[src.split(".")[0]]
    )


def test_no_import_runs_up_between_top_level_folders():
    assert _upward(_graph()) == []


def test_the_layer_check_finds_an_upward_import():
    graph = {
        "server.services": {"worker.queues", "engine.errors"},
        "worker.tasks": {"server.db"},
        "engine.errors": set(),
    }
    assert _upward(graph) == [("server.services", "worker.queues")]


@pytest.mark.parametrize("package", ["engine", "client"])
def test_the_engine_and_the_client_import_nothing_of_the_service_by_name(package: str):
    # importlib.import_module("server..."), entry points spelled in code: what the static graph cannot see
    named = [
        str(p.relative_to(ROOT))
        for p in (ROOT / package).rglob("*.py")
        if any(f'"{pkg}.' in p.read_text() or f"'{pkg}." in p.read_text() for pkg in ("server", "worker"))
    ]
    assert named == []
