"""Gradients of solve_qp: gradcheck in float64, central finite differences, broadcast sums, relaxation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hocbf.qp import Status, solve_qp
from tests.hocbf.qp._reference import planted_qp


@pytest.fixture(autouse=True)
def _float64_default():
    """This module's tests run with float64 as torch's default dtype (see tests/conftest.py)."""
    torch.set_default_dtype(torch.float64)
    yield


def _planted_batch(q, m, seed, n_active=None, B=4):
    rng = np.random.default_rng(seed)
    ks = [n_active if n_active is not None else i % (q + 1) for i in range(B)]
    problems = [planted_qp(rng, q, m, k) for k in ks]
    return [torch.tensor(np.stack([p[i] for p in problems])) for i in range(4)]


def _leaves(*tensors):
    return [t.detach().clone().requires_grad_(True) for t in tensors]


@pytest.mark.parametrize("q,method", [(1, "exact"), (2, "exact"), (3, "exact"), (2, "general"), (4, "general")])
def test_gradcheck_all_inputs(q, method):
    H, F, G, h = _leaves(*_planted_batch(q, q + 3, seed=q))
    assert torch.autograd.gradcheck(lambda *a: solve_qp(*a, method=method).u, (H, F, G, h), atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("method", ["exact", "general"])
def test_gradcheck_with_bounds(method):
    gen = torch.Generator().manual_seed(3)
    H = torch.eye(2) + 0.3 * torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    F = 2 * torch.randn(4, 2, generator=gen)
    G = torch.randn(4, 3, 2, generator=gen)
    h = 0.2 + torch.rand(4, 3, generator=gen)  # u = 0 is strictly feasible
    lo = torch.full((4, 2), -0.4, requires_grad=True)
    hi = torch.full((2,), 0.3, requires_grad=True)
    F = F.requires_grad_()

    def fn(F, lo, hi):
        return solve_qp(H, F, G, h, lo=lo, hi=hi, method=method).u

    res = solve_qp(H, F, G, h, lo=lo, hi=hi, method=method)
    assert (res.bound_multipliers != 0).any(), "the test needs active bounds"
    assert torch.autograd.gradcheck(fn, (F, lo, hi), atol=1e-6, rtol=1e-5)


def test_matches_central_finite_differences():
    """An explicit central difference of a scalar loss, independent of torch.autograd.gradcheck."""
    H, F, G, h = _planted_batch(2, 5, seed=9, B=6)
    w = torch.randn(6, 2)

    def loss(H, F, G, h):
        return (solve_qp(H, F, G, h).u * w).sum()

    leaves = _leaves(H, F, G, h)
    grads = torch.autograd.grad(loss(*leaves), leaves)
    eps = 1e-6
    for which, (x, g) in enumerate(zip((H, F, G, h), grads)):
        flat = x.reshape(-1)
        for i in range(0, flat.numel(), max(1, flat.numel() // 12)):
            plus, minus = [t.clone() for t in (H, F, G, h)], [t.clone() for t in (H, F, G, h)]
            plus[which].view(-1)[i] += eps
            minus[which].view(-1)[i] -= eps
            fd = (loss(*plus) - loss(*minus)) / (2 * eps)
            assert abs(float(fd) - float(g.reshape(-1)[i])) < 1e-6 * (1 + abs(float(fd)))


@pytest.mark.parametrize("method", ["exact", "general"])
def test_broadcast_gradients_are_summed(method):
    H, F, G, h = _planted_batch(2, 4, seed=21, n_active=1, B=5)
    G1 = G[:1].expand(5, -1, -1).clone()  # the same rows for every instance ...
    h1 = h[:1].expand(5, -1).clone()
    Hs, Gs, hs = _leaves(H[0], G[0], h[0])  # ... once passed unbatched (broadcast), once per instance
    Hb, Gb, hb = _leaves(H[0].expand(5, 2, 2), G1, h1)
    F = F.detach()
    F = torch.where(torch.arange(5).unsqueeze(-1) % 2 == 0, F, F[:1])
    (solve_qp(Hs, F, Gs, hs, method=method).u ** 2).sum().backward()
    (solve_qp(Hb, F, Gb, hb, method=method).u ** 2).sum().backward()
    for s, b in ((Hs, Hb), (Gs, Gb), (hs, hb)):
        assert torch.allclose(s.grad, b.grad.sum(0), atol=1e-12), "broadcast gradient must be the sum, not the mean"
        assert s.grad.shape == s.shape


def test_gradient_of_unconstrained_and_vertex_cases_is_closed_form():
    """No active row: du/dF = -H^{-1}; two active rows in 2-D (vertex): du/dF = 0, du/dh = G^{-1}."""
    H = torch.tensor([[2.0, 0.5], [0.5, 1.0]])
    G = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    F = torch.tensor([-1.0, -1.0], requires_grad=True)
    h = torch.tensor([10.0, 10.0], requires_grad=True)
    jac_F = torch.autograd.functional.jacobian(lambda F: solve_qp(H, F, G, h).u, F)
    assert torch.allclose(jac_F, -torch.linalg.inv(H), atol=1e-12)
    h2 = torch.tensor([-1.0, -1.0], requires_grad=True)
    jac_h = torch.autograd.functional.jacobian(lambda h: solve_qp(H, F, G, h).u, h2)
    assert torch.allclose(jac_h, torch.linalg.inv(G), atol=1e-12)
    jac_F2 = torch.autograd.functional.jacobian(lambda F: solve_qp(H, F, G, h2).u, F)
    assert torch.allclose(jac_F2, torch.zeros(2, 2), atol=1e-12)


@pytest.mark.parametrize("method", ["exact", "general"])
def test_relaxed_solution_and_its_gradient(method):
    """Infeasible rows inside a hard box: the relaxation is smooth and matches finite differences."""
    H = torch.tensor([[1.5, 0.2], [0.2, 1.0]])
    F = torch.tensor([[0.3, -0.2], [-0.1, 0.4]], requires_grad=True)
    G = torch.tensor([[[1.0, 0.3], [-0.2, 1.0]], [[1.0, 0.0], [0.0, 1.0]]], requires_grad=True)
    h = torch.tensor([[-3.0, 0.1], [-5.0, -5.0]], requires_grad=True)  # needs g u <= -3 with |u| <= 1
    lo, hi = -torch.ones(2), torch.ones(2)

    def fn(F, G, h):
        return solve_qp(H, F, G, h, lo=lo, hi=hi, method=method, infeasible="relax", relax_weight=50.0).u

    res = solve_qp(H, F, G, h, lo=lo, hi=hi, method=method, infeasible="relax", relax_weight=50.0)
    assert (res.status == Status.RELAXED).all()
    assert (res.u.abs() <= 1 + 1e-12).all(), "the box stays hard"
    assert (res.slack > 0).any()
    assert torch.autograd.gradcheck(fn, (F, G, h), atol=1e-6, rtol=1e-5)


def test_float32_inputs_with_float64_solve_keep_dtype_and_gradient():
    H, F, G, h = (t.float() for t in _planted_batch(2, 4, seed=5))
    F = F.requires_grad_()
    res = solve_qp(H, F, G, h, solve_dtype=torch.float64)
    assert res.u.dtype == torch.float32
    res.u.sum().backward()
    assert F.grad.dtype == torch.float32 and torch.isfinite(F.grad).all()
    ref = solve_qp(*(t.double() for t in (H, F.detach(), G, h))).u
    assert (res.u.double() - ref).abs().max() < 1e-6


def test_float32_solve_is_accurate_to_float32():
    H, F, G, h = _planted_batch(2, 4, seed=6, B=16)
    u64 = solve_qp(H, F, G, h).u
    u32 = solve_qp(H.float(), F.float(), G.float(), h.float()).u
    assert u32.dtype == torch.float32
    assert (u32.double() - u64).abs().max() < 1e-4


def test_gradients_of_infeasible_instances_in_flag_mode_are_finite():
    H = torch.eye(2)
    F = torch.zeros(3, 2, requires_grad=True)
    G = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
    h = torch.tensor([[-1.0, -1.0], [1.0, 1.0], [-1.0, -1.0]], requires_grad=True)
    res = solve_qp(H, F, G, h, infeasible="flag")
    assert res.status.tolist() == [Status.INFEASIBLE, Status.OPTIMAL, Status.INFEASIBLE]
    res.u.sum().backward()
    assert torch.isfinite(F.grad).all() and torch.isfinite(h.grad).all()
