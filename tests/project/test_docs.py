"""The docs site: every page of the nav exists, relative links resolve, and the user guide's code runs.

The strict build itself (``mkdocs build --strict``: API pages from the docstrings, no broken reference) runs in CI.
"""

import re

import pytest

from hocbf.errors import MissingExtraError
from tests.conftest import REPO_ROOT

yaml = pytest.importorskip("yaml")

ROOT = REPO_ROOT
DOCS = ROOT / "docs"
GUIDE = sorted((DOCS / "guide").glob("*.md"))


def _nav_pages(entries):
    for entry in entries:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        if isinstance(value, list):
            yield from _nav_pages(value)
        else:
            yield value


def _config() -> dict:
    return yaml.safe_load((ROOT / "mkdocs.yml").read_text())


def test_every_nav_page_exists_and_every_guide_page_is_in_the_nav():
    pages = list(_nav_pages(_config()["nav"]))
    assert [p for p in pages if not (DOCS / p).is_file()] == []
    assert {f"guide/{p.name}" for p in GUIDE} <= set(pages)


@pytest.mark.parametrize("page", [DOCS / "index.md", *GUIDE], ids=lambda p: p.name)
def test_relative_links_resolve(page):
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
    local = [link for link in links if "://" not in link]
    assert [link for link in local if not (page.parent / link).exists()] == []


@pytest.mark.parametrize("page", GUIDE, ids=lambda p: p.name)
def test_guide_code_runs(page):
    """Each page's python blocks run in order in one namespace, as a reader would paste them."""
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.DOTALL)
    namespace: dict = {}
    for block in blocks:
        try:
            exec(compile(block, str(page), "exec"), namespace)
        except MissingExtraError as exc:      # a base install: the page says which extra the snippet needs
            pytest.skip(str(exc))
