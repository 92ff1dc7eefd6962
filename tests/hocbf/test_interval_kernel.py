"""The compiled interval evaluator gives the NumPy evaluator's enclosures, operation by operation."""

import casadi as ca
import numpy as np
import pytest

from hocbf import _interval_c
from hocbf.interval import IntervalFunction
from tests.conftest import needs_cc

pytestmark = needs_cc

UNARY = {"neg": lambda x: -x, "twice": lambda x: 2 * x, "sq": lambda x: x**2, "sqrt": ca.sqrt, "exp": ca.exp,
         "log": ca.log, "log1p": ca.log1p, "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "atan": ca.atan,
         "tanh": ca.tanh, "sinh": ca.sinh, "asinh": ca.asinh, "expm1": ca.expm1, "fabs": ca.fabs, "sign": ca.sign,
         "inv": lambda x: 1 / x}
BINARY = {"add": lambda x, y: x + y, "sub": lambda x, y: x - y, "mul": lambda x, y: x * y, "div": lambda x, y: x / y,
          "fmin": ca.fmin, "fmax": ca.fmax}
#: operations whose enclosure is computed from correctly rounded IEEE-754 operations (the same bits in C)
IEEE = {"neg", "twice", "sq", "sqrt", "fabs", "sign", "inv", "add", "sub", "mul", "div", "fmin", "fmax"}


def _boxes(n, seed):
    """Boxes of every kind the evaluator must handle: narrow and wide, through 0, at domain edges (-1, 0), at
    poles and extrema of the periodic functions, unbounded, points."""
    rng = np.random.default_rng(seed)
    special = np.array([-np.inf, -1e300, -10.0, -np.pi, -1.0, -0.5 * np.pi, -1e-300, 0.0, 1e-300, 0.5 * np.pi,
                        1.0, np.pi, 10.0, 2.0**20 + 1, 1e300, np.inf])
    a = np.concatenate([rng.normal(0, 3, n), rng.choice(special, n), rng.normal(0, 1e-3, n)])
    b = np.concatenate([rng.normal(0, 3, n), rng.choice(special, n), a[2 * n:] + rng.exponential(1e-3, n)])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    point = rng.random(lo.size) < 0.1
    hi[point] = lo[point]
    return lo, hi


def _same(compiled, reference, exact):
    for (c_lo, c_hi), (n_lo, n_hi) in zip(compiled, reference):
        for c, n in ((c_lo, n_lo), (c_hi, n_hi)):
            np.testing.assert_array_equal(np.isnan(c), np.isnan(n))
            if exact:
                np.testing.assert_array_equal(c, n)
            else:       # libm and NumPy within an ulp of each other: closer than the 4-ulp widening
                ok = ~np.isnan(n)
                np.testing.assert_allclose(c[ok], n[ok], rtol=2.0**-51, atol=1e-300)


def _evaluate(fn, lo, hi, domain, compiled):
    f = IntervalFunction(fn, domain)
    if not compiled:
        f._compiled = None                  # the NumPy evaluator
    else:
        assert f._kernel_program() is not None
    return f([lo], [hi])


@pytest.mark.parametrize("domain", ["clip", "strict"])
@pytest.mark.parametrize("name", sorted(UNARY))
def test_a_unary_operation_encloses_as_numpy_does(name, domain):
    x = ca.SX.sym("x")
    fn = ca.Function("f", [x], [UNARY[name](x)])
    lo, hi = _boxes(3000, 1)
    lo, hi = lo[:, None], hi[:, None]
    _same(_evaluate(fn, lo, hi, domain, True), _evaluate(fn, lo, hi, domain, False), name in IEEE)


@pytest.mark.parametrize("name", sorted(BINARY))
def test_a_binary_operation_encloses_as_numpy_does(name):
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    fn = ca.Function("f", [ca.vertcat(x, y)], [BINARY[name](x, y)])
    (a_lo, a_hi), (b_lo, b_hi) = _boxes(3000, 2), _boxes(3000, 3)
    lo, hi = np.c_[a_lo, b_lo], np.c_[a_hi, b_hi]
    _same(_evaluate(fn, lo, hi, "strict", True), _evaluate(fn, lo, hi, "strict", False), True)


