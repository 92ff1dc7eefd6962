"""The two-control forward pass compiled from ``planar_kernel.c`` (CPU, float64), called through ctypes.

Same method, tie rule and outputs as :func:`hocbf.qp.planar.solve_planar`, one instance at a time in a C loop
instead of ~150 batched tensor operations: at BarrierNet batch sizes the torch version is bound by operator
dispatch, the C loop by arithmetic. The library is compiled on first use with the project's verified cached
builder (:func:`hocbf._compiled.build_library`). When it cannot be built or verified (no or a failing compiler,
an unusable or read-only cache), one :class:`~hocbf.errors.CompileWarning` says so and :func:`available` is
False: the torch version runs instead. ``HOCBF_QP_KERNEL=torch`` in the environment switches the kernel off
without a warning.

The kernel reads and writes raw pointers, so :func:`solve_planar_c` and :func:`planar_backward_c` check every
tensor's dtype, device, shape and layout before the call (a few attribute reads; a wrong tensor raises instead of
reading out of bounds). :func:`fused_solve` checks nothing: it is the fast path of :func:`hocbf.qp.solve_qp`,
whose caller has checked its tensors.
"""

from __future__ import annotations

import ctypes
import os
from functools import lru_cache
from pathlib import Path

import torch

from hocbf.errors import CompileError, NotPositiveDefiniteError, ShapeError
from hocbf.qp._fused import Fused
from hocbf.qp._validate import MESSAGES, format_indices
from hocbf.qp.planar import PlanarSolution

__all__ = ["available", "solve_planar_c", "planar_backward_c", "fused_solve", "kernel_library",
           "kernel_source", "KERNEL_FLAGS", "KERNEL_MESSAGES"]

_SOURCE = Path(__file__).with_name("planar_kernel.c")
#: compiler flags of the QP kernels (see :func:`kernel_library`)
KERNEL_FLAGS = ("-O2", "-ffp-contract=off")
_CHECKS = Path(__file__).with_name("qp_checks.c")
_P = ctypes.c_void_p
_I = ctypes.c_int64

KERNEL_MESSAGES = {
    "type": ("{name} must be a torch.Tensor of dtype {dtype} for the compiled kernel, got {got}; the torch "
             "implementation ({module}) handles other dtypes"),
    "device": ("{name} must be on the CPU for the compiled kernel, got {device}; the torch implementation "
               "({module}) handles other devices"),
    "shape": "{name} must have shape {expected} for the compiled kernel, got {shape}",
    "layout": "{name} must be contiguous for the compiled kernel (strides {strides}); pass {name}.contiguous()",
}


def kernel_source(source: Path) -> str:
    """The C text a QP kernel's library is built from: the shared checks (``qp_checks.c``), then ``source``."""
    return _CHECKS.read_text() + source.read_text()


def kernel_library(source: Path, name: str, purpose: str, fallback: str) -> ctypes.CDLL | None:
    """A compiled QP kernel (the checks of ``qp_checks.c`` built first into it), or None: switched off by
    ``HOCBF_QP_KERNEL=torch``, or not built (one :class:`~hocbf.errors.CompileWarning` naming ``purpose`` and
    ``fallback``). No ``-ffast-math``: the kernels compare excesses at the rounding level; ``-ffp-contract=off``:
    no fused multiply-adds, so the checks round as the validating path's formula does on every architecture."""
    if os.environ.get("HOCBF_QP_KERNEL", "c").lower() == "torch":
        return None
    from hocbf._compiled import load_library, warn_fallback

    try:
        return load_library(kernel_source(source), name, flags=KERNEL_FLAGS)
    except CompileError as exc:
        warn_fallback(exc, purpose=purpose, fallback=fallback)
        return None


@lru_cache(maxsize=1)
def _library():
    """The loaded ``(solve, backward, fast)`` kernels, or None (one warning) when they cannot be built, or switched
    off."""
    lib = kernel_library(_SOURCE, "hocbf_planar", "the compiled two-control QP kernel",
                         "the batched torch implementation")
    if lib is None:
        return None
    solve, backward, fast = lib.hocbf_planar_solve, lib.hocbf_planar_backward, lib.hocbf_planar_fast
    solve.restype = backward.restype = ctypes.c_int
    fast.restype = _I
    solve.argtypes = [_I, _I, _P, _I, ctypes.c_int, _P, _P, _I, _P, _I, ctypes.c_double, _P,
                      _P, _P, _P, _P, _P, _P, _P, _P]
    fast.argtypes = solve.argtypes[:11] + [ctypes.c_double] + solve.argtypes[11:] + [_P, _P]
    backward.argtypes = [_I, _I, _P, _I, ctypes.c_int, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _I, _I, _I]
    return solve, backward, fast


