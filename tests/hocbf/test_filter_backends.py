"""The three SafetyFilter solvers agree with each other, with cvxpy, and with hocbf.qp, on the vehicle QP and more."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hocbf.filter import SOLVERS, SafetyFilter
from hocbf.models import BICYCLE_U_MAX, BICYCLE_U_MIN, ames_acc, hocbf_acc
from tests._systems import driving_rows
from tests.hocbf._systems import planar

TOL = 1e-6


@pytest.fixture(scope="module")
def vehicle_filters():
    cs = driving_rows()
    return {s: SafetyFilter(cs, BICYCLE_U_MIN, BICYCLE_U_MAX, solver=s, infeasible="relax") for s in SOLVERS}


def vehicle_samples(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = rng.uniform([0, -1.5, -0.3, 2, -0.3], [30, 1.5, 0.3, 12, 0.3])
        theta = rng.uniform([-0.01, 15, -6.5, 0.5, 0.5], [0.01, 40, 6.5, 3, 3])   # kappa, obs s, d, p1, p2
        yield x, theta, rng.normal(size=2) * [3.0, 0.5]


def test_vehicle_backends_agree_feasible_and_relaxed(vehicle_filters):
    seen = set()
    for x, theta, u_ref in vehicle_samples(120):
        res = {s: f.filter(x, u_ref, theta)[1] for s, f in vehicle_filters.items()}
        ref = res["exact"]
        seen.add(ref.status)
        for s in ("casadi", "cvxpy"):
            assert res[s].status == ref.status, (s, x, theta, u_ref)
            atol = TOL if (ref.optimal or s == "casadi") else 1e-5   # relaxed: interior point ~1e-6 relative
            np.testing.assert_allclose(res[s].u, ref.u, atol=atol, err_msg=s)
            np.testing.assert_allclose(res[s].margins, ref.margins, atol=1e-5, rtol=1e-6, err_msg=s)
            np.testing.assert_allclose(res[s].slack, ref.slack, atol=1e-4, rtol=1e-6, err_msg=s)
        np.testing.assert_array_equal(res["casadi"].active, ref.active)   # both exact to ~1e-12
        if ref.optimal:
            assert np.all(ref.margins >= -1e-9) and np.all(ref.u >= BICYCLE_U_MIN) and np.all(ref.u <= BICYCLE_U_MAX)
    assert seen == {"optimal", "relaxed"}   # both branches exercised


def test_vehicle_exact_equals_a_fresh_cvxpy_problem(vehicle_filters):
    """Independent of the filter's own cvxpy backend: a plain cvxpy problem per state, Clarabel/OSQP."""
    cp = pytest.importorskip("cvxpy")
    cs = driving_rows()
    count = 0
    for x, theta, u_ref in vehicle_samples(60, seed=1):
        ev = cs.evaluate(x, theta)
        u = cp.Variable(2)
        prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - u_ref)),
                          [ev["A"] @ u + ev["c"] >= 0, u >= BICYCLE_U_MIN, u <= BICYCLE_U_MAX])
        prob.solve(solver="OSQP", eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=100000)
        if prob.status != "optimal":
            continue
        count += 1
        np.testing.assert_allclose(vehicle_filters["exact"].filter(x, u_ref, theta)[0], u.value, atol=TOL)
    assert count > 20


def test_exact_filter_equals_hocbf_qp():
    """The compiled enumeration and the project's torch solver (hocbf.qp) give the same u and statuses."""
    pytest.importorskip("torch")
    from hocbf.qp import solve_qp_numpy

    cs = driving_rows()
    sf = SafetyFilter(cs, BICYCLE_U_MIN, BICYCLE_U_MAX, infeasible="relax")
    for x, theta, u_ref in vehicle_samples(40, seed=2):
        ev = cs.evaluate(x, theta)
        ref = solve_qp_numpy(np.eye(2), -u_ref, -ev["A"], ev["c"], lo=BICYCLE_U_MIN, hi=BICYCLE_U_MAX,
                             infeasible="relax")
        u, res = sf.filter(x, u_ref, theta)
        np.testing.assert_allclose(u, ref.u, atol=TOL)
        assert res.optimal == (int(ref.status) == 0)


