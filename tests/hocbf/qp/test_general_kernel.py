"""The compiled dual active-set kernel (hocbf/qp/general_kernel.c) against the torch general method and Clarabel."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

import hocbf._compiled as compiled
import hocbf.qp._general_c as general_c
from hocbf.errors import CompileWarning, NotPositiveDefiniteError
from hocbf.qp import Status, solve_qp
from tests.hocbf.qp._reference import clarabel_qp, planted_qp, random_spd

pytestmark = pytest.mark.skipif(general_c._library() is None, reason="no C compiler: the kernel is not built")
D = torch.float64
TOL = 1e3 * torch.finfo(D).eps


def _solve(kernel, monkeypatch, *args, **kw):
    """solve_qp forward + backward with the kernel or the torch general method; the result and the gradients."""
    with monkeypatch.context() as mp:
        if kernel == "torch":
            mp.setattr(general_c, "available", lambda *t: False)
        leaves = [None if a is None else a.detach().clone().requires_grad_(True) for a in args]
        res = solve_qp(*leaves, infeasible="flag", method="general", **kw)
        w = torch.linspace(-1.0, 2.0, res.u.numel(), dtype=D).reshape(res.u.shape)
        ok = (res.status == Status.OPTIMAL).unsqueeze(-1)
        (res.u * w * ok).sum().backward()
    return res, [None if a is None else a.grad for a in leaves]


def _hard_batch(rng, q, m, B=120):
    """Random QPs plus planted vertices with weakly active rows, duplicated, nearly parallel, zero and absent rows,
    and contradictory pairs (infeasible)."""
    H = torch.tensor(np.stack([random_spd(rng, q, 1e3) for _ in range(B)]))
    F = torch.tensor(3 * rng.standard_normal((B, q)))
    G = torch.tensor(rng.standard_normal((B, m, q)))
    h = torch.tensor(rng.standard_normal((B, m)) + 0.8)
    G[::7, 1], h[::7, :2] = -G[::7, 0], -1.0                  # infeasible: g u <= -1 and -g u <= -1
    G[3::11, 1], h[3::11, 1] = G[3::11, 0], h[3::11, 0]       # duplicated row
    G[5::13, 1] = G[5::13, 0] * (1 + 1e-13)                   # nearly parallel rows
    G[2::9, 2], h[2::9, 2] = 0.0, 0.5                         # a zero row that holds ...
    G[4::17, 2], h[4::17, 2] = 0.0, -0.5                      # ... and one that cannot
    h[6::19, 3] = float("inf")                                # an absent row
    for b in range(1, B, 10):                                 # vertices and edges with a weakly active row
        p = planted_qp(rng, q, m, (q, q - 1, 2)[b % 3], weak=1)
        H[b], F[b], G[b], h[b] = (torch.tensor(x) for x in p[:4])
    return H, F, G, h


@pytest.mark.parametrize("q, m", [(4, 8), (6, 12), (10, 20)])
def test_kernel_matches_the_torch_method_and_clarabel(monkeypatch, q, m):
    rng = np.random.default_rng(10 * q + m)
    H, F, G, h = _hard_batch(rng, q, m)
    c, grads_c = _solve("c", monkeypatch, H, F, G, h)
    t, grads_t = _solve("torch", monkeypatch, H, F, G, h)
    assert torch.equal(c.status, t.status)
    assert (c.status == Status.INFEASIBLE).sum() >= 17 and (c.status == Status.OPTIMAL).sum() >= 90
    assert (c.u - t.u).abs().max() < 1e-9
    # the interior point keeps weakly active rows (zero multiplier) and both copies of a duplicated row, the dual
    # active set keeps neither a row it never had to raise nor a dependent one: its active set is a subset; where
    # they are equal, the multipliers and gradients agree
    assert not (c.active & ~t.active).any()
    same = (c.active == t.active).all(1)
    assert same.float().mean() > 0.75  # planted weak rows: 1 in 10 instances, duplicated rows: 1 in 11
    assert torch.allclose(c.multipliers[same], t.multipliers[same], rtol=0, atol=1e-8)
    for gc, gt in zip(grads_c, grads_t):
        assert torch.allclose(gc[same], gt[same], rtol=1e-7, atol=1e-7)
    checked = 0
    for b in range(0, 120, 5):
        ref, status = clarabel_qp(H[b].numpy(), F[b].numpy(), G[b].numpy(), h[b].numpy())
        if ref is None and "Infeasible" not in status:
            continue  # Clarabel did not converge: no evidence either way
        assert (ref is None) == (int(c.status[b]) == Status.INFEASIBLE), b
        if ref is not None:
            assert np.abs(c.u[b].detach().numpy() - ref).max() < 1e-8, b
            checked += 1
    assert checked >= 15


def test_kernel_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    p = planted_qp(rng, 4, 7, 2)  # two rows active with positive multipliers: the solution is smooth there
    args = tuple(torch.tensor(x, dtype=D, requires_grad=True) for x in p[:4])

    def u_of(H, F, G, h):
        return solve_qp(0.5 * (H + H.mT), F, G, h).u

    assert general_c.available(*args)
    assert torch.autograd.gradcheck(u_of, args, eps=1e-6, atol=1e-6, rtol=1e-5)


def test_kernel_handles_broadcast_inputs_and_sums_their_gradients(monkeypatch):
    rng = np.random.default_rng(5)
    H = torch.tensor(random_spd(rng, 5, 10.0))
    F = torch.tensor(rng.standard_normal((64, 5)))
    G = torch.tensor(rng.standard_normal((9, 5)))
    h = torch.tensor(rng.random(9))
    c, grads_c = _solve("c", monkeypatch, H, F, G, h)
    t, grads_t = _solve("torch", monkeypatch, H, F, G, h)
    assert torch.equal(c.status, t.status) and (c.u - t.u).abs().max() < 1e-10
    for gc, gt in zip(grads_c, grads_t):
        assert gc.shape == gt.shape and (gc - gt).abs().max() < 1e-8


def test_bounds_and_the_identity_hessian_go_through_the_kernel(monkeypatch):
    rng = np.random.default_rng(8)
    F = torch.tensor(5 * rng.standard_normal((40, 4)))
    G = torch.tensor(rng.standard_normal((40, 3, 4)))
    h = torch.tensor(rng.random((40, 3)))
    kw = {"lo": torch.full((4,), -1.0, dtype=D), "hi": torch.full((4,), 0.7, dtype=D)}
    c, _ = _solve("c", monkeypatch, None, F, G, h, **kw)
    t, _ = _solve("torch", monkeypatch, None, F, G, h, **kw)
    assert torch.equal(c.status, t.status) and (c.status == Status.OPTIMAL).all()
    assert (c.u - t.u).abs().max() < 1e-12
    assert (c.bound_multipliers - t.bound_multipliers).abs().max() < 1e-10
    for b in range(0, 40, 8):
        ref, _ = clarabel_qp(np.eye(4), F[b].numpy(), G[b].numpy(), h[b].numpy(), lo=-1.0, hi=0.7)
        assert np.abs(c.u[b].detach().numpy() - ref).max() < 1e-8


def test_an_unverified_instance_is_solved_by_the_torch_method(monkeypatch):
    # one active-set change is not enough for a vertex of four rows: the kernel hands those instances to the
    # interior point, whose result (verified there) is returned; nothing is reported optimal without a check
    rng = np.random.default_rng(2)
    p = planted_qp(rng, 4, 8, 4)
    H, F, G, h = (torch.tensor(x) for x in p[:4])
    sol = general_c.solve_general_c(H.unsqueeze(0), F.unsqueeze(0), G.unsqueeze(0), h.unsqueeze(0), TOL, 1)
    assert int(sol.code[0]) == 2
    res = solve_qp(H, F, G, h, method="general", max_iter=1, infeasible="flag")
    assert int(res.status) == Status.INACCURATE  # the interior point needs more than one iteration too
    res = solve_qp(H, F, G, h, method="general", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL and (res.u - torch.tensor(p[4])).abs().max() < 1e-12


def test_kernel_names_the_instances_whose_hessian_is_not_positive_definite():
    H = torch.eye(4, dtype=D).repeat(3, 1, 1)
    H[1, 0, 1] = H[1, 1, 0] = 2.0
    with pytest.raises(NotPositiveDefiniteError, match=r"\[1\]"):
        solve_qp(H, torch.zeros(3, 4, dtype=D), torch.ones(3, 1, 4, dtype=D), torch.ones(3, 1, dtype=D))


def test_kernel_wrappers_reject_tensors_they_cannot_read():
    F, G, h = torch.zeros(2, 4, dtype=D), torch.zeros(1, 3, 4, dtype=D), torch.zeros(1, 3, dtype=D)
    with pytest.raises(TypeError) as info:
        general_c.solve_general_c(None, F.float(), G, h, TOL, 10)
    assert str(info.value) == ("F must be a torch.Tensor of dtype torch.float64 for the compiled kernel, got "
                               "torch.float32; the torch implementation (hocbf.qp.general) handles other dtypes")
    with pytest.raises(ValueError, match=r"^h must have shape \(1, 3\) or \(2, 3\) for the compiled kernel"):
        general_c.solve_general_c(None, F, G, torch.zeros(3, 3, dtype=D), TOL, 10)


def test_a_failing_compiler_falls_back_to_torch_with_one_warning(tmp_path, monkeypatch):
    rng = np.random.default_rng(4)
    H, F, G, h = _hard_batch(rng, 4, 8, B=30)
    reference = solve_qp(H, F, G, h, infeasible="flag")
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv(compiled.COMPILER_ENV, str(tmp_path / "no-such-cc"))
    monkeypatch.delenv("HOCBF_QP_KERNEL", raising=False)
    monkeypatch.setattr(compiled, "_FAILED", {})
    monkeypatch.setattr(compiled, "_WARNED", set())
    general_c._library.cache_clear()
    try:
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            results = [solve_qp(H, F, G, h, infeasible="flag") for _ in range(3)]
        assert not general_c.available(F)
    finally:
        general_c._library.cache_clear()
    messages = [str(w.message) for w in record if issubclass(w.category, CompileWarning)]
    assert len(messages) == 1, messages
    assert messages[0].startswith("the compiled dual active-set QP kernel: ")
    assert messages[0].endswith("; falling back to the batched torch interior point")
    for res in results:
        assert torch.equal(res.status, reference.status)
        assert (res.u - reference.u).abs().max() < 1e-9
