"""The C export on one small relaxing filter with a CLF and a one-sided bound: the same controls as the Python
filter where the CLF weight decides the relaxed control, the candidate count and its limit, the stack figure
against the compiler's own measure, the mode of the written files, and a filter with no readable layout."""

import re
import subprocess

import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, SafetyFilter
from hocbf.clf import CLF
from hocbf.errors import ExportError
from hocbf.export import export_c, library, run_c
from hocbf.models import double_integrator_system
from tests.conftest import COMPILER, needs_cc

#: states (p, v) and references a: feasible ones, and relaxed ones whose control is interior to the bound
STATES = np.array([[0.0, 0.0], [0.5, 1.0], [0.9, 2.0], [1.5, 3.0], [1.2, 1.6], [0.0, -1.0]])
U_REF = np.array([[1.0], [3.0], [0.0], [-1.0], [3.0], [5.0]])


def _filter(rows: int = 1, infeasible: str = "relax") -> SafetyFilter:
    """Double integrator, walls ``p <= 1 + i / 10``, a CLF driving ``v`` to 1 (slack weight 1/2), ``a >= -2`` with no
    upper bound, and a light relaxation weight (0.1) so that the CLF's weight shapes the relaxed control."""
    di = double_integrator_system()
    walls = [HOCBF(di, 1 + i / 10 - di.state("p"), penalties=[1.0, 1.0], name=f"wall{i}") for i in range(rows)]
    clf = CLF(di, (di.state("v") - 1.0) ** 2, rate=2.0, slack_weight=0.5, name="cruise")
    return SafetyFilter(ConstraintSet(walls, name="walls"), u_min=-2.0, u_max=np.inf, clf=clf, infeasible=infeasible,
                        relax_weight=0.1, compile=False)


@pytest.fixture(scope="module")
def exported():
    sf = _filter()
    return sf, export_c(sf, prefix="guard")


@needs_cc
def test_the_c_library_relaxes_like_the_python_filter(exported):
    sf, lib = exported
    out = run_c(lib, STATES, U_REF)
    expected = [sf.filter(x, u) for x, u in zip(STATES, U_REF)]
    assert [str(res.status) for _, res in expected] == ["optimal", "optimal", "relaxed", "relaxed", "relaxed",
                                                        "optimal"]
    assert out.status.tolist() == [0, 0, 2, 2, 2, 0]
    np.testing.assert_allclose(out.u, [u for u, _ in expected], rtol=1e-12, atol=1e-12)
    assert np.all(out.u > -2.0 + 1e-3)                              # not decided by the bound alone


def test_a_relaxing_filter_counts_the_clf_among_the_violated_sets(exported):
    """One wall and one CLF may each be violated (2^2 sets), and the control sits at its finite lower bound or is
    free (2 sides): 8 candidates. Twelve walls and the CLF make 2^13 * 3 > 10^4 with |a| <= 2."""
    _, lib = exported
    assert lib.relax_candidates == 2**2 * 2
    di = double_integrator_system()
    walls = [HOCBF(di, 1 + i / 10 - di.state("p"), penalties=[1.0, 1.0], name=f"wall{i}") for i in range(12)]
    clf = CLF(di, (di.state("v") - 1.0) ** 2, rate=2.0, slack_weight=0.5, name="cruise")
    big = SafetyFilter(ConstraintSet(walls), -2.0, 2.0, clf=clf, infeasible="relax", compile=False)
    with pytest.raises(ValueError) as info:
        export_c(big)
    assert str(info.value) == library.MESSAGES["relax_size"].format(count=2**13 * 3, rows=13, q=1,
                                                                    limit=library.MAX_RELAX_CANDIDATES)


def _deepest_stack(directory, name: str, function: str) -> int:
    """Bytes of the deepest call chain from ``function`` in GCC's call graph with stack use (``-fcallgraph-info``)."""
    proc = subprocess.run([COMPILER, "-std=c99", "-O0", "-fcallgraph-info=su", "-c", name, "-o", "lib.o"],
                          cwd=directory, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"{COMPILER} has no -fcallgraph-info (GCC 10 or later): {proc.stderr[-200:]}")
    text = (directory / "lib.ci").read_text()
    frame = {m[1]: int(m[2]) for m in re.finditer(r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes', text)}
    calls = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
        calls.setdefault(m[1], set()).add(m[2])

    def deepest(node, seen=()):
        return frame.get(node, 0) + max((deepest(t, seen + (node,)) for t in calls.get(node, ()) if t not in seen),
                                        default=0)

    return deepest(function)


@needs_cc
def test_the_stack_figure_is_what_the_compiler_measures_less_its_scalars(exported, tmp_path):
    """Unoptimised, every local lives on the stack: the deepest chain from ``guard_step`` holds the work arrays
    the figure counts plus scalars and frame overhead, which stay well under the arrays' size here."""
    _, lib = exported
    for name, text in lib.files.items():
        (tmp_path / name).write_text(text)
    measured = _deepest_stack(tmp_path, "guard.c", "guard_step")
    assert 0.5 * measured <= lib.stack_bytes <= measured
    assert f"about {lib.stack_bytes} bytes of stack" in lib.files["guard.h"]


def test_written_files_are_readable_by_all_and_writable_by_the_owner_only(exported, tmp_path):
    _, lib = exported
    written = export_c(exported[0], tmp_path / "out", prefix="guard")
    assert written.files == lib.files
    assert {p.name: p.stat().st_mode & 0o777 for p in written.paths} == {name: 0o644 for name in lib.files}


def test_a_filter_without_a_readable_packed_layout_is_refused(exported, monkeypatch):
    sf, _ = exported
    monkeypatch.setattr(sf, "_slices", None)
    with pytest.raises(ExportError) as info:
        export_c(sf)
    assert str(info.value) == library.MESSAGES["layout"].format(detail="SafetyFilter._slices is missing")
