"""The layers of docs/architecture.md hold: each package imports only the packages its row allows, and no
import cycle exists between our modules. Every import counts, inside functions and under TYPE_CHECKING too."""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.fixtures import REPO

DOC = REPO / "docs" / "architecture.md"


def layer_table(text: str) -> dict[str, set[str]]:
    """``{package: packages it may import}`` from the doc's table (rows ``| `pkg` | ... | `a`, `b` |``)."""
    rules: dict[str, set[str]] = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and re.fullmatch(r"`\w+`", cells[0]):
            rules[cells[0].strip("`")] = set(re.findall(r"`(\w+)`", cells[2]))
    return rules


LAYERS = layer_table(DOC.read_text(encoding="utf-8"))


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def our_modules() -> dict[str, Path]:
    """Every module of the packages in the table, by dotted name."""
    return {module_name(f): f for package in LAYERS for f in sorted((REPO / package).rglob("*.py"))}


def imports_of(path: Path, name: str, modules: dict[str, Path]) -> Iterator[tuple[str, int]]:
    """(our module imported, line) for every import statement in the file, at any depth."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base
                                                                                               else []))
            # ``from a import b`` imports the module a.b where there is one, else names of a
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # ``import a.b.c`` of a name inside a module: that module
                target = target.rpartition(".")[0]
            if target:
                yield target, node.lineno


def import_graph() -> dict[str, dict[str, int]]:
    modules = our_modules()
    return {name: dict(imports_of(path, name, modules)) for name, path in modules.items()}


def test_the_table_covers_every_package():
    packages = {p.name for p in REPO.iterdir() if (p / "__init__.py").is_file() and p.name != "tests"}
    assert set(LAYERS) == packages
    for package, allowed in LAYERS.items():
        assert allowed <= set(LAYERS) - {package}, package


def test_every_import_respects_the_layers():
    broken = [f"{name} (line {line}) imports {target}: {name.split('.')[0]} may import "
              f"{', '.join(sorted(LAYERS[name.split('.')[0]])) or 'nothing of ours'}"
              for name, targets in import_graph().items() for target, line in targets.items()
              if target.split(".")[0] != name.split(".")[0]
              and target.split(".")[0] not in LAYERS[name.split(".")[0]]]
    assert not broken, "\n".join(broken)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


def test_no_import_cycle_between_our_modules():
    graph = {name: set(targets) - {name} for name, targets in import_graph().items()}
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


@pytest.mark.parametrize(("graph", "has_cycle"), [({"a": {"b"}, "b": {"c"}, "c": set()}, False),
                                                   ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, True),
                                                   ({"a": {"a"}}, True)])
def test_the_cycle_finder(graph, has_cycle):
    assert (find_cycle(graph) is not None) == has_cycle


def test_the_table_parser_reads_a_row():
    rules = layer_table("| `reports` | PDF, GLB | `core`, `geometry` |\n| package | what | may import |\n")
    assert rules == {"reports": {"core", "geometry"}}