@pytest.mark.parametrize("name", ["mul", "div"])
def test_products_of_nan_intervals_inside_a_program_match_numpy(name):
    """Products and quotients whose operand is already NaN inside the program (inf - inf upstream), mixed in one
    chunk with ordinary boxes and with 0 x inf: the compiled fast path hands exactly those chunks to the exact
    rule."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    fn = ca.Function("f", [ca.vertcat(x, y)], [BINARY[name](x + y, y), BINARY[name](y, x - y)])
    (a_lo, a_hi), (b_lo, b_hi) = _boxes(3000, 4), _boxes(3000, 5)
    lo, hi = np.c_[a_lo, b_lo], np.c_[a_hi, b_hi]
    got, want = _evaluate(fn, lo, hi, "strict", True), _evaluate(fn, lo, hi, "strict", False)
    assert np.isnan(want[0][0]).any() and not np.isnan(want[0][0]).all()
    _same(got, want, True)


def test_a_program_with_several_inputs_outputs_and_switches_matches_numpy():
    """Inputs side by side, a sparse output (structural zeros stay 0), and the sign switches of ``with_branches``."""
    x, y = ca.SX.sym("x", 2), ca.SX.sym("y")
    out = ca.SX(3, 2)
    out[0, 0] = ca.sin(x[0]) * y - ca.sign(x[1]) * ca.exp(-ca.fabs(x[1]))
    out[2, 1] = ca.sign(y) * x[0] / (1 + x[1] ** 2)
    fn = ca.Function("f", [x, y], [out, ca.log1p(ca.fabs(x[0]))])
    rng = np.random.default_rng(4)
    lo_x, lo_y = rng.normal(0, 2, (4000, 2)), rng.normal(0, 2, (4000, 1))
    hi_x, hi_y = lo_x + rng.exponential(0.5, (4000, 2)), lo_y + rng.exponential(0.5, (4000, 1))
    f = IntervalFunction(fn, "strict")
    assert f._kernel_program() is not None
    compiled = f.with_branches([lo_x, lo_y], [hi_x, hi_y])
    f._compiled = None
    reference = f.with_branches([lo_x, lo_y], [hi_x, hi_y])
    _same(compiled[0], reference[0], False)
    np.testing.assert_array_equal(compiled[1], reference[1])
    assert 0 < compiled[1].sum() < compiled[1].size
    np.testing.assert_array_equal(compiled[2][0], reference[2][0])
    np.testing.assert_array_equal(compiled[2][1], reference[2][1])
    assert np.all(compiled[0][0][0][:, [1, 2, 3, 4]] == 0)               # structural zeros of the 3 x 2 output


def test_an_operation_the_kernel_lacks_uses_numpy():
    x = ca.SX.sym("x")
    f = IntervalFunction(ca.Function("f", [x], [ca.floor(x) + x**3.5]))
    assert f._kernel_program() is None
    (lo, hi), = f([np.array([[1.2]])], [np.array([[1.8]])])
    assert lo[0, 0] <= 1 + 1.2**3.5 and hi[0, 0] >= 1 + 1.8**3.5


def test_the_kernel_can_be_switched_off(monkeypatch):
    monkeypatch.setenv("HOCBF_INTERVAL_KERNEL", "numpy")
    _interval_c._functions.cache_clear()
    try:
        assert not _interval_c.available()
        x = ca.SX.sym("x")
        assert IntervalFunction(ca.Function("f", [x], [x * x]))._kernel_program() is None
    finally:
        monkeypatch.delenv("HOCBF_INTERVAL_KERNEL")
        _interval_c._functions.cache_clear()
    assert _interval_c.available()



@pytest.mark.parametrize("a_shape, x_shape, axis", [((600, 4, 2), (600, 1, 2), -1), ((600, 1, 9), (600, 4, 9), -1),
                                                    ((300, 4, 2, 10), (300, 1, 2, 1), 2), ((5, 70), (70,), 0),
                                                    ((300, 3, 0), (300, 3, 0), -1)])
def test_scaled_totals_are_numpys_bit_for_bit(monkeypatch, a_shape, x_shape, axis):
    """The kernel's ``sum(a * x)`` (broadcast, strided, any axis) equals the NumPy twin's, non-finite and
    subnormal terms included; both enclose the exact sum."""
    from fractions import Fraction

    from hocbf.interval import scaled_total

    rng = np.random.default_rng(5)
    lo = rng.normal(size=a_shape)
    hi = lo + np.abs(rng.normal(size=a_shape))
    lo.flat[::97], hi.flat[::89], lo.flat[::83] = np.nan, np.inf, -np.inf
    x = rng.normal(size=x_shape)
    x.flat[::7], x.flat[::31] = 0.0, 1e-310
    assert _interval_c.scaled_total((lo, hi), x, axis) is not None or lo.size < _interval_c._SCALED_MIN
    got = scaled_total((lo, hi), x, axis)
    monkeypatch.setenv("HOCBF_INTERVAL_KERNEL", "numpy")
    _interval_c._functions.cache_clear()
    try:
        want = scaled_total((lo, hi), x, axis)
    finally:
        monkeypatch.delenv("HOCBF_INTERVAL_KERNEL")
        _interval_c._functions.cache_clear()
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    a_lo, a_hi, xs = (np.moveaxis(v, axis, -1) for v in np.broadcast_arrays(lo, hi, x))
    for i in list(np.ndindex(*a_lo.shape[:-1]))[:40]:
        terms = [sorted(Fraction(p) * Fraction(q) for p in (a_lo[i][j], a_hi[i][j]))
                 for j, q in enumerate(xs[i]) if np.isfinite([a_lo[i][j], a_hi[i][j]]).all()]
        if len(terms) == a_lo.shape[-1] and not np.isnan(got[0][i]):
            assert got[0][i] <= sum(t[0] for t in terms) and got[1][i] >= sum(t[1] for t in terms)


def test_scaled_totals_the_kernel_cannot_take_use_numpy():
    few = (np.zeros((2, 3)), np.ones((2, 3)))
    assert _interval_c.scaled_total(few, np.ones(3), -1) is None                  # fewer terms than the call costs
    assert _interval_c.scaled_total((np.zeros(100, np.float32), np.ones(100, np.float32)), np.ones(100), 0) is None
    deep = np.zeros((1,) * 9 + (100,))
    assert _interval_c.scaled_total((deep, deep), deep, -1) is None
