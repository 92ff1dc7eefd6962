"""The Row base: one contract over HOCBF, CLF and feasibility constraints, rows of any kind stacked and filtered."""

import re

import casadi as ca
import numpy as np
import pytest

from feasibility import feasibility_constraint
from feasibility._rows import MESSAGES as FZ_MESSAGES
from feasibility._rows import as_constraint_set
from hocbf import CLF, HOCBF, ConstraintSet, SafetyFilter
from hocbf.filter import MESSAGES as FILTER_MESSAGES
from hocbf.models import double_integrator_system
from hocbf.row import MESSAGES, Row


def wall(di):
    """``p <= 1``, p1 = 1, p2 = k (symbolic): ``psi_1 = -v + (1 - p)``, row ``-a - v + k (1 - p - v) >= 0``."""
    return HOCBF(di, 1 - di.state("p"), penalties=[1.0, "k"], name="wall")


def speed(di):
    """``V = (v - 2)^2``, rate 3: row ``-2 (v - 2) a - 3 (v - 2)^2 + delta >= 0``."""
    return CLF(di, (di.state("v") - 2) ** 2, rate=3.0, slack_weight=0.5, name="speed")


def wall_F(di):
    """``b_F = c + max(a_j u_min, a_j u_max)`` of the wall row with ``A = -1`` and ``-2 <= a <= 2``: ``b_F = c + 2``."""
    return feasibility_constraint(wall(di), ([-2.0], [2.0]))


# (build, (x, u, k) -> (A, c, value), slack weight) with hand-derived rows
CASES = {
    "hocbf": (wall, lambda p, v, a, k: (-1.0, -v + k * (1 - p - v), 1 - p), None),
    "clf": (speed, lambda p, v, a, k: (-2 * (v - 2), -3 * (v - 2) ** 2, (v - 2) ** 2), 0.5),
    "feasibility": (wall_F, lambda p, v, a, k: (0.0, -v + k * (1 - p - v) + 2.0, -v + k * (1 - p - v) + 2.0), None),
}


@pytest.mark.parametrize("kind", CASES)
def test_every_row_kind_meets_the_row_contract(kind):
    """margin = A u + c by hand; a one-row ConstraintSet gives A, c and the value; evaluate is the Function."""
    build, hand, weight = CASES[kind]
    row = build(double_integrator_system())
    assert isinstance(row, Row) and row.slack_weight == weight
    assert row.function.name_in() == ["x", "theta"]
    params = {"k": 1.5} if row.param_names else None
    stacked = ConstraintSet([row])
    assert stacked.slack_weights == (weight,) and stacked.param_names == row.param_names
    rng = np.random.default_rng(0)
    for _ in range(5):
        p, v, a = rng.uniform(-2, 2, 3)
        A, c, value = hand(p, v, a, 1.5)
        assert row.margin([p, v], [a], params) == pytest.approx(A * a + c, abs=1e-12)
        out = stacked.evaluate([p, v], params)
        np.testing.assert_allclose([out["A"][0, 0], out["c"][0], out["b"][0]], [A, c, value], atol=1e-12)
        direct = row.function([p, v], row.params_vector(params))
        for got, want in zip(row.evaluate([p, v], params), direct):
            np.testing.assert_array_equal(got, np.asarray(want).ravel().squeeze())


def test_row_is_abstract_and_checks_its_system():
    with pytest.raises(TypeError, match="abstract"):
        Row(double_integrator_system(), "r")
    with pytest.raises(TypeError, match=re.escape(MESSAGES["system"].format(got="str"))):
        HOCBF("di", ca.SX.sym("p"))


class SpeedLimit(Row):
    """A row written by hand: ``v <= v_max`` as ``-a + gain (v_max - v) >= 0`` (relative degree 1)."""

    kind = "speed limit"

    def __init__(self, system, v_max: float, gain: float, name: str = "vmax"):
        super().__init__(system, name)
        self._b = v_max - system.state("v")
        self._set_params([])
        self._gain = gain

    @property
    def A(self):
        return ca.SX(-1.0)

    @property
    def c(self):
        return self._gain * self._b

    @property
    def value(self):
        return self._b


