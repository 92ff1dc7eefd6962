"""The two-control forward pass compiled from ``planar_kernel.c`` (CPU, float64), called through ctypes.

Same method, tie rule and outputs as :func:`hocbf.qp.planar.solve_planar`, one instance at a time in a C loop
instead of ~150 batched tensor operations: at BarrierNet batch sizes the torch version is bound by operator
dispatch, the C loop by arithmetic. The library is compiled on first use with the project's cached builder
(:func:`hocbf._compiled.build_library`); without a C compiler, or with ``HOCBF_QP_KERNEL=torch`` in the
environment, :func:`available` is False and the torch version runs instead.
"""

from __future__ import annotations

import ctypes
import os
from functools import lru_cache
from pathlib import Path

import torch

from hocbf.errors import NotPositiveDefiniteError
from hocbf.qp._validate import MESSAGES, format_indices
from hocbf.qp.planar import PlanarSolution

__all__ = ["available", "solve_planar_c", "planar_backward_c"]

_SOURCE = Path(__file__).with_name("planar_kernel.c")
_P = ctypes.c_void_p
_I = ctypes.c_int64


@lru_cache(maxsize=1)
def _library():
    """The loaded ``(solve, backward)`` kernels, or None when it cannot be built (no compiler) or is switched off."""
    if os.environ.get("HOCBF_QP_KERNEL", "c").lower() == "torch":
        return None
    from hocbf._compiled import build_library, compiler_available

    if not compiler_available():
        return None
    # no -ffast-math: the selection compares excesses at the ulp level
    lib = ctypes.CDLL(str(build_library(_SOURCE.read_text(), "hocbf_planar", flags=("-O2",))))
    solve, backward = lib.hocbf_planar_solve, lib.hocbf_planar_backward
    solve.restype = backward.restype = ctypes.c_int
    solve.argtypes = [_I, _I, _P, _I, ctypes.c_int, _P, _P, _I, _P, _I, ctypes.c_double, _P,
                      _P, _P, _P, _P, _P, _P, _P, _P]
    backward.argtypes = [_I, _I, _P, _I, ctypes.c_int, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P]
    return solve, backward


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
    B, m = F.shape[0], G.shape[-2]
    identity = H is None
    Hc = F.new_zeros(1, 2, 2) if identity else H.contiguous()
    Fc, Gc, hc = F.contiguous(), G.contiguous(), h.contiguous()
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


def planar_backward_c(sol: PlanarSolution, solved: torch.Tensor, grad_u: torch.Tensor, m: int):
    """:func:`hocbf.qp.planar.planar_backward` in C for a :func:`solve_planar_c` solution."""
    fn = _library()[1]
    B = sol.u.shape[0]
    g = grad_u.to(torch.float64).contiguous()
    gH, gF, gG, gh = g.new_empty(B, 2, 2), g.new_empty(B, 2), g.new_empty(B, m, 2), g.new_empty(B, m)
    factor, identity = sol.factor
    fn(B, m, factor.data_ptr(), factor.shape[0], int(identity), sol.u.data_ptr(), sol.multipliers.data_ptr(),
       sol.active_index.data_ptr(), sol.active_mask.data_ptr(), solved.contiguous().data_ptr(), sol.rows.data_ptr(),
       g.data_ptr(), gH.data_ptr(), gF.data_ptr(), gG.data_ptr(), gh.data_ptr())
    return gH, gF, gG, gh
