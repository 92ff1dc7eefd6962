"""Interval enclosures contain every sampled value, for every supported operation (one contract over all)."""

import casadi as ca
import numpy as np
import pytest

import feasibility as fz

X = ca.SX.sym("x", 3)
x0, x1, x2 = X[0], X[1], X[2]
EXPRESSIONS = {
    "arith": x0 * x1 - x2 / (3 + x1**2) + 2 * x0,
    "sin_cos": ca.sin(3 * x0) * ca.cos(x1 - x2),
    "tan_atan": ca.atan(0.5 * ca.tan(x2)),
    "sqrt_fabs": ca.sqrt(ca.fabs(x1)) + ca.fabs(x0 - x1),
    "pow": x0**3 - x1**4 + ca.fabs(x2) ** 2.5 + (x1**2 + 1) ** -1,
    "exp_log": ca.exp(-x0**2) * ca.log(2 + x1**2) + ca.log1p(ca.exp(-2 * ca.fabs(x2))),
    "minmax": ca.fmax(x0, x1) - ca.fmin(x1, x2),
    "if_else": ca.if_else(x0 > x1, x2, -x2),
    "hyperbolic": ca.tanh(x0) * ca.cosh(x1) + ca.sinh(x2) / 10,
    "inverse_trig": ca.asin(x0 / 3) + ca.acos(x1 / 3),
    "atan2": ca.atan2(x1, x0 + 4),
    "division_through_zero": x0 / x1,
    "sign": ca.sign(x0) * x1,
    "jacobian": ca.jacobian(ca.sin(x0) * x1**2 + ca.atan(x2 * x0), X),
}


@pytest.mark.parametrize("name", list(EXPRESSIONS))
def test_enclosure_contains_samples(name):
    expr = EXPRESSIONS[name]
    fn = ca.Function(name, [X], [ca.vec(expr)])
    enclose = fz.IntervalFunction(fn)
    rng = np.random.default_rng(11)
    centre = rng.uniform(-2.5, 2.5, (200, 3))
    width = rng.uniform(0, 0.7, (200, 3)) * rng.choice([0.0, 1.0], (200, 3), p=[0.1, 0.9])
    lo, hi = centre - width, centre + width
    (e_lo, e_hi), = enclose([lo], [hi])
    mapped = fn.map(200)
    for _ in range(30):
        z = lo + (hi - lo) * rng.random(lo.shape)
        vals = np.asarray(mapped(z.T)).T
        ok = ~np.isfinite(vals) | np.isnan(e_lo) | ((vals >= e_lo) & (vals <= e_hi))
        assert ok.all(), (name, np.argwhere(~ok)[:3])
    # degenerate boxes give (nearly) the point value
    (p_lo, p_hi), = enclose([centre], [centre])
    vals = np.asarray(mapped(centre.T)).T
    fin = np.isfinite(vals) & np.isfinite(p_lo) & np.isfinite(p_hi)
    assert np.allclose(p_lo[fin], vals[fin], rtol=1e-12, atol=1e-12)
    assert np.allclose(p_hi[fin], vals[fin], rtol=1e-12, atol=1e-12)


def test_structural_zeros_and_shapes():
    fn = ca.Function("f", [X], [ca.vertcat(x0, ca.SX(1, 1), 2 * x1)])
    (lo, hi), = fz.interval_eval(fn, np.zeros((1, 3)), np.ones((1, 3)))
    assert lo[0, 0] == 0.0 and lo[0, 1] == hi[0, 1] == 0.0 and -1e-300 < lo[0, 2] <= 0.0 and hi[0, 2] >= 2.0
    with pytest.raises(ValueError, match=r"needs shape \(2, 3\)"):
        fz.IntervalFunction(fn)([np.zeros((2, 3))], [np.zeros((1, 3))])
    with pytest.raises(ValueError, match="lo > hi"):
        fz.IntervalFunction(fn)([np.ones((1, 3))], [np.zeros((1, 3))])
    with pytest.raises(TypeError, match="casadi.Function"):
        fz.IntervalFunction(lambda z: z)


def test_unsupported_operation_is_named():
    fn = ca.Function("f", [X], [ca.erf(x0)])
    with pytest.raises(fz.IntervalUnsupportedError, match="OP_ERF"):
        fz.IntervalFunction(fn)
