"""The compiled two-control kernel (hocbf/qp/planar_kernel.c) against the torch implementation of the same method."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import hocbf.qp._planar_c as planar_c
from hocbf.errors import NotPositiveDefiniteError
from hocbf.qp import Status, solve_qp
from tests.hocbf.qp._reference import clarabel_qp, planted_qp, random_spd

pytestmark = pytest.mark.skipif(planar_c._library() is None, reason="no C compiler: the kernel is not built")


def _solve(kernel, monkeypatch, *args, **kw):
    """solve_qp forward + backward with the C kernel or the torch path; returns the result and the gradients."""
    with monkeypatch.context() as mp:
        if kernel == "torch":
            mp.setattr(planar_c, "available", lambda *t: False)
        leaves = [None if a is None else a.detach().clone().requires_grad_(True) for a in args]
        res = solve_qp(*leaves, infeasible="flag", **kw)
        w = torch.linspace(-1.0, 2.0, res.u.numel(), dtype=res.u.dtype).reshape(res.u.shape)
        ok = (res.status == Status.OPTIMAL).unsqueeze(-1)
        (res.u * w * ok).sum().backward()
    return res, [None if a is None else a.grad for a in leaves]


def _hard_batch(rng, m, B=240, identity=False):
    """Random QPs plus planted degenerate vertices, parallel rows, infeasible pairs, zero and absent rows."""
    H = None if identity else torch.tensor(np.stack([random_spd(rng, 2, 1e3) for _ in range(B)]))
    F = torch.tensor(3 * rng.standard_normal((B, 2)))
    G = torch.tensor(rng.standard_normal((B, m, 2)))
    h = torch.tensor(rng.standard_normal((B, m)) + 0.8)
    if m >= 2:
        G[::7, 1], h[::7, :2] = -G[::7, 0], -1.0                  # infeasible: g u <= -1 and -g u <= -1
        G[3::11, 1], h[3::11, 1] = G[3::11, 0], h[3::11, 0]       # duplicated row
        G[5::13, 1] = G[5::13, 0] * (1 + 1e-13)                   # nearly parallel rows
    if m >= 3:
        G[2::9, 2], h[2::9, 2] = 0.0, 0.5                         # a zero row that holds ...
        G[4::17, 2], h[4::17, 2] = 0.0, -0.5                      # ... and one that cannot
        h[6::19, 2] = float("inf")                                # an absent row
        for b in range(1, B, 23):                                 # a vertex with a weakly active third row
            H_b = np.eye(2) if identity else H[b].numpy()
            p = planted_qp(rng, 2, m, 2, weak=1)
            G[b], h[b] = torch.tensor(p[2]), torch.tensor(p[3])
            F[b] = torch.tensor(-H_b @ p[4] - p[2].T @ p[5])
    return H, F, G, h


@pytest.mark.parametrize("identity", [False, True])
@pytest.mark.parametrize("m", [0, 1, 2, 3, 8])
def test_kernel_matches_torch_path(monkeypatch, m, identity):
    rng = np.random.default_rng(100 + m + 7 * identity)
    H, F, G, h = _hard_batch(rng, m, identity=identity)
    c, grads_c = _solve("c", monkeypatch, H, F, G, h)
    t, grads_t = _solve("torch", monkeypatch, H, F, G, h)
    assert torch.equal(c.status, t.status)
    assert (c.u - t.u).abs().max() < 1e-12
    # at a degenerate vertex (three rows through the optimum) rounding may pick another, equally valid active
    # set; everywhere else the choice, multipliers and gradients must agree
    same = (c.active == t.active).all(1)
    assert same.float().mean() > 0.98
    assert torch.allclose(c.multipliers[same], t.multipliers[same], rtol=0, atol=1e-9)
    for gc, gt in zip(grads_c, grads_t):
        if gc is not None:
            assert torch.allclose(gc[same], gt[same], rtol=1e-9, atol=1e-9)
    if m >= 2:
        assert (c.status == Status.INFEASIBLE).sum() >= 20
    for b in range(0, 240, 29):  # and both against an independent solver
        Hb = np.eye(2) if identity else H[b].numpy()
        ref, status = clarabel_qp(Hb, F[b].numpy(), G[b].numpy().reshape(m, 2), h[b].numpy())
        if ref is None and "Infeasible" not in status:
            continue  # Clarabel did not converge (e.g. InsufficientProgress): no evidence either way
        assert (ref is None) == (int(c.status[b]) == Status.INFEASIBLE)
        if ref is not None:
            assert np.abs(c.u[b].detach().numpy() - ref).max() < 1e-6


def test_kernel_handles_broadcast_inputs_and_sums_their_gradients(monkeypatch):
    rng = np.random.default_rng(5)
    H = torch.tensor(random_spd(rng, 2, 10.0))
    F = torch.tensor(rng.standard_normal((64, 2)))
    G = torch.tensor(rng.standard_normal((3, 2)))
    h = torch.tensor(rng.random(3))
    c, grads_c = _solve("c", monkeypatch, H, F, G, h)
    t, grads_t = _solve("torch", monkeypatch, H, F, G, h)
    assert (c.u - t.u).abs().max() < 1e-12
    for gc, gt in zip(grads_c, grads_t):
        assert gc.shape == gt.shape and (gc - gt).abs().max() < 1e-10


def test_kernel_names_the_instances_whose_hessian_is_not_positive_definite():
    H = torch.eye(2, dtype=torch.float64).repeat(4, 1, 1)
    H[2] = torch.tensor([[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(NotPositiveDefiniteError, match=r"\[2\]"):
        solve_qp(H, torch.zeros(4, 2, dtype=torch.float64))


def test_environment_switches_the_kernel_off(monkeypatch):
    planar_c._library.cache_clear()
    monkeypatch.setenv("HOCBF_QP_KERNEL", "torch")
    try:
        assert not planar_c.available(torch.zeros(1, dtype=torch.float64))
    finally:
        monkeypatch.delenv("HOCBF_QP_KERNEL")
        planar_c._library.cache_clear()
    x = torch.zeros(1, dtype=torch.float64)
    assert planar_c.available(x) and not planar_c.available(x.float())
