"""The SafetyFilter and the row evaluators fail closed: no control that breaks a row is ever called optimal.

Each test plants one way to fail open (a NaN row, a flipped penalty, a stale solver value, a small or huge row,
an extreme scale) and checks the clear error or the honest status, against hand-derived answers.
"""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.clf import CLF
from hocbf.errors import (
    InfeasibleQPError,
    NonFiniteInputError,
    NotPositiveDefiniteError,
    PenaltyError,
    ShapeError,
    SolverError,
)
from hocbf.filter import CONIC_SOLVERS, SOLVERS, SafetyFilter
from hocbf.models import double_integrator_system

torch = pytest.importorskip("torch")

PENALTY_MESSAGE = (r"params\['wall_p2'\] \(penalty p2 of barrier 'wall'\) must be a finite number > 0, got {value}: "
                   r"a non-positive penalty flips the safety condition")


def wall(di, scale=1.0, penalties=(1.0, 1.0), name="wall"):
    """``p <= 1`` scaled: with p1 = p2 = 1 the row is ``scale (-a - 2 v + 1 - p) >= 0``, i.e. ``a <= 1 - p - 2 v``."""
    return HOCBF(di, scale * (1 - di.state("p")), penalties=list(penalties), name=name)


def nan_rows():
    """A wall and a square-root wall: the second row is NaN for p > 1 (outside its barrier's domain)."""
    di = double_integrator_system()
    return ConstraintSet([wall(di), HOCBF(di, ca.sqrt(1 - di.state("p")), penalties=[1.0, 1.0], name="sqrtwall")])


