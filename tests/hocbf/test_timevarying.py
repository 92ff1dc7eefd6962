"""Time-varying barriers b(x, t): the psi chain against a hand derivation and a clock state, every backend, the
filter and the layer with t by name, the errors for a bad clock (the moving-obstacle closed loop runs the example, in
``tests/vehicle``)."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, NameMismatchError, RelativeDegreeError
from hocbf.filter import SafetyFilter
from hocbf.lie import MESSAGES, lie_f, relative_degree

RADIUS = 1.0                      #: disk radius R (m)
CENTRE0 = (4.0, 0.3)              #: its centre at t = 0 (m)
OBSTACLE_VELOCITY = (-1.0, 0.0)   #: its velocity v_o (m/s)
P1, P2 = 2.0, 2.0                 #: penalties of the HOCBF (1/s)


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(7)


def clocked_system() -> tuple[ControlAffineSystem, ca.SX]:
    """``p'' = a`` in the plane (states ``px, py, vx, vy``; controls ``ax, ay``; ``f = (v, 0)``, ``g = (0, I)``) and
    the clock ``t``."""
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    f, g = ca.vertcat(vx, vy, 0, 0), ca.vertcat(ca.SX.zeros(2, 2), ca.SX.eye(2))
    return ControlAffineSystem(ca.vertcat(px, py, vx, vy), ca.vertcat(ax, ay), f, g), ca.SX.sym("t")


def moving_row(di: ControlAffineSystem, t: ca.SX) -> HOCBF:
    """``b(x, t) = |p - c(t)|^2 - R^2`` with ``c(t) = c0 + v_o t``, time-varying (parameter ``t``)."""
    centre = ca.DM(CENTRE0) + ca.DM(OBSTACLE_VELOCITY) * t
    return HOCBF(di, ca.sumsqr(di.x[:2] - centre) - RADIUS**2, penalties=[P1, P2], name="disk", time=t)


def hand_row(x, t):
    """The moving-disk row by hand: A (2,), c, psi (2,). With ``d = p - c(t)``, ``w = v - v_o``: ``psi_1 = 2 d.w +
    p1 b`` and ``psi_2 = 2 |w|^2 + 2 d.a + 2 p1 d.w + p2 psi_1``."""
    d = x[:2] - (np.asarray(CENTRE0) + np.asarray(OBSTACLE_VELOCITY) * t)
    w = x[2:] - np.asarray(OBSTACLE_VELOCITY)
    b = d @ d - RADIUS**2
    psi1 = 2 * d @ w + P1 * b
    return 2 * d, 2 * w @ w + 2 * P1 * d @ w + P2 * psi1, np.array([b, psi1])


def random_points(rng, n):
    return rng.uniform(-5, 5, (n, 4)), rng.uniform(0, 5, n)


def test_row_matches_the_hand_derivation(rng):
    di, t = clocked_system()
    row = moving_row(di, t)
    assert row.param_names == ("t",) and row.degree == 2 and row.time is t
    for x, tk in zip(*random_points(rng, 20)):
        A, c, psi = row.evaluate(x, {"t": tk})
        A_h, c_h, psi_h = hand_row(x, tk)
        np.testing.assert_allclose(A, A_h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c, c_h, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(psi, psi_h, rtol=1e-12, atol=1e-10)


def test_row_matches_a_clock_state(rng):
    """The same barrier on the system extended by a clock state tau' = 1 (a time-invariant HOCBF) gives the same row."""
    di, _ = clocked_system()
    tau = ca.SX.sym("tau")
    ext = ControlAffineSystem(ca.vertcat(di.x, tau), di.u, ca.vertcat(di.f, 1), ca.vertcat(di.g, ca.SX.zeros(1, 2)))
    p = ca.vertcat(ext.state("px"), ext.state("py"))
    c = ca.DM(CENTRE0) + ca.DM(OBSTACLE_VELOCITY) * tau
    clock_row = HOCBF(ext, ca.sumsqr(p - c) - RADIUS**2, penalties=[P1, P2], name="disk")
    di2, t = clocked_system()
    row = moving_row(di2, t)
    for x, tk in zip(*random_points(rng, 10)):
        for got, want in zip(row.evaluate(x, {"t": tk}), clock_row.evaluate(np.append(x, tk))):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-10)


