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


# --- outward rounding ------------------------------------------------------------------------------------------

from fractions import Fraction  # noqa: E402

from hocbf import interval as core  # noqa: E402
from hocbf.errors import NonFiniteInputError  # noqa: E402

A, B = ca.SX.sym("a"), ca.SX.sym("b")
IEEE_OPS = {"add": (A + B, lambda x, y: x + y), "sub": (A - B, lambda x, y: x - y),
            "mul": (A * B, lambda x, y: x * y), "div": (A / B, lambda x, y: x / y)}


@pytest.mark.parametrize("name", list(IEEE_OPS))
def test_ieee_operations_enclose_the_exact_result_within_five_ulp(name):
    """The exact rational result of ``a op b`` on floats lies in the enclosure (no widening fails this), which
    reaches at most 5 ulp beyond it at each end (the directed bound ``|x| 2^-51``: 2 to 4 ulp, plus rounding)."""
    expr, exact = IEEE_OPS[name]
    fn = core.IntervalFunction(ca.Function(name, [ca.vertcat(A, B)], [expr]))
    rng = np.random.default_rng(5)
    x = rng.uniform(-1e3, 1e3, 4000) * 10.0 ** rng.integers(-8, 8, 4000)
    y = rng.uniform(-1e3, 1e3, 4000) * 10.0 ** rng.integers(-8, 8, 4000)
    z = np.c_[x, y]
    (lo, hi), = fn([z], [z])
    for xi, yi, l, h in zip(x, y, lo[:, 0], hi[:, 0]):
        value = exact(Fraction(float(xi)), Fraction(float(yi)))
        assert Fraction(float(l)) <= value <= Fraction(float(h)), (name, xi, yi)
        rounded = float(value)
        assert h - rounded <= 5 * np.spacing(abs(rounded)) and rounded - l <= 5 * np.spacing(abs(rounded))


def test_composite_power_is_sound_where_one_final_widening_was_not():
    """``10^300.5`` runs exp(300.5 log 10): the rounding of the logarithm is amplified 700-fold, so a final
    4-ulp widening missed the true value by 147 ulp; widening every step keeps it inside."""
    x = ca.SX.sym("x")
    (lo, hi), = core.IntervalFunction(ca.Function("p", [x], [x ** 300.5]))([np.array([[10.0]])],
                                                                          [np.array([[10.0]])])
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.prec = 200
    true = mpmath.power(10, mpmath.mpf(300.5))
    assert lo[0, 0] <= true <= hi[0, 0]


def test_log1p_near_zero_keeps_its_upper_bound():
    """log1p over [0, 1e-20] reaches 1e-20 - 5e-41; evaluating log(1 + x) rounded 1 + 1e-20 to 1 and gave an
    upper bound of 2e-323."""
    x = ca.SX.sym("x")
    (lo, hi), = core.IntervalFunction(ca.Function("l", [x], [ca.log1p(x)]))([np.array([[0.0]])],
                                                                           [np.array([[1e-20]])])
    assert lo[0, 0] <= 0.0 and hi[0, 0] >= 1e-20 - 5e-41 and hi[0, 0] < 1.1e-20


def test_nan_boxes_raise_and_strict_domains_give_no_enclosure():
    x = ca.SX.sym("x")
    fn = ca.Function("s", [x], [ca.sqrt(x)])
    with pytest.raises(NonFiniteInputError, match=r"input 0 of 's' contains NaN in the boxes \[0\]"):
        core.IntervalFunction(fn)([np.array([[np.nan]])], [np.array([[1.0]])])
    (lo, hi), = core.IntervalFunction(fn)([np.array([[-1.0]])], [np.array([[4.0]])])
    assert lo[0, 0] == 0.0 and 2.0 <= hi[0, 0] <= 2.0 + 1e-15                  # clip: the part inside the domain
    (lo, hi), = core.IntervalFunction(fn, domain="strict")([np.array([[-1.0]])], [np.array([[4.0]])])
    assert np.isnan(lo[0, 0]) and np.isnan(hi[0, 0])
    with pytest.raises(ValueError, match="domain must be one of"):
        core.IntervalFunction(fn, domain="wide")


def test_elementary_functions_meet_the_accuracy_the_rounding_assumes():
    """The widening after elementary functions assumes errors below ELEMENTARY_ULPS ulp; measured here against
    mpmath on this machine (worst error must stay below half the budget)."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.prec = 120
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(-10, 10, 400), np.arange(1, 60) * np.pi, rng.normal(0, 1e-4, 40)])
    pos = np.concatenate([rng.uniform(1e-3, 50, 400), 1 + rng.normal(0, 1e-7, 40)])
    cases = [(np.sin, mpmath.sin, x), (np.cos, mpmath.cos, x), (np.tan, mpmath.tan, x[:400]),
             (np.arctan, mpmath.atan, x), (np.exp, mpmath.exp, x), (np.log, mpmath.log, pos),
             (np.log1p, mpmath.log1p, pos - 0.5), (np.tanh, mpmath.tanh, x), (np.sinh, mpmath.sinh, x[:400]),
             (np.cosh, mpmath.cosh, x[:400]), (np.arcsinh, mpmath.asinh, x), (np.expm1, mpmath.expm1, x)]
    for fn, ref, pts in cases:
        vals = fn(pts)
        for p, v in zip(pts, vals):
            true = ref(mpmath.mpf(float(p)))
            ulp = np.spacing(abs(float(true))) if float(true) != 0 else 5e-324
            assert float(abs(mpmath.mpf(float(v)) - true) / ulp) < core.ELEMENTARY_ULPS / 2, (fn.__name__, p)


def test_branch_tracking_reports_switching_boxes():
    x = ca.SX.sym("x")
    fn = core.IntervalFunction(ca.Function("g", [x], [ca.sign(x) * x + ca.if_else(x > 1, x, 0)]))
    lo, hi = np.array([[-1.0], [0.5], [2.0], [0.0]]), np.array([[1.0], [0.9], [3.0], [0.0]])
    (v_lo, v_hi), = fn([lo], [hi])
    outs, branch_free, (s_lo, s_hi) = fn.with_branches([lo], [hi])
    assert np.array_equal(outs[0][0], v_lo) and np.array_equal(outs[0][1], v_hi)
    assert branch_free.tolist() == [False, True, True, True] and fn.n_switching == s_lo.shape[1] >= 2
    assert s_lo[0, 0] == -1.0 and s_hi[0, 0] == 1.0 and s_lo[2, 0] == s_hi[2, 0] == 1.0   # sign(x) on each box


def test_sums_of_intervals_are_widened_once_and_soundly():
    """``total`` sums k intervals with one widening of ``k 2^-52 sum |x|``: the exact rational sum stays inside,
    across magnitudes from 1e-10 to 1e10 (cancellation included)."""
    rng = np.random.default_rng(8)
    x = rng.normal(size=(500, 9)) * 10.0 ** rng.integers(-10, 10, (500, 9))
    lo, hi = core.total((x, x + np.abs(x) * 1e-3), -1)
    for row, up, low, high in zip(x, x + np.abs(x) * 1e-3, lo, hi):
        assert Fraction(float(low)) <= sum(Fraction(float(v)) for v in row)
        assert sum(Fraction(float(v)) for v in up) <= Fraction(float(high))
