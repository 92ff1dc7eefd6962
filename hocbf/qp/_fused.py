"""The fast path's autograd function: one compiled call forward and one backward, for any QP kernel.

:func:`hocbf.qp.solve_qp` sends contiguous CPU float64 problems to a kernel's fused call (``fused_solve`` of
:mod:`hocbf.qp._planar_c` for two controls, of :mod:`hocbf.qp._general_c` for more): the input check, the solve,
the active rows and the final check of ``hocbf.qp.solve._verified`` in one C call, and the gradients in one more,
an input shared by the batch given the sum of its per-instance gradients in C.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from torch.autograd.function import once_differentiable

__all__ = ["Fused", "FusedQP"]


class Fused(NamedTuple):
    """What a kernel's fused call returns (batch ``B``, ``q`` controls, ``m`` rows)."""

    u: torch.Tensor  # (B, q)
    multipliers: torch.Tensor  # (B, m)
    active: torch.Tensor  # (B, m) bool
    ok: torch.Tensor  # (B,) bool: the verified optima
    others: int  # -1: an input not clean; -2: an H not positive definite; else the instances not ok
    backward: Callable[..., tuple]  # (u, multipliers, ok, G, grad_u, oH, oG, oh) -> (gH, gF, gG, gh)


class FusedQP(torch.autograd.Function):
    """``FusedQP.apply(H, F, G, h, solve)``: ``solve(H, F, G, h) -> Fused``, a kernel's fused call on contiguous
    CPU float64 ``H`` (1 or B, q, q) or None for the identity, ``F`` (B, q), ``G`` (1 or B, m, q), ``h``
    (1 or B, m), their shapes checked by the caller. Returns ``(u, multipliers, active, ok, others)`` as in
    :class:`Fused`; only ``u`` is differentiable, and the instances that are not ``ok`` get no gradient (the caller
    uses only the others; the validating path decides those). The backward is first order only: a second
    derivative through it raises (``torch.autograd.function.once_differentiable``) instead of coming back zero.
    """

    @staticmethod
    def forward(ctx, H, F, G, h, solve: Callable[..., Fused]):
        sol = solve(H, F, G, h)
        ctx.save_for_backward(sol.u, sol.multipliers, sol.ok, G)   # version-checked: an in-place edit stops backward
        ctx.kernel = sol.backward
        ctx.lead = (1 if H is None else H.shape[0], G.shape[0], h.shape[0])
        ctx.mark_non_differentiable(sol.multipliers, sol.active, sol.ok)
        return sol.u, sol.multipliers, sol.active, sol.ok, sol.others

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_u, *unused):
        if grad_u is None:
            return None, None, None, None, None
        u, lam, ok, G = ctx.saved_tensors
        gH, gF, gG, gh = ctx.kernel(u, lam, ok, G, grad_u.to(torch.float64).contiguous(), *ctx.lead)
        needs = ctx.needs_input_grad
        return (gH if needs[0] else None, gF if needs[1] else None, gG if needs[2] else None,
                gh if needs[3] else None, None)
