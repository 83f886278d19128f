"""The package layout's promises, checked on the import graph of the source (no code is run).

Imports inside ``if TYPE_CHECKING:`` count too: a type-only cycle is still two modules that need
each other. Implicit imports of parent packages do not.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("polysim", "exporters")


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of this project that ``name`` imports anywhere in its source."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "import_module" and node.args \
                and isinstance(node.args[0], ast.Constant):
            targets = [node.args[0].value]
        else:
            continue
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def _within(name: str, *prefixes: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_graph_is_read(graph):
    assert "polysim.stages.planes" in graph["polysim.pipeline"]
    assert "polysim.geometry.polytope" in graph["exporters.parts"] or "polysim.io.polytopes_json" in graph["exporters.parts"]


def test_no_import_cycle(graph):
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))
    assert _cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]  # the search finds one when there is one


def test_exporters_depend_on_geometry_only(graph):
    allowed = ("exporters", "polysim.errors", "polysim.geometry", "polysim.util", "polysim.io")
    for name, targets in graph.items():
        if _within(name, "exporters"):
            bad = sorted(t for t in targets if not _within(t, *allowed))
            assert not bad, f"{name} imports {bad}"


def test_only_the_commands_and_the_checkers_asset_reading_import_exporters(graph):
    for name, targets in graph.items():
        if _within(name, "polysim") and any(_within(t, "exporters") for t in targets):
            assert _within(name, "polysim.commands", "polysim.checks.assets"), name


def test_the_floor_stands_on_nothing_above_it(graph):
    above = ("polysim.stages", "polysim.solvers", "polysim.checks", "polysim.evaluation", "polysim.pipeline",
             "polysim.config", "polysim.commands", "polysim.cli", "exporters")
    for name, targets in graph.items():
        if _within(name, "polysim.geometry", "polysim.util", "polysim.io"):
            bad = sorted(t for t in targets if _within(t, *above))
            assert not bad, f"{name} imports {bad}"
