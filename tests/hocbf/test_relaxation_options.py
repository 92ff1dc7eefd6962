"""Relaxation options of infeasible QPs: slack on chosen rows only, bounded slack, the L1 exact penalty, and which
side gives way (the rows or the bounds), in solve_qp (exact partition enumeration), the safety filter (every solver)
and the layer: hand derivations, an independent Clarabel solve of the relaxation, the exact-penalty theorem, the
statuses (with the flagged fallback when the relaxation has no point), gradients against finite differences, errors.
"""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.filter import MESSAGES, SafetyFilter
from hocbf.qp.status import Status

torch = pytest.importorskip("torch")

from hocbf.qp import solve_qp  # noqa: E402
from hocbf.qp._validate import canonicalize  # noqa: E402
from hocbf.qp.solve import MAX_RELAX_PARTITIONS, _relax_partitions, _relaxation  # noqa: E402
from hocbf.qp.solve import MESSAGES as QP  # noqa: E402

SOLVERS = ("exact", "casadi", "cvxpy")
OPTIONS = {                               # (solve_qp keywords, SafetyFilter keywords) of each option
    "chosen rows": ({"relax_rows": [0]}, {"relax_rows": ["w0"]}),
    "two of three rows": ({"relax_rows": [0, 2]}, {"relax_rows": ["w0", "w2"]}),
    "bounded slack": ({"max_slack": 2.5}, {"max_slack": 2.5}),
    "l1": ({"relax_penalty": "l1"}, {"relax_penalty": "l1"}),
    "l1 bounded on chosen rows": ({"relax_penalty": "l1", "relax_rows": [1, 2], "max_slack": [1.0, 2.0]},
                                  {"relax_penalty": "l1", "relax_rows": ["w1", "w2"], "max_slack": [1.0, 2.0]}),
    "bounds give way": ({"relax_side": "bounds"}, {"relax_side": "bounds"}),
    "bounds give way, l1, bounded": ({"relax_side": "bounds", "relax_penalty": "l1", "max_slack": 1.5},
                                     {"relax_side": "bounds", "relax_penalty": "l1", "max_slack": 1.5}),
}


def t(a):
    return torch.tensor(a, dtype=torch.float64)


