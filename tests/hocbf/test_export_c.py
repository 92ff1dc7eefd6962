"""The standalone C export of a SafetyFilter (hocbf.export): the same statuses and controls as the Python filter.

Four filters (Ames' ACC CLF-CBF-QP in ``infeasible="raise"`` mode, Xiao and Belta's HOCBF ACC with run-time
penalties in ``"flag"`` mode, a unicycle with a distance barrier and a coupled ``H`` in ``"relax"`` mode, the
vehicle's 3-row dCBF QP in ``"relax"`` mode) are exported, compiled with ``-std=c99 -Wall -Wextra -Werror -O2``
and run over 10^4 random inputs each (2 % with NaN or inf), in one harness process per filter; every status must
equal the Python filter's, every control agree to 1e-12 (relative to ``max(1, |u|)``).
"""

import functools
import itertools
import os
import shutil
import subprocess
import sys
import tempfile
from fractions import Fraction
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import (
    CompileError,
    ExportError,
    InfeasibleQPError,
    NonFiniteInputError,
    PenaltyError,
    ShapeError,
    SolverError,
)
from hocbf.export import STATUSES, STRICT_FLAGS, export_c, harness, library, run_c
from hocbf.filter import SafetyFilter
from hocbf.models import BICYCLE_U_MAX, BICYCLE_U_MIN, ames_acc, double_integrator_system, hocbf_acc
from tests._systems import driving_rows
from tests.conftest import COMPILER, REPO_ROOT, needs_cc

REPO = REPO_ROOT
N_STATES = 10_000
CORRUPT = 0.02  #: fraction of inputs with one NaN or inf entry
RELAX_WEIGHT = 1e6  #: relax_weight of every filter here
SANITIZE = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")


# --- the filters and their random inputs --------------------------------------------------------------------------
def unicycle_filter() -> SafetyFilter:
    """``(px, py, theta, v)``, controls ``(omega, a)``: keep ``sqrt((px - ox)^2 + (py - oy)^2) >= 1`` (undefined at
    the centre) and ``v <= 2``; coupled ``H``, asymmetric bounds, ``infeasible="relax"``."""
    px, py, th, v = (ca.SX.sym(n) for n in ("px", "py", "theta", "v"))
    omega, a = ca.SX.sym("omega"), ca.SX.sym("a")
    system = ControlAffineSystem.from_dynamics([px, py, th, v], [omega, a],
                                               [v * ca.cos(th), v * ca.sin(th), omega, a], name="unicycle")
    ox, oy = ca.SX.sym("ox"), ca.SX.sym("oy")
    distance = HOCBF(system, ca.sqrt((px - ox) ** 2 + (py - oy) ** 2) - 1.0, penalties=[1.0, 2.0], params=[ox, oy],
                     name="obstacle")
    speed = HOCBF(system, 2.0 - v, penalties=1.0, name="speed")
    return SafetyFilter(ConstraintSet([distance, speed], name="unicycle"), u_min=[-3.0, -2.0], u_max=[3.0, 1.5],
                        H=[[2.0, 0.5], [0.5, 1.0]], infeasible="relax", relax_weight=RELAX_WEIGHT)


def acc_filter() -> SafetyFilter:
    model = ames_acc()
    return SafetyFilter(model.constraints, model.u_min, model.u_max, H=model.H, clf=model.clf)


def hocbf_acc_filter() -> SafetyFilter:
    model = hocbf_acc(penalties=(None, None))
    return SafetyFilter(model.constraints, model.u_min, model.u_max, H=model.H, clf=model.clf, infeasible="flag",
                        relax_weight=RELAX_WEIGHT)


def vehicle_filter() -> SafetyFilter:
    return SafetyFilter(driving_rows(), BICYCLE_U_MIN, BICYCLE_U_MAX, infeasible="relax", relax_weight=RELAX_WEIGHT)


def _uniform(rng, lo, hi, n):
    return rng.uniform(lo, hi, size=(n, len(lo)))


