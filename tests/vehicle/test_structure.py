"""The vehicle case study's structure: no import cycles, one command table, subpackages that import nothing."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT

PACKAGE = "examples.vehicle"
ROOT = REPO_ROOT / "examples" / "vehicle"


def _modules(root: Path, package: str) -> dict[str, Path]:
    """Dotted name -> file of every module below ``root`` (a package ``__init__`` is named like the package)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join((package, *parts))] = path
    return out


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module -> the modules of ``package`` it imports anywhere in its body (functions included)."""
    modules = _modules(root, package)
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = here.rsplit(".", node.level - 1)[0] if node.level > 1 else here
                    base = f"{anchor}.{base}" if base else anchor
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                           for alias in node.names]
            else:
                continue
            edges.update(t for t in targets if t in modules and t != name)
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle ``[a, b, ..., a]`` of ``graph``, or None if it is acyclic."""
    state: dict[str, int] = {}            # 1: on the current path, 2: done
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

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_sees_an_import_inside_a_function(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import g\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    graph = import_graph(pkg, "pkg")
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.c"} and graph["pkg.c"] == {"pkg.a"}
    assert find_cycle(graph) == ["pkg.a", "pkg.sub.b", "pkg.c", "pkg.a"]
    (pkg / "c.py").write_text("import numpy\n")
    assert find_cycle(import_graph(pkg, "pkg")) is None


def test_the_case_study_has_no_import_cycle():
    graph = import_graph(ROOT, PACKAGE)
    assert len(graph) > 40 and graph[f"{PACKAGE}.cli"]
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"


def test_no_module_registers_with_the_command_line():
    """The command table of ``cli`` is the only one: no module of the case study imports ``cli`` back."""
    graph = import_graph(ROOT, PACKAGE)
    importers = sorted(m for m, edges in graph.items() if f"{PACKAGE}.cli" in edges)
    assert importers == [f"{PACKAGE}.__main__"]


@pytest.mark.parametrize("init", sorted(p.relative_to(ROOT).as_posix() for p in ROOT.rglob("__init__.py")))
def test_package_inits_import_nothing(init):
    tree = ast.parse((ROOT / init).read_text())
    assert ast.get_docstring(tree), f"{init} says what the package holds"
    assert not [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))], init


def test_constants_are_defined_in_one_place():
    """dt, bounds, radii, lane widths and speeds live in ``constants``; no other module assigns one of them."""
    from examples.vehicle import constants

    names = set(constants.__all__)
    assert {"DT", "U_MIN", "U_MAX", "DISK_RADIUS", "LANE_HALF_WIDTH", "LANE_THRESHOLD", "SPEED_REF"} <= names
    redefined = {}
    for name, path in _modules(ROOT, PACKAGE).items():
        if name == f"{PACKAGE}.constants":
            continue
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] \
                if isinstance(node, ast.AnnAssign) else []
            assigned = {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
            if assigned & names:
                redefined[name] = sorted(assigned & names)
    assert not redefined, f"constants assigned outside examples.vehicle.constants: {redefined}"


def test_no_text_cites_documents_users_cannot_see():
    """Docstrings and comments cite the paper or say it, never an internal document or an issue number."""
    benchmarks = [REPO_ROOT / "benchmarks" / f"{n}.py" for n in ("constraint_eval", "nmpc", "qp_layer",
                                                                       "render", "safety_filter")]
    cited = re.compile(r"DESIGN(\.md)? ?(section )?[0-9]|[Ii]ssue[ -]?[0-9]")
    hits = [f"{p.name}:{i}" for p in [*ROOT.rglob("*.py"), *benchmarks]
            for i, line in enumerate(p.read_text().splitlines(), 1) if cited.search(line)]
    assert not hits, hits
