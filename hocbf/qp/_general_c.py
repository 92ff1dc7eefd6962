"""QPs of any size on CPU in float64: a compiled dual active-set method (``general_kernel.c``) through ctypes.

The kernel solves each instance with the dual active-set method of Goldfarb and Idnani in the whitened
coordinates of :mod:`hocbf.qp.general`, then verifies the final active set with the tests of that module (rows,
multiplier signs, the point's size); its implicit backward pass is :func:`hocbf.qp.kkt.kkt_backward` in C. Each
instance ends in one of three ways: a verified optimum, an infeasibility proven by a Farkas vector that passes
the test of :mod:`hocbf.qp.general`, or neither; those last instances are solved again by the torch
implementation (:func:`hocbf.qp.general.solve_general`), so the kernel never decides a status the torch method
would not. At small batches the torch method is bound by operator dispatch and its interior point iterates the
whole batch; the kernel costs a few microseconds per instance. :func:`fused_solve` is the fast path of
:func:`hocbf.qp.solve_qp` (through :class:`~hocbf.qp._fused.FusedQP`): the input check, the solve, the active rows
and the final check in one call, the gradients in one more; it leaves the instances it does not verify to the
caller's validating path.

The library is compiled on first use with the verified cached builder (:func:`hocbf._compiled.load_library`);
when it cannot be built, one :class:`~hocbf.errors.CompileWarning` says so and :func:`available` is False (the
torch implementation runs). ``HOCBF_QP_KERNEL=torch`` switches it off, as it does the two-control kernel.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import torch

from hocbf.errors import NotPositiveDefiniteError
from hocbf.qp._fused import Fused
from hocbf.qp._planar_c import _check, _size, kernel_library
from hocbf.qp._validate import MESSAGES, format_indices
from hocbf.qp.general import solve_general
from hocbf.qp.kkt import CoreSolution
from hocbf.qp.status import Status

__all__ = ["available", "KernelSolution", "solve_general_c", "general_backward_c", "solve", "fused_solve"]

_SOURCE = Path(__file__).with_name("general_kernel.c")
_MODULE = "hocbf.qp.general"
_P = ctypes.c_void_p
_I = ctypes.c_int64
_VERIFIED, _INFEASIBLE, _UNVERIFIED = 0, 1, 2  # the kernel's status codes


@lru_cache(maxsize=1)
def _library():
    """The loaded ``(solve, backward)`` kernels, or None (one warning) when they cannot be built, or switched off."""
    lib = kernel_library(_SOURCE, "hocbf_general", "the compiled dual active-set QP kernel",
                         "the batched torch interior point")
    if lib is None:
        return None
    solve, backward, fast = lib.hocbf_general_solve, lib.hocbf_general_backward, lib.hocbf_general_fast
    solve.restype = backward.restype = ctypes.c_int
    fast.restype = _I
    solve.argtypes = [_I, _I, _I, _P, _I, ctypes.c_int, _P, _P, _I, _P, _I, ctypes.c_double, _I,
                      _P, _P, _P, _P, _P, _P, _P, _P, _P]
    fast.argtypes = solve.argtypes[:12] + [ctypes.c_double] + solve.argtypes[12:] + [_P, _P]
    backward.argtypes = [_I, _I, _I, _I, _P, _I, ctypes.c_int, _P, _I, _P, _P, _P, _P, _P, _P,
                         ctypes.c_double, _P, _P, _P, _P, _P, _I, _I, _I]
    return solve, backward, fast


def available(*tensors: torch.Tensor) -> bool:
    """Whether the compiled kernel can solve a problem with these tensors (CPU float64, library built)."""
    return all(t.device.type == "cpu" and t.dtype == torch.float64 for t in tensors) and _library() is not None


class KernelSolution(NamedTuple):
    """Output of :func:`solve_general_c` (batch ``B``, ``q`` controls, ``m`` rows)."""

    u: torch.Tensor  # (B, q)
    multipliers: torch.Tensor  # (B, m), original row scaling
    active_index: torch.Tensor  # (B, q) int64, padded with 0
    active_mask: torch.Tensor  # (B, q) bool
    code: torch.Tensor  # (B,) int64: 0 verified optimum, 1 proven infeasible, 2 neither
    factor: torch.Tensor  # (1 or B, q, q) lower Cholesky factor of H (the identity for H = I)
    identity: bool  # H = I (the factor is not applied)


def solve_general_c(H: torch.Tensor | None, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor, tol: float,
                    max_steps: int) -> KernelSolution:
    """The kernel's forward pass (trusted canonical inputs, CPU float64; ``H`` None for the identity).

    Parameters
    ----------
    H : torch.Tensor or None, shape (1 or B, q, q)
    F : torch.Tensor, shape (B, q)
    G : torch.Tensor, shape (1 or B, m, q)
    h : torch.Tensor, shape (1 or B, m)
        ``+inf`` entries are absent rows.
    tol : float
        Relative tolerance (see :func:`hocbf.qp._whiten.default_tol`).
    max_steps : int
        Active-set changes allowed per instance; an instance that needs more is reported unverified (code 2).

    Returns
    -------
    KernelSolution

    Raises
    ------
    NotPositiveDefiniteError
        ``H`` is not positive definite (naming the instances).
    """
    fn = _library()[0]
    B, q, m = _size(F, 2, 0), _size(F, 2, 1), _size(G, 3, 1)
    _check(F, "F", ((B, q),), contiguous=False, module=_MODULE)
    _check(G, "G", ((1, m, q), (B, m, q)), contiguous=False, module=_MODULE)
    _check(h, "h", ((1, m), (B, m)), contiguous=False, module=_MODULE)
    identity = H is None
    if not identity:
        _check(H, "H", ((1, q, q), (B, q, q)), contiguous=False, module=_MODULE)
    Hc = F.new_zeros(1, q, q) if identity else H.contiguous()
    Fc, Gc, hc = F.contiguous(), G.contiguous(), h.contiguous()
    nH = Hc.shape[0]
    work = F.new_empty(_forward_work(q, m))
    iwork = torch.empty(q, dtype=torch.long)
    u, lam = F.new_empty(B, q), F.new_empty(B, m)
    idx = torch.empty(B, q, dtype=torch.long)
    slot = torch.empty(B, q, dtype=torch.bool)
    code = torch.empty(B, dtype=torch.long)
    factor = F.new_empty(nH, q, q)
    pd = torch.empty(nH, dtype=torch.bool)
    fn(B, q, m, Hc.data_ptr(), nH, int(identity), Fc.data_ptr(), Gc.data_ptr(), Gc.shape[0], hc.data_ptr(),
       hc.shape[0], float(tol), int(max_steps), work.data_ptr(), iwork.data_ptr(), u.data_ptr(), lam.data_ptr(),
       idx.data_ptr(), slot.data_ptr(), code.data_ptr(), factor.data_ptr(), pd.data_ptr())
    if not identity and not bool(pd.all()):
        raise NotPositiveDefiniteError(MESSAGES["not_pd"].format(which=format_indices(~pd)))
    return KernelSolution(u, lam, idx, slot, code, factor, identity)


def general_backward_c(factor: torch.Tensor, identity: bool, G: torch.Tensor, u: torch.Tensor, lam: torch.Tensor,
                       idx: torch.Tensor, amask: torch.Tensor, solved: torch.Tensor, grad_u: torch.Tensor,
                       regularize: float):
    """:func:`hocbf.qp.kkt.kkt_backward` in C (``factor`` the lower Cholesky factor, ``identity`` for H = I).

    Returns
    -------
    tuple of torch.Tensor
        ``grad_H`` (B, q, q), ``grad_F`` (B, q), ``grad_G`` (B, m, q), ``grad_h`` (B, m), per instance.
    """
    fn = _library()[1]
    B, q, m, k = _size(u, 2, 0), _size(u, 2, 1), _size(G, 3, 1), _size(idx, 2, 1)
    _check(factor, "factor", ((1, q, q), (B, q, q)), module=_MODULE)
    _check(G, "G", ((1, m, q), (B, m, q)), module=_MODULE)
    _check(u, "u", ((B, q),), module=_MODULE)
    _check(lam, "lam", ((B, m),), module=_MODULE)
    _check(idx, "idx", ((B, k),), torch.long, module=_MODULE)
    _check(amask, "amask", ((B, k),), torch.bool, module=_MODULE)
    _check(solved, "solved", ((B,),), torch.bool, contiguous=False, module=_MODULE)
    g = grad_u.to(torch.float64)
    _check(g, "grad_u", ((B, q),), contiguous=False, module=_MODULE)
    g, solved = g.contiguous(), solved.contiguous()
    work = g.new_empty(_backward_work(q, m, k))
    gH, gF, gG, gh = g.new_empty(B, q, q), g.new_empty(B, q), g.new_empty(B, m, q), g.new_empty(B, m)
    fn(B, q, m, k, factor.data_ptr(), factor.shape[0], int(identity), G.data_ptr(), G.shape[0], u.data_ptr(),
       lam.data_ptr(), idx.data_ptr(), amask.data_ptr(), solved.data_ptr(), g.data_ptr(), float(regularize),
       work.data_ptr(), gH.data_ptr(), gF.data_ptr(), gG.data_ptr(), gh.data_ptr(), B, B, B)
    return gH, gF, gG, gh


def _forward_work(q: int, m: int) -> int:
    """Doubles of work ``hocbf_general_solve`` needs."""
    return 2 * m * q + 4 * m + 2 * q * q + 8 * q


def _backward_work(q: int, m: int, k: int) -> int:
    """Doubles of work ``hocbf_general_backward`` needs for ``k`` active slots."""
    return k * q + 3 * k * k + 6 * k + 3 * q + m


def _pad(t: torch.Tensor, k: int) -> torch.Tensor:
    """``t`` (B, j) padded with zeros (False) to (B, k)."""
    return t if t.shape[1] == k else torch.cat((t, t.new_zeros(t.shape[0], k - t.shape[1])), 1)


def solve(H: torch.Tensor, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor, tol: float, max_iter: int,
          identity: bool, detect_infeasible: bool = True) -> CoreSolution:
    """The core solver of the general method with the kernel: verified instances from C, the others from torch.

    Inputs are canonical CPU float64 tensors (``H`` (1 or B, q, q) ignored when ``identity``); ``max_iter`` limits
    the kernel's active-set changes per instance and the torch interior point's iterations for the instances the
    kernel leaves unverified. With ``detect_infeasible=False`` (problems feasible by construction, such as the
    elastic relaxation) an instance the kernel proves infeasible goes to the torch path as well, which then looks
    for no certificate. The returned backward pass is
    :func:`general_backward_c` with the regularisation of :func:`hocbf.qp.general.solve_general`.
    """
    B, q = F.shape
    sol = solve_general_c(None if identity else H, F, G, h, tol, max_iter)
    u, lam, idx, amask, code = sol.u, sol.multipliers, sol.active_index, sol.active_mask, sol.code
    status = torch.where(code == _INFEASIBLE, int(Status.INFEASIBLE), int(Status.OPTIMAL))
    unsettled = (code == _UNVERIFIED) if detect_infeasible else (code != _VERIFIED)
    redo = unsettled.nonzero().flatten()
    # the kernel's active rows are independent; those of the torch instances may not be: then the regularised
    # backward of solve_general for the whole batch
    regularize = torch.finfo(F.dtype).eps ** 0.7 if redo.numel() else 0.0
    if redo.numel():
        def take(t):
            return t if t.shape[0] == 1 else t.index_select(0, redo)

        L = None if identity else take(sol.factor)
        ts = solve_general(L, F.index_select(0, redo), take(G), take(h), tol, max_iter,
                           detect_infeasible=detect_infeasible)
        k = max(q, ts.active_index.shape[1])
        idx, amask = _pad(idx, k), _pad(amask, k)
        u, lam = u.index_copy(0, redo, ts.u), lam.index_copy(0, redo, ts.multipliers)
        idx = idx.index_copy(0, redo, _pad(ts.active_index, k))
        amask = amask.index_copy(0, redo, _pad(ts.active_mask, k))
        status = status.index_copy(0, redo, ts.status)
    # real slots come first in both solvers: keep the narrowest padding the active sets need (a cheaper backward)
    width = int(amask.sum(1).max()) if B and amask.shape[1] else 0
    idx, amask = idx[:, :width], amask[:, :width]
    solved = status != int(Status.INFEASIBLE)
    factor, Gc = sol.factor, G.contiguous()

    def backward(grad_u):
        return general_backward_c(factor, identity, Gc, u, lam, idx.contiguous(), amask.contiguous(), solved,
                                  grad_u, regularize)

    return CoreSolution(u, lam, idx, amask, solved, status, None, regularize, backward)


def fused_solve(H, F, G, h, tol: float, max_steps: int, check_tol: float | None = None) -> Fused:
    """One ``hocbf_general_fast`` call (input check, solve, final check, active rows) on the trusted inputs of
    :class:`~hocbf.qp._fused.FusedQP`, at most ``max_steps`` active-set changes per instance, the final check at
    ``check_tol`` (default ``tol``: a test may ask for another). Instances the kernel proves infeasible or leaves
    unverified are not ``ok`` (the caller's validating path decides them). The returned backward is one
    ``hocbf_general_backward`` call; the scratch buffer it reads (the factor and active slots) lives as long as that
    closure.
    """
    B, q = F.shape
    m = G.shape[1]
    identity = H is None
    nH = 1 if identity else H.shape[0]
    u, lam = F.new_empty(B, q), F.new_empty(B, m)
    active, ok = torch.empty(B, m, dtype=torch.bool), torch.empty(B, dtype=torch.bool)
    # what only the kernels read, in one buffer: doubles and int64 first (the buffer is 64-byte aligned); each
    # backward call has its own work (two threads may differentiate one graph at once)
    n_work = _forward_work(q, m)
    scratch = torch.empty(8 * (n_work + nH * q * q + q + B * q + B) + B * q + nH, dtype=torch.uint8)

    def addresses():
        """The work, factor (nH, q, q), iwork (q), idx (B, q), status (B), slot (B, q) and pd (nH) in scratch."""
        work = scratch.data_ptr()
        factor = work + 8 * n_work
        iwork = factor + 8 * nH * q * q
        idx = iwork + 8 * q
        status = idx + 8 * B * q
        slot = status + 8 * B
        return work, factor, iwork, idx, status, slot, slot + B * q

    work, factor, iwork, idx, status, slot, pd = addresses()
    others = _library()[2](B, q, m, 0 if identity else H.data_ptr(), nH, int(identity), F.data_ptr(),
                           G.data_ptr(), G.shape[0], h.data_ptr(), h.shape[0], tol,
                           tol if check_tol is None else check_tol, int(max_steps), work, iwork, u.data_ptr(),
                           lam.data_ptr(), idx, slot, status, factor, pd, active.data_ptr(), ok.data_ptr())

    def backward(u, lam, ok, G, g, oH, oG, oh):
        _, factor, _, idx, _, slot, _ = addresses()
        work = g.new_empty(_backward_work(q, m, q))
        gH, gF, gG, gh = g.new_empty(oH, q, q), g.new_empty(B, q), g.new_empty(oG, m, q), g.new_empty(oh, m)
        _library()[1](B, q, m, q, factor, nH, int(identity), G.data_ptr(), G.shape[0], u.data_ptr(),
                      lam.data_ptr(), idx, slot, ok.data_ptr(), g.data_ptr(), 0.0, work.data_ptr(), gH.data_ptr(),
                      gF.data_ptr(), gG.data_ptr(), gh.data_ptr(), oH, oG, oh)
        return gH, gF, gG, gh

    return Fused(u, lam, active, ok, others, backward)
