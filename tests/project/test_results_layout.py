"""Results in one place: ``docs/results/<study>/``, every file naming the command, machine and date that made it,
and every link of the README to a local file resolving."""

import re

import pytest

from tests.conftest import REPO_ROOT

REPO = REPO_ROOT
RESULTS = REPO / "docs" / "results"
FILES = sorted(p for p in RESULTS.rglob("*.md") if p.name != "README.md")


def test_the_studies_have_their_folders():
    assert {p.parent.relative_to(RESULTS).parts[0] for p in FILES} == {"vehicle", "benchmarks", "feasibility"}
    assert not list((REPO / "examples" / "vehicle").rglob("RESULTS*.md"))
    assert not (REPO / "examples" / "vehicle" / "results_vision").exists()
    assert not (REPO / "feasibility" / "RESULTS.md").exists()


@pytest.mark.parametrize("path", FILES, ids=[p.relative_to(RESULTS).as_posix() for p in FILES])
def test_every_results_file_says_how_it_was_made(path):
    text = path.read_text().lower()
    for word in ("command", "machine", "date"):
        assert word in text, f"{path.relative_to(REPO)} does not say its {word}"


def test_the_readme_links_resolve_and_results_links_point_to_docs_results():
    readme = (REPO / "README.md").read_text()
    links = [t for t in re.findall(r"\]\(([^)#\s]+)\)", readme) if not re.match(r"[a-z]+://", t)]
    assert links, "the README lost its links"
    missing = [t for t in links if not (REPO / t).exists()]
    assert not missing, f"README links to missing files: {missing}"
    results = [t for t in links if "RESULTS" in t or t.endswith((".png", ".rrd", ".json"))]
    assert results and all(t.startswith("docs/") for t in results), results
