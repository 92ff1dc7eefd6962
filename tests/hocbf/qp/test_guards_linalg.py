"""The QP's small linear algebra, whitening and NumPy front end: Cholesky verdicts per instance and relative to the
instance's own scale (unrolled and LAPACK sizes), triangular solves of single and stacked right-hand sides against
LAPACK, zero rows at ``h = 0``, and float64 results from integer, float32 and torch inputs."""

import numpy as np
import pytest
import scipy.linalg
import torch

from hocbf.qp import solve_qp_numpy
from hocbf.qp._linalg import cholesky, solve_lower, solve_upper_t
from hocbf.qp._relax_choices import check_choices
from hocbf.qp._whiten import whiten

D = torch.float64


def _diag(*values):
    return torch.diag(torch.tensor(values, dtype=D))


@pytest.mark.parametrize("q", [2, 3, 4, 5])
def test_a_matrix_singular_relative_to_its_own_scale_is_refused(q):
    # diag(1, ..., 1, 1e-20): positive, but 1e-20 is below 1e-14 times the largest diagonal entry
    H = _diag(*([1.0] * (q - 1)), 1e-20).unsqueeze(0)
    L, ok = cholesky(H)
    assert ok.shape == (1,) and not bool(ok[0])
    H = _diag(*([1.0] * (q - 1)), 1e-12).unsqueeze(0)           # 1e-12 > 1e-14: accepted, factor exact
    L, ok = cholesky(H)
    assert bool(ok[0]) and torch.allclose(L[0], _diag(*([1.0] * (q - 1)), 1e-6), rtol=1e-15, atol=0)


@pytest.mark.parametrize("q", [2, 3, 4])
def test_each_instance_is_judged_alone_in_a_batch_of_q_instances(q):
    # instance 0: diag(1, ..., 1e-10) is positive definite (ratio 1e-10 > 1e-14); the other instances have large
    # off-diagonal entries and a scale of 1e13, which must not make instance 0 look singular (nor the reverse)
    big = torch.full((q, q), 1e6, dtype=D) + torch.eye(q, dtype=D) * (1e13 - 1e6)
    first = _diag(*([1.0] * (q - 1)), 1e-10)
    singular = _diag(*([1e13] * (q - 1)), 1e-10)                 # 1e-10 / 1e13 < 1e-14: refused
    H = torch.stack([first] + [big] * (q - 2) + [singular])
    L, ok = cholesky(H)
    assert ok.tolist() == [True] * (q - 1) + [False]
    for b in range(q):
        assert bool(cholesky(H[b:b + 1])[1][0]) == bool(ok[b])
    for b in range(q - 1):
        assert np.allclose(L[b].numpy(), np.linalg.cholesky(H[b].numpy()), rtol=1e-14, atol=0)


@pytest.mark.parametrize("q", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("stacked", [False, True])
def test_triangular_solves_match_lapack(q, stacked):
    rng = np.random.default_rng(q)
    B, m = 3, 2
    A = rng.standard_normal((B, q, q))
    H = A @ A.transpose(0, 2, 1) + q * np.eye(q)
    X = rng.standard_normal((B, m, q) if stacked else (B, q))
    L, ok = cholesky(torch.from_numpy(H))
    assert bool(ok.all())
    lower, upper = solve_lower(L, torch.from_numpy(X)).numpy(), solve_upper_t(L, torch.from_numpy(X)).numpy()
    assert lower.shape == X.shape and upper.shape == X.shape
    for b in range(B):
        Lb = np.linalg.cholesky(H[b])
        rhs = X[b].T if stacked else X[b]
        want_lo = scipy.linalg.solve_triangular(Lb, rhs, lower=True)
        want_up = scipy.linalg.solve_triangular(Lb.T, rhs, lower=False)
        assert np.allclose(lower[b], want_lo.T if stacked else want_lo, rtol=1e-12, atol=1e-12)
        assert np.allclose(upper[b], want_up.T if stacked else want_up, rtol=1e-12, atol=1e-12)


def test_a_zero_row_is_violated_only_when_its_right_hand_side_is_negative():
    # rows 0 u <= h: feasible iff h >= 0; h = 0 exactly is feasible
    F = torch.tensor([[-1.0, -2.0]] * 3, dtype=D)
    G = torch.tensor([[[0.0, 0.0], [2.0, 0.0]]], dtype=D)
    h = torch.tensor([[0.0, 4.0], [-1e-300, 4.0], [1.0, 4.0]], dtype=D)
    w = whiten(None, F, G, h)
    assert w.zero_row_violated.tolist() == [False, True, False]
    assert w.usable.tolist() == [[False, True]] * 3
    assert torch.equal(w.hn[:, 1], torch.tensor([2.0, 2.0, 2.0], dtype=D))     # 4 / ||(2, 0)||
    assert torch.equal(w.Wn[0, 1], torch.tensor([1.0, 0.0], dtype=D)) and torch.equal(w.v0, -F)


def test_whitening_scales_each_row_in_the_metric_of_h():
    # H = diag(4, 1): L = diag(2, 1); row g = (2, 0) -> w = L^-1 g = (1, 0), norm 1; row (0, 3) -> (0, 3), norm 3
    L = _diag(2.0, 1.0).unsqueeze(0)
    w = whiten(L, torch.tensor([[-4.0, 1.0]], dtype=D), torch.tensor([[[2.0, 0.0], [0.0, 3.0]]], dtype=D),
               torch.tensor([[1.0, 6.0]], dtype=D))
    assert torch.equal(w.v0, torch.tensor([[2.0, -1.0]], dtype=D))
    assert torch.equal(w.hn, torch.tensor([[1.0, 2.0]], dtype=D)) and torch.equal(w.norms, torch.tensor([[1.0, 3.0]],
                                                                                                        dtype=D))


def test_integer_and_float32_inputs_are_solved_in_float64():
    res = solve_qp_numpy([[1, 0], [0, 1]], [-1, -1], [[1, 1]], [1])
    assert res.u.dtype == np.float64 and np.allclose(res.u, [0.5, 0.5], rtol=1e-15, atol=0) and res.optimal.all()
    res = solve_qp_numpy(np.eye(2, dtype=np.float32), np.array([-1.0, -3.0], dtype=np.float32),
                         np.array([[1.0, 1.0]], dtype=np.float32), np.array([1.0], dtype=np.float32))
    assert res.u.dtype == np.float64 and np.allclose(res.u, [-0.5, 1.5], rtol=1e-15, atol=0)
    assert res.multipliers.dtype == np.float64 and np.allclose(res.multipliers, [1.5], rtol=1e-15, atol=0)


def test_torch_inputs_are_accepted_as_they_are_even_with_gradients():
    H = torch.eye(2, dtype=D, requires_grad=True)
    res = solve_qp_numpy(H, torch.tensor([-1.0, -1.0], dtype=D), None, None)
    assert isinstance(res.u, np.ndarray) and np.allclose(res.u, [1.0, 1.0], rtol=1e-15, atol=0)


def test_relaxation_choices():
    for penalty in ("l2", "l1"):
        for side in ("rows", "bounds"):
            assert check_choices(penalty, side) is None
    with pytest.raises(ValueError) as err:
        check_choices("l3", "rows")
    assert str(err.value) == "relax_penalty must be one of ('l2', 'l1'), got 'l3'"
    with pytest.raises(ValueError) as err:
        check_choices("l1", "both")
    assert str(err.value) == "relax_side must be one of ('rows', 'bounds'), got 'both'"
