"""The fast path of solve_qp (contiguous CPU float64 tensors, compiled kernels) against the validating path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import hocbf.qp._general_c as general_c
import hocbf.qp.solve as solve_module
from hocbf.errors import InfeasibleQPError, NonFiniteInputError
from hocbf.qp import Status, solve_qp
from tests.hocbf.qp._reference import random_spd

pytestmark = pytest.mark.skipif(general_c._library() is None, reason="no C compiler: the kernels are not built")
D = torch.float64
TOL = 1e3 * torch.finfo(D).eps


def _problem(rng, B, q, m, batched_rows=True):
    H = torch.tensor(np.stack([random_spd(rng, q, 100.0) for _ in range(B)]))
    F = torch.tensor(3 * rng.standard_normal((B, q)))
    shape = (B, m) if batched_rows else (m,)
    G = torch.tensor(rng.standard_normal((*shape, q)))
    h = torch.tensor(rng.random(shape))
    return H, F, G, h


def _both(monkeypatch, *args, **kw):
    """solve_qp through the fast path (asserted taken) and through the validating path, with gradients."""
    out = []
    for fast in (True, False):
        with monkeypatch.context() as mp:
            calls: list[bool] = []

            def spy(*a, fast=fast, calls=calls, original=solve_module._fast_path, **k):
                res = original(*a, **k) if fast else None
                calls.append(res is not None and res.redo is None)      # the fast path solved the whole batch
                return res

            mp.setattr(solve_module, "_fast_path", spy)
            leaves = [None if a is None else a.detach().clone().requires_grad_(True) for a in args]
            box = {k: v.detach().clone().requires_grad_(True) for k, v in kw.items()}   # lo, hi
            res = solve_qp(*leaves, **box)
            w = torch.linspace(-1.0, 2.0, res.u.numel(), dtype=D).reshape(res.u.shape)
            (res.u * w).sum().backward()
            assert calls == [fast]
            out.append((res, [None if a is None else a.grad for a in [*leaves, *box.values()]]))
    return out


def _assert_same(fast, slow, grads_fast=(), grads_slow=(), value_tol=1e-12, grad_tol=1e-10):
    """Equal results (integer and boolean fields exactly, the others to ``value_tol`` relative to 1 + |value|)
    and gradients (to ``grad_tol``, likewise), with equal shapes and dtypes."""
    for a, b in zip(fast, slow):
        assert a.shape == b.shape and a.dtype == b.dtype
        assert torch.equal(a, b) if a.dtype in (torch.bool, torch.long) else (
            (a - b).abs().max() <= value_tol * (1 + b.abs().max()))
    for a, b in zip(grads_fast, grads_slow):
        assert a.shape == b.shape and a.dtype == b.dtype and (a - b).abs().max() <= grad_tol * (1 + b.abs().max())


@pytest.mark.parametrize("q", [2, 4, 7])
@pytest.mark.parametrize("batched_rows", [True, False])
def test_fast_path_returns_what_the_validating_path_returns(monkeypatch, q, batched_rows):
    rng = np.random.default_rng(q + 10 * batched_rows)
    H, F, G, h = _problem(rng, 50, q, 2 * q + 1, batched_rows)
    (fast, g_fast), (slow, g_slow) = _both(monkeypatch, H, F, G, h)
    assert torch.equal(fast.status, slow.status) and (fast.status == Status.OPTIMAL).all()
    _assert_same(fast, slow, g_fast, g_slow)


@pytest.mark.parametrize("q", [2, 5])
def test_fast_path_keeps_unbatched_shapes_and_the_identity_hessian(monkeypatch, q):
    rng = np.random.default_rng(q)
    F, G, h = torch.tensor(rng.standard_normal(q)), torch.tensor(rng.standard_normal((3, q))), torch.ones(3, dtype=D)
    (fast, g_fast), (slow, g_slow) = _both(monkeypatch, None, F, G, h)
    assert fast.u.shape == (q,) and fast.active.shape == (3,) and fast.status.shape == ()
    assert (fast.u - slow.u).abs().max() < 1e-13 and torch.equal(fast.active, slow.active)
    assert all((a - b).abs().max() < 1e-12 for a, b in zip(g_fast[1:], g_slow[1:]))


@pytest.mark.parametrize("q", [2, 4])
@pytest.mark.parametrize("name, bad, message", [
    ("F", float("nan"), "F contains NaN"),
    ("G", float("inf"), "G contains infinite entries; only h (+inf: absent row), lo (-inf) and hi (+inf) may"),
    ("h", float("-inf"), "h contains -inf; use +inf for an absent row"),
    ("H", float("nan"), "H contains NaN"),
])
def test_non_finite_inputs_leave_the_fast_path_and_are_reported(q, name, bad, message):
    rng = np.random.default_rng(1)
    args = dict(zip("HFGh", _problem(rng, 4, q, 3)))
    args[name].view(-1)[5] = bad
    with pytest.raises(NonFiniteInputError) as info:
        solve_qp(args["H"], args["F"], args["G"], args["h"])
    assert str(info.value) == message


def test_infeasible_instances_leave_the_fast_path_and_follow_the_mode(monkeypatch):
    rng = np.random.default_rng(2)
    H, F, G, h = _problem(rng, 6, 4, 5)
    G[3, 1], h[3, :2] = -G[3, 0], -1.0
    with pytest.raises(InfeasibleQPError, match=r"indices \[3\]"):
        solve_qp(H, F, G, h)
    flagged = solve_qp(H, F, G, h, infeasible="flag")
    relaxed = solve_qp(H, F, G, h, infeasible="relax")
    assert flagged.status.tolist() == [0, 0, 0, int(Status.INFEASIBLE), 0, 0]
    assert int(relaxed.status[3]) == Status.RELAXED and float(relaxed.slack[3].max()) > 0.5


def _fused(q, H, F, G, h, tol, check_tol=None):
    """The fast path's compiled call for ``q`` controls (``H`` None for the identity)."""
    import hocbf.qp._planar_c as planar_c

    if q == 2:
        return planar_c.fused_solve(H, F, G, h, tol, check_tol)
    return general_c.fused_solve(H, F, G, h, tol, 100, check_tol)