def planar_walls(gap):
    """Single integrator ``x' = u`` at x = 0: rows ``u_x <= 0`` and ``u_x >= gap`` (infeasible by ``gap``)."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s2 = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    return s2, [HOCBF(s2, -x, penalties=1.0, name="w1"), HOCBF(s2, x - gap, penalties=1.0, name="w2")]


@pytest.fixture(params=SOLVERS)
def solver(request):
    return request.param


# --- 1. rows that evaluate to NaN or inf at a finite state ------------------------------------------------
@pytest.mark.parametrize("mode", ["raise", "flag", "relax"])
def test_nan_row_raises_naming_the_row(solver, mode):
    sf = SafetyFilter(nan_rows(), u_min=-5, u_max=5, solver=solver, infeasible=mode)
    with pytest.raises(NonFiniteInputError, match=r"rows \['sqrtwall'\] evaluate to NaN or inf at x=\[2\. 0\.\]"):
        sf.filter([2.0, 0.0], [0.5])                    # sqrt(1 - p) at p = 2
    u, res = sf.filter([0.0, 0.0], [0.5])               # in the domain: an ordinary optimal answer
    assert res.status == "optimal" and u[0] == pytest.approx(0.5)


def test_nan_clf_row_is_named(solver):
    di = double_integrator_system()
    speed = CLF(di, ca.log(di.state("v")), rate=1.0, name="logspeed")      # log(v): NaN for v < 0
    sf = SafetyFilter(wall(di), u_min=-5, u_max=5, clf=speed, solver=solver)
    with pytest.raises(NonFiniteInputError, match=r"rows \['logspeed'\] evaluate to NaN or inf"):
        sf.filter([0.0, -1.0], [0.5])


def batch(backend, x):
    """``(x, theta)`` for the parameter-free rows, as tensors for the torch backend."""
    theta = np.zeros((len(x), 0))
    return (torch.tensor(x), torch.tensor(theta)) if backend == "torch" else (x, theta)


@pytest.mark.parametrize("backend", ["numpy", "torch", "casadi"])
def test_evaluators_raise_naming_the_row_and_batch_entry(backend):
    ev = nan_rows().evaluator(backend)
    args = batch(backend, np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 0.1]]))
    match = r"rows \['sqrtwall'\] of 'constraints' evaluate to NaN or inf \(batch entries \[1\]\)"
    with np.errstate(invalid="ignore"), pytest.raises(NonFiniteInputError, match=match):
        ev(*args)
    good = ev(args[0][[0, 2]], args[1][[0, 2]])
    np.testing.assert_allclose(np.asarray(good["c"])[:, 0], [1.0, 0.5 - 0.2])     # 1 - p - 2 v


@pytest.mark.parametrize("backend", ["numpy", "torch", "casadi"])
def test_evaluators_name_a_non_finite_input(backend):
    ev = nan_rows().evaluator(backend)
    match = r"input 'x' of 'constraints' contains NaN or inf \(batch entries \[1\]\)"
    with np.errstate(invalid="ignore"), pytest.raises(NonFiniteInputError, match=match):
        ev(*batch(backend, np.array([[0.0, 0.0], [0.0, np.inf]])))


def test_constraint_set_evaluate_raises_naming_the_row():
    cs = nan_rows()
    match = r"rows \['sqrtwall'\] of 'constraints' evaluate to NaN or inf \(at x=\[2\. 0\.\]"
    with pytest.raises(NonFiniteInputError, match=match):
        cs.evaluate([2.0, 0.0])
    with pytest.raises(NonFiniteInputError, match=r"input 'x' of 'constraints' contains NaN or inf \(entries \[1\]\)"):
        cs.evaluate([0.0, np.nan])


# --- 2. run-time penalties are checked like construction-time ones -----------------------------------------
@pytest.mark.parametrize("bad", [-1.0, 0.0])
def test_filter_rejects_non_positive_runtime_penalties(solver, bad):
    di = double_integrator_system()
    sf = SafetyFilter(wall(di, penalties=(1.0, None)), u_min=-5, u_max=5, solver=solver)
    with pytest.raises(PenaltyError, match=PENALTY_MESSAGE.format(value=bad)):
        sf.filter([0.5, 0.0], [0.5], {"wall_p2": bad})
    u, res = sf.filter([0.5, 0.0], [0.5], {"wall_p2": 2.0})    # row: -a - 2 v - v + 2 (1 - p) >= 0 -> a <= 1
    assert res.optimal and u[0] == pytest.approx(0.5)


def test_filter_rejects_a_non_positive_clf_rate():
    di = double_integrator_system()
    speed = CLF(di, (di.state("v") - 1) ** 2, rate="lam", name="speed")
    sf = SafetyFilter(wall(di), clf=speed)
    with pytest.raises(PenaltyError, match=r"params\['lam'\] \(rate of CLF 'speed'\) must be a finite number > 0"):
        sf.filter([0.0, 0.0], [0.5], {"lam": -2.0})


@pytest.mark.parametrize("backend", ["numpy", "torch", "casadi"])
def test_evaluators_and_evaluate_reject_non_positive_penalties(backend):
    """The batched evaluators check the penalties in the same single reduction as the finiteness of the rows."""
    cs = ConstraintSet([wall(double_integrator_system(), penalties=(1.0, None))])
    assert cs.positive_params == {"wall_p2": ("penalty p2 of barrier 'wall'", ": a non-positive penalty flips the "
                                                                             "safety condition")}
    with pytest.raises(PenaltyError, match=PENALTY_MESSAGE.format(value=-1.0)):
        cs.evaluate([0.5, 0.0], {"wall_p2": -1.0})
    x, theta = np.zeros((3, 2)), np.array([[1.0], [-1.0], [2.0]])
    args = (torch.tensor(x), torch.tensor(theta)) if backend == "torch" else (x, theta)
    ev = cs.evaluator(backend)
    with pytest.raises(PenaltyError, match=PENALTY_MESSAGE.format(value=-1.0)):
        ev(*args)
    ok = ev(args[0], args[1] * 0 + 3.0)
    np.testing.assert_allclose(np.asarray(ok["c"])[:, 0], 3.0)                   # p2 (1 - p) at p = v = 0


# --- 3. cvxpy never returns a stale control -------------------------------------------------------------------
def test_cvxpy_failure_raises_instead_of_reusing_the_previous_control(monkeypatch):
    cp = pytest.importorskip("cvxpy")
    di = double_integrator_system()
    for mode in ("raise", "flag", "relax"):
        sf = SafetyFilter(wall(di), u_min=-5, u_max=5, solver="cvxpy", infeasible=mode)
        u, res = sf.filter([0.2, 0.3], [3.0])                  # a <= 0.2
        assert res.optimal and u[0] == pytest.approx(0.2, abs=1e-7)
        problem = sf._cvx._problem[0]

        def broken(*args, **kwargs):
            raise cp.error.SolverError("planted failure")

        monkeypatch.setattr(problem, "solve", broken)
        with pytest.raises(SolverError, match=r"cvxpy failed at x=\[0\. 0\.\]: OSQP: planted failure; CLARABEL"):
            sf.filter([0.0, 0.0], [3.0])                         # a <= 1; the stale answer would be 0.2


def test_cvxpy_answer_that_violates_a_row_is_not_optimal(monkeypatch):
    """A solver that reports optimal with a violating point (as OSQP does at |u_ref| = 1e8) is rejected."""
    pytest.importorskip("cvxpy")
    sf = SafetyFilter(wall(double_integrator_system()), u_min=-5, u_max=5, solver="cvxpy")
    problem, y, _ = sf._cvx._problem

    def lying(*args, **kwargs):
        y.value = np.array([3.0])                              # violates a <= 0.2
        problem._status = "optimal"

    monkeypatch.setattr(problem, "solve", lying)
    with pytest.raises(SolverError, match="OSQP: optimal, failing the final check"):
        sf.filter([0.2, 0.3], [3.0])


def test_casadi_answer_that_violates_a_row_is_not_optimal(monkeypatch):
    """Every conic solver in turn claims success with a violating point: no answer passes the final check."""
    from hocbf.filter import _ConicQP

    sf = SafetyFilter(wall(double_integrator_system()), u_min=-5, u_max=5, solver="casadi")
    monkeypatch.setattr(_ConicQP, "solve", lambda self, *args: (np.array([3.0]), True))
    with pytest.raises(SolverError, match=r"solver='casadi' returned a control that violates rows \['wall'\] at "
                                          r"x=\[0\.2 0\.3\] \(violation / row norm: wall=2\.8\)"):
        sf.filter([0.2, 0.3], [3.0])


# --- 4 and 6. row scaling: no row dropped, same status and u ---------------------------------------------------
@pytest.mark.parametrize("scale", [1e-12, 1e-8, 1e-7, 1e12])
def test_row_scale_changes_nothing(solver, scale):
    di = double_integrator_system()
    conics = CONIC_SOLVERS if solver == "casadi" else ("daqp",)
    for conic in conics:
        ref = SafetyFilter(wall(di), u_min=-5, u_max=5, solver=solver, conic=conic, infeasible="flag")
        sf = SafetyFilter(wall(di, scale), u_min=-5, u_max=5, solver=solver, conic=conic, infeasible="flag")
        for x, u_ref, expected in (([0.2, 0.3], 3.0, 0.2), ([0.0, 2.0], 0.0, -3.0), ([0.0, 0.0], 0.5, 0.5)):
            (u, res), (u0, res0) = sf.filter(x, [u_ref]), ref.filter(x, [u_ref])
            assert res.status == res0.status == "optimal", (conic, x)
            np.testing.assert_allclose(u, [expected], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(u, u0, rtol=1e-9, atol=1e-12)
            assert (res.active == res0.active).all() and (res.active_bounds == res0.active_bounds).all()


def test_row_scale_keeps_an_infeasible_qp_infeasible(solver):
    di = double_integrator_system()
    for scale in (1e-12, 1.0, 1e6):
        sf = SafetyFilter(wall(di, scale), u_min=-1, u_max=1, solver=solver, infeasible="flag")
        u, res = sf.filter([0.0, 2.0], [0.0])                   # needs a <= -3
        assert res.status == "infeasible", scale
        # the relaxation weighs violations in row units: a row of 1e-12 costs nothing to violate
        expected = -3e6 * scale**2 / (1 + 1e6 * scale**2)
        np.testing.assert_allclose(u, [max(expected, -1.0)], rtol=1e-6, atol=1e-12)
    with pytest.raises(InfeasibleQPError):
        SafetyFilter(wall(di, 1e12), u_min=-1, u_max=1, solver=solver).filter([0.0, 2.0], [0.0])


def linear_rows(n_rows):
    """Single integrator at x = 0: row i is ``a_i . u + d_i >= 0`` with parameters ``(a1_i, a2_i, d_i)``."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s2 = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    rows = []
    for i in range(n_rows):
        a1, a2, d = (ca.SX.sym(f"{n}{i}") for n in ("a1_", "a2_", "d_"))
        rows.append(HOCBF(s2, a1 * x + a2 * y + d, penalties=1.0, params=[a1, a2, d], name=f"row{i}"))
    return ConstraintSet(rows)


