"""Interval enclosures: comparisons at equality ("maybe" for touching boxes), conditions on boxes touching 0, sin and
atan ranges, integer powers, functions of no inputs, and the box checks."""

import casadi as ca
import numpy as np
import pytest

from hocbf.errors import ShapeError
from hocbf.interval import MESSAGES, IntervalFunction, scale

A, B = ca.SX.sym("a"), ca.SX.sym("b")
FN = ca.Function("cmp", [ca.vertcat(A, B)], [ca.vertcat(A < B, A <= B, A == B, A != B, A > B, A >= B)])
NAMES = ("a < b", "a <= b", "a == b", "a != b", "a > b", "a >= b")
MAYBE, TRUE, FALSE = (0.0, 1.0), (1.0, 1.0), (0.0, 0.0)

CASES = [  # (a box, b box, expected enclosure of each comparison, in NAMES order)
    ((0.0, 1.0), (1.0, 2.0), [MAYBE, TRUE, MAYBE, MAYBE, FALSE, MAYBE]),    # touching at a = b = 1
    ((1.0, 2.0), (0.0, 1.0), [FALSE, MAYBE, MAYBE, MAYBE, MAYBE, TRUE]),    # touching the other way
    ((1.0, 1.0), (1.0, 1.0), [FALSE, TRUE, TRUE, FALSE, FALSE, TRUE]),      # the same point
    ((0.0, 1.0), (1.5, 2.0), [TRUE, TRUE, FALSE, TRUE, FALSE, FALSE]),      # apart
    ((0.0, 2.0), (1.0, 1.0), [MAYBE] * 6),                                  # a point inside the other box
]


@pytest.mark.parametrize("a, b, expected", CASES)
def test_comparisons_of_touching_and_apart_boxes(a, b, expected):
    (lo, hi), = IntervalFunction(FN)([np.array([[a[0], b[0]]])], [np.array([[a[1], b[1]]])])
    got = list(zip(lo[0], hi[0]))
    assert got == expected, dict(zip(NAMES, got))


@pytest.mark.parametrize("a, b, expected", CASES)
def test_every_point_value_lies_in_the_enclosure(a, b, expected):
    # the ends and the middles of both boxes
    for x in (a[0], 0.5 * (a[0] + a[1]), a[1]):
        for y in (b[0], 0.5 * (b[0] + b[1]), b[1]):
            value = np.asarray(FN([x, y])).ravel()
            assert all(lo <= v <= hi for v, (lo, hi) in zip(value, expected)), (x, y)


def test_the_number_of_input_boxes_must_match_the_function():
    with pytest.raises(ShapeError) as err:
        IntervalFunction(FN)([np.zeros((1, 2)), np.zeros((1, 2))], [np.zeros((1, 2))])
    assert str(err.value) == MESSAGES["n_inputs"].format(name="cmp", n=1, lo=2, hi=1)


def test_a_matrix_input_is_refused_with_its_shape():
    m = ca.SX.sym("m", 2, 2)
    fn = ca.Function("mat", [m], [ca.trace(m)])
    with pytest.raises(ShapeError) as err:
        IntervalFunction(fn)
    assert str(err.value) == MESSAGES["input_shape"].format(i=0, name="mat", shape=(2, 2))


@pytest.mark.parametrize("x, expected", [(2.0, (-2.0, 6.0)), (-2.0, (-6.0, 2.0)), (0.0, (0.0, 0.0))])
def test_scale_encloses_x_times_the_interval(x, expected):
    lo, hi = scale((np.array([-1.0]), np.array([3.0])), np.array([x]))
    assert lo[0] <= expected[0] and hi[0] >= expected[1]                  # outward rounded
    assert lo[0] == pytest.approx(expected[0], abs=1e-14) and hi[0] == pytest.approx(expected[1], abs=1e-14)


LOGIC = ca.Function("logic", [ca.vertcat(A, B)], [ca.vertcat(ca.logic_and(A > 0, B > 0), ca.logic_or(A > 0, B > 0),
                                                              ca.logic_not(B > 0), A < B, ca.if_else(B > 0, A, 0),
                                                              ca.atan2(B, A + 2))])