def test_every_backend_takes_t_by_name(rng):
    di, t = clocked_system()
    cs = ConstraintSet([moving_row(di, t)])
    X, T = random_points(rng, 6)
    want_A = np.stack([hand_row(x, tk)[0] for x, tk in zip(X, T)])[:, None, :]
    want_c = np.array([hand_row(x, tk)[1] for x, tk in zip(X, T)])[:, None]
    theta = cs.params_vector({"t": T})
    for backend in ("numpy", "casadi", "torch"):
        if backend == "torch":
            torch = pytest.importorskip("torch")
            out = cs.evaluator("torch")(torch.as_tensor(X), torch.as_tensor(theta))
            out = {k: v.numpy() for k, v in out.items()}
        else:
            out = cs.evaluator(backend)(X, theta)
        np.testing.assert_allclose(np.asarray(out["A"]).reshape(want_A.shape), want_A, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(out["c"]).reshape(want_c.shape), want_c, rtol=1e-12, atol=1e-9)


def test_filter_and_layer_agree_on_t(rng):
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    di, t = clocked_system()
    cs = ConstraintSet([moving_row(di, t)])
    safe = SafetyFilter(cs, solver="exact")
    layer = BarrierLayer.from_constraints(cs)
    X, T = random_points(rng, 5)
    U = rng.uniform(-3, 3, (5, 2))
    got = layer(torch.as_tensor(X), torch.as_tensor(U), params={"t": torch.as_tensor(T)}).u.numpy()
    for x, tk, u_ref, u_layer in zip(X, T, U, got):
        u, _ = safe.filter(x, u_ref, {"t": tk})
        A, c, _ = hand_row(x, tk)
        # one row, no bounds: the projection onto the half-plane, by hand
        want = u_ref + max(0.0, -(A @ u_ref + c)) / (A @ A) * A
        np.testing.assert_allclose(u, want, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(u_layer, want, rtol=1e-9, atol=1e-9)


def test_time_dependent_dynamics_through_a_system_parameter():
    """x' = -t x + u, b = 1 - x: psi_1 = -(-t x + u) + p (1 - x); t is a system parameter, named once."""
    x, u, t = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("t")
    sys = ControlAffineSystem.from_dynamics([x], [u], [-t * x + u], params=[t])
    row = HOCBF(sys, 1 - x, penalties=3.0, name="wall", time=t)
    assert row.param_names == ("t",)
    A, c, _ = row.evaluate([0.4], {"t": 2.0})
    np.testing.assert_allclose([A[0], c], [-1.0, 2.0 * 0.4 + 3.0 * 0.6], rtol=1e-14)


def test_relative_degree_uses_the_total_derivative():
    """b = t - x1 for x1' = x2, x2' = u: degree 2 with the clock (db/dt = 1 - x2), and lie_f adds d/dt."""
    x1, x2, u, t = ca.SX.sym("x1"), ca.SX.sym("x2"), ca.SX.sym("u"), ca.SX.sym("t")
    sys = ControlAffineSystem.from_dynamics([x1, x2], [u], [x2, u])
    assert relative_degree(sys, t - x1, time=t).degree == 2
    fn = ca.Function("lf", [sys.x, t], [lie_f(t**2 - x1, sys, t)])
    assert float(fn([0.0, 3.0], 2.0)) == pytest.approx(2 * 2.0 - 3.0)
    with pytest.raises(RelativeDegreeError, match="no control"):
        HOCBF(sys, 5 - t, name="deadline", time=t)


@pytest.mark.parametrize("bad, exc, message", [
    ("twice", TypeError, re.escape(MESSAGES["time"].format(got="(2.*t)"))),
    ("state", NameMismatchError, "is a state or a control"),
    ("number", TypeError, re.escape(MESSAGES["time"].format(got=1.0))),
])
def test_bad_clock_is_refused(bad, exc, message):
    di, t = clocked_system()
    clock = {"twice": 2 * t, "state": di.state("px"), "number": 1.0}[bad]
    with pytest.raises(exc, match=message):
        HOCBF(di, 1 - di.state("px"), penalties=[1.0, 1.0], name="w", time=clock)


def test_filter_needs_t_and_refuses_nan():
    di, t = clocked_system()
    safe = SafetyFilter(ConstraintSet([moving_row(di, t)]))
    with pytest.raises(NameMismatchError, match="t"):
        safe.filter(np.zeros(4), np.zeros(2), {})
    with pytest.raises(ValueError, match="params"):
        safe.filter(np.zeros(4), np.zeros(2), {"t": float("nan")})