def _c_dot(x, y):
    """``x . y`` over the last axis in the order of ``dot`` in qp_checks.c (four partial sums; no fused
    multiply-add, as the kernels are built), so that the check below rounds exactly as the kernel does."""
    q, part, i = x.shape[-1], [np.zeros(x.shape[:-1]) for _ in range(4)], 0
    for i in range(0, q - q % 4, 4):
        for j in range(4):
            part[j] = part[j] + x[..., i + j] * y[..., i + j]
    for i in range(q - q % 4, q):
        part[0] = part[0] + x[..., i] * y[..., i]
    return (part[0] + part[1]) + (part[2] + part[3])


def _final_check(u, H, F, G, h, tol):
    """The validating path's final check (``_verified``), evaluated with the kernel's operations: (B,) bool."""
    u, F, G, h = (t.numpy() for t in (u, F, G, h))
    hmax = np.ones(len(F)) if H is None else np.abs(np.diagonal(H.numpy(), axis1=1, axis2=2)).max(1)
    u_scale = np.sqrt(_c_dot(u, u)) + np.sqrt(_c_dot(F, F)) / hmax
    present = h < np.inf
    h = np.where(present, h, 0.0)
    excess = _c_dot(G, u[:, None, :]) - h
    bound = tol * (np.sqrt(_c_dot(G, G)) * u_scale[:, None] + np.abs(h))
    return torch.tensor(np.isfinite(u).all(1) & ((excess <= bound) | ~present).all(1))


@pytest.mark.parametrize("q, m, identity", [(2, 3, True), (2, 4, False), (5, 9, False), (4, 6, True)])
def test_the_fused_calls_final_check_is_the_validating_paths_formula(q, m, identity):
    """The fused call's own final check (verified_one) at check tolerances from 0 to the solve's: the instances it
    finds ok are exactly those that the validating path's formula keeps OPTIMAL on the same points (evaluated with
    the kernel's roundings); at tolerances about the rounding of a row's excess it demotes some, at 0 many."""
    rng = np.random.default_rng(7 + q)
    B = 400
    H, F, G, h = _problem(rng, B, q, m)
    h[::37, 0] = float("inf")                            # absent rows are skipped by both
    Hk = None if identity else H
    sol = _fused(q, Hk, F, G, h, TOL)
    assert sol.others == 0 and sol.ok.all()
    demoted = []
    for check_tol in (0.0, 1e-17, 5e-17, 1e-16, 3e-16, 1e-15, TOL):
        u, _, _, ok, others, _ = _fused(q, Hk, F, G, h, TOL, check_tol)
        assert torch.equal(u, sol.u)
        expected = _final_check(u, Hk, F, G, h, check_tol)
        assert torch.equal(ok, expected) and others == int((~expected).sum())
        demoted.append(others)
    assert demoted[0] >= 20 and len(set(demoted)) >= 4   # the tolerances separate the points differently


