"""The QP's cost ``1/2 (u - u_ref)^T H(x, theta) (u - u_ref) + F(x, theta)^T u`` in the filter, the layer and
barrier_qp: the ACC cost of Ames et al. against its hand derivation and Clarabel, a state-dependent coupled ``H``
against an independent solve, run-time checks (not positive definite, NaN), calls without ``u_ref``, the layer's
gradient with respect to the cost's parameters against finite differences."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ControlAffineSystem
from hocbf.errors import NameMismatchError, NonFiniteInputError, NotPositiveDefiniteError, ShapeError
from hocbf.filter import MESSAGES, SafetyFilter
from hocbf.models import GRAVITY, LEAD_SPEED, MASS, ames_acc, drag
from hocbf.qp.status import Status

SOLVERS = ("exact", "casadi", "cvxpy")


# --- the ACC of Ames et al. 2014: cost (u - F_r(v))^2 / m^2 -------------------------------------------------------
@pytest.fixture(scope="module")
def acc():
    return ames_acc()


def acc_cost(model):
    """``(u - F_r)^2 / m^2 = 1/2 H u^2 + F u + const`` with ``H = 2 / m^2``, ``F = -2 F_r(v) / m^2``."""
    v = model.system.state("v")
    return {"H": 2.0 / MASS**2, "F": -2.0 * drag(v) / MASS**2}


def acc_states(n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([np.zeros(n), rng.uniform(5.0, 30.0, n), rng.uniform(20.0, 120.0, n)])


@pytest.mark.parametrize("solver", SOLVERS)
def test_acc_cost_matches_the_hand_derivation(acc, solver):
    # row h' + h >= 0 with h = z - 1.8 v:  (v0 - v) - 1.8 (u - F_r) / m + (z - 1.8 v) >= 0
    #   <=>  u <= F_r + m (v0 - v + z - 1.8 v) / 1.8;  the cost's minimiser is F_r (the force that holds v)
    sf = SafetyFilter(acc.constraints, acc.u_min, acc.u_max, solver=solver, infeasible="flag", **acc_cost(acc))
    checked = 0
    for x in acc_states(40, seed=1):
        v, z = x[1], x[2]
        F_r = drag(v)
        u_row = F_r + MASS * (LEAD_SPEED - v + z - 1.8 * v) / 1.8
        u, res = sf.filter(x)                                  # no u_ref: the cost says it all
        assert res.u_ref == pytest.approx([F_r], rel=1e-12)   # the unconstrained minimiser
        if u_row < acc.u_min:                                 # braking at c m g does not keep h' + h >= 0
            assert res.status == Status.INFEASIBLE
            continue
        expected = min(F_r, u_row, acc.u_max)
        assert res.status == Status.OPTIMAL
        assert u[0] == pytest.approx(expected, rel=1e-9, abs=1e-9 * MASS * GRAVITY)
        assert res.active[0] == (u_row < F_r)
        checked += 1
    assert checked >= 25


def test_acc_cost_with_its_clf_matches_clarabel(acc):
    import cvxpy as cp

    cost = acc_cost(acc)
    filters = [SafetyFilter(acc.constraints, acc.u_min, acc.u_max, clf=acc.clf, solver=s, **cost) for s in SOLVERS]
    w = acc.clf.slack_weight
    u, delta = cp.Variable(), cp.Variable()
    A, c = cp.Parameter(2), cp.Parameter(2)
    F_r = cp.Parameter()
    # the same QP written out independently, its objective multiplied by m^2 / 2 (same minimiser, unit scale)
    objective = 0.5 * cp.square(u - F_r) + 0.5 * MASS**2 * (0.5 * w * cp.square(delta))
    problem = cp.Problem(cp.Minimize(objective), [A[0] * u + c[0] >= 0, A[1] * u + c[1] + delta >= 0,
                                                  u >= acc.u_min, u <= acc.u_max])
    rows = ca.Function("rows", [acc.system.x], [ca.vertcat(acc.cbf.A, acc.clf.A), ca.vertcat(acc.cbf.c, acc.clf.c)])
    compared = 0
    for x in acc_states(30, seed=2):
        a_x, c_x = (np.asarray(v).ravel() for v in rows(x))
        A.value, c.value, F_r.value = a_x, c_x, drag(x[1])
        problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        if problem.status != "optimal":
            continue
        for sf in filters:
            got, res = sf.filter(x)
            assert res.status == Status.OPTIMAL
            assert got[0] == pytest.approx(u.value, rel=1e-6, abs=1e-6)
            assert res.clf_slack[0] == pytest.approx(delta.value, rel=1e-6, abs=1e-6)
        compared += 1
    assert compared >= 20


def test_acc_cost_equals_the_default_cost_around_the_nominal(acc):
    """``H = 2/m^2, F = -2 F_r / m^2`` with no u_ref is the default cost ``1/2 H |u - F_r|^2`` (the same QP)."""
    with_f = SafetyFilter(acc.constraints, acc.u_min, acc.u_max, infeasible="relax", **acc_cost(acc))
    default = SafetyFilter(acc.constraints, acc.u_min, acc.u_max, H=acc.H, infeasible="relax")
    X = acc_states(50, seed=3)
    u_f, res_f = with_f.filter_batch(X)
    u_d, res_d = default.filter_batch(X, drag(X[:, 1:2]))
    np.testing.assert_allclose(u_f, u_d, rtol=1e-10, atol=1e-8)
    assert list(res_f.status) == list(res_d.status)
    np.testing.assert_allclose(res_f.u_ref, drag(X[:, 1:2]), rtol=1e-12)


# --- a state-dependent, coupled H(x, theta) -------------------------------------------------------------------
@pytest.fixture(scope="module")
def planar():
    """A planar double integrator, a wall ``px + py / 2 <= 1``, a coupled weight with a cost parameter ``k``."""
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    system = ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay])
    wall = HOCBF(system, 1 - px - 0.5 * py, penalties=[1.0, 2.0], name="wall")
    k = ca.SX.sym("k")
    H = ca.vertcat(ca.horzcat(1 + vx**2, k * vx * vy), ca.horzcat(k * vx * vy, 2 + vy**2))
    F = ca.vertcat(vx - k, -vy)
    cost = ca.Function("cost", [system.x, k], [H, F])
    return system, wall, k, H, F, cost


def planar_cases(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(-1, 1, 4), rng.normal(size=2) * 2, float(rng.uniform(-0.9, 0.9))


def clarabel_qp(H, f, A, c, lo, hi):
    """``min 1/2 u^T H u + f^T u  s.t.  A u + c >= 0, lo <= u <= hi``, solved by Clarabel directly (tight)."""
    import cvxpy as cp

    u = cp.Variable(H.shape[0])
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(u, cp.psd_wrap(H)) + f @ u),
                         [A @ u + c >= 0, u >= lo, u <= hi])
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert problem.status == "optimal"
    return u.value


@pytest.mark.parametrize("solver", SOLVERS)
def test_state_dependent_H_matches_an_independent_solve(planar, solver):
    system, wall, k, H, F, cost = planar
    sf = SafetyFilter([wall], -3.0, 3.0, H=H, F=F, cost_params=[k], solver=solver)
    assert sf.param_names == ("k",)
    rows = wall.function
    active = 0
    for x, u_ref, kv in planar_cases(25, seed=4):
        Hx, Fx = (np.asarray(v) for v in cost(x, kv))
        A, c, _ = rows(x, [])
        expected = clarabel_qp(Hx, Fx.ravel() - Hx @ u_ref, np.asarray(A), np.asarray(c).ravel(), -3.0, 3.0)
        u, res = sf.filter(x, u_ref, {"k": kv})
        assert res.status == Status.OPTIMAL
        np.testing.assert_allclose(u, expected, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(res.u_ref, u_ref - np.linalg.solve(Hx, Fx.ravel()), rtol=1e-12, atol=1e-12)
        active += bool(res.active[0])
    assert active >= 5


def test_state_dependent_H_equals_the_constant_H_of_that_state(planar):
    """The factorisation in the graph gives the constant-H filter's answer (numpy's Cholesky) to rounding."""
    system, wall, k, H, F, cost = planar
    sf = SafetyFilter([wall], -3.0, 3.0, H=H, F=F, cost_params=[k])
    for x, u_ref, kv in planar_cases(20, seed=5):
        Hx, Fx = (np.asarray(v) for v in cost(x, kv))
        constant = SafetyFilter([wall], -3.0, 3.0, H=Hx)
        expected = constant.filter(x, u_ref - np.linalg.solve(Hx, Fx.ravel()))[0]
        np.testing.assert_allclose(sf.filter(x, u_ref, [kv])[0], expected, rtol=1e-11, atol=1e-12)


def test_state_dependent_H_is_scale_invariant(planar):
    system, wall, k, H, F, cost = planar
    unit = SafetyFilter([wall], -3.0, 3.0, H=H, F=F, cost_params=[k])
    for scale in (1e-9, 1e9):
        scaled = SafetyFilter([wall], -3.0, 3.0, H=scale * H, F=scale * F, cost_params=[k])
        for x, u_ref, kv in planar_cases(10, seed=6):
            np.testing.assert_allclose(scaled.filter(x, u_ref, [kv])[0], unit.filter(x, u_ref, [kv])[0],
                                       rtol=1e-10, atol=1e-12)


def test_filter_batch_with_a_state_dependent_cost_equals_filter(planar):
    system, wall, k, H, F, cost = planar
    sf = SafetyFilter([wall], -3.0, 3.0, H=H, F=F, cost_params=[k], infeasible="relax")
    cases = list(planar_cases(12, seed=7))
    X, K = np.array([x for x, _, _ in cases]), np.array([kv for _, _, kv in cases])
    u, res = sf.filter_batch(X, params={"k": K})                    # no U_ref
    for i, (x, _, kv) in enumerate(cases):
        u_i, res_i = sf.filter(x, params={"k": kv})
        np.testing.assert_allclose(u[i], u_i, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(res.u_ref[i], res_i.u_ref, rtol=1e-12, atol=1e-13)
        assert res.status[i] == res_i.status


# --- run-time checks ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def wall_1d():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    system = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    return system, HOCBF(system, 1 - p, penalties=[1.0, 1.0], name="wall")


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("infeasible", ("raise", "flag", "relax"))
def test_a_weight_that_is_not_positive_definite_raises(planar, solver, infeasible):
    system, wall, k, H, F, cost = planar
    vx, vy = system.state("vx"), system.state("vy")
    coupled = ca.vertcat(ca.horzcat(1, vx), ca.horzcat(vx, 1 + vy))       # det = 1 + vy - vx^2
    sf = SafetyFilter([wall], -3.0, 3.0, H=coupled, solver=solver, infeasible=infeasible)
    assert sf.filter([0, 0, 0.5, 0], [1.0, 0.0])[1].status == Status.OPTIMAL
    with pytest.raises(NotPositiveDefiniteError, match=re.escape(MESSAGES["cost_not_pd"].split("{")[0])):
        sf.filter([0, 0, 2.0, 0], [1.0, 0.0])                                # det = -3
    with pytest.raises(NotPositiveDefiniteError):
        sf.filter([0, 0, 1.0, 1e-15], [1.0, 0.0])       # det = 1e-15: a pivot within the rounding of 1
    with pytest.raises(NotPositiveDefiniteError, match=r"^filter_batch, state 1 of 3: "):
        sf.filter_batch(np.array([[0, 0, 0.5, 0], [0, 0, 2.0, 0], [0, 0, 0, 0]]), [1.0, 0.0])


def test_a_badly_conditioned_weight_is_positive_definite(planar):
    """``det = 1e-6`` (cond about 4e6) passes the pivot test and solves like a constant weight."""
    system, wall, *_ = planar
    vx, vy = system.state("vx"), system.state("vy")
    coupled = ca.vertcat(ca.horzcat(1, vx), ca.horzcat(vx, 1 + vy))
    x = np.array([0.0, 0.0, 1.0, 1e-6])
    expected = SafetyFilter([wall], -3.0, 3.0, H=[[1, 1], [1, 1 + 1e-6]]).filter(x, [1.0, 0.0])[0]
    for solver in SOLVERS:
        got = SafetyFilter([wall], -3.0, 3.0, H=coupled, solver=solver).filter(x, [1.0, 0.0])[0]
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_cost_undefined_at_the_state_is_nonfinite(wall_1d, solver):
    system, wall = wall_1d
    v = system.state("v")
    sf = SafetyFilter([wall], -2.0, 2.0, H=ca.sqrt(1 + v), F=ca.log(2 + v), solver=solver)
    assert sf.filter([0.0, 0.0], [1.0])[1].status == Status.OPTIMAL
    with pytest.raises(NonFiniteInputError, match=r"the cost's H and F evaluates to NaN or inf at x=\[ 0. -3.\]"):
        sf.filter([0.0, -3.0], [1.0])
    u, res = sf.filter_batch(np.array([[0.0, 0.0], [0.0, -3.0]]), [1.0])
    assert list(res.status) == [Status.OPTIMAL, Status.NONFINITE] and np.isnan(u[1]).all()


# --- calls without u_ref ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", SOLVERS)
def test_calls_without_u_ref(wall_1d, solver):
    system, wall = wall_1d
    v = system.state("v")
    # 1/2 u^2 - (1 - v) u: the minimiser is 1 - v; the row a <= -2 v + (1 - p) holds it at p = 0, v = 0.25
    sf = SafetyFilter([wall], -2.0, 2.0, F=-(1 - v), solver=solver)
    u, res = sf.filter([0.0, 0.25])
    assert u == pytest.approx([0.5]) and res.u_ref == pytest.approx([0.75]) and res.active[0]
    u, res = sf.filter([-5.0, 0.0])
    assert u == pytest.approx([1.0]) and not res.modified                  # the minimiser itself
    assert sf(x=[0.0, 0.25]) == pytest.approx([0.5])
    assert sf.filter([0.0, 0.25], [0.0])[0] == pytest.approx([0.5])        # u_ref = 0 is the default
    U, batch = sf.filter_batch(np.array([[0.0, 0.25], [-5.0, 0.0]]))
    np.testing.assert_allclose(U, [[0.5], [1.0]])
    plain = SafetyFilter([wall], -2.0, 2.0, solver=solver)
    with pytest.raises(TypeError, match=re.escape(MESSAGES["u_ref_required"].format(arg="u_ref"))):
        plain.filter([0.0, 0.0])
    with pytest.raises(TypeError, match="U_ref is required"):
        plain.filter_batch(np.zeros((2, 2)))


# --- construction -----------------------------------------------------------------------------------------------
def test_cost_construction_errors(wall_1d):
    system, wall = wall_1d
    p, v, a = system.state("p"), system.state("v"), system.control("a")
    m = ca.SX.sym("m")
    cases = [
        ({"H": 1 + a**2}, NameMismatchError, "uses the control"),
        ({"F": m * v}, NameMismatchError, r"depends on unknown symbol\(s\) \['m'\]; declare them in cost_params"),
        ({"H": ca.SX.ones(2, 2) * v}, ShapeError, r"H must have shape \(1, 1\) or \(1,\), got shape \(2, 2\)"),
        ({"F": ca.vertcat(v, v)}, ShapeError, r"F must have shape \(1,\), got shape \(2, 1\)"),
        ({"H": ca.MX.sym("h")}, TypeError, "casadi.MX symbols are not supported"),
        ({"F": [np.nan]}, NonFiniteInputError, "F contains NaN or inf"),
    ]
    for kwargs, error, message in cases:
        with pytest.raises(error, match=message):
            SafetyFilter([wall], -2.0, 2.0, **kwargs)
    sf = SafetyFilter([wall], -2.0, 2.0, H=1 + p**2, F=m * v, cost_params=[m])
    assert sf.param_names == ("m",) and sf.F.shape == (1, 1)
    assert sf.filter([0.0, 0.0], params={"m": 1.0})[1].status == Status.OPTIMAL
    constant = SafetyFilter([wall], -2.0, 2.0, H=ca.SX(4.0), F=ca.SX(0.0) * v)
    assert np.array_equal(constant.H, [[4.0]])                            # a constant expression is a constant
    tunable = HOCBF(system, 1 - p, penalties=[None, None], name="gap")    # symbolic penalties gap_p1, gap_p2
    p1 = next(s for s in ca.symvar(tunable.theta) if s.name() == "gap_p1")
    shared = SafetyFilter([tunable], -2.0, 2.0, H=p1 + v**2, cost_params=[p1])      # the row's own symbol
    assert shared.param_names == ("gap_p1", "gap_p2")
    with pytest.raises(NameMismatchError, match="cost_params: a different symbol is already named 'gap_p1'"):
        SafetyFilter([tunable], -2.0, 2.0, H=1 + v**2, cost_params=[ca.SX.sym("gap_p1")])


def test_the_casadi_function_refuses_a_state_dependent_cost(wall_1d):
    system, wall = wall_1d
    v = system.state("v")
    sf = SafetyFilter([wall], -2.0, 2.0, F=-v, solver="casadi")
    with pytest.raises(AttributeError, match=r"SafetyFilter.function of solver='casadi' calls the conic solver"):
        _ = sf.function
    exact = SafetyFilter([wall], -2.0, 2.0, H=1 + v**2, F=-v)
    fn = exact.function                       # the exact Function carries the cost: u at (x, theta, u_ref, bounds)
    assert float(fn(x=[0.0, 0.5], theta=[], u_ref=0.0, u_min=-2.0, u_max=2.0)["u"]) == pytest.approx(
        exact.filter([0.0, 0.5])[0][0])


def test_export_refuses_a_state_dependent_cost(wall_1d):
    from hocbf.export import export_c
    from hocbf.export.library import MESSAGES as EXPORT

    system, wall = wall_1d
    v = system.state("v")
    for kwargs in ({"F": -v}, {"H": 1 + v**2}):
        with pytest.raises(ValueError, match=re.escape(EXPORT["cost"].split("{")[0])):
            export_c(SafetyFilter([wall], -2.0, 2.0, **kwargs))


# --- the layer and barrier_qp ----------------------------------------------------------------------------------
torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def layer(planar):
    from hocbf.constraints import ConstraintSet
    from hocbf.nn import BarrierLayer

    system, wall, k, H, F, cost = planar
    return BarrierLayer.from_constraints(ConstraintSet([wall]), H=H, F=F, cost_params=[k], u_min=-3.0, u_max=3.0)


def test_the_layer_takes_the_filter_s_cost(planar, layer):
    system, wall, k, H, F, cost = planar
    sf = SafetyFilter([wall], -3.0, 3.0, H=H, F=F, cost_params=[k])
    cases = list(planar_cases(16, seed=8))
    x = torch.tensor(np.array([c[0] for c in cases]), dtype=torch.float64)
    u_ref = torch.tensor(np.array([c[1] for c in cases]), dtype=torch.float64)
    kv = torch.tensor([c[2] for c in cases], dtype=torch.float64)
    assert layer.param_names == ("k",)
    out = layer(x, u_ref, params={"k": kv})
    free = layer(x, params={"k": kv})                                    # no u_ref: u_ref = 0
    for i, (xi, ui, ki) in enumerate(cases):
        np.testing.assert_allclose(out.u[i].numpy(), sf.filter(xi, ui, [ki])[0], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(free.u[i].numpy(), sf.filter(xi, params=[ki])[0], rtol=1e-9, atol=1e-10)


def test_the_layer_gradient_with_respect_to_the_cost_parameters(layer):
    cases = list(planar_cases(8, seed=9))
    x = torch.tensor(np.array([c[0] for c in cases]), dtype=torch.float64)
    u_ref = torch.tensor(np.array([c[1] for c in cases]), dtype=torch.float64)
    kv = torch.tensor([c[2] for c in cases], dtype=torch.float64, requires_grad=True)
    weights = torch.linspace(0.5, 1.5, 2 * len(cases), dtype=torch.float64).reshape(-1, 2)

    def loss(k_values):
        return (layer(x, u_ref, params={"k": k_values}).u * weights).sum()

    (grad,) = torch.autograd.grad(loss(kv), kv)
    eps = 1e-6
    for i in range(len(cases)):
        step = torch.zeros_like(kv)
        step[i] = eps
        fd = (loss(kv.detach() + step) - loss(kv.detach() - step)) / (2 * eps)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-7)
    assert torch.count_nonzero(grad) >= 4
    torch.autograd.gradcheck(lambda k_values: layer(x, u_ref, params={"k": k_values}).u, (kv,))


def test_the_layer_refuses_a_weight_that_is_not_positive_definite(planar):
    from hocbf.constraints import ConstraintSet
    from hocbf.nn import BarrierLayer

    system, wall, *_ = planar
    vx = system.state("vx")
    bad = BarrierLayer.from_constraints(ConstraintSet([wall]), H=ca.vertcat(ca.horzcat(1, vx), ca.horzcat(vx, 1)))
    x = torch.tensor([[0, 0, 0.5, 0], [0, 0, 2.0, 0]], dtype=torch.float64)
    with pytest.raises(NotPositiveDefiniteError, match=r"instances \[1\]"):
        bad(x, torch.zeros(2, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="u_ref is required: this layer's cost has no linear term F"):
        bad(x)


def test_barrier_qp_takes_a_linear_term():
    from hocbf.nn import barrier_qp
    from hocbf.nn.functional import MESSAGES as NN

    A = torch.tensor([[[-1.0, -1.0]]], dtype=torch.float64)
    c = torch.tensor([[1.0]], dtype=torch.float64)
    F = torch.tensor([[-2.0, -2.0]], dtype=torch.float64, requires_grad=True)
    out = barrier_qp(None, A, c, F=F)                  # 1/2 |u|^2 - 2 (u1 + u2), u1 + u2 <= 1: u = (0.5, 0.5)
    np.testing.assert_allclose(out.u.detach().numpy(), [[0.5, 0.5]])
    # on the face u1 + u2 = 1 the minimiser is (1 - F1 + F2, 1 + F1 - F2) / 2: du1/dF1 = -1/2, du1/dF2 = 1/2
    (grad,) = torch.autograd.grad(out.u[0, 0], F)
    np.testing.assert_allclose(grad.numpy(), [[-0.5, 0.5]])
    same = barrier_qp(torch.tensor([[2.0, 2.0]], dtype=torch.float64), A, c)
    np.testing.assert_allclose(same.u.numpy(), out.u.detach().numpy())
    with pytest.raises(ValueError, match=re.escape(NN["u_ref_required"])):
        barrier_qp(None, A, c)
    with pytest.raises(ShapeError, match=r"F must have shape \(2,\) or \(B, 2\)"):
        barrier_qp(torch.zeros(1, 2, dtype=torch.float64), A, c, F=torch.zeros(3, dtype=torch.float64))