def acc_inputs(rng, n):
    x = _uniform(rng, [0.0, 0.0, 20.0], [100.0, 30.0, 150.0], n)                   # p, v, z
    return x, rng.normal(0.0, 4000.0, size=(n, 1)), np.zeros((n, 0))


def hocbf_acc_inputs(rng, n):
    x, u_ref, _ = acc_inputs(rng, n)
    return x, u_ref, _uniform(rng, [-0.03, -0.03], [3.0, 3.0], n)                # gap_p1, gap_p2


def unicycle_inputs(rng, n):
    x = _uniform(rng, [-1.0, -1.0, -np.pi, -0.5], [6.0, 6.0, np.pi, 3.0], n)
    theta = _uniform(rng, [1.0, 1.0], [4.0, 4.0], n)                              # ox, oy
    x[: n // 100, :2] = theta[: n // 100]                                         # at the centre: rows undefined
    return x, rng.normal(0.0, 2.0, size=(n, 2)), theta


def vehicle_inputs(rng, n):
    x = _uniform(rng, [0.0, -1.9, -0.3, 0.0, -0.3], [30.0, 1.9, 0.3, 12.0, 0.3], n)   # s, d, mu, v, delta
    theta = _uniform(rng, [-0.02, 30.0, -6.5, 0.2, 0.2], [0.02, 70.0, 6.5, 3.0, 3.0], n)
    theta[: n // 100, 3] = 0.0                                                    # a zero dCBF penalty
    return x, rng.normal(size=(n, 2)) * [3.0, 0.5], theta


FILTERS = {  # name: (filter, inputs, statuses the random inputs must reach)
    "acc": (acc_filter, acc_inputs, {"optimal", "infeasible", "nonfinite"}),
    "hocbf_acc": (hocbf_acc_filter, hocbf_acc_inputs, {"optimal", "infeasible", "nonfinite", "penalty"}),
    "unicycle": (unicycle_filter, unicycle_inputs, {"optimal", "relaxed", "nonfinite"}),
    "vehicle": (vehicle_filter, vehicle_inputs, {"optimal", "relaxed", "nonfinite", "penalty"}),
}


def random_inputs(name: str, n: int = N_STATES, seed: int = 0):
    """Inputs of filter ``name``; a fraction :data:`CORRUPT` of them get one NaN, +inf or -inf entry."""
    rng = np.random.default_rng(seed)
    arrays = FILTERS[name][1](rng, n)
    widths = np.cumsum([a.shape[1] for a in arrays])
    for i in rng.choice(n, int(CORRUPT * n), replace=False):
        column = int(rng.integers(widths[-1]))
        part = int(np.searchsorted(widths, column, side="right"))
        arrays[part][i, column - (widths[part - 1] if part else 0)] = rng.choice([np.nan, np.inf, -np.inf])
    return arrays


def python_outcome(sf: SafetyFilter, x, u_ref, theta):
    """``(status name, u, margins)`` of the Python filter; an exception becomes the status the C library gives."""
    try:
        u, res = sf.filter(x, u_ref, theta)
    except NonFiniteInputError:
        return "nonfinite", None, None
    except PenaltyError:
        return "penalty", None, None
    except InfeasibleQPError:
        return "infeasible", None, None
    except SolverError:
        return "solver", None, None
    return str(res.status), u, res.margins


def soft_rows(sf: SafetyFilter, x, theta):
    """``(A, c, rho)`` of the relaxation's soft rows: the HOCBF rows (capped weights), then the CLF rows."""
    cs, values = sf.constraints, dict(zip(sf.param_names, theta))
    A, c, _ = (np.asarray(v, dtype=float) for v in cs.function(x, [values[n] for n in cs.param_names]))
    rho = RELAX_WEIGHT / np.clip(RELAX_WEIGHT * np.sum(A**2, axis=1) / np.linalg.eigvalsh(sf.H)[0] / 1e10, 1, 1e300)
    rows, consts, weights = list(A), list(c.ravel()), list(rho)
    for clf in sf.clfs:
        a, b, _ = clf.evaluate(x, {n: values[n] for n in clf.param_names} or None)
        rows.append(np.ravel(a))
        consts.append(float(b))
        weights.append(clf.slack_weight)
    return np.array(rows), np.array(consts), np.array(weights)


def exact_relaxed_optimum(sf: SafetyFilter, x, u_ref, theta, u):
    """The minimiser of the filter's relaxation ``1/2 |u - u_ref|_H^2 + sum 1/2 rho_i min(0, A_i u + c_i)^2`` over
    the box, in exact rational arithmetic, on the partition of ``u`` (the rows it violates, the bounds it sits on);
    None when no reading of that partition satisfies the exact KKT conditions."""
    A, c, rho = soft_rows(sf, x, theta)
    H = [[Fraction(v) for v in row] for row in sf.H]
    lo, hi, q = sf.u_min, sf.u_max, len(u)
    side = [2 if u[j] == hi[j] else 1 if u[j] == lo[j] else 0 for j in range(q)]
    value = A @ u + c
    sure = [bool(v < 0) for v in value]
    unsure = [i for i, v in enumerate(value) if abs(v) <= 1e-9 * (abs(c[i]) + np.abs(A[i]) @ np.abs(u))]
    Af, cf, rf = [[Fraction(v) for v in row] for row in A], [Fraction(v) for v in c], [Fraction(v) for v in rho]
    ur = [Fraction(v) for v in u_ref]
    for flips in itertools.product((False, True), repeat=len(unsure)):
        P = list(sure)
        for i, flip in zip(unsure, flips):
            P[i] = P[i] != flip
        ue = [Fraction(lo[j]) if side[j] == 1 else Fraction(hi[j]) if side[j] == 2 else Fraction(0) for j in range(q)]
        free = [j for j in range(q) if side[j] == 0]
        # grad F(u) = H (u - u_ref) + sum_P rho_i (A_i u + c_i) A_i = K u - g: solve K_FF u_F = g_F - K_FD u_D
        K = [[H[a][b] + sum(rf[i] * Af[i][a] * Af[i][b] for i in range(len(c)) if P[i]) for b in range(q)]
             for a in range(q)]
        g = [sum(H[a][b] * ur[b] for b in range(q)) - sum(rf[i] * cf[i] * Af[i][a] for i in range(len(c)) if P[i])
             for a in range(q)]
        M = [[K[a][b] for b in free] + [g[a] - sum(K[a][b] * ue[b] for b in range(q) if side[b])] for a in free]
        for col in range(len(free)):                                       # Gauss-Jordan, exact
            pivot = next(r for r in range(col, len(free)) if M[r][col] != 0)
            M[col], M[pivot] = M[pivot], M[col]
            M[col] = [v / M[col][col] for v in M[col]]
            for r in range(len(free)):
                if r != col:
                    M[r] = [v - M[r][col] * w for v, w in zip(M[r], M[col])]
        for r, j in enumerate(free):
            ue[j] = M[r][-1]
        v = [sum(Af[i][j] * ue[j] for j in range(q)) + cf[i] for i in range(len(c))]
        grad = [sum(K[a][b] * ue[b] for b in range(q)) - g[a] for a in range(q)]
        if (all((v[i] <= 0) if P[i] else (v[i] >= 0) for i in range(len(c)))
                and all(lo[j] <= ue[j] <= hi[j] for j in range(q))
                and all(grad[j] <= 0 if side[j] == 2 else grad[j] >= 0 if side[j] == 1 else True for j in range(q))):
            return np.array([float(w) for w in ue])
    return None


@functools.cache
def comparison(name: str):
    """Filter ``name``, its inputs, the C library's outputs and the Python filter's outcomes (computed once)."""
    sf = FILTERS[name][0]()
    inputs = random_inputs(name)
    out = run_c(export_c(sf, prefix=f"t_{name}"), *inputs)
    return sf, inputs, out, [python_outcome(sf, *args) for args in zip(*inputs)]


def disagreements(out, expected):
    """Indices where both return a control and the controls differ beyond 1e-12 of ``max(1, |u|)``."""
    return [i for i, (_, u, _) in enumerate(expected)
            if u is not None and np.any(np.abs(out.u[i] - u) > 1e-12 * np.maximum(1.0, np.abs(u)))]


# --- the contract: same status, same control ----------------------------------------------------------------------
@needs_cc
@pytest.mark.parametrize("name", sorted(FILTERS))
def test_c_library_matches_the_python_filter_on_random_states(name):
    sf, inputs, out, expected = comparison(name)
    names = np.array([e[0] for e in expected])
    codes = np.array([STATUSES[s] for s in names])
    mismatch = np.nonzero(out.status != codes)[0]
    assert mismatch.size == 0, (f"{mismatch.size} statuses differ, first at {mismatch[0]}: C "
                                f"{out.status[mismatch[0]]} vs Python {names[mismatch[0]]!r}")
    assert FILTERS[name][2] <= set(names), f"the random inputs reach only {set(names)}"
    control = np.array([e[1] is not None for e in expected])
    assert np.isnan(out.u[~control]).all() and np.isnan(out.margins[~control]).all()
    assert np.isfinite(out.u[control]).all()
    # where the controls differ, the Python filter's relaxation is the inexact one: the C control is the exact
    # optimum of the relaxation (rational arithmetic, KKT verified), the Python control is not
    differ = disagreements(out, expected)
    for i in differ:
        assert names[i] in ("relaxed", "infeasible"), f"state {i}: the C control of an optimal QP differs"
        exact = exact_relaxed_optimum(sf, inputs[0][i], inputs[1][i], inputs[2][i], out.u[i])
        assert exact is not None, f"state {i}: the C control is not the exact optimum of the relaxation"
        np.testing.assert_array_less(np.abs(out.u[i] - exact), 1e-12 * np.maximum(1.0, np.abs(exact)))
        assert np.any(np.abs(expected[i][1] - exact) > 1e-12 * np.maximum(1.0, np.abs(exact)))
    agree = control.copy()
    agree[differ] = False
    m_py = np.array([e[2] for i, e in enumerate(expected) if agree[i]])
    np.testing.assert_allclose(out.margins[agree], m_py, rtol=1e-9, atol=1e-9)


@needs_cc
def test_python_relaxation_agrees_with_the_exact_export():
    """On one of these relaxed vehicle states daqp stops with a slack 1.6e-4 (relative) off the optimum; the re-solve
    on its active set is the optimum (KKT verified) and must be kept, though it moved that far."""
    _, _, out, expected = comparison("vehicle")
    assert disagreements(out, expected) == []


def sanitizers_work() -> bool:
    """Whether the compiler builds and runs a program under AddressSanitizer and UBSan."""
    with tempfile.TemporaryDirectory() as work:
        src = Path(work) / "t.c"
        src.write_text("int main(void) { return 0; }\n")
        try:
            built = subprocess.run([COMPILER, *SANITIZE, str(src), "-o", str(src.with_suffix(""))],
                                   capture_output=True, timeout=60).returncode == 0
            return built and subprocess.run([str(src.with_suffix(""))], capture_output=True, timeout=60).returncode == 0
        except (OSError, subprocess.SubprocessError):
            return False


@pytest.mark.slow
@needs_cc
def test_c_library_is_clean_under_address_and_undefined_behaviour_sanitizers():
    if not sanitizers_work():
        pytest.skip(f"{COMPILER} has no AddressSanitizer / UBSan runtime")
    sf, inputs, out, _ = comparison("vehicle")            # its states reach the relaxation
    checked = run_c(export_c(sf, prefix="t_vehicle"), *inputs, flags=STRICT_FLAGS + SANITIZE)
    np.testing.assert_array_equal(checked.status, out.status)
    np.testing.assert_array_equal(checked.u, out.u)


@needs_cc
def test_exported_filter_is_scale_invariant_where_the_python_relaxation_overflows():
    """Rows ``k (-a - 2 v + 1 - p) >= 0`` and ``k (a + 2 v + 2 + p) >= 0``, ``|a| <= 2``, for k = 1e-2 .. 1e300: at
    ``(p, v) = (0, 0)`` the row ``a <= 1`` projects ``u_ref = 1.5`` to 1; at ``(0, 3)`` it asks ``a <= -5``, the
    QP is infeasible, and the relaxation (``rho k^2 >= 100``) brakes at the bound, -2. Beyond k ~ 1e150 the Python
    relaxation overflows (``|A|^2``) and its conic solvers give up; the exported one does not."""
    di = double_integrator_system()
    k = ca.SX.sym("k")
    rows = [HOCBF(di, k * (1 - di.state("p")), penalties=[1.0, 1.0], params=[k], name="wall"),
            HOCBF(di, k * (2 + di.state("p")), penalties=[1.0, 1.0], params=[k], name="floor")]
    sf = SafetyFilter(ConstraintSet(rows), -2.0, 2.0, infeasible="relax", compile=False)
    scales = 10.0 ** np.arange(-2, 301, 22)
    x = np.repeat([[0.0, 0.0], [0.0, 3.0]], len(scales), axis=0)
    u_ref = np.repeat([[1.5], [0.0]], len(scales), axis=0)
    out = run_c(export_c(sf, prefix="wall"), x, u_ref, np.tile(scales, 2)[:, None])
    assert out.status.tolist() == [STATUSES["optimal"]] * len(scales) + [STATUSES["relaxed"]] * len(scales)
    np.testing.assert_allclose(out.u[:, 0], [1.0] * len(scales) + [-2.0] * len(scales), rtol=1e-12)


# --- the library as a C user sees it ------------------------------------------------------------------------------
TWO_FILTERS = r"""
#include <math.h>
#include <stdio.h>
#include "t_acc.h"
#include "t_unicycle.h"

int main(void)
{
    const double x_acc[T_ACC_N_STATES] = {0.0, 20.0, 100.0}, u_ref_acc[T_ACC_N_CONTROLS] = {500.0};
    const double x_uni[T_UNICYCLE_N_STATES] = {0.0, 0.0, 0.5, 1.5}, u_ref_uni[T_UNICYCLE_N_CONTROLS] = {0.0, 1.0};
    const double params[T_UNICYCLE_N_PARAMS] = {1.5, 1.0};
    double u[2], margins[2];
    int status = 99, rc;
    rc = t_acc_step(x_acc, u_ref_acc, NULL, u, &status, margins);
    printf("acc %d %s %.17g %.17g\n", rc, t_acc_status_name(status), u[0], margins[0]);
    rc = t_unicycle_step(x_uni, u_ref_uni, params, u, &status, NULL);
    printf("unicycle %d %s %.17g %.17g\n", rc, t_unicycle_status_name(status), u[0], u[1]);
    rc = t_unicycle_step(x_uni, u_ref_uni, NULL, u, &status, margins);
    printf("no-params %d %s %d %d\n", rc, t_unicycle_status_name(status), isnan(u[0]) != 0, isnan(margins[1]) != 0);
    rc = t_acc_step(NULL, u_ref_acc, NULL, u, NULL, NULL);
    printf("null-x %d\n", rc);
    printf("names %s %s\n", t_acc_status_name(T_ACC_PENALTY), t_unicycle_status_name(42));
    return 0;
}
"""


@needs_cc
def test_two_exported_filters_link_into_one_program(tmp_path):
    acc, unicycle = acc_filter(), unicycle_filter()
    export_c(acc, tmp_path, prefix="t_acc")
    export_c(unicycle, tmp_path, prefix="t_unicycle")
    (tmp_path / "main.c").write_text(TWO_FILTERS)
    subprocess.run([COMPILER, *STRICT_FLAGS, "main.c", "t_acc.c", "t_unicycle.c", "-o", "main", "-lm"], cwd=tmp_path,
                   check=True, capture_output=True, timeout=300)
    lines = subprocess.run(["./main"], cwd=tmp_path, check=True, capture_output=True, text=True).stdout.splitlines()
    words = [line.split() for line in lines]
    u, res = acc.filter([0.0, 20.0, 100.0], [500.0])
    assert words[0][:3] == ["acc", "0", "optimal"]
    np.testing.assert_allclose([float(w) for w in words[0][3:]], [u[0], res.margins[0]], rtol=1e-12)
    u, res = unicycle.filter([0.0, 0.0, 0.5, 1.5], [0.0, 1.0], [1.5, 1.0])
    assert words[1][:3] == ["unicycle", "0", str(res.status)] and res.modified     # the filter acts here
    np.testing.assert_allclose([float(w) for w in words[1][3:]], u, rtol=1e-12)
    assert lines[2:] == ["no-params 1 argument 1 1", "null-x 1", "names penalty unknown"]


@pytest.mark.skipif(shutil.which("make") is None, reason="no make on PATH")
@needs_cc
def test_the_makefile_builds_the_library_and_the_harness(tmp_path):
    export_c(acc_filter(), tmp_path, prefix="acc")
    subprocess.run(["make", "-s", "libacc.a", "acc_harness", "CFLAGS=" + " ".join(STRICT_FLAGS)], cwd=tmp_path,
                   check=True, capture_output=True, timeout=300)
    assert (tmp_path / "libacc.a").stat().st_size > 0 and os.access(tmp_path / "acc_harness", os.X_OK)


@needs_cc
def test_harness_times_every_call():
    sf = acc_filter()
    inputs = [a[:200] for a in random_inputs("acc")]
    timed = run_c(export_c(sf, prefix="t_acc"), *inputs, repeats=3)
    assert timed.times.shape == (3, 200) and (timed.times > 0).all() and (timed.times < 1e-2).all()
    expected = [STATUSES[python_outcome(sf, *args)[0]] for args in zip(*inputs)]
    np.testing.assert_array_equal(timed.status, expected)


# --- generation: deterministic, inert at import, safe writes, precise refusals ------------------------------------
SUBPROCESS = """
import sys
import hocbf.export
from hocbf.filter import SafetyFilter
from hocbf.models import BICYCLE_U_MAX, BICYCLE_U_MIN
from tests._systems import driving_rows
sf = SafetyFilter(driving_rows(), BICYCLE_U_MIN, BICYCLE_U_MAX, infeasible="relax", compile=False)
hocbf.export.export_c(sf, sys.argv[1], prefix="veh")
"""


def test_generation_is_deterministic_and_compiles_nothing(tmp_path):
    files = export_c(vehicle_filter(), prefix="veh").files
    assert export_c(vehicle_filter(), prefix="veh").files == files            # a fresh filter: the same bytes
    cache = tmp_path / "cache"
    env = {**os.environ, "PYTHONHASHSEED": "12345", "PATH": "", "HOCBF_CACHE_DIR": str(cache)}
    subprocess.run([sys.executable, "-c", SUBPROCESS, str(tmp_path / "out")], cwd=REPO, env=env, check=True,
                   capture_output=True, timeout=300)
    assert {p.name: p.read_text() for p in (tmp_path / "out").iterdir()} == files
    assert not cache.exists()              # no compiler on PATH, no cache: generating the C runs none of it


def test_files_are_replaced_not_written_through_links(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    out = tmp_path / "out"
    out.mkdir()
    (out / "wall.h").symlink_to(victim)
    lib = export_c(wall_filter(), out, prefix="wall")
    assert victim.read_text() == "keep"
    assert not (out / "wall.h").is_symlink() and (out / "wall.h").read_text() == lib.files["wall.h"]
    assert sorted(p.name for p in out.iterdir()) == ["Makefile", "wall.c", "wall.h", "wall_harness.c"]
    assert lib.paths == tuple(out / name for name in lib.files)


@functools.cache
def wall_filter(rows: int = 1, infeasible: str = "raise", solver: str = "exact") -> SafetyFilter:
    """``p <= 1 + i / 10`` for ``rows`` rows, ``|a| <= 2``."""
    di = double_integrator_system()
    walls = [HOCBF(di, 1 + i / 10 - di.state("p"), penalties=[1.0, 1.0], name=f"wall{i}") for i in range(rows)]
    return SafetyFilter(ConstraintSet(walls), -2.0, 2.0, solver=solver, infeasible=infeasible, compile=False)


REFUSALS = [
    (lambda: export_c("filter"), TypeError, library.MESSAGES["filter"].format(got="str")),
    (lambda: export_c(wall_filter(solver="casadi")), ValueError, library.MESSAGES["solver"].format(got="casadi")),
    *[(lambda p=p: export_c(wall_filter(), prefix=p), ValueError, library.MESSAGES["prefix"].format(got=p))
      for p in ("", "Wall", "1wall", "wall-1", "casadi_wall", "w" * 41, 7)],
    (lambda: export_c(wall_filter(14, "relax")), ValueError,
     library.MESSAGES["relax_size"].format(count=2**14 * 3, rows=14, q=1, limit=library.MAX_RELAX_CANDIDATES)),
]


@pytest.mark.parametrize("call, error, message", REFUSALS)
def test_export_refuses_with_a_precise_message(call, error, message):
    with pytest.raises(error) as info:
        call()
    assert str(info.value) == message


def test_export_refuses_a_file_as_directory(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError) as info:
        export_c(wall_filter(), tmp_path / "file")
    assert str(info.value) == library.MESSAGES["directory"].format(path=tmp_path / "file")


def test_run_c_refuses_bad_batches_with_a_precise_message():
    lib = export_c(wall_filter(), prefix="wall")
    veh = export_c(vehicle_filter(), prefix="veh")
    cases = [
        (lambda: run_c(lib.files, [[0, 0]], [[0]]), TypeError, harness.MESSAGES["exported"].format(got="dict")),
        (lambda: run_c(lib, [[0, 0, 0]], [[0]]), ShapeError,
         harness.MESSAGES["batch"].format(name="x", size=2, names="p, v", shape=(1, 3))),
        (lambda: run_c(lib, [[0, 0]], [[0], [1]]), ShapeError, harness.MESSAGES["length"].format(counts=[1, 2, 1])),
        (lambda: run_c(veh, np.zeros((1, 5)), np.zeros((1, 2))), ValueError,
         harness.MESSAGES["params"].format(names=list(veh.param_names))),
        (lambda: run_c(lib, [[0, 0]], [[0]], repeats=-1), ValueError, harness.MESSAGES["repeats"].format(got=-1)),
        (lambda: run_c(lib, [[0, 0]], [[0]], compiler="no-such-cc"), CompileError,
         harness.MESSAGES["no_compiler"].format(compiler="no-such-cc")),
    ]
    for call, error, message in cases:
        with pytest.raises(error) as info:
            call()
        assert str(info.value) == message


@needs_cc
def test_run_c_reports_a_failing_compiler_and_a_failing_harness():
    lib = export_c(wall_filter(), prefix="wall")
    with pytest.raises(CompileError, match="compiling the harness of 'wall' failed"):
        run_c(lib, [[0.0, 0.0]], [[0.0]], compiler="false")
    broken = lib.files["wall_harness.c"].replace("    in = read_all(argv[1], &count);", "    return 3;", 1)
    with pytest.raises(ExportError, match=r"the harness of 'wall' failed \(.*exit status 3\)"):
        run_c(lib._replace(files={**lib.files, "wall_harness.c": broken}), [[0.0, 0.0]], [[0.0]], flags=("-O0",))