def test_exact_rows_scaled_by_1e12_and_1e_minus_12_change_nothing():
    """Random 3-row QPs in a box; each row scaled by 1e-12, 1 or 1e12: same status, same u to 1e-9 relative."""
    sf = SafetyFilter(linear_rows(3), u_min=-3, u_max=3, infeasible="flag")
    rng = np.random.default_rng(5)
    statuses = set()
    for _ in range(300):
        rows = np.column_stack([rng.normal(size=(3, 2)), rng.normal(size=3) * 2])     # (a1, a2, d) per row
        u_ref = rng.normal(size=2) * 4
        a = sf.filter(np.zeros(2), u_ref, rows.ravel())[1]
        scaled = rows * np.array([1e-12, 1e12, 1.0])[rng.permutation(3)][:, None]
        b = sf.filter(np.zeros(2), u_ref, scaled.ravel())[1]
        statuses.add(a.status)
        assert a.status == b.status, (rows, u_ref)
        if a.optimal:
            np.testing.assert_allclose(b.u, a.u, rtol=1e-9, atol=1e-9 * np.abs(a.u).max())
            assert (a.active == b.active).all() and (a.active_bounds == b.active_bounds).all()
    assert statuses == {"optimal", "infeasible"}


# --- 6. the scale of u_ref ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("u_ref", [[0.0, 1e8], [1e8, 1e8], [0.3, -1e8]])
def test_infeasible_qp_stays_infeasible_when_u_ref_is_huge(solver, u_ref):
    s2, rows = planar_walls(gap=1e-6)
    sf = SafetyFilter(rows, u_min=-10, u_max=[10, 1e9], solver=solver, infeasible="flag")
    u, res = sf.filter([0.0, 0.0], u_ref)
    assert res.status == "infeasible"
    assert res.margins.min() < 0 and res.slack.max() > 0
    with pytest.raises(InfeasibleQPError):
        SafetyFilter(rows, u_min=-10, u_max=[10, 1e9], solver=solver).filter([0.0, 0.0], u_ref)