@pytest.mark.parametrize("q", [2, 5])
def test_the_fused_calls_input_check(q):
    F, G, h = torch.zeros(2, q, dtype=D), torch.zeros(1, 4, q, dtype=D), torch.zeros(1, 4, dtype=D)
    assert _fused(q, None, F, G, h, TOL).others == 0
    h[0, 1] = float("inf")
    assert _fused(q, None, F, G, h, TOL).others == 0     # +inf: an absent row
    for t, bad in ((h, float("-inf")), (h, float("nan")), (G, float("inf")), (F, float("nan"))):
        keep = t.view(-1)[0].item()
        t.view(-1)[0] = bad
        assert _fused(q, None, F, G, h, TOL).others == -1
        t.view(-1)[0] = keep
    H = torch.eye(q, dtype=D).unsqueeze(0)
    H[0, -1, -1] = float("inf")
    assert _fused(q, H, F, G, h, TOL).others == -1
    H[0, -1, -1] = -1.0
    assert _fused(q, H, F, G, h, TOL).others == -2       # not positive definite


@pytest.mark.parametrize("q", [2, 4])
@pytest.mark.parametrize("unbatched_hessian", [True, False])
def test_a_shared_hessian_gets_the_sum_of_the_gradients(monkeypatch, q, unbatched_hessian):
    # the two-control path sums dL/dH over the batch in C; the validating path sums the per-instance tensors
    rng = np.random.default_rng(3 + q)
    _, F, G, h = _problem(rng, 40, q, 2 * q + 1)
    H = torch.tensor(random_spd(rng, q, 10.0))
    H = H if unbatched_hessian else H.unsqueeze(0)
    (fast, g_fast), (slow, g_slow) = _both(monkeypatch, H, F, G, h)
    assert (fast.status == Status.OPTIMAL).all() and int(fast.active.sum()) >= 20
    assert g_fast[0].shape == H.shape
    _assert_same((), (), g_fast, g_slow, grad_tol=1e-11)


def test_an_indefinite_hessian_leaves_the_two_control_fast_path_and_is_reported():
    from hocbf.errors import NotPositiveDefiniteError

    rng = np.random.default_rng(4)
    H, F, G, h = _problem(rng, 5, 2, 3)
    H[2] = torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=D)
    with pytest.raises(NotPositiveDefiniteError, match=r"\[2\]"):
        solve_qp(H, F, G, h)


@pytest.mark.parametrize("q", [2, 4])
@pytest.mark.parametrize("which", ["both", "lo", "hi", "shared"])
def test_a_box_takes_the_fast_path_and_returns_what_the_validating_path_returns(monkeypatch, q, which):
    rng = np.random.default_rng(5 + q)
    H, F, G, h = _problem(rng, 60, q, q + 1)
    F = 4.0 * F                                       # the box binds on many instances
    lo = torch.tensor(-rng.uniform(0.2, 1.0, (60, q)))
    hi = torch.tensor(rng.uniform(0.2, 1.0, (60, q)))
    lo[::7, 0], hi[::5, -1] = float("-inf"), float("inf")        # unbounded entries are absent rows
    if which == "shared":
        lo, hi = lo[1], hi[2]
    box = {"both": dict(lo=lo, hi=hi), "lo": dict(lo=lo), "hi": dict(hi=hi), "shared": dict(lo=lo, hi=hi)}[which]
    (fast, g_fast), (slow, g_slow) = _both(monkeypatch, H, F, G, h, **box)
    assert (fast.status == Status.OPTIMAL).all() and int((fast.bound_multipliers != 0).sum()) >= 10
    _assert_same(fast, slow, g_fast, g_slow)