def _check(t, name: str, shapes: tuple, dtype: torch.dtype = torch.float64, contiguous: bool = True,
           module: str = "hocbf.qp.planar") -> None:
    """Raise unless ``t`` is a CPU tensor of ``dtype`` with one of ``shapes`` (-1: a size not known), contiguous
    when asked; one cheap test, the detailed diagnosis only on failure. ``module`` is the torch implementation
    the messages point to."""
    if (isinstance(t, torch.Tensor) and t.dtype is dtype and t.is_cpu and t.shape in shapes
            and (not contiguous or t.is_contiguous())):
        return
    if not isinstance(t, torch.Tensor) or t.dtype is not dtype:
        raise TypeError(KERNEL_MESSAGES["type"].format(name=name, dtype=dtype, module=module,
                                                       got=getattr(t, "dtype", type(t).__name__)))
    if not t.is_cpu:
        raise ValueError(KERNEL_MESSAGES["device"].format(name=name, device=t.device, module=module))
    if t.shape not in shapes:
        expected = " or ".join("(" + ", ".join("any" if d < 0 else str(d) for d in s) + ")"
                               for s in dict.fromkeys(shapes))
        raise ShapeError(KERNEL_MESSAGES["shape"].format(name=name, expected=expected, shape=tuple(t.shape)))
    raise ValueError(KERNEL_MESSAGES["layout"].format(name=name, strides=t.stride()))


@lru_cache(maxsize=1)
def _zeros_h() -> torch.Tensor:
    """The (1, 2, 2) zeros passed for ``H`` when it is the identity (the kernel does not read it), one constant."""
    return torch.zeros(1, 2, 2, dtype=torch.float64)


def _size(t, ndim: int, dim: int) -> int:
    """``t.shape[dim]`` when ``t`` is a tensor with ``ndim`` dimensions, else -1 (the check then names it)."""
    return t.shape[dim] if isinstance(t, torch.Tensor) and t.dim() == ndim else -1


def available(*tensors: torch.Tensor) -> bool:
    """Whether the compiled kernel can solve a problem with these tensors (CPU float64, library built)."""
    return all(t.device.type == "cpu" and t.dtype == torch.float64 for t in tensors) and _library() is not None


def solve_planar_c(H: torch.Tensor | None, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor,
                   tol: float) -> PlanarSolution:
    """:func:`hocbf.qp.planar.solve_planar` in C (same arguments and errors); inputs CPU float64.

    The result's ``factor`` is ``(array (nH, 3) of L11, L21, L22, identity flag)`` and ``rows`` one (B, 6) array,
    the layouts :func:`planar_backward_c` reads (the torch version keeps tuples of (B,) tensors).
    """
    fn = _library()[0]
    B, m = _size(F, 2, 0), _size(G, 3, 1)
    _check(F, "F", ((B, 2),), contiguous=False)
    _check(G, "G", ((1, m, 2), (B, m, 2)), contiguous=False)
    _check(h, "h", ((1, m), (B, m)), contiguous=False)
    identity = H is None
    if not identity:
        _check(H, "H", ((1, 2, 2), (B, 2, 2)), contiguous=False)
    Hc = _zeros_h() if identity else H.contiguous()
    Fc, Gc, hc = F.contiguous(), G.contiguous(), h.contiguous()  # no copies when already contiguous
    nH = Hc.shape[0]
    work = F.new_empty(max(9 * m, 1))
    u, lam, rows = F.new_empty(B, 2), F.new_empty(B, m), F.new_empty(B, 6)
    idx = torch.empty(B, 2, dtype=torch.long)
    slot = torch.empty(B, 2, dtype=torch.bool)
    feasible = torch.empty(B, dtype=torch.bool)
    factor = F.new_empty(nH, 3)
    pd = torch.empty(nH, dtype=torch.bool)
    fn(B, m, Hc.data_ptr(), nH, int(identity), Fc.data_ptr(), Gc.data_ptr(), Gc.shape[0], hc.data_ptr(),
       hc.shape[0], float(tol), work.data_ptr(), u.data_ptr(), lam.data_ptr(), idx.data_ptr(), slot.data_ptr(),
       feasible.data_ptr(), rows.data_ptr(), factor.data_ptr(), pd.data_ptr())
    if not identity and not bool(pd.all()):
        raise NotPositiveDefiniteError(MESSAGES["not_pd"].format(which=format_indices(~pd)))
    return PlanarSolution(u, lam, idx, slot, feasible, (factor, identity), rows)


