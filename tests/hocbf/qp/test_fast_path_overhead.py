"""The fast path of solve_qp for ``H=None`` (CPU float64): the identity is known, never built and compared per call.

Its answer and gradients are those of the same QPs with ``H = I`` passed explicitly (which the cores recognise by
comparing it to an identity), for two controls (the planar kernel) and four (the dual active-set kernel).
"""

import pytest
import torch

from hocbf.qp import solve as solve_module
from hocbf.qp import solve_qp
from hocbf.qp._planar_c import available as planar_available


def problem(B, q, m, seed=0):
    g = torch.Generator().manual_seed(seed)
    F = torch.randn(B, q, dtype=torch.float64, generator=g, requires_grad=True)
    G = torch.randn(B, m, q, dtype=torch.float64, generator=g, requires_grad=True)
    h = torch.rand(B, m, dtype=torch.float64, generator=g).requires_grad_()
    return F, G, h


def solve_and_grad(H, F, G, h):
    res = solve_qp(H, F, G, h)
    grads = torch.autograd.grad((res.u * torch.arange(1.0, 1 + F.shape[1], dtype=torch.float64)).sum(), (F, G, h))
    return res, grads


@pytest.mark.parametrize("q,m", [(2, 3), (4, 6)])
def test_h_none_needs_no_identity_test_and_equals_an_explicit_identity(q, m, monkeypatch):
    if not planar_available(torch.zeros(1, dtype=torch.float64)):
        pytest.skip("no compiled kernel")
    F, G, h = problem(64, q, m)
    explicit, grads_explicit = solve_and_grad(torch.eye(q, dtype=torch.float64), F, G, h)

    def refuse(H):
        raise AssertionError("H=None was compared to an identity")

    monkeypatch.setattr(solve_module, "is_identity", refuse)
    res, grads = solve_and_grad(None, F, G, h)
    assert torch.equal(res.status, explicit.status) and int((res.status == 0).sum()) >= 32
    torch.testing.assert_close(res.u, explicit.u, rtol=0, atol=1e-14)
    for g, ge in zip(grads, grads_explicit):
        torch.testing.assert_close(g, ge, rtol=0, atol=1e-12)
