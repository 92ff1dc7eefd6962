"""SafetyFilter contracts: planted cases (modify / leave u_ref), bounds, infeasibility modes, every error message."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, models
from hocbf.clf import CLF
from hocbf.errors import InfeasibleQPError, NameMismatchError, NonFiniteInputError, ShapeError
from hocbf.filter import SOLVERS, FilterResult, SafetyFilter
from hocbf.models import double_integrator_system
from hocbf.qp.status import Status
from tests._systems import driving_rows
from tests.hocbf._systems import planar


def wall_filter(solver="exact", **kw):
    """``p <= 1`` with p1 = p2 = 1: the row is ``-a - 2 v + (1 - p) >= 0``, i.e. ``a <= 1 - p - 2 v``."""
    di = double_integrator_system()
    wall = HOCBF(di, 1 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    return SafetyFilter(ConstraintSet([wall]), solver=solver, **kw)


@pytest.fixture(params=SOLVERS)
def solver(request):
    return request.param


# --- planted cases ------------------------------------------------------------------------------
def test_safe_reference_is_left_unchanged(solver):
    sf = wall_filter(solver, u_min=-5, u_max=5)
    u, res = sf.filter([0.0, 0.0], [0.5])               # limit a <= 1
    assert isinstance(res, FilterResult)
    assert res.status == "optimal" and res.optimal and not res.modified
    np.testing.assert_allclose(u, [0.5], atol=1e-7)
    assert not res.active[0] and res.active_bounds.tolist() == [0]
    np.testing.assert_allclose(res.margins, [0.5], atol=1e-7)
    np.testing.assert_allclose(res.b, [1.0])
    np.testing.assert_allclose(res.slack, [0.0])


def test_unsafe_reference_is_projected_onto_the_row(solver):
    sf = wall_filter(solver, u_min=-5, u_max=5)
    x = np.array([0.2, 0.3])                            # limit a <= 1 - 0.2 - 0.6 = 0.2
    u, res = sf.filter(x, [3.0])
    assert res.modified and res.active[0] and res.status == "optimal"
    np.testing.assert_allclose(u, [0.2], atol=1e-7)
    np.testing.assert_allclose(res.margins, [0.0], atol=1e-7)
    assert res.solve_time > 0


def test_bound_is_active_when_it_binds_first(solver):
    sf = wall_filter(solver, u_min=-1.0, u_max=0.5)
    u, res = sf.filter([0.0, 0.0], [2.0])               # row allows 1, bound 0.5
    np.testing.assert_allclose(u, [0.5], atol=1e-7)
    assert res.active_bounds.tolist() == [1] and not res.active[0]
    u, res = sf.filter([0.0, 0.0], [-3.0])
    np.testing.assert_allclose(u, [-1.0], atol=1e-7)
    assert res.active_bounds.tolist() == [-1]


def test_weighted_projection_in_two_controls(solver):
    """Disk in front: the safe set of u is a half plane; the H-weighted projection has a closed form."""
    _, cs = planar()
    H = np.array([[2.0, 0.3], [0.3, 1.0]])
    sf = SafetyFilter(cs, H=H, solver=solver)
    x, theta, u_ref = np.array([0.0, 0.1]), np.array([2.0, 0.0]), np.array([3.0, 0.5])
    A, c = (np.asarray(v) for v in cs.function(x, theta)[:2])
    c = c.ravel()
    a, c0 = A[0], float(c[0])
    assert a @ u_ref + c0 < 0                           # planted: the disk row is violated by u_ref
    Hinv = np.linalg.inv(H)
    expected = u_ref + Hinv @ a * (-(a @ u_ref + c0)) / (a @ Hinv @ a)
    assert A[1] @ expected + c[1] > 0                   # ... and the wall row is not active there
    u, res = sf.filter(x, u_ref, {"cx": 2.0, "cy": 0.0})
    np.testing.assert_allclose(u, expected, atol=1e-6)
    assert res.active.tolist() == [True, False]


def test_vertex_of_two_rows_and_a_bound(solver):
    """Rows and bounds meet: the answer is a vertex, checked against brute force on a fine grid."""
    _, cs = planar()
    sf = SafetyFilter(cs, u_min=[-0.5, -2.0], u_max=[2.0, 2.0], solver=solver)
    x, theta, u_ref = np.array([1.5, 0.9]), np.array([2.0, 0.0]), np.array([3.0, -3.0])
    u, res = sf.filter(x, u_ref, theta)
    A, c = (np.asarray(v) for v in cs.function(x, theta)[:2])
    c = c.ravel()
    g = np.stack(np.meshgrid(np.linspace(-0.5, 2, 1001), np.linspace(-2, 2, 1601)), -1).reshape(-1, 2)
    ok = np.all(g @ A.T + c >= 0, axis=1)
    best = g[ok][np.argmin(np.sum((g[ok] - u_ref) ** 2, axis=1))]
    np.testing.assert_allclose(u, best, atol=5e-3)
    assert np.all(res.margins >= -1e-9)


def test_status_is_the_one_status_type_and_equals_its_name(solver):
    """The filter reports :class:`Status` members; they still compare (and key dicts) like the old strings."""
    sf = wall_filter(solver, u_min=-1.0, u_max=1.0, infeasible="relax")
    feasible, relaxed = sf.filter([0.0, 0.0], [0.5])[1].status, sf.filter([0.0, 2.0], [0.0])[1].status
    assert feasible is Status.OPTIMAL and relaxed is Status.RELAXED
    assert feasible == "optimal" and relaxed == "relaxed" and relaxed != "optimal" and int(relaxed) == 2
    assert {"optimal": 0, "relaxed": 1}[relaxed] == 1 and f"{feasible}" == "optimal"


# --- infeasibility --------------------------------------------------------------------------------
def test_infeasible_raise_names_the_rows(solver):
    sf = wall_filter(solver, u_min=-1.0, u_max=1.0)
    with pytest.raises(InfeasibleQPError, match=r"wall=-?\d"):
        sf.filter([0.0, 2.0], [0.0])                    # needs a <= -3


@pytest.mark.parametrize("mode", ["flag", "relax"])
def test_infeasible_flag_and_relax_return_the_least_violation_point(solver, mode):
    sf = wall_filter(solver, u_min=-1.0, u_max=1.0, infeasible=mode)
    u, res = sf.filter([0.0, 2.0], [0.0])
    assert res.status == ("relaxed" if mode == "relax" else "infeasible") and not res.optimal
    np.testing.assert_allclose(u, [-1.0], atol=1e-6)     # the bound is hard, the row is relaxed
    np.testing.assert_allclose(res.slack, [2.0], atol=1e-5)
    np.testing.assert_allclose(res.margins, [-2.0], atol=1e-5)
    assert res.active_bounds.tolist() == [-1]


def test_zero_row_with_negative_c_is_infeasible_for_every_solver(solver):
    """At the disk centre grad b = 0, so the disk row reads 0 u + 2 p b >= 0 with b < 0."""
    _, cs = planar()
    sf = SafetyFilter(cs, u_min=-4, u_max=4, solver=solver, infeasible="flag")
    u, res = sf.filter([0.5, 0.0], [0.0, 0.0], [0.5, 0.0])
    assert res.status == "infeasible"
    np.testing.assert_allclose(res.slack, [2.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(u, [0.0, 0.0], atol=1e-5)


# --- options and structure -------------------------------------------------------------------------
def test_exact_without_compiler_equals_compiled():
    a = wall_filter("exact", u_min=-2, u_max=2, compile=True)
    b = wall_filter("exact", u_min=-2, u_max=2, compile=False)
    assert a.compiled and not b.compiled
    rng = np.random.default_rng(3)
    for _ in range(30):
        x, u_ref = rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 1)
        ra, rb = a.filter(x, u_ref)[1], b.filter(x, u_ref)[1]
        np.testing.assert_allclose(ra.u, rb.u, atol=1e-13)
        assert ra.status == rb.status and (ra.active == rb.active).all()


def test_import_is_light():
    """hocbf.filter / clf / interop load neither torch, cvxpy, python-control nor matplotlib at import."""
    import subprocess
    import sys

    code = ("import sys, hocbf.filter, hocbf.clf, hocbf.interop; "
            "print([m for m in ('torch', 'cvxpy', 'control', 'matplotlib') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_exact_function_is_one_branch_free_casadi_function():
    sf = wall_filter("exact", u_min=-2, u_max=2)
    fn = sf.function
    assert fn.name_in() == ["x", "theta", "u_ref", "u_min", "u_max"]
    u, feasible, _ = fn([0.2, 0.3], [], [3.0], [-2.0], [2.0])
    assert float(u) == pytest.approx(0.2, abs=1e-12) and float(feasible) == 1.0
    with pytest.raises(AttributeError, match="not 'cvxpy'"):
        _ = wall_filter("cvxpy").function


def test_casadi_function_embeds_the_conic_solver(tmp_path):
    cs, lo, hi = driving_rows(), models.BICYCLE_U_MIN, models.BICYCLE_U_MAX
    sf = SafetyFilter(cs, lo, hi, solver="casadi")
    fn = sf.function
    assert fn.name_in() == ["x", "theta", "u_ref", "u_min", "u_max"] and fn.name_out() == ["u"]
    x, theta, u_ref = [10.0, 0.5, 0.05, 8.0, 0.02], [0.0, 25.0, 5.5, 1.0, 1.0], [1.0, 0.8]
    u = np.asarray(fn(x, theta, u_ref, lo, hi)).ravel()
    np.testing.assert_allclose(u, sf.filter(x, u_ref, theta)[0], atol=1e-8)
    np.testing.assert_allclose(u, SafetyFilter(cs, lo, hi).filter(x, u_ref, theta)[0], atol=1e-8)
    from hocbf.backends import generate_c

    source = generate_c(fn, tmp_path)                   # C source for deployment (links against the solver)
    assert source.stat().st_size > 1000


def test_call_returns_only_the_control_and_params_by_name():
    _, cs = planar()
    sf = SafetyFilter(cs)
    assert sf.param_names == ("cx", "cy")
    u1 = sf([0.0, 0.1], [3.0, 0.5], {"cx": 2.0, "cy": 0.0})
    u2 = sf([0.0, 0.1], [3.0, 0.5], [2.0, 0.0])
    np.testing.assert_allclose(u1, u2)
    np.testing.assert_allclose(sf.params_vector({"cy": 0.0, "cx": 2.0}), [2.0, 0.0])


def test_accepts_hocbf_or_list_and_reports_properties():
    di = double_integrator_system()
    wall = HOCBF(di, 1 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    for rows in (wall, [wall]):
        sf = SafetyFilter(rows, u_min=-1, u_max=2, H=[3.0])
        assert sf.row_names == ("wall",) and sf.solver == "exact" and sf.infeasible == "raise"
        np.testing.assert_allclose(sf.H, [[3.0]])
        np.testing.assert_allclose(sf.u_min, [-1.0]) and np.testing.assert_allclose(sf.u_max, [2.0])
    assert "wall" in repr(sf)


def test_one_sided_and_absent_bounds(solver):
    sf = wall_filter(solver, u_min=None, u_max=[np.inf])
    u, res = sf.filter([0.0, 0.0], [-50.0])
    np.testing.assert_allclose(u, [-50.0], atol=1e-6)
    assert res.active_bounds.tolist() == [0]


def test_exact_refuses_an_enumeration_that_is_too_large():
    rows, xs = [], [ca.SX.sym(f"x{i}") for i in range(6)]
    us = [ca.SX.sym(f"u{i}") for i in range(6)]
    sys6 = ControlAffineSystem.from_dynamics(xs, us, us)
    rows = [HOCBF(sys6, 1 - xs[i] - xs[(i + 1) % 6], penalties=1.0, name=f"r{i}") for i in range(6)]
    with pytest.raises(ValueError, match="use solver='casadi'"):
        SafetyFilter(rows, u_min=-1, u_max=1)
    SafetyFilter(rows, u_min=-1, u_max=1, solver="casadi")   # the conic solver has no such limit


# --- error messages -------------------------------------------------------------------------------
CONSTRUCTOR_ERRORS = [
    (dict(solver="qpth"), ValueError, "solver must be one of"),
    (dict(infeasible="ignore"), ValueError, "infeasible must be one of"),
    (dict(conic="gurobi"), ValueError, "conic must be one of"),
    (dict(relax_weight=0.0), ValueError, "relax_weight must be a finite number > 0"),
    (dict(relax_weight=float("nan")), ValueError, "relax_weight must be a finite number > 0"),
    (dict(active_tol=-1e-3), ValueError, r"active_tol must be a number in \[0, 1\)"),
    (dict(compile="yes"), ValueError, "compile must be True, False or 'auto'"),
    (dict(u_min=[0.0, 1.0]), ShapeError, r"u_min must be a number or have shape \(1,\)"),
    (dict(u_max=np.zeros((1, 1))), ShapeError, r"u_max must be a number or have shape \(1,\)"),
    (dict(u_min=[np.nan]), NonFiniteInputError, "u_min contains NaN"),
    (dict(u_min=1.0, u_max=-1.0), ValueError, "u_min must not exceed u_max: control 'a'"),
    (dict(H=np.eye(2)), ShapeError, r"H must have shape \(1, 1\)"),
    (dict(H=[[np.inf]]), NonFiniteInputError, "H contains NaN or inf"),
    (dict(H=[[-1.0]]), ValueError, "H must be symmetric positive definite"),
]


@pytest.mark.parametrize("kwargs, exc, match", CONSTRUCTOR_ERRORS)
def test_constructor_errors(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        wall_filter(**kwargs)


def test_constructor_type_errors():
    with pytest.raises(TypeError, match="constraints must be a ConstraintSet"):
        SafetyFilter("wall")
    with pytest.raises(TypeError, match="clf must be a CLF"):
        wall_filter(clf="speed")
    di = double_integrator_system()
    other = double_integrator_system()
    with pytest.raises(ValueError, match="build it on the constraints' system"):
        wall_filter(clf=CLF(other, (other.state("v") - 1) ** 2))
    wall = HOCBF(di, 1 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    with pytest.raises(NameMismatchError, match="'wall' is used twice"):
        SafetyFilter(wall, clf=CLF(di, (di.state("v") - 1) ** 2, name="wall"))
    with pytest.raises(TypeError, match="unexpected keyword"):
        SafetyFilter(wall, bounds=(0, 1))


FILTER_ERRORS = [
    (([0.0], [0.0], None), ShapeError, r"x must have shape \(2,\) \(p, v\), got shape \(1,\)"),
    (([0.0, np.nan], [0.0], None), NonFiniteInputError, r"x contains NaN or inf at entries \[1\] \(v\)"),
    (([0.0, 0.0], [0.0, 1.0], None), ShapeError, r"u_ref must have shape \(1,\) \(a\)"),
    (([0.0, 0.0], [np.inf], None), NonFiniteInputError, r"u_ref contains NaN or inf at entries \[0\] \(a\)"),
]


@pytest.mark.parametrize("args, exc, match", FILTER_ERRORS)
def test_filter_errors(solver, args, exc, match):
    with pytest.raises(exc, match=match):
        wall_filter(solver).filter(*args)


def test_params_errors():
    _, cs = planar()
    sf = SafetyFilter(cs)
    with pytest.raises(NameMismatchError, match=r"params are required: this filter has parameters \['cx', 'cy'\]"):
        sf.filter([0, 0], [0, 0])
    with pytest.raises(NameMismatchError, match=r"unknown names \['cz'\], missing names \['cy'\]"):
        sf.filter([0, 0], [0, 0], {"cx": 1.0, "cz": 2.0})
    with pytest.raises(ShapeError, match=r"params must have shape \(2,\) ordered like \['cx', 'cy'\]"):
        sf.filter([0, 0], [0, 0], [1.0])
    with pytest.raises(NonFiniteInputError, match=r"params contains NaN or inf at entries \[1\] \(cy\)"):
        sf.filter([0, 0], [0, 0], [1.0, np.nan])