@pytest.mark.parametrize("u_ref", [[1e8, 1e8], [1e12, 1e12], [1e8, -1e8 + 3.0]])
def test_feasible_qp_stays_feasible_when_u_ref_is_huge(u_ref):
    """A diagonal row ``(x + y) / sqrt 2 <= 1`` and u_ref far away: the projection, to the rounding of its own terms."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s2 = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    row = HOCBF(s2, 1 - (x + y) / np.sqrt(2), penalties=1.0, name="diag")
    u_ref = np.array(u_ref)
    n = np.array([1.0, 1.0]) / np.sqrt(2)
    expected = u_ref - n * (n @ u_ref - 1.0)                      # row: -n . u + 1 >= 0 at x = 0
    for solver in ("exact", "casadi"):
        u, res = SafetyFilter(row, solver=solver).filter([0.0, 0.0], u_ref)
        assert res.status == "optimal" and res.active[0]
        np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-15 * np.abs(u_ref).max())


# --- 5. the relaxation at extreme weights ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", [dict(H=1e-9), dict(relax_weight=1e12), dict(H=1e9)])
def test_relaxation_solves_with_small_H_or_large_weight(solver, kwargs):
    """Needs a <= -3 with |a| <= 1: the relaxation keeps the bound and violates the row by
    ``2 w / (w + H)`` (minimise ``H/2 a^2 + w/2 (a + 3)^2`` over ``a >= -1``: the bound is active when ``3 w > H``)."""
    H, w = kwargs.get("H", 1.0), kwargs.get("relax_weight", 1e6)
    a = max(-1.0, -3 * w / (w + H))
    for conic in (CONIC_SOLVERS if solver != "cvxpy" else ("daqp",)):
        sf = SafetyFilter(wall(double_integrator_system()), u_min=-1, u_max=1, solver=solver, conic=conic,
                          infeasible="relax", **kwargs)
        u, res = sf.filter([0.0, 2.0], [0.0])
        assert res.status == "relaxed"
        np.testing.assert_allclose(u, [a], rtol=1e-6)
        np.testing.assert_allclose(res.slack, [3 + a], rtol=1e-6)


def test_only_a_truly_non_positive_definite_H_is_an_error():
    di = double_integrator_system()
    for H in ([[-1.0]], [[0.0]]):
        with pytest.raises(NotPositiveDefiniteError, match="H must be symmetric positive definite"):
            SafetyFilter(wall(di), H=H)
    SafetyFilter(wall(di), H=[[1e-300]])


# --- 6. exact optimality at cond(H) = 1e8 -------------------------------------------------------------------
def kkt_certificate(H, u_ref, A, c, lo, hi, u, tol=1e-9):
    """Verify that ``u`` solves ``min 1/2 |u - u_ref|_H^2  s.t.  A u + c >= 0, lo <= u <= hi`` (convex: KKT suffices).

    Rows and bounds within ``tol`` of active get multipliers from stationarity ``H (u - u_ref) = A_S^T lam + ...``
    by least squares; ``u`` is certified when they are >= 0 and the stationarity residual is at the rounding
    level of its terms (``1e-14 max(|H| (|u| + |u_ref|) + |N| |lam|)``: ~100 eps, whatever cond(H)).
    """
    margins = A @ u + c
    assert np.all(margins >= -tol * (1 + np.abs(c) + np.abs(A) @ np.abs(u)))
    act = np.abs(margins) <= tol * (1 + np.abs(c) + np.abs(A) @ np.abs(u))
    cols = [A[i] for i in np.nonzero(act)[0]]
    for j in range(len(u)):
        if u[j] >= hi[j] - tol * (1 + abs(hi[j])):
            cols.append(-np.eye(len(u))[j])
        elif u[j] <= lo[j] + tol * (1 + abs(lo[j])):
            cols.append(np.eye(len(u))[j])
    grad = H @ (u - u_ref)
    rounding = 1e-14 * np.abs(H) @ (np.abs(u) + np.abs(u_ref))
    if not cols:
        return bool(np.all(np.abs(grad) <= rounding))
    N = np.array(cols).T
    lam = np.linalg.lstsq(N, grad, rcond=None)[0]
    rounding = np.max(rounding + 1e-14 * np.abs(N) @ np.abs(lam))        # least squares mixes the components
    return bool(np.all(np.abs(N @ lam - grad) <= rounding) and lam.min() >= -1e-9 * np.abs(lam).max())


@pytest.mark.parametrize("rotation", [0.0, 0.3])
def test_exact_filter_is_optimal_at_cond_H_1e8(rotation):
    """cond(H) = 1e8: every optimal answer carries a KKT certificate (once 300x off the optimal objective)."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s2 = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    cx, cy = ca.SX.sym("cx"), ca.SX.sym("cy")
    disk = HOCBF(s2, (x - cx) ** 2 + (y - cy) ** 2 - 1.0, penalties=2.0, params=[cx, cy], name="disk")
    cs = ConstraintSet([disk, HOCBF(s2, 3.0 - x, penalties=1.0, name="wall")])
    R = np.array([[np.cos(rotation), -np.sin(rotation)], [np.sin(rotation), np.cos(rotation)]])
    H = R @ np.diag([1e8, 1.0]) @ R.T
    sf = SafetyFilter(cs, u_min=-4, u_max=4, H=H, infeasible="flag")
    rng = np.random.default_rng(0)
    lo, hi, checked = np.full(2, -4.0), np.full(2, 4.0), 0
    for _ in range(300):
        state, u_ref = rng.uniform(-3, 3, 2), rng.uniform(-5, 5, 2)
        u, res = sf.filter(state, u_ref, [0.5, 0.0])
        if res.optimal:
            ev = cs.evaluate(state, [0.5, 0.0])
            assert kkt_certificate(H, u_ref, ev["A"], ev["c"], lo, hi, u), (state, u_ref, u)
            checked += 1
    assert checked > 150


