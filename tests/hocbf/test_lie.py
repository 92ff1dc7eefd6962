"""Lie derivatives and the structural relative degree."""

import casadi as ca
import numpy as np
import pytest

from hocbf import ControlAffineSystem, RelativeDegreeError, lie_f, lie_g, relative_degree


def chain(n):
    """x1' = x2, ..., x_{n}' = u: the output x1 has relative degree n."""
    xs = [ca.SX.sym(f"x{i}") for i in range(n)]
    u = ca.SX.sym("u")
    return ControlAffineSystem.from_dynamics(xs, [u], xs[1:] + [u])


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_relative_degree_of_integrator_chain(n):
    sys = chain(n)
    rd = relative_degree(sys, sys.x[0])
    assert rd.degree == n and rd.is_uniform


def test_mixed_relative_degree_is_reported_per_input():
    x, y, vy = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("vy")
    ux, uy = ca.SX.sym("ux"), ca.SX.sym("uy")
    sys = ControlAffineSystem.from_dynamics([x, y, vy], [ux, uy], [ux, vy, uy])
    rd = relative_degree(sys, x + y)
    assert rd.degree == 1 and rd.per_input == (1, 2) and not rd.is_uniform
    assert "mixed" in rd.describe()


def test_unreachable_output_raises():
    x, y, u = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics([x, y], [u], [u, -y])
    with pytest.raises(RelativeDegreeError, match="relative degree is undefined"):
        relative_degree(sys, y)


def test_an_output_that_reads_a_control_has_relative_degree_zero():
    sys = chain(2)
    with pytest.raises(RelativeDegreeError, match=r"depends on the controls \['u'\] directly \(relative degree 0\)"):
        relative_degree(sys, sys.x[0] + sys.u[0])


def test_structural_not_sampled():
    # L_g b = cos(x)^2 + sin(x)^2 - 1 vanishes numerically everywhere but is not a structural zero;
    # a structural zero from cancellation x - x is detected.
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics([x], [u], [u])
    assert relative_degree(sys, x - x + 0 * x + ca.sin(x)).degree == 1
    with pytest.raises(RelativeDegreeError):
        relative_degree(sys, x - x)


def test_lie_derivatives_of_unicycle_match_hand():
    px, py, th = ca.SX.sym("px"), ca.SX.sym("py"), ca.SX.sym("th")
    v, w = ca.SX.sym("v"), ca.SX.sym("w")
    sys = ControlAffineSystem.from_dynamics([px, py, th], [v, w], [v * ca.cos(th), v * ca.sin(th), w])
    b = px**2 + py**2 - 1
    fn = ca.Function("lg", [sys.x], [lie_g(b, sys), lie_f(b, sys)])
    state = np.array([0.4, -2.0, 1.1])
    lg, lf = fn(state)
    np.testing.assert_allclose(np.asarray(lg).ravel(), [2 * 0.4 * np.cos(1.1) + 2 * -2.0 * np.sin(1.1), 0.0])
    assert float(lf) == 0.0
    rd = relative_degree(sys, b)
    assert rd.per_input == (1, None) and rd.degree == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_relative_degree_refuses_a_max_order_below_one(bad):
    sys = chain(2)
    with pytest.raises(ValueError, match=rf"max_order must be an integer >= 1 .* got {bad!r}"):
        relative_degree(sys, sys.x[0], max_order=bad)
    assert relative_degree(sys, sys.x[0], max_order=2).degree == 2
