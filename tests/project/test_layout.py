"""The test tree mirrors the packages: core tests never import the case studies, no test module imports another."""

import ast
import textwrap

import pytest

from tests.conftest import REPO_ROOT

TESTS = REPO_ROOT / "tests"
CORE = ("hocbf", "feasibility", "perception")     #: test folders of the library's packages
FOLDERS = (*CORE, "vehicle", "project")


def _imported_modules(source: str) -> set[str]:
    """Modules imported by ``source``, and by any string constant in it that parses as Python (a subprocess
    script); relative imports are left out (the test tree has none)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "import" in node.value:
            try:
                names |= _imported_modules(textwrap.dedent(node.value))
            except SyntaxError:
                continue
    return names


def _files(*folders: str) -> list:
    return sorted(p for folder in folders for p in (TESTS / folder).rglob("*.py"))


def test_every_test_module_lives_in_a_package_folder():
    assert sorted(p.name for p in TESTS.glob("test_*.py")) == []
    for folder in {p.parent for p in TESTS.rglob("*.py")}:
        assert (folder / "__init__.py").is_file(), f"{folder.relative_to(REPO_ROOT)} is not a package"
    assert {p.name for p in TESTS.iterdir() if p.is_dir() and (p / "__init__.py").is_file()} == set(FOLDERS)


@pytest.mark.parametrize("path", [*_files(*CORE), *TESTS.glob("*.py")], ids=lambda p: str(p.relative_to(TESTS)))
def test_core_tests_and_shared_helpers_never_import_the_examples(path):
    found = {m for m in _imported_modules(path.read_text()) if m == "examples" or m.startswith("examples.")}
    assert not found, f"{path.relative_to(REPO_ROOT)} imports {sorted(found)}: take the system from hocbf.models"


@pytest.mark.parametrize("path", _files(*FOLDERS), ids=lambda p: str(p.relative_to(TESTS)))
def test_no_test_module_imports_another(path):
    found = {m for m in _imported_modules(path.read_text()) if m.rsplit(".", 1)[-1].startswith("test_")}
    assert not found, f"{path.relative_to(REPO_ROOT)} imports {sorted(found)}: move the builder to a helper module"
