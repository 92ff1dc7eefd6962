"""Stochastic CBFs: the generator row against hand derivations, the layer and the filter, the exit-probability bound
by hand, the errors for bad inputs (the Monte Carlo check of the bound runs the example, in ``tests/vehicle``)."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import ConstraintSet, ControlAffineSystem, NotAffineError, PenaltyError, RelativeDegreeError, ShapeError
from hocbf.filter import SafetyFilter
from hocbf.stochastic import MESSAGES, StochasticCBF, exit_probability_bound

RADIUS = 1.0        #: r of the safe disk h = r^2 - |x|^2 (m)
NOISE = 0.5         #: s, noise intensity per axis (m / sqrt(s))
RATE = 1.0          #: lambda of the linear class-K term (1/s)
PUSH = (2.0, 0.0)   #: u_ref (m/s), towards the boundary


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(3)


def single_integrator() -> ControlAffineSystem:
    """``x' = u`` in the plane (``f = 0``, ``g = I``); the noise enters through the row's sigma."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    return ControlAffineSystem(x, u, ca.SX.zeros(2), ca.SX.eye(2), name="si2")


def test_row_matches_the_hand_generator(rng):
    si = single_integrator()
    row = StochasticCBF(si, RADIUS**2 - ca.sumsqr(si.x), sigma=NOISE * ca.SX.eye(2), penalty=RATE, name="disk")
    for x in rng.uniform(-1, 1, (10, 2)):
        A, c, h = row.evaluate(x)
        h_hand = RADIUS**2 - x @ x
        np.testing.assert_allclose(A, -2 * x, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose([c, h], [-2 * NOISE**2 + RATE * h_hand, h_hand], rtol=1e-13, atol=1e-14)


def test_state_dependent_sigma_and_a_drift(rng):
    """dx1 = (x2 + u) dt + a x1 dW1, dx2 = -x1 dt + b dW2, h = 1 - x1^2 - x2^2 / 4:
    L_f h = -2 x1 x2 + x1 x2 / 2, generator 1/2 (a^2 x1^2 (-2) + b^2 (-1/2))."""
    x1, x2, u, a, b = (ca.SX.sym(n) for n in ("x1", "x2", "u", "a", "b"))
    sys = ControlAffineSystem.from_dynamics([x1, x2], [u], [x2 + u, -x1], params=[a])
    sigma = ca.vertcat(ca.horzcat(a * x1, 0), ca.horzcat(0, b))
    row = StochasticCBF(sys, 1 - x1**2 - x2**2 / 4, sigma, penalty="k", params=[b], name="ell")
    assert row.param_names == ("a", "b", "k") and set(row.positive_params) == {"k"}
    for x in rng.uniform(-1, 1, (5, 2)):
        av, bv, k = 0.3, 0.7, 1.5
        A, c, h = row.evaluate(x, {"a": av, "b": bv, "k": k})
        gen = 0.5 * (-2 * av**2 * x[0] ** 2 - 0.5 * bv**2)
        np.testing.assert_allclose(A, [-2 * x[0]], rtol=1e-14)
        np.testing.assert_allclose(c, -1.5 * x[0] * x[1] + gen + k * h, rtol=1e-13, atol=1e-14)
    with pytest.raises(PenaltyError, match="penalty"):
        ConstraintSet([row]).evaluate([0.1, 0.2], {"a": 0.3, "b": 0.7, "k": -1.0})


def test_filter_and_layer_solve_the_generator_row(rng):
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    si = single_integrator()
    row = StochasticCBF(si, RADIUS**2 - ca.sumsqr(si.x), sigma=NOISE, penalty="lam", name="disk")
    cs = ConstraintSet([row])
    layer = BarrierLayer.from_constraints(cs)
    assert layer.penalty_names == ("lam",)
    X = rng.uniform(-0.99, 0.99, (6, 2))
    U = np.tile(PUSH, (6, 1))
    got = layer(torch.as_tensor(X), torch.as_tensor(U), torch.full((6, 1), 2.0, dtype=torch.float64)).u.numpy()
    safe = SafetyFilter(cs)
    for x, u_ref, u_layer in zip(X, U, got):
        A, c = -2 * x, -2 * NOISE**2 + 2.0 * (1 - x @ x)
        want = u_ref + max(0.0, -(A @ u_ref + c)) / (A @ A) * A
        np.testing.assert_allclose(safe.filter(x, u_ref, {"lam": 2.0})[0], want, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(u_layer, want, rtol=1e-9, atol=1e-12)


def test_exit_probability_bound_values():
    assert exit_probability_bound(1.0, 1.0, 1.0, 1.0) == pytest.approx(1 - np.exp(-1.0), rel=1e-15)
    assert exit_probability_bound(0.5, 2.0, 0.0, 3.0) == pytest.approx(0.75, rel=1e-15)
    assert exit_probability_bound(0.0, 2.0, 1.0, 3.0) == 1.0


@pytest.mark.parametrize("bad, exc, message", [
    ("degree", RelativeDegreeError, re.escape(MESSAGES["degree"].format(label="stochastic barrier 'h'"))),
    ("sigma_shape", ShapeError, re.escape(MESSAGES["sigma"].format(label="stochastic barrier 'h'", n=2,
                                                                    got=(3, 1)))),
    ("sigma_u", NotAffineError, re.escape(MESSAGES["sigma_u"].format(label="stochastic barrier 'h'"))),
    ("penalty", PenaltyError, "penalty of stochastic barrier 'h' must be a finite number > 0"),
    ("barrier", ShapeError, "must be a scalar expression"),
])
def test_bad_rows_are_refused(bad, exc, message):
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    args = {"barrier": 1 - v, "sigma": 0.1, "penalty": 1.0}
    args.update({"degree": {"barrier": 1 - p}, "sigma_shape": {"sigma": ca.SX.ones(3, 1)},
                 "sigma_u": {"sigma": ca.vertcat(a, 0)}, "penalty": {"penalty": 0.0},
                 "barrier": {"barrier": ca.vertcat(p, v)}}[bad])
    with pytest.raises(exc, match=message):
        StochasticCBF(di, args["barrier"], args["sigma"], penalty=args["penalty"])


@pytest.mark.parametrize("args", [(1.5, 1.0, 1.0, 1.0), (0.5, 0.0, 1.0, 1.0), (0.5, 1.0, -1.0, 1.0),
                                  (0.5, 1.0, 1.0, float("nan")), (-0.1, 1.0, 1.0, 1.0)])
def test_bad_bound_arguments(args):
    with pytest.raises(ValueError, match="exit_probability_bound needs finite"):
        exit_probability_bound(*args)