def clarabel_relaxation(H, F, G, h, lo, hi, rows=None, l1=False, weight=10.0, max_slack=None, side="rows"):
    """The relaxation written out independently (``G u <= h`` form), solved by Clarabel; None when infeasible."""
    import cvxpy as cp

    q, m = H.shape[0], G.shape[0]
    u = cp.Variable(q)
    cost = 0.5 * cp.quad_form(u, cp.psd_wrap(H)) + F @ u

    def penalty(s):
        return weight * cp.sum(s) if l1 else 0.5 * weight * cp.sum_squares(s)

    if side == "rows":
        relaxed = list(range(m)) if rows is None else list(rows)
        hard = [i for i in range(m) if i not in relaxed]
        s = cp.Variable(len(relaxed), nonneg=True)
        cons = [G[relaxed] @ u - s <= h[relaxed], u >= lo, u <= hi] + ([G[hard] @ u <= h[hard]] if hard else [])
        cons += [] if max_slack is None else [s <= max_slack]
        cost = cost + penalty(s)
    else:
        above, below = cp.Variable(q, nonneg=True), cp.Variable(q, nonneg=True)
        cons = [G @ u <= h, u <= hi + above, u >= lo - below]
        cons += [] if max_slack is None else [above <= max_slack, below <= max_slack]
        cost = cost + penalty(above) + penalty(below)
    problem = cp.Problem(cp.Minimize(cost), cons)
    for tight in ({"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 500},
                  {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}):
        try:
            problem.solve(solver="CLARABEL", **tight)
            break
        except cp.error.SolverError:
            continue
    assert problem.status in ("optimal", "infeasible")
    return u.value if problem.status == "optimal" else None


# --- solve_qp: hand derivations ---------------------------------------------------------------------------------
# one control in [-1, 1], objective 1/2 u^2 - 0.3 u; row 0: u >= 2 (conflicts with the box), row 1: u <= 0.5
LINE = (t([[1.0]]), t([-0.3]), t([[-1.0], [1.0]]), t([-2.0, 0.5]))


def line(**options):
    return solve_qp(*LINE, lo=t([-1.0]), hi=t([1.0]), infeasible="relax", **{"relax_weight": 10.0, **options})


def test_chosen_rows_give_way_and_the_others_hold():
    out = line(relax_rows=[0])                   # u <= 0.5 hard: u = 0.5, row 0 violated by 1.5
    assert int(out.status) == Status.RELAXED
    np.testing.assert_allclose(out.u.numpy(), [0.5])
    np.testing.assert_allclose(out.slack.numpy(), [1.5, 0.0])
    # stationarity u - 0.3 + 10 * 1.5 * (-1) + lambda_1 = 0: the hard row carries 14.8
    np.testing.assert_allclose(out.multipliers.numpy(), [15.0, 14.8])
    assert out.active.tolist() == [True, True]


def test_l1_gives_way_only_where_it_must():
    out = line(relax_penalty="l1")               # phi(u) = 1/2 u^2 - 0.3 u + 10 (2 - u)_+ + 10 (u - 0.5)_+
    np.testing.assert_allclose(out.u.numpy(), [0.5])          # the kink at 0.5: slope 0.2 - 10 + [0, 10] holds 0
    np.testing.assert_allclose(out.slack.numpy(), [1.5, 0.0])
    np.testing.assert_allclose(out.multipliers.numpy(), [10.0, 9.8])    # row 1 at its kink: 9.8 < 10
    small = line(relax_penalty="l1", relax_weight=0.1)        # 0.1 < 9.8: row 1 gives way too, u - 0.3 - 0.1 = 0
    np.testing.assert_allclose(small.u.numpy(), [0.4])
    np.testing.assert_allclose(small.slack.numpy(), [1.6, 0.0])


# two controls in [-1, 1]^2, objective 1/2 |u - (0, 1)|^2; row 0: u0 >= 2 (conflicts with the box), row 1: u1 <= -0.5
CORNER = (t(np.eye(2)), t([0.0, -1.0]), t([[-1.0, 0.0], [0.0, 1.0]]), t([-2.0, -0.5]))


def corner(**options):
    return solve_qp(*CORNER, lo=t([-1.0, -1.0]), hi=t([1.0, 1.0]), infeasible="relax", **options)


def test_the_l1_exact_penalty_theorem():
    """Row 1 can hold; with it hard its multiplier is 1.5 (the pull of u1 towards 1 from -0.5). An L1 weight above
    1.5 relaxing it too gives the same solution (row 1 does not give way); below 1.5 it gives way; L2 always moves
    it (slack lambda / weight)."""
    hard = corner(relax_rows=[0], relax_penalty="l1", relax_weight=2.0)
    np.testing.assert_allclose(hard.u.numpy(), [1.0, -0.5])
    assert float(hard.multipliers[1]) == pytest.approx(1.5)
    above = corner(relax_penalty="l1", relax_weight=2.0)
    np.testing.assert_allclose(above.u.numpy(), hard.u.numpy(), rtol=1e-14)
    np.testing.assert_allclose(above.slack.numpy(), [1.0, 0.0])
    below = corner(relax_penalty="l1", relax_weight=1.0)       # u1 - 1 + 1 = 0 on the violated side: u1 = 0
    np.testing.assert_allclose(below.u.numpy(), [1.0, 0.0])
    np.testing.assert_allclose(below.slack.numpy(), [1.0, 0.5])
    quadratic = corner(relax_weight=100.0)                     # u1 - 1 + 100 (u1 + 0.5) = 0
    np.testing.assert_allclose(quadratic.u.numpy(), [1.0, -49.0 / 101.0])
    assert float(quadratic.slack[1]) == pytest.approx(1.5 / 101.0)


@pytest.mark.parametrize("seed", range(4))
def test_the_exact_penalty_theorem_on_feasible_qps(seed):
    """A feasible QP: its L1 relaxation with a weight above the largest multiplier has the QP's own solution; with a
    weight below it, a row with a larger multiplier gives way."""
    rng = np.random.default_rng(seed)
    q, m = 2, 4
    M = rng.normal(size=(q, q))
    H = M @ M.T + np.eye(q)
    G, h = rng.normal(size=(m, q)), rng.uniform(0.1, 1.0, m)                  # u = 0 is feasible
    H, F, G, h = t(H), t(-H @ (5.0 * G[0])), t(G), t(h)           # the unconstrained minimiser 5 g_0 breaks row 0
    posed = solve_qp(H, F, G, h)
    assert int(posed.status) == Status.OPTIMAL
    largest = float(posed.multipliers.max())
    assert largest > 0.1
    c = canonicalize(H, F, G, h, None, None)
    every = torch.zeros(1, dtype=torch.long)
    for weight, same in ((1.01 * largest, True), (0.5 * largest, False)):
        spec = _relaxation(None, "l1", None, "rows", c)
        u, slack, *_ = _relax_partitions(c, every, spec, weight, 1e-12, 50, "exact")
        if same:
            np.testing.assert_allclose(u[0].numpy(), posed.u.numpy(), rtol=1e-10, atol=1e-12)
            assert float(slack.max()) <= 1e-12
        else:
            assert float(slack.max()) > 1e-6 and float((u[0] - posed.u).abs().max()) > 1e-6


def test_bounded_slack():
    out = line(max_slack=3.0)                              # both rows relaxed, s <= 3: the default's point
    default = line()
    np.testing.assert_allclose(out.u.numpy(), default.u.numpy(), rtol=1e-12)
    assert int(out.status) == Status.RELAXED
    tight = line(relax_rows=[0], max_slack=1.6)            # u >= 0.4 and u <= 0.5: 1/2 u^2 - 0.3u + 5 (2 - u)^2
    np.testing.assert_allclose(tight.u.numpy(), [0.5])
    capped = line(relax_rows=[0], relax_penalty="l1", relax_weight=0.1, max_slack=1.55)   # unbounded: u = 0.4
    np.testing.assert_allclose(capped.u.numpy(), [0.45])                                  # the cap: 2 - u <= 1.55
    np.testing.assert_allclose(capped.slack.numpy(), [1.55, 0.0])


@pytest.mark.parametrize("infeasible, label", [("relax", Status.RELAXED), ("flag", Status.INFEASIBLE)])
def test_a_relaxation_without_a_point_is_flagged_with_the_default_point(infeasible, label):
    default = solve_qp(*LINE, lo=t([-1.0]), hi=t([1.0]), infeasible=infeasible, relax_weight=10.0)
    assert int(default.status) == label
    for options in ({"relax_rows": [1]}, {"max_slack": 0.5}, {"relax_rows": [0], "max_slack": 1.0},
                    {"relax_side": "bounds"}):          # rows 0 and 1 conflict: no bound giving way helps
        out = solve_qp(*LINE, lo=t([-1.0]), hi=t([1.0]), infeasible=infeasible, relax_weight=10.0, **options)
        assert int(out.status) == Status.INFEASIBLE, options
        np.testing.assert_allclose(out.u.numpy(), default.u.numpy(), rtol=1e-12)
        np.testing.assert_allclose(out.slack.numpy(), default.slack.numpy(), rtol=1e-9)


def test_the_bounds_give_way():
    G, h = t([[-1.0]]), t([-2.0])                          # u >= 2 with u in [-1, 1]
    out = solve_qp(t([[1.0]]), t([0.0]), G, h, lo=t([-1.0]), hi=t([1.0]), infeasible="relax", relax_weight=10.0,
                   relax_side="bounds")
    np.testing.assert_allclose(out.u.numpy(), [2.0])      # the row holds; the box gives 1
    assert int(out.status) == Status.RELAXED and float(out.slack[0]) == 0.0
    # 1/2 u^2 + 5 (u - 1)^2 with u >= 2: the row is active, its multiplier 2 + 10 = 12; the bound's 10 (signed +)
    np.testing.assert_allclose(out.multipliers.numpy(), [12.0])
    np.testing.assert_allclose(out.bound_multipliers.numpy(), [10.0])
    capped = solve_qp(t([[1.0]]), t([0.0]), G, h, lo=t([-1.0]), hi=t([1.0]), infeasible="relax",
                      relax_side="bounds", max_slack=0.5)           # 2 > 1 + 0.5: no point, flagged
    assert int(capped.status) == Status.INFEASIBLE


# --- solve_qp against an independent solve -------------------------------------------------------------------
def random_infeasible(rng, q):
    while True:
        m = int(rng.integers(2, 5))
        M = rng.normal(size=(q, q))
        H, F = M @ M.T + 0.5 * np.eye(q), rng.normal(size=q) * 2
        G, h = rng.normal(size=(m, q)), rng.normal(size=m) - 1.5
        lo, hi = -np.ones(q), np.ones(q)
        if int(solve_qp(t(H), t(F), t(G), t(h), lo=t(lo), hi=t(hi), infeasible="flag").status) != 0:
            return H, F, G, h, lo, hi


CLARABEL_OPTIONS = [
    ({"relax_rows": [0]}, {"rows": [0]}),
    ({"relax_rows": [0, 1]}, {"rows": [0, 1]}),
    ({"max_slack": 0.8}, {"max_slack": 0.8}),
    ({"relax_penalty": "l1"}, {"l1": True}),
    ({"relax_penalty": "l1", "relax_rows": [1]}, {"l1": True, "rows": [1]}),
    ({"relax_penalty": "l1", "max_slack": 1.5}, {"l1": True, "max_slack": 1.5}),
    ({"relax_side": "bounds"}, {"side": "bounds"}),
    ({"relax_side": "bounds", "relax_penalty": "l1"}, {"side": "bounds", "l1": True}),
    ({"relax_side": "bounds", "max_slack": 1.0}, {"side": "bounds", "max_slack": 1.0}),
]


@pytest.mark.parametrize("options, reference", CLARABEL_OPTIONS, ids=[str(o) for o, _ in CLARABEL_OPTIONS])
def test_solve_qp_relaxations_match_clarabel(options, reference):
    rng = np.random.default_rng(len(str(options)))
    seen = {Status.RELAXED: 0, Status.INFEASIBLE: 0}
    for trial in range(30):
        H, F, G, h, lo, hi = random_infeasible(rng, q=1 + trial % 3)
        out = solve_qp(t(H), t(F), t(G), t(h), lo=t(lo), hi=t(hi), infeasible="relax", relax_weight=10.0, **options)
        expected = clarabel_relaxation(H, F, G, h, lo, hi, weight=10.0, **reference)
        status = Status(int(out.status))
        seen[status] += 1
        if expected is None:
            assert status == Status.INFEASIBLE
            continue
        assert status == Status.RELAXED
        np.testing.assert_allclose(out.u.numpy(), expected, rtol=1e-7, atol=1e-7)
    assert seen[Status.RELAXED] >= 3


def test_a_batch_mixes_feasible_relaxed_and_flagged_instances():
    H, F = t(np.eye(2)), t([[0.0, 0.0], [-3.0, 0.0], [-3.0, 0.0]])
    G = t([[[1.0, 0.0], [-1.0, 0.0]]]).expand(3, 2, 2)
    h = t([[1.0, 1.0], [1.0, -2.0], [-1.5, -2.0]])  # 0: feasible; 1: u0 >= 2 vs u0 <= 1; 2: u0 <= -1.5 vs the box
    out = solve_qp(H, F, G, h, lo=t([-1.0, -1.0]), hi=t([1.0, 1.0]), infeasible="relax", relax_rows=[1],
                   relax_weight=10.0)
    assert out.status.tolist() == [Status.OPTIMAL, Status.RELAXED, Status.INFEASIBLE]
    np.testing.assert_allclose(out.u[1].numpy(), [1.0, 0.0])     # u0 <= 1 hard; 1/2 u0^2 - 3 u0 + 5 (2 - u0)^2
    np.testing.assert_allclose(out.slack[1].numpy(), [0.0, 1.0])


# --- gradients ------------------------------------------------------------------------------------------------
GRADIENT_CASES = [
    {"relax_rows": [0]},
    {"relax_penalty": "l1"},
    {"relax_penalty": "l1", "relax_rows": [0, 1], "max_slack": 0.8},
    {"max_slack": 2.5},
    {"relax_side": "bounds"},
    {"relax_side": "bounds", "relax_penalty": "l1", "max_slack": 1.5},
]


@pytest.mark.parametrize("options", GRADIENT_CASES, ids=[str(o) for o in GRADIENT_CASES])
def test_relaxation_gradients_match_finite_differences(options):
    # two controls in [-1, 1]^2; rows: u0 + u1 >= 2.5 (needs more than the box), u0 - u1 <= 0.2, u1 <= 0.9 (or 1.5
    # when the bounds give way: the rows must then hold together)
    H = t([[2.0, 0.3], [0.3, 1.0]])
    F = t([-0.5, 0.2]).requires_grad_()
    G = t([[-1.0, -1.0], [1.0, -1.0], [0.0, 1.0]]).requires_grad_()
    h = t([-2.5, 0.2, 1.5 if options.get("relax_side") == "bounds" else 0.9]).requires_grad_()
    lo, hi = t([-1.0, -1.0]), t([1.0, 1.0])

    def u_of(F_, G_, h_):
        out = solve_qp(H, F_, G_, h_, lo=lo, hi=hi, infeasible="relax", relax_weight=3.0, **options)
        assert int(out.status) == Status.RELAXED
        return out.u

    torch.autograd.gradcheck(u_of, (F, G, h), eps=1e-6, atol=1e-6)
    assert float(torch.autograd.grad(u_of(F, G, h).sum(), h)[0].abs().sum()) > 0


# --- errors -------------------------------------------------------------------------------------------------
SOLVE_ERRORS = [
    ({"relax_penalty": "l3"}, QP["relax_penalty"].format(choices=("l2", "l1"), got="l3")),
    ({"relax_side": "box"}, QP["relax_side"].format(choices=("rows", "bounds"), got="box")),
    ({"relax_rows": [2]}, QP["relax_rows"].format(m=2, got=[2])),
    ({"relax_rows": [0, 0]}, QP["relax_rows"].format(m=2, got=[0, 0])),
    ({"relax_rows": []}, QP["relax_rows"].format(m=2, got=[])),
    ({"relax_rows": [0], "relax_side": "bounds"}, QP["relax_rows_side"]),
    ({"max_slack": 0.0}, QP["max_slack"].format(what="row", count=2, got=0.0)),
    ({"max_slack": [1.0, np.nan]}, QP["max_slack"].format(what="row", count=2, got=[1.0, np.nan])),
    ({"max_slack": [1.0, 2.0, 3.0]}, QP["max_slack"].format(what="row", count=2, got=[1.0, 2.0, 3.0])),
    ({"relax_side": "bounds", "max_slack": [1.0, 2.0]},
     QP["max_slack"].format(what="control (both of its bounds)", count=1, got=[1.0, 2.0])),
]


@pytest.mark.parametrize("options, message", SOLVE_ERRORS, ids=[str(o) for o, _ in SOLVE_ERRORS])
def test_solve_qp_relaxation_errors(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        solve_qp(*LINE, lo=t([-1.0]), hi=t([1.0]), infeasible="relax", **options)


def test_solve_qp_refuses_bounds_that_cannot_give_way_and_too_many_partitions():
    with pytest.raises(ValueError, match=re.escape(QP["relax_no_bounds"])):
        solve_qp(*LINE, infeasible="relax", relax_side="bounds")
    m = 13
    with pytest.raises(ValueError, match=re.escape(QP["partitions"].format(count=2**m, p=m,
                                                                           limit=MAX_RELAX_PARTITIONS))):
        solve_qp(t([[1.0]]), t([0.0]), t(np.ones((m, 1))), t(np.ones(m)), infeasible="relax", relax_penalty="l1")


# --- the safety filter -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walls():
    """A planar double integrator in a box of controls [-1, 1]^2 with three walls (HOCBFs of relative degree 2)."""
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    system = ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay])
    rows = [HOCBF(system, 1 - px - 0.3 * py, penalties=[1.0, 1.0], name="w0"),
            HOCBF(system, 1 + px - 0.2 * py, penalties=[1.0, 2.0], name="w1"),
            HOCBF(system, 1 - py, penalties=[2.0, 1.0], name="w2")]
    return ConstraintSet(rows)


