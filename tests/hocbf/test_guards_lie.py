"""Relative degree with mixed degrees: a control that reappears at a higher order keeps its first order; Lie
derivatives by hand, with and without a clock, and the clock's refusals."""

import re

import casadi as ca
import pytest

from hocbf import ControlAffineSystem, lie_f, lie_f_power, lie_g, relative_degree
from hocbf.errors import NameMismatchError, RelativeDegreeError, ShapeError
from hocbf.lie import MESSAGES, check_time


def _staircase():
    """x1' = x2 + x1^2 + u1, x2' = x3 + x2^2 + u2, x3' = u3; h = x1.

    By hand: L_g h = (1, 0, 0); L_f h = x2 + x1^2, L_g L_f h = (2 x1, 1, 0) (u1 reappears, u2 first);
    L_f^2 h = 2 x1 (x2 + x1^2) + x3 + x2^2, L_g L_f^2 h = (.., 2 x2 + 2 x1, 1) (u3 first at order 3).
    """
    x1, x2, x3 = (ca.SX.sym(n) for n in ("x1", "x2", "x3"))
    u1, u2, u3 = (ca.SX.sym(n) for n in ("u1", "u2", "u3"))
    sys = ControlAffineSystem.from_dynamics([x1, x2, x3], [u1, u2, u3], [x2 + x1**2 + u1, x3 + x2**2 + u2, u3])
    return sys, x1


def test_a_control_that_reappears_keeps_the_order_it_first_appeared_at():
    sys, h = _staircase()
    rd = relative_degree(sys, h)
    assert rd.per_input == (1, 2, 3)
    assert rd.degree == 1 and not rd.is_uniform
    assert rd.describe() == "relative degree 1 (mixed; u1: 1, u2: 2, u3: 3)"


def test_the_search_stops_at_max_order_and_reports_the_rest_as_never():
    sys, h = _staircase()
    rd = relative_degree(sys, h, max_order=2)
    assert rd.per_input == (1, 2, None)
    assert rd.describe() == "relative degree 1 (mixed; u1: 1, u2: 2, u3: never)"


def test_the_degree_is_the_lowest_order_whatever_the_control_order():
    # the same staircase with the controls listed the other way round: the degree is still the first order
    x1, x2, x3 = (ca.SX.sym(n) for n in ("x1", "x2", "x3"))
    u1, u2, u3 = (ca.SX.sym(n) for n in ("u1", "u2", "u3"))
    sys = ControlAffineSystem.from_dynamics([x1, x2, x3], [u3, u2, u1], [x2 + x1**2 + u1, x3 + x2**2 + u2, u3])
    rd = relative_degree(sys, x1)
    assert rd.per_input == (3, 2, 1) and rd.degree == 1


def test_uniform_degree_when_every_control_first_appears_at_the_same_order():
    x, v, u1, u2 = (ca.SX.sym(n) for n in ("x", "v", "u1", "u2"))
    sys = ControlAffineSystem.from_dynamics([x, v], [u1, u2], [v, u1 - u2])
    rd = relative_degree(sys, x)
    assert rd.per_input == (2, 2) and rd.degree == 2 and rd.is_uniform
    assert rd.describe() == "relative degree 2 (uniform; u1: 2, u2: 2)"


def test_an_output_of_a_control_is_refused_naming_it():
    sys, _ = _staircase()
    with pytest.raises(RelativeDegreeError, match=r"depends on the controls \['u2'\] directly \(relative degree 0\)"):
        relative_degree(sys, sys.x[0] + sys.u[1])


@pytest.mark.parametrize("bad", [True, 1.5, 0])
def test_max_order_message(bad):
    sys, h = _staircase()
    with pytest.raises(ValueError) as err:
        relative_degree(sys, h, max_order=bad)
    assert str(err.value) == MESSAGES["max_order"].format(got=bad)


def test_lie_f_power_orders():
    sys, h = _staircase()
    fn = ca.Function("l", [sys.x], [lie_f_power(h, sys, 0), lie_f_power(h, sys, 2)])
    x = [0.5, -1.0, 2.0]
    l0, l2 = (float(v) for v in fn(x))
    assert l0 == 0.5
    assert l2 == pytest.approx(2 * 0.5 * (-1.0 + 0.25) + 2.0 + 1.0, abs=1e-15)
    with pytest.raises(ValueError, match="order must be >= 0, got -1"):
        lie_f_power(h, sys, -1)


def test_max_order_one_searches_the_first_derivative_only():
    sys, h = _staircase()
    assert relative_degree(sys, h, max_order=1).per_input == (1, None, None)


def test_a_vector_output_is_refused_with_its_shape():
    sys, _ = _staircase()
    with pytest.raises(ShapeError, match=r"^expr must be a scalar expression, got shape \(2, 1\)$"):
        lie_f(sys.x[:2], sys)
    with pytest.raises(ShapeError, match=r"^output must be a scalar expression, got shape \(3, 1\)$"):
        relative_degree(sys, sys.x)


def test_lie_g_by_hand():
    """``h = x1 x2`` on the staircase: ``L_g h = (dh/dx) g = (x2, x1, 0)``."""
    sys, _ = _staircase()
    fn = ca.Function("lg", [sys.x], [lie_g(sys.x[0] * sys.x[1], sys)])
    assert [float(v) for v in fn([0.5, -1.0, 2.0]).full().ravel()] == [-1.0, 0.5, 0.0]


def test_a_clock_adds_the_partial_time_derivative():
    """``h = x1 - t^2``: ``L_f h = x2 + x1^2 - 2 t`` with the clock ``t``; without it the clock would be a stray
    symbol, so the total derivative needs ``time``."""
    sys, h = _staircase()
    t = ca.SX.sym("t")
    fn = ca.Function("lf", [sys.x, t], [lie_f(h - t**2, sys, time=t)])
    assert float(fn([0.5, -1.0, 2.0], 3.0)) == pytest.approx(-1.0 + 0.25 - 6.0, abs=1e-15)


@pytest.mark.parametrize("make", [lambda t: 2 * t, lambda t: ca.vertcat(t, t), lambda t: 1.0])
def test_a_clock_that_is_not_one_symbol_is_refused(make):
    sys, h = _staircase()
    bad = make(ca.SX.sym("t"))
    with pytest.raises(TypeError, match=re.escape(MESSAGES["time"].format(got=bad))):
        check_time(bad, sys)


def test_a_clock_named_like_a_state_is_refused():
    sys, h = _staircase()
    with pytest.raises(NameMismatchError, match=re.escape(MESSAGES["time_state"].format(name="x2"))):
        lie_f(h, sys, time=ca.SX.sym("x2"))
