"""SafetyFilter where the bounds give way: how far ``u`` leaves the box, the final check of the slack caps, and the
message of a state-dependent weight that is not positive definite (it names the state)."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import NotPositiveDefiniteError
from hocbf.filter import MESSAGES, SOLVERS, SafetyFilter
from hocbf.qp._enumerate import PIVOT_TOL
from hocbf.qp.status import Status


@pytest.fixture(scope="module")
def line():
    """``x' = u`` with the barriers ``h = x`` (row ``u + x >= 0``) and ``h = -x`` (row ``-u - x >= 0``)."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    system = ControlAffineSystem.from_dynamics([x], [u], [u])
    return system, HOCBF(system, x, penalties=[1.0], name="right"), HOCBF(system, -x, penalties=[1.0], name="left")


# a row that asks for u >= 2 (at x = -2) or u <= -2 (at x = 2) with u in [-1, 1]: the box gives 1 on that side
SIDES = [("right", -2.0, 2.0, 1.0), ("left", 2.0, -2.0, 1.0)]


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("row, x, u_row, beyond", SIDES, ids=[s[0] for s in SIDES])
def test_the_bound_slack_is_how_far_u_leaves_the_box(line, solver, row, x, u_row, beyond):
    system, right, left = line
    sf = SafetyFilter(ConstraintSet([right if row == "right" else left]), -1.0, 1.0, solver=solver,
                      infeasible="relax", relax_weight=10.0, relax_side="bounds")
    u, res = sf.filter([x], [0.0])
    # the row stays hard: the least 1/2 u^2 + 5 s^2 with |u| <= 1 + s and the row is u = u_row, s = |u_row| - 1
    assert res.status == Status.RELAXED
    np.testing.assert_allclose(u, [u_row], rtol=1e-7)
    np.testing.assert_allclose(res.bound_slack, [beyond], rtol=1e-7)
    assert res.margins[0] >= -1e-9                            # the row holds


@pytest.mark.parametrize("u, holds", [([-1.6], False), ([1.6], False), ([-1.5], True), ([1.5], True),
                                      ([0.3], True)])
def test_the_final_check_refuses_a_control_beyond_either_slack_cap(line, u, holds):
    """With ``max_slack = 0.5`` the box may give way to [-1.5, 1.5]: a point past either end fails the check
    that clears the relaxation's answer, whichever side it leaves by (the other side holding)."""
    system, right, left = line
    rows = ConstraintSet([right])
    sf = SafetyFilter(rows, -1.0, 1.0, solver="cvxpy", infeasible="relax", relax_side="bounds", max_slack=0.5)
    at = rows.evaluate([5.0])                                 # u + 5 >= 0: the row holds at every u tried
    assert sf._holds_hard(at["A"], at["c"], np.array(u)) is holds


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_weight_that_is_not_positive_definite_names_the_state(line, solver):
    system, right, _ = line
    x = system.state("x")
    sf = SafetyFilter(ConstraintSet([right]), -1.0, 1.0, H=x, solver=solver, compile=False)      # H(x) = x
    assert sf.filter([0.5], [0.0])[1].status == Status.OPTIMAL
    state = -0.123456789
    with pytest.raises(NotPositiveDefiniteError) as err:
        sf.filter([state], [0.0])
    assert str(err.value) == MESSAGES["cost_not_pd"].format(x="[-0.123457]", eig=state, tol=PIVOT_TOL)   # x to 6 digits