def infeasible_states(walls, n, seed):
    """States whose QP is infeasible (moving fast towards the walls), with their rows and reference."""
    plain = SafetyFilter(walls, -1.0, 1.0, infeasible="flag")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x = np.concatenate([rng.uniform(-0.5, 0.8, 2), rng.uniform(-2.5, 2.5, 2)])
        u_ref = rng.normal(size=2)
        if plain.filter(x, u_ref)[1].status == Status.INFEASIBLE:
            rows = walls.evaluate(x)
            out.append((x, u_ref, np.asarray(rows["A"]), np.asarray(rows["c"]).ravel()))
    return out


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", OPTIONS)
def test_filter_relaxation_options_match_the_partition_solve(walls, solver, name):
    """The filter (the cvxpy reference of the relaxation) against solve_qp's exact partition enumeration."""
    qp_options, filter_options = OPTIONS[name]
    sf = SafetyFilter(walls, -1.0, 1.0, solver=solver, infeasible="relax", relax_weight=10.0, **filter_options)
    bounds = filter_options.get("relax_side") == "bounds"
    rows = None if bounds else tuple(filter_options.get("relax_rows", walls.row_names))
    assert sf.relaxation == {"relax_penalty": "l2", "max_slack": None, "relax_side": "rows", **filter_options,
                             "relax_rows": rows}
    seen = set()
    for x, u_ref, A, c in infeasible_states(walls, 8, seed=11):
        u, res = sf.filter(x, u_ref)
        ref = solve_qp(t(np.eye(2)), t(-u_ref), t(-A), t(c), lo=t([-1.0, -1.0]), hi=t([1.0, 1.0]),
                       infeasible="relax", relax_weight=10.0, **qp_options)
        assert int(res.status) == int(ref.status)
        seen.add(res.status)
        np.testing.assert_allclose(u, ref.u.numpy(), rtol=1e-6, atol=1e-6)
        margins = A @ u + c
        hard = [i for i in range(3) if f"w{i}" not in filter_options.get("relax_rows", ["w0", "w1", "w2"])]
        if res.status == Status.RELAXED:
            if filter_options.get("relax_side") == "bounds":
                assert np.all(margins >= -1e-8) and np.all(res.slack == 0)
                np.testing.assert_allclose(res.bound_slack, np.maximum(np.abs(u) - 1.0, 0.0), atol=1e-12)
            else:
                assert np.all(margins[hard] >= -1e-8) and np.all(res.slack[hard] == 0)
                assert np.all(np.abs(u) <= 1.0) and np.all(res.bound_slack == 0)
            cap = filter_options.get("max_slack")
            if cap is not None:
                limit = np.max(cap)
                assert np.all(res.slack <= limit + 1e-8) and np.all(res.bound_slack <= limit + 1e-8)
    assert Status.RELAXED in seen


