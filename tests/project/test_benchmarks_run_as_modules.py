"""The benchmarks run as ``python -m benchmarks.<name>`` from the repository root, with no ``sys.path`` edits."""

import os
import subprocess
import sys

from tests.conftest import REPO_ROOT

REPO = REPO_ROOT
NAMES = ("constraint_eval", "nmpc", "qp_layer", "render", "safety_filter", "robust_rows", "stress_qp", "export_c",
         "certify", "mutation", "evaluation_profile", "certify_speed")


def test_benchmarks_leave_sys_path_alone():
    # benchmarks.mutation sets sys.path only in a forked child, to import a mutated copy of the package
    edits = [n for n in NAMES if n != "mutation" and "sys.path" in (REPO / "benchmarks" / f"{n}.py").read_text()]
    assert not edits, edits


def test_benchmarks_import_as_modules_of_the_package():
    code = ("import importlib, sys\nfrom pathlib import Path\n"
            f"mods = [importlib.import_module('benchmarks.' + n) for n in {NAMES!r}]\n"
            "print(all(hasattr(m, 'main') for m in mods),\n"
            "      sys.modules['benchmarks'].RESULTS_DIR.relative_to(Path.cwd()))")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "docs/results/benchmarks"]


def test_the_evaluation_profile_attributes_the_time_to_its_stages(tmp_path):
    # one short run of two variants: the stages and the projection are written, and the stages are disjoint calls
    out = tmp_path / "PROFILE.md"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-m", "benchmarks.evaluation_profile", "--episodes", "2", "--steps", "6",
                           "--variants", "no_dcbf,dcbf_gt", "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    rows = [line for line in text.splitlines() if line.startswith(("| no_dcbf", "| dcbf_gt"))]
    assert len(rows) == 2 and "800,000 frames" in text and "multiply-adds per 80 x 200 frame" in text
    for row in rows:
        shares = [float(c.strip().rstrip(" %")) for c in row.strip("|").split("|")[5:]]
        assert len(shares) == 9 and all(s >= 0 for s in shares) and abs(sum(shares) - 100) <= 5