@pytest.mark.parametrize("builder", [ames_acc, hocbf_acc])
def test_clf_cbf_qp_backends_agree_along_acc_states(builder):
    """Badly scaled (H = 2/m^2, forces in kN): compare relative to the force bound."""
    mdl = builder()
    filters = {s: SafetyFilter(mdl.constraints, mdl.u_min, mdl.u_max, H=mdl.H, clf=mdl.clf, solver=s,
                               infeasible="relax") for s in SOLVERS}
    rng = np.random.default_rng(4)
    seen = set()
    for _ in range(40):
        x = rng.uniform([0, 10, 5], [300, 30, 110])
        res = {s: f.filter(x, mdl.nominal(x))[1] for s, f in filters.items()}
        seen.add(res["exact"].status)
        np.testing.assert_allclose(res["casadi"].clf_slack, res["exact"].clf_slack, atol=1e-8, rtol=1e-8)
        for s in ("casadi", "cvxpy"):
            assert res[s].status == res["exact"].status
            np.testing.assert_allclose(res[s].u / mdl.u_max, res["exact"].u / mdl.u_max, atol=TOL, err_msg=s)
            if res["exact"].optimal:
                np.testing.assert_allclose(res[s].clf_slack, res["exact"].clf_slack, atol=1e-4, rtol=1e-5,
                                           err_msg=s)
            # relaxed: delta's share of the objective is ~1e-8 of the violation term, below what an
            # interior point resolves; only the exact (polished) solvers pin it down
    assert seen == {"optimal", "relaxed"}


PLANAR_H = {"identity": np.eye(2), "coupled": np.array([[0.5, 0.09], [0.09, 1.0]]), "stiff": np.diag([50.0, 0.2])}
_PLANAR = {}


def planar_filters(name):
    if name not in _PLANAR:
        _, cs = planar()
        _PLANAR[name] = [SafetyFilter(cs, u_min=-4, u_max=4, H=PLANAR_H[name], solver=s, infeasible="flag")
                         for s in SOLVERS]
    return _PLANAR[name]


@pytest.mark.parametrize("h_name", sorted(PLANAR_H))
@settings(max_examples=60, deadline=None)
@given(x=st.lists(st.floats(-3, 3), min_size=2, max_size=2), u_ref=st.lists(st.floats(-5, 5), min_size=2, max_size=2))
def test_random_planar_qps_agree(h_name, x, u_ref):
    """Disk + wall rows of a single integrator, incl. states inside the disk (infeasible) and at its centre
    (a zero row with c < 0: every solver must call it infeasible)."""
    out = [sf.filter(x, u_ref, [0.5, 0.0])[1] for sf in planar_filters(h_name)]
    exact, casadi, cvx = out
    assert casadi.status == exact.status == cvx.status
    np.testing.assert_allclose(casadi.u, exact.u, atol=1e-8)
    # the relaxation's weight (1e6) leaves an interior point about 1e-6 relative accuracy on u
    np.testing.assert_allclose(cvx.u, exact.u, atol=TOL if exact.optimal else 1e-5)


@pytest.mark.parametrize("x, u_ref, u_star", [
    ([3.0, 0.0], [3.0, 2.0], [0.0, 2.27]),
    ([3.0 - 2**-51, 0.0], [1.0, 2.0], [2**-51, 2.09 - 0.09 * 2**-51]),
])
def test_every_backend_holds_a_row_through_a_small_control_with_coupled_H(x, u_ref, u_star):
    """On the wall (x = 3, or one ulp inside) the optimum has ``u_x`` of 0 or 4e-16; ``u = L^-T w`` rounds relative
    to ``|L^-T| |w|``, far above that, and the wall row was broken by 5.6e-17 of its norm: casadi raised a
    SolverError, and the exact solver judged the true face broken and returned the vertex on ``u_y = 4`` (an
    objective 8 times the optimum's). ``u*``: ``u_x`` on the wall, ``u_y = u_ref_y - H_yx (u_x - u_ref_x) / H_yy``."""
    results = [sf.filter(x, u_ref, [0.5, 0.0]) for sf in planar_filters("coupled")]
    (u_exact, exact), (u_casadi, casadi), (u_cvx, cvx) = results
    assert exact.status == casadi.status == cvx.status == "optimal"
    np.testing.assert_allclose(u_exact, u_star, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(u_casadi, u_exact, atol=1e-8)
    np.testing.assert_allclose(u_cvx, u_exact, atol=TOL)