def test_unbounded_boxes_give_unbounded_answers_not_nan():
    # a in [1, 2], b in [-inf, inf]: "a > 0 and b > 0", "not b > 0", "a < b" are "maybe" ([0, 1]), "a > 0 or
    # b > 0" is surely true; -inf + inf is not a NaN input
    (lo, hi), = IntervalFunction(LOGIC)([np.array([[1.0, -np.inf]])], [np.array([[2.0, np.inf]])])
    assert not np.isnan(lo).any() and not np.isnan(hi).any()
    np.testing.assert_array_equal(lo[0, :4], [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(hi[0, :4], 1.0)
    assert lo[0, 4] <= 0.0 and hi[0, 4] >= 2.0                 # if_else(b > 0, a, 0) with a in [1, 2]
    assert lo[0, 5] <= -np.pi / 2 and hi[0, 5] >= np.pi / 2      # atan2(b, a + 2) over the right half-plane



X = ca.SX.sym("x")
UNARY = ca.Function("unary", [X], [ca.vertcat(ca.sin(X), ca.cos(X), ca.atan(X), X**3, ca.logic_not(X),
                                              ca.if_else(X, 1, 0), ca.logic_and(X, 1))])
BOXES = [(3.0, 3.5), (-1.0, 0.0), (0.0, 1.0), (-2.0, 1.0), (0.0, 100.0), (-7.0, -6.5)]


@pytest.mark.parametrize("box", BOXES)
def test_every_point_value_of_the_unary_operations_lies_in_the_enclosure(box):
    """A box that touches 0 is a condition that may be false ("maybe"), not surely true."""
    (lo, hi), = IntervalFunction(UNARY)([np.array([[box[0]]])], [np.array([[box[1]]])])
    for x in np.linspace(box[0], box[1], 41):
        value = np.asarray(UNARY(x)).ravel()
        assert (lo[0] <= value).all() and (value <= hi[0]).all(), (x, value, lo[0], hi[0])


@pytest.mark.parametrize("box, expected", [((3.0, 3.5), (np.sin(3.5), np.sin(3.0))),
                                           ((-7.0, -6.5), (np.sin(-7.0), np.sin(-6.5)))])
def test_sin_over_a_short_box_is_the_range_of_its_ends(box, expected):
    """sin is monotone on [3, 3.5] and on [-7, -6.5] (no multiple of pi/2 + k pi inside): no widening to
    [-1, 1]."""
    (lo, hi), = IntervalFunction(UNARY)([np.array([[box[0]]])], [np.array([[box[1]]])])
    assert lo[0, 0] == pytest.approx(expected[0], abs=1e-12) and hi[0, 0] == pytest.approx(expected[1], abs=1e-12)


def test_atan_of_a_wide_box_reaches_towards_half_pi():
    (lo, hi), = IntervalFunction(UNARY)([np.array([[0.0]])], [np.array([[np.inf]])])
    assert lo[0, 2] <= 0.0 and np.pi / 2 <= hi[0, 2] <= np.nextafter(np.pi / 2, 4.0)


def test_a_function_of_no_inputs_is_one_box():
    (lo, hi), = IntervalFunction(ca.Function("two", [], [ca.DM([2.0])]))([], [])
    np.testing.assert_array_equal(lo, [[2.0]])
    np.testing.assert_array_equal(hi, [[2.0]])


@pytest.mark.parametrize("lo, hi", [(np.zeros((2, 2)), np.zeros((2, 3))), (np.zeros((2, 3)), np.zeros((2, 3)))],
                         ids=["hi of another shape", "three entries for two"])
def test_boxes_of_the_wrong_shape_are_refused(lo, hi):
    with pytest.raises(ShapeError) as err:
        IntervalFunction(FN)([lo], [hi])
    assert str(err.value) == MESSAGES["box_shape"].format(i=0, batch=2, n=2, lo=lo.shape, hi=hi.shape)


N = ca.SX.sym("n")
POWER = ca.Function("power", [ca.vertcat(X, N)], [X**N])


@pytest.mark.parametrize("n", [2.0, 3.0, 4.0, 5.0])
@pytest.mark.parametrize("box", [(-2.0, 1.0), (-1.0, 3.0), (-3.0, -1.0)])
def test_integer_powers_enclose_every_point_value_tightly(n, box):
    """``x ** n`` with the exponent a point box: an odd power keeps the sign of ``x`` (monotone), an even one is
    ``>= 0``; the enclosure is the exact range, rounded outward."""
    (lo, hi), = IntervalFunction(POWER)([np.array([[box[0], n]])], [np.array([[box[1], n]])])
    values = np.r_[np.linspace(box[0], box[1], 41), np.clip(0.0, *box)] ** n       # 0 too, where the box holds it
    assert lo[0, 0] <= values.min() and values.max() <= hi[0, 0]
    assert lo[0, 0] == pytest.approx(values.min(), rel=1e-12) and hi[0, 0] == pytest.approx(values.max(), rel=1e-12)


def test_scaled_total_encloses_the_exact_sum_of_products():
    """``scaled_total`` against exact rational arithmetic (products and sums of the floats, no rounding), and no
    wider than ``total(scale(...))`` by more than its own widening; ``0 * inf`` gives no enclosure."""
    from fractions import Fraction

    from hocbf.interval import scale, scaled_total, total

    rng = np.random.default_rng(5)
    mag = 10.0 ** rng.integers(-300, 300, (400, 7))
    a_lo = rng.normal(0, 1, (400, 7)) * mag
    a_hi = a_lo + np.abs(rng.normal(0, 1, (400, 7))) * mag
    a_hi[::9, 3] = a_lo[::9, 3]                                      # point intervals
    x = rng.normal(0, 1, (400, 7)) * 10.0 ** rng.integers(-20, 20, (400, 7))
    lo, hi = scaled_total((a_lo, a_hi), x)
    ref_lo, ref_hi = total(scale((a_lo, a_hi), x))
    for i in range(400):
        exact_lo = sum(min(Fraction(a_lo[i, j]) * Fraction(x[i, j]), Fraction(a_hi[i, j]) * Fraction(x[i, j]))
                       for j in range(7))
        exact_hi = sum(max(Fraction(a_lo[i, j]) * Fraction(x[i, j]), Fraction(a_hi[i, j]) * Fraction(x[i, j]))
                       for j in range(7))
        if np.isfinite(lo[i]) and np.isfinite(hi[i]):
            assert Fraction(lo[i]) <= exact_lo and exact_hi <= Fraction(hi[i]), i
    finite = np.isfinite(ref_lo) & np.isfinite(ref_hi)
    assert finite.mean() > 0.9
    assert np.all(hi[finite] - lo[finite] <= 1.001 * (ref_hi[finite] - ref_lo[finite]) + 1e-300)
    tiny = 2.0**-1074                  # a subnormal product rounds by up to half of it: the floor must cover it
    lo, hi = scaled_total((np.array([[3 * tiny]]), np.array([[3 * tiny]])), np.array([[0.5]]))
    assert lo[0] <= 1.5 * tiny <= hi[0] and lo[0] < tiny
    big = 2.0**60                      # cancellation: (2^60 + 1) - 2^60 with products that round
    lo, hi = scaled_total((np.array([[big + 256.0, -big]]), np.array([[big + 256.0, -big]])), np.array([[1.1, 1.1]]))
    exact = (Fraction(big + 256.0) - Fraction(big)) * Fraction(1.1)
    assert Fraction(lo[0]) <= exact <= Fraction(hi[0])
    nan_lo, nan_hi = scaled_total((np.array([[0.0, 1.0]]), np.array([[0.0, 2.0]])), np.array([[np.inf, 1.0]]))
    assert np.isnan(nan_lo[0]) and np.isnan(nan_hi[0])


def test_a_zero_times_unbounded_product_does_not_depend_on_the_other_boxes():
    """``[0, 0] * [-inf, inf]`` is 0 (widened by the rounding step) whether or not another box of the batch has an
    undefined operand: each box's enclosure is its own."""
    from hocbf.interval import mul

    alone = mul((np.array([0.0]), np.array([0.0])), (np.array([-np.inf]), np.array([np.inf])))
    lo, hi = mul((np.array([0.0, np.nan]), np.array([0.0, np.nan])),
                 (np.array([-np.inf, 1.0]), np.array([np.inf, 1.0])))
    assert (lo[0], hi[0]) == (alone[0][0], alone[1][0]) and alone[0][0] <= 0.0 <= alone[1][0]
    assert abs(alone[0][0]) < 1e-320 and np.isnan(lo[1]) and np.isnan(hi[1])