@pytest.mark.parametrize("q", [2, 4])
def test_a_crossed_or_wrong_box_leaves_the_fast_path_and_is_reported(q):
    rng = np.random.default_rng(6)
    H, F, G, h = _problem(rng, 4, q, 3)
    lo, hi = -torch.ones(q, dtype=D), torch.ones(q, dtype=D)
    lo[1] = 2.0
    with pytest.raises(ValueError, match="lo must not exceed hi"):
        solve_qp(H, F, G, h, lo=lo, hi=hi)
    with pytest.raises(NonFiniteInputError, match="lo contains"):
        solve_qp(H, F, G, h, lo=torch.full((q,), float("inf"), dtype=D))


@pytest.mark.parametrize("q", [2, 4])
@pytest.mark.parametrize("mode", ["flag", "relax"])
@pytest.mark.parametrize("shared_rows", [False, True])
def test_unverified_instances_alone_are_validated_again(monkeypatch, q, mode, shared_rows):
    # a batch with a few infeasible instances: the fast path keeps its verified optima and hands only the others
    # to the validating path; the result and the gradients are those of the validating path on the whole batch
    rng = np.random.default_rng(8 + q)
    H, F, G, h = _problem(rng, 30, q, q + 2, batched_rows=not shared_rows)
    first = torch.eye(q, dtype=D)[:1]                          # one more row: u_0 <= 1
    G = torch.cat([G, first if shared_rows else first.expand(30, 1, q)], -2)
    h = torch.cat([h, torch.ones(1, dtype=D) if shared_rows else torch.ones(30, 1, dtype=D)], -1)
    lo, hi = -torch.ones(30, q, dtype=D), torch.ones(30, q, dtype=D)
    bad = [3, 17, 18]
    lo[bad, 0], hi[bad, 0] = 2.0, 3.0                          # no control has u_0 <= 1 and u_0 >= 2
    calls = []

    def spy(*a, original=solve_module._validated, **k):
        calls.append(a[1].shape[0])
        return original(*a, **k)

    monkeypatch.setattr(solve_module, "_validated", spy)
    leaves = [t.detach().clone().requires_grad_(True) for t in (H, F, G, h, lo, hi)]
    res = solve_qp(*leaves[:4], lo=leaves[4], hi=leaves[5], infeasible=mode)
    (res.u * torch.linspace(-1.0, 2.0, 30 * q, dtype=D).reshape(30, q)).sum().backward()
    assert calls == [len(bad)]
    fast, g_fast = res, [t.grad for t in leaves]
    monkeypatch.setattr(solve_module, "_fast_path", lambda *a: None)
    leaves = [t.detach().clone().requires_grad_(True) for t in (H, F, G, h, lo, hi)]
    slow = solve_qp(*leaves[:4], lo=leaves[4], hi=leaves[5], infeasible=mode)
    (slow.u * torch.linspace(-1.0, 2.0, 30 * q, dtype=D).reshape(30, q)).sum().backward()
    g_slow = [t.grad for t in leaves]
    expected = int(Status.RELAXED if mode == "relax" else Status.INFEASIBLE)
    assert fast.status[bad].tolist() == [expected] * 3 and int((fast.status == 0).sum()) == 27
    _assert_same(fast, slow, g_fast, g_slow, value_tol=1e-9, grad_tol=1e-8)


def test_a_crossed_box_in_a_partly_verified_batch_is_reported_for_the_whole_batch():
    rng = np.random.default_rng(9)
    H, F, G, h = _problem(rng, 12, 2, 3)
    lo, hi = -torch.ones(12, 2, dtype=D), torch.ones(12, 2, dtype=D)
    lo[7, 1], hi[7, 1] = 0.5, -0.5
    with pytest.raises(ValueError, match=r"instance 7, control 1"):
        solve_qp(H, F, G, h, lo=lo, hi=hi, infeasible="relax")


@pytest.mark.parametrize("q", [2, 4])
def test_float32_inputs_take_the_fast_path_and_get_the_validating_paths_float32_result(monkeypatch, q):
    rng = np.random.default_rng(10 + q)
    H, F, G, h = (t.float() for t in _problem(rng, 40, q, q + 2))
    lo, hi = -torch.ones(q), torch.ones(q)
    (fast, g_fast), (slow, g_slow) = _both(monkeypatch, H, F, G, h, lo=lo, hi=hi)
    assert (fast.status == Status.OPTIMAL).all() and fast.u.dtype == torch.float32
    assert all(g.dtype == torch.float32 for g in g_fast)
    _assert_same(fast, slow, g_fast, g_slow, value_tol=1e-6, grad_tol=1e-5)