def test_a_new_row_kind_stacks_and_filters_like_the_built_in_ones():
    """Wall and speed limit at ``x = (0, 0.5)``, k = 1: ``a <= 1 - 0.5 - 0.5 = 0`` (wall), ``a <= 2 (1 - 0.5)``."""
    di = double_integrator_system()
    limit = SpeedLimit(di, v_max=1.0, gain=2.0)
    cs = ConstraintSet([wall(di), limit])
    out = cs.evaluate([0.0, 0.5], {"k": 1.0})
    np.testing.assert_allclose(out["A"], [[-1.0], [-1.0]])
    np.testing.assert_allclose(out["c"], [0.0, 1.0])             # -v + k (1 - p - v) = 0, gain (v_max - v) = 1
    np.testing.assert_allclose(out["b"], [1.0, 0.5])
    u, res = SafetyFilter(cs).filter([0.0, 0.5], [3.0], {"k": 1.0})
    np.testing.assert_allclose(u, [0.0], atol=1e-12)
    assert res.active.tolist() == [True, False] and res.status == "optimal"
    assert limit.label == "speed limit 'vmax'"


def test_a_clf_inside_the_constraint_set_is_relaxed_like_clf_given_apart():
    di = double_integrator_system()
    w, s = wall(di), speed(di)
    mixed = ConstraintSet([s, w])
    assert mixed.slack_weights == (0.5, None) and mixed.row_names == ("speed", "wall")
    np.testing.assert_allclose(mixed.evaluate([0.0, 1.0], {"k": 2.0})["b"], [1.0, 1.0])   # V = (1 - 2)^2, b = 1
    inside = SafetyFilter(mixed, u_min=-3, u_max=3, infeasible="relax")
    apart = SafetyFilter(w, u_min=-3, u_max=3, clf=s, infeasible="relax")
    assert inside.row_names == apart.row_names == ("wall",) and inside.clf_names == apart.clf_names == ("speed",)
    rng = np.random.default_rng(4)
    for _ in range(20):
        x, u_ref = rng.uniform([-1, -1], [0.9, 2]), rng.uniform(-3, 3, 1)
        r1, r2 = inside.filter(x, u_ref, [2.0])[1], apart.filter(x, u_ref, [2.0])[1]
        assert r1.status == r2.status
        np.testing.assert_array_equal(r1.u, r2.u)
        np.testing.assert_array_equal(r1.clf_slack, r2.clf_slack)


def test_a_filter_needs_a_hard_row():
    di = double_integrator_system()
    with pytest.raises(ValueError, match=re.escape(FILTER_MESSAGES["hard_rows"].format(rows=["speed"]))):
        SafetyFilter(ConstraintSet([speed(di)]))


def test_a_feasibility_constraint_is_a_hard_row_on_the_state():
    """``b_F = 2 - v + (1 - p - v)`` with k = 1: where it is negative no bounded control meets the wall row."""
    di = double_integrator_system()
    fc = wall_F(di)
    sf = SafetyFilter(fc, u_min=-2, u_max=2, infeasible="flag")
    u, res = sf.filter([0.0, 0.5], [1.5], {"k": 1.0})          # b_F = -0.5 + 0.5 + 2 = 2 > 0: u_ref kept
    np.testing.assert_allclose(u, [1.5])
    np.testing.assert_allclose(res.margins, [2.0]) and np.testing.assert_allclose(res.b, [2.0])
    assert res.status == "optimal"
    u, res = sf.filter([0.0, 2.0], [0.0], {"k": 1.0})          # b_F = -2 - 1 + 2 = -1: wall needs a <= -3
    assert res.status == "infeasible"
    np.testing.assert_allclose(res.margins, [-1.0]) and np.testing.assert_allclose(res.slack, [1.0])
    assert fc.margin([0.0, 2.0], [5.0], {"k": 1.0}) == pytest.approx(-1.0)     # whatever the control


def test_feasibility_tools_refuse_rows_without_a_psi_chain():
    di = double_integrator_system()
    message = FZ_MESSAGES["not_hocbf"].format(what="constraints", rows=["CLF 'speed'"])
    with pytest.raises(TypeError, match=re.escape(message)):
        as_constraint_set([wall(di), speed(di)], "constraints")
    assert as_constraint_set(wall(di)).row_names == ("wall",)
