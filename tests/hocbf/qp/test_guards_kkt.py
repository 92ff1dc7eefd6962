"""The KKT backward of inputs shared by the batch (leading size 1): the gradient is the sum over the instances."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hocbf.qp import solve_qp  # noqa: E402

D = torch.float64


def _instances():
    rng = np.random.default_rng(5)
    F = torch.tensor(rng.standard_normal((3, 2)) * 2.0)
    G = torch.tensor([[[1.0, 0.5], [-0.3, 1.0], [0.2, -1.0]]], dtype=D)     # (1, m, q): shared
    h = torch.tensor([[0.3, 0.4, 0.5]], dtype=D)
    return F, G, h


@pytest.mark.parametrize("method", ["exact", "general"])
def test_a_shared_input_gets_the_sum_of_the_per_instance_gradients(method):
    F, G, h = _instances()
    Gs, hs = G.clone().requires_grad_(True), h.clone().requires_grad_(True)
    weights = torch.tensor([[1.0, -2.0], [0.5, 1.0], [-1.0, 0.25]], dtype=D)
    res = solve_qp(torch.eye(2, dtype=D), F, Gs, hs, method=method)
    assert res.u.shape == (3, 2) and bool(res.active.any(-1).all())   # rows active in every instance
    (res.u * weights).sum().backward()
    assert Gs.grad.shape == (1, 3, 2) and hs.grad.shape == (1, 3)
    g_sum, h_sum = torch.zeros(1, 3, 2, dtype=D), torch.zeros(1, 3, dtype=D)
    for b in range(3):
        Gb, hb = G.clone().requires_grad_(True), h.clone().requires_grad_(True)
        ub = solve_qp(torch.eye(2, dtype=D), F[b:b + 1], Gb, hb, method=method).u
        (ub * weights[b]).sum().backward()
        g_sum, h_sum = g_sum + Gb.grad, h_sum + hb.grad
    torch.testing.assert_close(Gs.grad, g_sum, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(hs.grad, h_sum, rtol=1e-10, atol=1e-12)