def test_a_box_crossed_by_less_than_the_tolerance_is_still_reported():
    rng = np.random.default_rng(11)
    H, F, G, h = _problem(rng, 6, 2, 3)
    lo, hi = -torch.ones(6, 2, dtype=D), torch.ones(6, 2, dtype=D)
    lo[4, 0], hi[4, 0] = 1.0 + 1e-14, 1.0            # crossed, but within the solve's rounding tolerance
    F[4] = torch.tensor([-5.0, 0.0], dtype=D)        # pushes u_0 onto the crossed pair
    with pytest.raises(ValueError, match=r"instance 4, control 0"):
        solve_qp(H, F, G, h, lo=lo, hi=hi, infeasible="relax")


def test_mixed_dtypes_and_a_batched_box_on_one_instance_are_the_validating_paths(monkeypatch):
    rng = np.random.default_rng(12)
    H, F, G, h = _problem(rng, 1, 2, 3)
    res = solve_qp(H[0].float(), F[0].float(), G[0], h[0])            # float32 and float64: promoted
    assert res.u.dtype == torch.float64 and res.u.shape == (2,)
    boxed = solve_qp(H[0], F[0], G[0], h[0], lo=-torch.ones(1, 2, dtype=D), hi=torch.ones(1, 2, dtype=D))
    assert boxed.u.shape == (1, 2)                                    # a 2-D bound makes the call batched
    monkeypatch.setattr(solve_module, "_fast_path", lambda *a: None)
    assert torch.equal(solve_qp(H[0].float(), F[0].float(), G[0], h[0]).u, res.u)


@pytest.mark.parametrize("q", [2, 4])
def test_an_in_place_edit_of_g_between_forward_and_backward_is_caught(q):
    """The backward reads G (or rows cached from it): autograd's version check stops a gradient for another G."""
    rng = np.random.default_rng(4)
    H, F, G, h = _problem(rng, 8, q, 3)
    G.requires_grad_(False)
    F.requires_grad_(True)
    res = solve_qp(H, F, G, h)
    G.mul_(2.0)
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        res.u.sum().backward()


def _with_infeasible(rng, B, q, m, bad):
    """Random problems with a shared SPD H (diagonal far from 1) whose instances ``bad`` are infeasible."""
    H = torch.tensor(random_spd(rng, q, 10.0)).unsqueeze(0) * 7.0
    _, F, G, h = _problem(rng, B, q, m)
    for b in bad:                                            # g_1 = -g_0, h_0 = h_1 = -1: no point holds both
        G[b, 1] = -G[b, 0]
        h[b, :2] = -1.0
    return H, F, G, h


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("q", [2, 4])
def test_an_infeasible_first_instance_leaves_the_others_gradients_with_a_shared_hessian(monkeypatch, fast, q):
    """The other instances' gradients are those of the batch without instance 0 (a shared H's factor inverse must
    not be skipped with the instance that first needs it, in the fast path's backward and the validating path's)."""
    H, F, G, h = _with_infeasible(np.random.default_rng(0), 6, q, 5, bad=[0])
    if not fast:
        monkeypatch.setattr(solve_module, "_fast_path", lambda *a, **k: None)

    w = torch.linspace(-1.0, 2.0, 6 * q, dtype=D).reshape(6, q)

    def grads(idx):
        leaves = [t.detach().clone().requires_grad_(True) for t in (H, F[idx], G[idx], h[idx])]
        res = solve_qp(*leaves, infeasible="flag")
        (res.u * w[idx]).sum().backward()
        return res, [t.grad for t in leaves]

    full, g_full = grads(list(range(6)))
    part, g_part = grads(list(range(1, 6)))
    assert int(full.status[0]) == Status.INFEASIBLE and (full.status[1:] == Status.OPTIMAL).all()
    assert torch.equal(full.u[1:], part.u)
    for a, b in zip(g_full[1:], g_part[1:]):                 # F, G, h per instance
        assert (a[1:] - b).abs().max() <= 1e-12 * (1 + b.abs().max())