def test_exact_vertex_with_four_rows_at_cond_H_1e10():
    """Four integer rows through the optimum (3, 0), u_ref far along H's weak direction, cond(H) = 1e10.

    Vertices once came from the whitened Gram matrix, whose determinant is ~1e-10 here: the vertex lost
    ~1e-8 and the row ``2 u_2 <= 0`` through it rejected every candidate (a false 'infeasible').
    """
    G = np.array([[-1.0, 2.0], [0.0, 2.0], [1.0, -2.0], [3.0, 0.0], [-1.0, 1.0], [3.0, -3.0]])
    h = np.array([-1.0, 0.0, 4.0, 9.0, -3.0, 9.0])
    H = np.array([[91266.78074635722, 28232.12366692855], [28232.12366692855, 8733.21926364276]])
    u_ref = np.array([180764.79832723885, -584353.7524445876])
    sf = SafetyFilter(linear_rows(6), H=H, infeasible="flag")
    u, res = sf.filter(np.zeros(2), u_ref, np.column_stack([-G, h]).ravel())
    assert res.status == "optimal"
    np.testing.assert_allclose(u, [3.0, 0.0], atol=1e-12)
    assert res.active.tolist() == [False, True, False, True, True, True]


@pytest.mark.parametrize("solver", ["casadi", "cvxpy"])
@pytest.mark.parametrize("scale", [1.0, 1e-12, 1e12])
def test_conic_backends_at_cond_H_1e10_with_scaled_rows(solver, scale):
    """cond(H) = 1e10 (a rotated weight): the conic backends solve whitened and agree with the exact filter,
    rows scaled by 1e-12 or 1e12 and a zero row with a huge ``c`` included (OSQP once called it infeasible)."""
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s], [s, c]])
    H = (R * np.array([1e5, 1e-5])) @ R.T
    G = np.array([[-2.3250307746388343, -0.21879166393254573], [-1.2459109472530652, -0.7322673547034516],
                  [-0.5442589828573099, -0.31630015636915454], [0.4116305363741328, 1.0425133694426776], [0.0, 0.0]])
    h = np.array([1.5039615758421696, -0.11790704470760083, 2.3220113633283233, -0.8204309700132935, 1.0])
    u_ref = np.array([0.3771907035594294, -0.3963147200857691])
    factors = np.array([1.9e3, 3e-6, scale, scale, 3.3e7])
    theta = np.column_stack([-G, h]) * factors[:, None]
    u_exact, res_exact = SafetyFilter(linear_rows(5), H=H, infeasible="flag").filter(np.zeros(2), u_ref, theta.ravel())
    u, res = SafetyFilter(linear_rows(5), H=H, solver=solver, infeasible="flag").filter(np.zeros(2), u_ref,
                                                                                       theta.ravel())
    assert res_exact.status == res.status == "optimal"
    np.testing.assert_allclose(u, u_exact, rtol=1e-6)


