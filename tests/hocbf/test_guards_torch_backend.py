"""The torch (and NumPy) translation of comparisons and logic at equality, against CasADi's own evaluation."""

import itertools

import casadi as ca
import numpy as np
import pytest

from hocbf.backends import evaluator

torch = pytest.importorskip("torch")

A, B = ca.SX.sym("a"), ca.SX.sym("b")
EXPRS = {
    "a < b": A < B, "a <= b": A <= B, "a > b": A > B, "a >= b": A >= B, "a == b": A == B, "a != b": A != B,
    "a and b": ca.logic_and(A, B), "a or b": ca.logic_or(A, B), "not a": ca.logic_not(A),
    "if a <= b: a else b": ca.if_else(A <= B, A, B), "if a == b: 1 else a - b": ca.if_else(A == B, 1, A - B),
    "fmin(2, a)": ca.fmin(2, A), "fmax(a, -1)": ca.fmax(A, -1), "fmin(a, b)": ca.fmin(A, B),
    "copysign(1.5, b)": ca.copysign(1.5, B), "atan2(0.5, a)": ca.atan2(0.5, A), "fmod(a, 1.5)": ca.fmod(A, 1.5),
}
FN = ca.Function("logic", [ca.vertcat(A, B)], [ca.vertcat(*EXPRS.values())])
# every pair of -2 .. 2 (a == b five times, a = 0 and b = 0 for the logic operators)
POINTS = np.array(list(itertools.product(np.arange(-2.0, 3.0), repeat=2)))
REFERENCE = np.stack([np.asarray(FN(p)).ravel() for p in POINTS])


def test_the_reference_is_what_the_operators_mean():
    a, b = POINTS.T
    expected = np.column_stack([a < b, a <= b, a > b, a >= b, a == b, a != b, (a != 0) & (b != 0),
                                (a != 0) | (b != 0), a == 0, np.where(a <= b, a, b), np.where(a == b, 1, a - b),
                                np.minimum(2, a), np.maximum(a, -1), np.minimum(a, b), np.copysign(1.5, b),
                                np.arctan2(0.5, a), np.fmod(a, 1.5)]).astype(float)
    np.testing.assert_array_equal(REFERENCE, expected)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_torch_matches_casadi_at_equality(dtype):
    out = evaluator(FN, "torch")(torch.tensor(POINTS, dtype=dtype))["o0"]
    assert out.dtype == dtype and out.shape == (len(POINTS), len(EXPRS))
    got = out.double().numpy()
    for k, name in enumerate(EXPRS):
        np.testing.assert_allclose(got[:, k], REFERENCE[:, k], rtol=1e-6, atol=0, err_msg=name)


def test_numpy_matches_casadi_at_equality():
    got = evaluator(FN, "numpy")(POINTS)["o0"].reshape(len(POINTS), -1)
    for k, name in enumerate(EXPRS):
        np.testing.assert_array_equal(got[:, k], REFERENCE[:, k], err_msg=name)


def test_a_comparison_is_differentiable_through_if_else():
    x = torch.tensor([[1.0, 1.0], [0.5, 2.0], [3.0, -1.0]], dtype=torch.float64, requires_grad=True)
    out = evaluator(FN, "torch")(x)["o0"][:, list(EXPRS).index("if a <= b: a else b")]
    out.sum().backward()
    # min(a, b) with ties to a: the gradient goes to a where a <= b, to b elsewhere
    np.testing.assert_array_equal(x.grad.numpy(), [[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def test_constant_and_zero_outputs_fill_the_batch():
    fn = ca.Function("c", [ca.vertcat(A, B)], [ca.SX(2.5), ca.vertcat(A, ca.SX(-1.0)), ca.SX(1, 1)])
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], dtype=torch.float32)
    out = evaluator(fn, "torch")(x)
    assert out["o0"].dtype == torch.float32
    np.testing.assert_array_equal(out["o0"].numpy().reshape(3), [2.5, 2.5, 2.5])
    np.testing.assert_array_equal(out["o1"].numpy().reshape(3, 2), [[1.0, -1.0], [3.0, -1.0], [5.0, -1.0]])
    np.testing.assert_array_equal(out["o2"].numpy().reshape(3), [0.0, 0.0, 0.0])
