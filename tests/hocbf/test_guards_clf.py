"""The CLF's repr: one rate bare, several as a list, class-K functions named when not linear; each rate named by
its order in the messages; the rate and rates read back."""

import re

import casadi as ca
import pytest

from hocbf import CLF, ConstraintSet, ControlAffineSystem, PenaltyError, power
from hocbf.clf import MESSAGES


def _double_integrator():
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    return ControlAffineSystem.from_dynamics([p, v], [u], [v, u]), p, v


def test_repr_shows_one_rate_bare_and_several_as_a_list():
    di, p, v = _double_integrator()
    assert repr(CLF(di, (v - 3) ** 2, rate=0.5, slack_weight=2.0, name="speed")) == (
        "CLF('speed', V=sq((v-3)), rate=0.5, slack_weight=2)")
    assert repr(CLF(di, (p - 1) ** 2, rate=[1.0, 2.0])) == "CLF('clf', V=sq((p-1)), rate=[1, 2], slack_weight=1)"
    assert repr(CLF(di, (p - 1) ** 2, rate=[1.0, "k"], class_k=[power(3), power(3)])) == (
        "CLF('clf', V=sq((p-1)), rate=[1, k], class_k=[psi^3, psi^3], slack_weight=1)")


def test_a_fixed_rate_that_is_not_positive_is_named_by_its_order():
    di, p, _ = _double_integrator()
    with pytest.raises(PenaltyError, match=re.escape("rate p2 of CLF 'goal' must be a finite number > 0, got -2.0")):
        CLF(di, (p - 1) ** 2, rate=[1.0, -2.0], name="goal")


def test_a_symbolic_rate_that_is_not_positive_is_named_by_its_order():
    di, p, _ = _double_integrator()
    goal = CLF(di, (p - 1) ** 2, rate=[1.0, "k2"], name="goal")
    with pytest.raises(PenaltyError, match=re.escape("params['k2'] (rate p2 of CLF 'goal') must be a finite number "
                                                     "> 0, got -1.0")):
        ConstraintSet([goal]).evaluate([0.0, 0.0], {"k2": -1.0})


def test_rate_and_rates_read_back():
    """One order: ``rate`` is the number; two orders: ``rates`` holds both and ``rate`` says to read them."""
    di, p, v = _double_integrator()
    speed = CLF(di, (v - 3) ** 2, rate=0.5, name="speed")
    assert speed.rate == 0.5 and speed.rates == (0.5,) and speed.relative_degree.degree == 1
    goal = CLF(di, (p - 1) ** 2, rate=[1.0, 2.0], name="goal")
    assert goal.rates == (1.0, 2.0) and goal.relative_degree.per_input == (2,)
    with pytest.raises(AttributeError, match=re.escape(MESSAGES["rate_order"].format(name="goal", m=2))):
        _ = goal.rate
