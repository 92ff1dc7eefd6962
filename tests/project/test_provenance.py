"""Run provenance: the command, machine, date, versions and commit recorded with every results file."""

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hocbf import _provenance as pv


def test_command_line_quotes_what_a_shell_would_split():
    assert pv.command_line("python -m examples.vehicle", ["demo", "--out", "my out", "x;y"]) == \
        "python -m examples.vehicle demo --out 'my out' 'x;y'"
    assert pv.command_line("python -m benchmarks.render", []) == "python -m benchmarks.render"


def test_run_info_records_command_machine_date_and_versions():
    info = pv.run_info("python -m benchmarks.x --quick", packages=("numpy", "no_such_package_here"))
    assert info["command"] == "python -m benchmarks.x --quick"
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", info["date"])
    assert info["versions"] == {"python": ".".join(map(str, sys.version_info[:3])), "numpy": np.__version__,
                                "no_such_package_here": None}
    assert f"{info['cpus']} logical CPUs" in info["machine"] and info["cpus"] >= 1
    assert json.loads(json.dumps(info)) == info
    lines = pv.markdown_lines(info)
    assert lines[0] == "- command: `python -m benchmarks.x --quick`" and lines[1] == f"- date: {info['date']}"
    assert f"numpy {np.__version__}" in lines[3] and lines[4].startswith("- code: git ")


def test_versions_are_looked_up_without_importing():
    code = ("import sys\nfrom hocbf._provenance import run_info\ninfo = run_info(packages=('torch', 'matplotlib'))\n"
            "print(sorted(m for m in ('torch', 'matplotlib') if m in sys.modules), info['command'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("[] ")                     # default command: this process's own command line
    assert "-c" in out


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_commit_of_a_checkout_and_outside_one(tmp_path):
    assert pv.git_commit(tmp_path) is None
    repo = tmp_path / "repo"
    repo.mkdir()
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    (repo / "a.txt").write_text("1")
    subprocess.run([*git, "add", "a.txt"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "one"], check=True)
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert pv.git_commit(repo) == head
    (repo / "b.txt").write_text("untracked files do not count")
    assert pv.git_commit(repo) == head
    (repo / "a.txt").write_text("2")
    assert pv.git_commit(repo) == f"{head}+modified"