def planar_backward_c(sol: PlanarSolution, solved: torch.Tensor, grad_u: torch.Tensor, m: int, trusted: bool = False):
    """:func:`hocbf.qp.planar.planar_backward` in C for a :func:`solve_planar_c` solution (``trusted``: ``sol`` and
    ``solved`` are that call's own outputs, unchanged; ``grad_u`` is checked in any case)."""
    fn = _library()[1]
    B = _size(sol.u, 2, 0)
    factor, identity = sol.factor
    if not trusted:
        _check(sol.u, "sol.u", ((B, 2),))
        _check(sol.multipliers, "sol.multipliers", ((B, m),))
        _check(sol.active_index, "sol.active_index", ((B, 2),), torch.long)
        _check(sol.active_mask, "sol.active_mask", ((B, 2),), torch.bool)
        _check(sol.rows, "sol.rows", ((B, 6),))
        _check(factor, "sol.factor", ((1, 3), (B, 3)))
        _check(solved, "solved", ((B,),), torch.bool, contiguous=False)
    g = grad_u.to(torch.float64)
    _check(g, "grad_u", ((B, 2),), contiguous=False)
    g = g.contiguous()
    gH, gF, gG, gh = g.new_empty(B, 2, 2), g.new_empty(B, 2), g.new_empty(B, m, 2), g.new_empty(B, m)
    fn(B, m, factor.data_ptr(), factor.shape[0], int(identity), sol.u.data_ptr(), sol.multipliers.data_ptr(),
       sol.active_index.data_ptr(), sol.active_mask.data_ptr(), solved.contiguous().data_ptr(), sol.rows.data_ptr(),
       g.data_ptr(), gH.data_ptr(), gF.data_ptr(), gG.data_ptr(), gh.data_ptr(), B, B, B)
    return gH, gF, gG, gh


def fused_solve(H, F, G, h, tol: float, check_tol: float | None = None) -> Fused:
    """One ``hocbf_planar_fast`` call (input check, solve, final check, active rows) on the trusted inputs of
    :class:`~hocbf.qp._fused.FusedQP`, with the final check at ``check_tol`` (default ``tol``: a test may ask for
    another). The returned backward is one ``hocbf_planar_backward`` call; the scratch buffer it reads (the
    factor, active slots and rows) lives as long as that closure.
    """
    B, m = F.shape[0], G.shape[1]
    identity = H is None
    Hc = _zeros_h() if identity else H
    nH = Hc.shape[0]
    u, lam = F.new_empty(B, 2), F.new_empty(B, m)
    active, ok = torch.empty(B, m, dtype=torch.bool), torch.empty(B, dtype=torch.bool)
    # what only the kernels read, in one buffer: doubles and int64 first (the buffer is 64-byte aligned)
    n_work = max(9 * m, 1)
    scratch = torch.empty(8 * (n_work + 3 * nH + 8 * B) + 3 * B + nH, dtype=torch.uint8)

    def addresses():
        """The work, factor (nH, 3), rows (B, 6), idx (B, 2), slot (B, 2), feasible (B) and pd (nH) in scratch."""
        work = scratch.data_ptr()
        factor = work + 8 * n_work
        rows = factor + 24 * nH
        idx = rows + 48 * B
        slot = idx + 16 * B
        return work, factor, rows, idx, slot, slot + 2 * B, slot + 3 * B

    work, factor, rows, idx, slot, feasible, pd = addresses()
    others = _library()[2](B, m, Hc.data_ptr(), nH, int(identity), F.data_ptr(), G.data_ptr(), G.shape[0],
                           h.data_ptr(), h.shape[0], tol, tol if check_tol is None else check_tol, work,
                           u.data_ptr(), lam.data_ptr(), idx, slot, feasible, rows, factor, pd, active.data_ptr(),
                           ok.data_ptr())

    def backward(u, lam, ok, G, g, oH, oG, oh):       # G: the backward reads the rows kept in scratch
        _, factor, rows, idx, slot, _, _ = addresses()
        gH, gF, gG, gh = g.new_empty(oH, 2, 2), g.new_empty(B, 2), g.new_empty(oG, m, 2), g.new_empty(oh, m)
        _library()[1](B, m, factor, nH, int(identity), u.data_ptr(), lam.data_ptr(), idx, slot, ok.data_ptr(),
                      rows, g.data_ptr(), gH.data_ptr(), gF.data_ptr(), gG.data_ptr(), gh.data_ptr(), oH, oG, oh)
        return gH, gF, gG, gh

    return Fused(u, lam, active, ok, others, backward)