# --- 7. smaller ones -------------------------------------------------------------------------------------------------
def test_constraint_set_evaluate_refuses_a_batch():
    cs = nan_rows()
    with pytest.raises(ShapeError, match=r"x must have shape \(2,\) \(p, v\); evaluate a batch with "
                                         r"evaluator\('numpy'\), got shape \(3, 2\)"):
        cs.evaluate(np.zeros((3, 2)))


def test_casadi_evaluator_refuses_a_short_theta():
    cs = ConstraintSet([wall(double_integrator_system(), penalties=(None, None))])
    ev = cs.evaluator("casadi")
    with pytest.raises(ShapeError, match=r"input 'theta' must have shape \(B, 2\) or \(2,\), got \(1,\)"):
        ev(np.zeros(2), np.ones(1))
    with pytest.raises(ShapeError, match=r"input 'theta' has batch size 3, others have 2"):
        ev(np.zeros((2, 2)), np.ones((3, 2)))


@pytest.mark.parametrize("kwargs, match", [
    (dict(u_min=np.inf), r"u_min is inf for control 'a', which no control satisfies; use -inf \(or None\) for no"),
    (dict(u_max=-np.inf), r"u_max is -inf for control 'a', which no control satisfies; use inf \(or None\) for no"),
    (dict(u_max=[np.nan]), r"u_max contains NaN"),
])
def test_bounds_that_admit_no_control_are_refused(kwargs, match):
    with pytest.raises(NonFiniteInputError, match=match):
        SafetyFilter(wall(double_integrator_system()), **kwargs)


def test_exact_filter_falls_back_to_the_casadi_vm_when_compilation_fails(monkeypatch):
    import hocbf._compiled as compiled

    monkeypatch.setattr(compiled, "compiled_or_none", lambda fn, *, purpose: None)
    sf = SafetyFilter(wall(double_integrator_system()), u_min=-5, u_max=5)
    assert not sf.compiled
    u, res = sf.filter([0.2, 0.3], [3.0])
    assert res.optimal and u[0] == pytest.approx(0.2, abs=1e-12)