@pytest.mark.parametrize("solver", SOLVERS)
def test_filter_l1_keeps_the_rows_that_need_not_give_way(solver):
    """The exact penalty in the filter, on the corner of ``test_the_l1_exact_penalty_theorem`` as CBF rows of a
    single integrator at the origin: ``u0 + (p0 - 2) >= 0`` (needs u0 >= 2) and ``-u1 + (-0.5 - p1) >= 0``."""
    p0, p1, u0, u1 = (ca.SX.sym(n) for n in ("p0", "p1", "u0", "u1"))
    system = ControlAffineSystem.from_dynamics([p0, p1], [u0, u1], [u0, u1])
    rows = [HOCBF(system, p0 - 2, penalties=1.0, name="far"), HOCBF(system, -0.5 - p1, penalties=1.0, name="cap")]

    def relaxed(**options):
        return SafetyFilter(rows, -1.0, 1.0, solver=solver, infeasible="relax", **options).filter([0, 0], [0, 1])

    u, res = relaxed(relax_penalty="l1", relax_weight=2.0)           # 2 > 1.5, the cap row's multiplier
    np.testing.assert_allclose(u, [1.0, -0.5], atol=1e-8)
    np.testing.assert_allclose(res.slack, [1.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(relaxed(relax_penalty="l1", relax_weight=2.0, relax_rows=["far"])[0], u, atol=1e-8)
    u, res = relaxed(relax_penalty="l1", relax_weight=1.0)           # 1 < 1.5: the cap row gives way
    np.testing.assert_allclose(u, [1.0, 0.0], atol=1e-7)
    u, res = relaxed(relax_weight=100.0)                             # L2 moves it by 1.5 / 101
    np.testing.assert_allclose(u, [1.0, -49.0 / 101.0], atol=1e-7)


@pytest.mark.parametrize("solver", SOLVERS)
def test_filter_statuses_of_the_options(walls, solver):
    x, u_ref, A, c = infeasible_states(walls, 1, seed=13)[0]
    default = SafetyFilter(walls, -1.0, 1.0, solver=solver, infeasible="relax", relax_weight=10.0)
    u_default, res_default = default.filter(x, u_ref)
    assert default.relaxation is None and res_default.status == Status.RELAXED
    for mode, label in (("relax", Status.RELAXED), ("flag", Status.INFEASIBLE)):
        given = SafetyFilter(walls, -1.0, 1.0, solver=solver, infeasible=mode, relax_weight=10.0, relax_side="bounds")
        assert given.filter(x, u_ref)[1].status == label
        # the slack bound leaves no point: flagged in either mode, with the default relaxation's control
        none = SafetyFilter(walls, -1.0, 1.0, solver=solver, infeasible=mode, relax_weight=10.0, max_slack=1e-6)
        u, res = none.filter(x, u_ref)
        assert res.status == Status.INFEASIBLE
        np.testing.assert_allclose(u, u_default, rtol=1e-6, atol=1e-6)
    U, batch = SafetyFilter(walls, -1.0, 1.0, solver=solver, infeasible="relax", relax_side="bounds",
                            relax_weight=10.0).filter_batch(np.vstack([x, [0.0, 0.0, 0.0, 0.0]]), [u_ref, [0.1, 0.1]])
    assert batch.status.tolist() == [Status.RELAXED, Status.OPTIMAL]
    assert batch.bound_slack[0].max() > 0 and np.all(batch.bound_slack[1] == 0)


FILTER_ERRORS = [
    ({"relax_penalty": "huber"}, MESSAGES["relax_penalty"].format(choices=("l2", "l1"), got="huber")),
    ({"relax_side": "both"}, MESSAGES["relax_side"].format(choices=("rows", "bounds"), got="both")),
    ({"relax_rows": ["w9"]}, MESSAGES["relax_rows"].format(names=["w0", "w1", "w2"], got=["w9"])),
    ({"relax_rows": ["w0", "w0"]}, MESSAGES["relax_rows"].format(names=["w0", "w1", "w2"], got=["w0", "w0"])),
    ({"relax_rows": ["w0"], "relax_side": "bounds"}, MESSAGES["relax_rows_side"]),
    ({"max_slack": -1.0}, MESSAGES["max_slack"].format(what="relaxed row (in the order of relax_rows)", count=3,
                                                       got=-1.0)),
    ({"relax_side": "bounds", "max_slack": [1.0, 2.0, 3.0]},
     MESSAGES["max_slack"].format(what="control (both of its bounds)", count=2, got=[1.0, 2.0, 3.0])),
]


@pytest.mark.parametrize("options, message", FILTER_ERRORS, ids=[str(o) for o, _ in FILTER_ERRORS])
def test_filter_relaxation_errors(walls, options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        SafetyFilter(walls, -1.0, 1.0, infeasible="relax", **options)


def test_filter_refuses_bounds_that_cannot_give_way(walls):
    with pytest.raises(ValueError, match=re.escape(MESSAGES["relax_no_bounds"])):
        SafetyFilter(walls, infeasible="relax", relax_side="bounds")


def test_export_refuses_the_relaxation_options(walls):
    from hocbf.export import export_c
    from hocbf.export.library import MESSAGES as EXPORT

    with pytest.raises(ValueError, match=re.escape(EXPORT["relaxation"].split("{")[0])):
        export_c(SafetyFilter(walls, -1.0, 1.0, infeasible="relax", relax_penalty="l1"))
    exported = export_c(SafetyFilter(walls, -1.0, 1.0, infeasible="raise", relax_penalty="l1"))   # never relaxes
    assert exported.relax_candidates == 0


# --- the layer ---------------------------------------------------------------------------------------------------
def test_the_layer_relaxes_with_options_and_differentiates(walls):
    from hocbf.nn import BarrierLayer

    layer = BarrierLayer.from_constraints(walls, u_min=-1.0, u_max=1.0, relax_rows=["w0", "w2"],
                                          relax_penalty="l1", relax_weight=10.0)
    assert layer.relaxation["relax_rows"] == [0, 2] and "relax_penalty='l1'" in repr(layer)
    cases = infeasible_states(walls, 6, seed=14)
    x = t(np.array([cs[0] for cs in cases]))
    u_ref = t(np.array([cs[1] for cs in cases])).requires_grad_()
    out = layer(x, u_ref)
    sf = SafetyFilter(walls, -1.0, 1.0, infeasible="relax", relax_rows=["w0", "w2"], relax_penalty="l1",
                      relax_weight=10.0)
    for i, (xi, ui, _, _) in enumerate(cases):
        u_i, res = sf.filter(xi, ui)
        assert int(out.status[i]) == int(res.status)
        np.testing.assert_allclose(out.u[i].detach().numpy(), u_i, rtol=1e-6, atol=1e-6)
    torch.autograd.gradcheck(lambda v: layer(x, v).u, (u_ref,), eps=1e-6, atol=1e-6)
    with pytest.raises(KeyError, match=re.escape("relax_rows names ['w7'] that are not rows of the constraint set")):
        BarrierLayer.from_constraints(walls, relax_rows=["w7"])
    with pytest.raises(ValueError, match=re.escape(QP["relax_side"].format(choices=("rows", "bounds"), got="box"))):
        BarrierLayer.from_constraints(walls, relax_side="box")


def test_barrier_qp_passes_the_options():
    from hocbf.nn import barrier_qp

    A, c = t([[[1.0], [-1.0]]]), t([[-2.0, 0.5]])              # u >= 2 and u <= 0.5: the line above
    out = barrier_qp(t([[0.3]]), A, c, u_min=t([-1.0]), u_max=t([1.0]), relax_weight=10.0, relax_rows=[0])
    np.testing.assert_allclose(out.u.numpy(), [[0.5]])
    assert int(out.status[0]) == Status.RELAXED and out.slack.numpy().tolist() == [[1.5, 0.0]]
