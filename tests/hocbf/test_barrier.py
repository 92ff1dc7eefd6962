"""HOCBF rows against hand derivations; penalties, class-K functions, safe sets, ConstraintSet."""

import casadi as ca
import numpy as np
import pytest

from hocbf import (
    HOCBF,
    ConstraintSet,
    ControlAffineSystem,
    NameMismatchError,
    PenaltyError,
    RelativeDegreeError,
    ShapeError,
    custom,
    linear,
    power,
)

M, F0, F1, F2, V0 = 1650.0, 0.1, 5.0, 0.25, 13.89


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(0)


def acc_system():
    p, v, z, u = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("z"), ca.SX.sym("u")
    fr = F0 + F1 * v + F2 * v**2
    return ControlAffineSystem.from_dynamics([p, v, z], [u], [v, (u - fr) / M, V0 - v], name="acc")


def drag(v):
    return F0 + F1 * v + F2 * v**2


def test_ames_acc_relative_degree_one_row(rng):
    sys = acc_system()
    v, z = sys.state("v"), sys.state("z")
    cbf = HOCBF(sys, z - 1.8 * v, penalties=0.7, name="h")
    assert cbf.degree == 1
    for _ in range(20):
        x = rng.uniform([0, 5, 10], [100, 30, 120])
        A, c, psi = cbf.evaluate(x)
        h = x[2] - 1.8 * x[1]
        np.testing.assert_allclose(A, [-1.8 / M], rtol=1e-14)
        np.testing.assert_allclose(c, (V0 - x[1]) + 1.8 * drag(x[1]) / M + 0.7 * h, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(psi, [h], rtol=1e-14)


def test_hocbf_acc_relative_degree_two_row_with_symbolic_penalties(rng):
    sys = acc_system()
    cbf = HOCBF(sys, sys.state("z") - 10, penalties=None, name="gap")
    assert cbf.degree == 2 and cbf.param_names == ("gap_p1", "gap_p2")
    for _ in range(20):
        x = rng.uniform([0, 5, 10], [100, 30, 120])
        p1, p2 = rng.uniform(0.1, 3, 2)
        A, c, psi = cbf.evaluate(x, {"gap_p1": p1, "gap_p2": p2})
        v, z = x[1], x[2]
        np.testing.assert_allclose(A, [-1 / M], rtol=1e-14)
        expected = drag(v) / M + (p1 + p2) * (V0 - v) + p1 * p2 * (z - 10)
        np.testing.assert_allclose(c, expected, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(psi, [z - 10, (V0 - v) + p1 * (z - 10)], rtol=1e-13)


def test_terms_add_up_to_the_row(rng):
    sys = acc_system()
    cbf = HOCBF(sys, sys.state("z") - 10, penalties=[0.5, 2.0])
    t = cbf.terms
    check = ca.Function("t", [sys.x], [t.lf_m_b + t.lower_order + t.class_k - cbf.c, t.lg_lf_b - cbf.A])
    for _ in range(5):
        res = check(rng.uniform(0, 30, 3))
        assert abs(float(res[0])) < 1e-10 and abs(float(res[1])) < 1e-15
    v = 20.0
    lf2 = ca.Function("lf2", [sys.x], [t.lf_m_b])([0, v, 50])
    assert float(lf2) == pytest.approx(drag(v) / M, rel=1e-13)  # L_f^2 (z - 10) = -v' = F_r / M


def test_power_class_k_on_double_integrator(rng):
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    sys = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    cbf = HOCBF(sys, 1 - p, class_k=[power(3), linear()], penalties=[2.0, 3.0])
    for _ in range(10):
        x = rng.uniform(-2, 2, 2)
        A, c, _ = cbf.evaluate(x)
        b, v_ = 1 - x[0], x[1]
        np.testing.assert_allclose(A, [-1.0])
        np.testing.assert_allclose(c, -3 * 2.0 * b**2 * v_ + 3.0 * (-v_ + 2.0 * b**3), rtol=1e-12, atol=1e-12)


def test_fractional_power_is_sign_preserving():
    s = ca.SX.sym("s")
    f = ca.Function("a", [s], [power(0.5)(s)])
    assert float(f(-4.0)) == pytest.approx(-2.0) and float(f(9.0)) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="positive exponent"):
        power(0)


@pytest.mark.parametrize("fn", [lambda s: ca.atan(s), lambda s: s**3, lambda s: s / (1 + ca.fabs(s)),
                                lambda s: ca.sign(s) * ca.fabs(s) ** 0.5, lambda s: 2 * s])
def test_custom_class_k_accepts_extended_class_k(fn):
    assert custom(fn, "alpha").name == "alpha"


CUSTOM_ERRORS = [
    (lambda s: s + 1, r"must satisfy alpha\(0\) = 0, got 1\.0"),                               # offset
    (lambda s: s**2, r"must have the sign of its argument .* got alpha\(-1e\+06\) = 1e\+12"),   # even power
    (lambda s: s**4 + s, r"must have the sign of its argument"),        # increasing on [0, 2], wrong for s < -1
    (lambda s: -s, r"must have the sign of its argument"),                                     # decreasing
    (lambda s: 0 * s, r"strictly increasing through 0 .* alpha\(-1e\+06\) = 0 >= alpha"),      # flat
    (lambda s: ca.fmax(s, 0), r"strictly increasing through 0"),                                # flat for s < 0
    (lambda s: ca.tanh(s), r"strictly increasing through 0 .* = -1 >= .* = -1 \(flat or saturating"),
    (lambda s: ca.sinh(s), r"must be finite on \+-1e6, got alpha\(-1e\+06\) = -inf"),          # overflows
]


@pytest.mark.parametrize("fn, match", CUSTOM_ERRORS)
def test_custom_class_k_rejects(fn, match):
    with pytest.raises(ValueError, match=match):
        custom(fn)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_non_positive_penalties_rejected(bad):
    sys = acc_system()
    with pytest.raises(PenaltyError, match="must be a finite number > 0"):
        HOCBF(sys, sys.state("z") - 10, penalties=[1.0, bad])


def test_wrong_number_of_penalties_and_class_k():
    sys = acc_system()
    with pytest.raises(ShapeError, match="penalties needs 2 entries"):
        HOCBF(sys, sys.state("z") - 10, penalties=[1.0, 1.0, 1.0])
    with pytest.raises(TypeError, match="class_k entries must be ClassK"):
        HOCBF(sys, sys.state("z") - 10, class_k=[lambda s: s, linear()])


def test_barrier_errors():
    sys = acc_system()
    with pytest.raises(RelativeDegreeError, match="barrier 'b'.*undefined"):
        HOCBF(sys, sys.state("p") * 0 + 3.0)
    with pytest.raises(NameMismatchError, match=r"unknown symbol\(s\) \['q'\]"):
        HOCBF(sys, sys.state("z") - ca.SX.sym("q"))
    with pytest.raises(ShapeError, match="scalar expression"):
        HOCBF(sys, sys.x)


def test_safe_sets_theorem_1_condition():
    sys = acc_system()
    cbf = HOCBF(sys, sys.state("z") - 10, penalties=[1.0, 1.0])
    assert cbf.in_safe_sets([0, 13.0, 50]).tolist() == [True, True]
    # gap fine, closing too fast: psi_1 = (v0 - v) + (z - 10) < 0
    assert cbf.in_safe_sets([0, 40.0, 12]).tolist() == [True, False]


def test_constraint_set_stacks_and_shares_parameters():
    sys = acc_system()
    p1 = ca.SX.sym("p1")
    rows = [HOCBF(sys, sys.state("z") - 10, penalties=[p1, 1.0], name="gap"),
            HOCBF(sys, sys.state("z") - 1.8 * sys.state("v"), penalties=p1, name="h")]
    cs = ConstraintSet(rows)
    assert cs.param_names == ("p1",) and cs.n_rows == 2
    out = cs.evaluate([0, 20, 80], {"p1": 0.5})
    assert out["A"].shape == (2, 1)
    np.testing.assert_allclose(out["b"], [70, 80 - 36])
    with pytest.raises(NameMismatchError, match="two different symbols are named .p1."):
        ConstraintSet([rows[0], HOCBF(sys, sys.state("z") - 5, penalties=ca.SX.sym("p1"), name="other")])
    with pytest.raises(NameMismatchError, match="used twice"):
        ConstraintSet([rows[0], rows[0]])
    other = acc_system()
    with pytest.raises(ValueError, match="same ControlAffineSystem"):
        ConstraintSet([rows[0], HOCBF(other, other.state("z") - 1, name="x")])