def test_a_tiny_tolerance_never_takes_more_active_rows_than_controls():
    """At tol = 1e-300 rounding makes a (q+1)-th row look independent of q active ones; the kernel must not take
    it (it would write past its active-set arrays). Instance 0's answer is known: u = (0, 1, 1, 1), row 0 active."""
    q = 4
    Q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((q, q)))
    G, h, F = torch.zeros(3, q + 1, q, dtype=D), torch.zeros(3, q + 1, dtype=D), torch.zeros(3, q, dtype=D)
    for e in (0, 2):                                         # u_0 <= 0 binding, the other rows slack
        G[e, :q], h[e, 1:], F[e] = torch.eye(q, dtype=D), 100.0, -1.0
    G[1] = torch.tensor(np.vstack([Q, -Q.sum(0)]))
    h[1] = torch.tensor(np.r_[-np.ones(q), -(q + 0.5)])
    F[1] = torch.tensor(-10.0 * Q.sum(0))
    Fl = F.clone().requires_grad_(True)
    res = solve_qp(None, Fl, G, h, tol=1e-300, infeasible="flag")
    res.u[0].sum().backward()
    assert int(res.status[0]) == Status.OPTIMAL and torch.equal(res.u[0], torch.tensor([0.0, 1, 1, 1], dtype=D))
    assert res.active[0].tolist() == [True, False, False, False, False]
    assert Fl.grad[0].tolist() == [0.0, -1.0, -1.0, -1.0]


def test_two_threads_differentiating_one_graph_get_the_serial_gradients():
    import threading

    H, F, G, h = _problem(np.random.default_rng(5), 64, 6, 10)
    F.requires_grad_(True)
    u = solve_qp(H, F, G, h).u
    serial = torch.autograd.grad(u.sum(), F, retain_graph=True)[0]
    out = [None] * 16

    def work(i):
        out[i] = torch.autograd.grad(u.sum(), F, retain_graph=True)[0]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(torch.equal(g, serial) for g in out)


@pytest.mark.parametrize("q", [2, 4])
def test_the_fused_backward_gives_an_instance_it_did_not_verify_no_gradient(q):
    """Called with a gradient for every instance, the fused backward writes zeros for the not-ok one and leaves it
    out of the sums of shared inputs: they equal the sums over the verified instances alone."""
    H, F, G, h = _with_infeasible(np.random.default_rng(2), 6, q, 5, bad=[2])
    Gs, hs = G[:1].clone(), h[:1].clone()                   # shared rows: instance 2 made infeasible by F instead
    F[2] = 0.0
    hs[0, :2], Gs[0, 1] = torch.tensor([1.0, 1.0], dtype=D), -Gs[0, 0]
    F = F.clone()
    sol = _fused(q, H, F, Gs, hs, TOL)
    g = torch.ones(6, q, dtype=D)
    keep = sol.ok.nonzero().flatten()
    sub = _fused(q, H, F[keep], Gs, hs, TOL)
    assert 0 < len(keep) < 6 or sol.others == 0
    gH, gF, gG, gh = sol.backward(sol.u, sol.multipliers, sol.ok, Gs, g, 1, 1, 1)
    sH, sF, sG, sh = sub.backward(sub.u, sub.multipliers, sub.ok, Gs, g[keep], 1, 1, 1)
    assert not gF[~sol.ok].any() and torch.allclose(gF[keep], sF, rtol=0, atol=1e-13)
    for a, b in ((gH, sH), (gG, sG), (gh, sh)):
        assert torch.allclose(a, b, rtol=0, atol=1e-12)


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("q", [2, 4])
def test_a_second_derivative_through_the_qp_raises(monkeypatch, fast, q):
    """The implicit gradient is first order (the active set and the factor are held fixed): asking for a
    second derivative fails loudly instead of returning a wrong one."""
    if not fast:
        monkeypatch.setattr(solve_module, "_fast_path", lambda *a, **k: None)
    H, F, G, h = _problem(np.random.default_rng(6), 4, q, 3)
    F.requires_grad_(True)
    (g,) = torch.autograd.grad(solve_qp(H, F, G, h).u.pow(2).sum(), F, create_graph=True)
    with pytest.raises(RuntimeError, match="marked with @once_differentiable"):
        g.sum().backward()
