"""Every third-party module the code imports is provided by a dependency that ``pyproject.toml`` declares.

A green run on a machine with packages installed by hand once hid an undeclared ``reportlab``; this
test reads the imports themselves (``ast``), so a missing declaration fails here on any machine where
the package happens to be installed. The rules:

- the shipped packages' module-level imports come from ``project.dependencies``;
- an import inside a function of a shipped package (an optional feature, loaded when used) may also
  come from an optional extra other than ``test`` (``cluster``: Ray);
- the tests and benchmarks may use the dependencies and every extra.

A module is mapped to the distributions that provide it with ``importlib.metadata``.
"""

from __future__ import annotations

import ast
import importlib.metadata as metadata
import re
import sys
import tomllib
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


@dataclass(frozen=True)
class Import:
    """One third-party import: top-level module, where it is, and whether it runs when its module loads."""

    module: str
    file: Path
    line: int
    lazy: bool


def _requirement_name(requirement: str) -> str:
    """The normalised distribution name of a PEP 508 requirement (``Pillow>=10`` → ``pillow``)."""
    return re.sub(r"[-_.]+", "-", re.split(r"[\s<>=!~;\[(@]", requirement.strip(), maxsplit=1)[0]).lower()


def _normalise(distribution: str) -> str:
    return re.sub(r"[-_.]+", "-", distribution).lower()


def declared(extras: list[str]) -> set[str]:
    """Distribution names of the dependencies and of the given extras."""
    project = PYPROJECT["project"]
    requirements = list(project["dependencies"])
    for extra in extras:
        requirements += project["optional-dependencies"][extra]
    return {_requirement_name(r) for r in requirements}


def shipped_packages() -> list[str]:
    """Top-level packages the wheel ships (setuptools' ``packages.find.include`` patterns)."""
    patterns = PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]
    return sorted(p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()
                  and any(fnmatch(p.name, pattern) for pattern in patterns))


def _local_names() -> set[str]:
    """Our own importable names: the packages at the root, and the benchmarks, which import each other."""
    names = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    return names | {f.stem for f in (ROOT / "tests" / "benchmarks").glob("*.py")}


def python_files(folder: Path) -> list[Path]:
    """The ``.py`` files under ``folder``, leaving out hidden folders and installed tools."""
    skip = {"node_modules", "build", "dist", "tools"}
    return sorted(f for f in folder.rglob("*.py")
                  if not any(part.startswith(".") or part in skip for part in f.relative_to(ROOT).parts[:-1]))


class _ImportVisitor(ast.NodeVisitor):
    def __init__(self, file: Path) -> None:
        self.file = file
        self.depth = 0
        self.found: list[Import] = []

    def _function(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function  # noqa: N815

    def _add(self, name: str, node: ast.AST) -> None:
        self.found.append(Import(name.split(".")[0], self.file, node.lineno, lazy=self.depth > 0))

    def visit_Import(self, node: ast.Import) -> None:  # noqa: N802
        for alias in node.names:
            self._add(alias.name, node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:  # noqa: N802
        if node.module and not node.level:
            self._add(node.module, node)


def imports_in(source: str, file: Path) -> list[Import]:
    """The imports of a source text that are not of the standard library."""
    visitor = _ImportVisitor(file)
    visitor.visit(ast.parse(source, filename=str(file)))
    return [i for i in visitor.found if i.module not in sys.stdlib_module_names]


def third_party_imports(files: list[Path]) -> list[Import]:
    """Imports of modules that are neither the standard library nor ours."""
    ours = _local_names()
    return [i for file in files for i in imports_in(file.read_text(encoding="utf-8"), file) if i.module not in ours]


def providers() -> dict[str, list[str]]:
    """Top-level module → distributions, as ``packages_distributions`` gives it, plus the top-level extension
    modules that it leaves out (in 3.11 it infers names from ``.py`` files only: xatlas ships one ``.so``)."""
    found = {name: list(dists) for name, dists in metadata.packages_distributions().items()}
    for distribution in metadata.distributions():
        for file in distribution.files or ():
            if len(file.parts) == 1 and file.suffix in (".so", ".pyd"):
                found.setdefault(file.name.split(".")[0], []).append(distribution.metadata["Name"])
    return found


def undeclared(imports: list[Import], allowed: set[str], lazy_allowed: set[str]) -> list[str]:
    """One line per import that no allowed distribution provides."""
    providers_of = providers()
    problems = []
    for item in imports:
        dists = {_normalise(d) for d in providers_of.get(item.module, [])}
        permitted = lazy_allowed if item.lazy else allowed
        if not dists & permitted:
            where = f"{item.file.relative_to(ROOT)}:{item.line}"
            what = f"provided by {', '.join(sorted(dists))}" if dists else "not installed here"
            problems.append(f"{where}: import {item.module} ({what}) is not declared in pyproject.toml")
    return problems


def test_shipped_code_imports_only_declared_dependencies():
    runtime = declared([])
    optional = declared([e for e in PYPROJECT["project"]["optional-dependencies"] if e != "test"])
    files = [f for package in shipped_packages() for f in python_files(ROOT / package)]
    assert len(files) > 50  # the walk found the code
    problems = undeclared(third_party_imports(files), runtime, optional)
    assert not problems, "\n".join(problems)


def test_tests_and_benchmarks_import_only_declared_dependencies():
    everything = declared(list(PYPROJECT["project"]["optional-dependencies"]))
    problems = undeclared(third_party_imports(python_files(ROOT / "tests")), everything, everything)
    assert not problems, "\n".join(problems)


def test_the_checker_sees_an_undeclared_import():
    """The rules on a module that imports numpy at the top and pytest in a function."""
    source = "import numpy\n\ndef later():\n    import pytest\n    return pytest\n"
    imports = imports_in(source, ROOT / "tests" / "probe.py")
    assert [(i.module, i.lazy) for i in imports] == [("numpy", False), ("pytest", True)]
    assert len(undeclared(imports, allowed=set(), lazy_allowed={"pytest"})) == 1  # numpy at the top: undeclared
    assert undeclared(imports, allowed={"numpy"}, lazy_allowed={"numpy", "pytest"}) == []
    assert len(undeclared(imports, allowed={"numpy"}, lazy_allowed={"numpy"})) == 1  # pytest: no extra has it


@pytest.mark.parametrize("requirement, name", [("Pillow>=10.0", "pillow"), ("opencv_contrib-python-headless",
                                               "opencv-contrib-python-headless"), ("ray[default]>=2.9", "ray"),
                                              ("torch>=2.3; python_version>'3'", "torch")])
def test_requirement_names(requirement, name):
    assert _requirement_name(requirement) == name
