"""Implicit differentiation of a QP at its active set, as a ``torch.autograd.Function`` (DESIGN 3.3).

At a solution ``u`` with active rows ``A`` and multipliers ``lam`` the KKT system is
``H u + F + G_A^T lam_A = 0``, ``G_A u = h_A``. For an upstream gradient ``g = dL/du`` solve

``[[H, G_A^T], [G_A, 0]] [dx; dlam] = [-g; 0]``

and read off ``dL/dF = dx``, ``dL/dh_A = -dlam``, ``dL/dG = dlam u^T + lam dx^T``,
``dL/dH = (dx u^T + u dx^T) / 2``. Inputs that were broadcast over the batch (leading size 1) receive the
**sum** of the per-instance gradients. Instances that were not solved (infeasible) get zero gradient.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

__all__ = ["CoreSolution", "QPFunction", "kkt_backward"]


class CoreSolution(NamedTuple):
    """What a core solver returns to :class:`QPFunction` (batch ``B``, ``k`` active slots)."""

    u: torch.Tensor  # (B, q)
    multipliers: torch.Tensor  # (B, m)
    active_index: torch.Tensor  # (B, k) int64 row indices, padding entries arbitrary
    active_mask: torch.Tensor  # (B, k) bool
    solved: torch.Tensor  # (B,) bool: u is an optimum (gradients flow)
    status: torch.Tensor  # (B,) int64
    regularize: float  # relative regularisation of the backward KKT solve (0 for independent active rows)


def kkt_backward(H, G, u, lam, idx, amask, solved, grad_u, regularize: float = 0.0):
    """Gradients of ``L`` with respect to ``(H, F, G, h)`` given ``grad_u = dL/du``.

    Parameters
    ----------
    H : torch.Tensor, shape (1 or B, q, q)
    G : torch.Tensor, shape (1 or B, m, q)
    u : torch.Tensor, shape (B, q)
    lam : torch.Tensor, shape (B, m)
    idx, amask : torch.Tensor, shape (B, k)
        Active rows (indices into ``G``) and which slots are real.
    solved : torch.Tensor, shape (B,), bool
    grad_u : torch.Tensor, shape (B, q)
    regularize : float
        ``> 0`` adds ``-regularize`` on the multiplier block (rows scaled to unit norm) and refines twice
        against the unregularised system; use it when active rows may be linearly dependent.

    Returns
    -------
    tuple of torch.Tensor
        ``grad_H`` (B, q, q), ``grad_F`` (B, q), ``grad_G`` (B, m, q), ``grad_h`` (B, m), per instance.
    """
    B, q = u.shape
    k = idx.shape[1]
    Gb = G.expand(B, -1, -1)
    Gs = torch.gather(Gb, 1, idx.unsqueeze(-1).expand(B, k, q))
    norms = torch.linalg.vector_norm(Gs, dim=-1)
    live = amask & (norms > 0)
    scale = torch.where(live, norms, torch.ones_like(norms))
    Gs = torch.where(live.unsqueeze(-1), Gs / scale.unsqueeze(-1), torch.zeros_like(Gs))
    Hb = H.expand(B, q, q)
    hscale = torch.linalg.matrix_norm(Hb).reshape(B, 1)
    corner0 = torch.diag_embed((~live).to(u.dtype))
    K0 = torch.cat((torch.cat((Hb, Gs.mT), -1), torch.cat((Gs, corner0), -1)), 1)
    g = torch.where(solved.unsqueeze(-1), grad_u, torch.zeros_like(grad_u))
    rhs = torch.cat((-g, g.new_zeros(B, k)), 1).unsqueeze(-1)
    if regularize > 0 and k:
        shift = torch.cat((u.new_zeros(B, q), live.to(u.dtype) * regularize * hscale), 1)
        K = K0 - torch.diag_embed(shift)
        LU, piv = torch.linalg.lu_factor(K)
        sol = torch.linalg.lu_solve(LU, piv, rhs)
        for _ in range(2):
            sol = sol + torch.linalg.lu_solve(LU, piv, rhs - K0 @ sol)
    else:
        sol = torch.linalg.solve(K0, rhs)
    sol = sol.squeeze(-1)
    dx = sol[:, :q]
    dl = torch.where(live, sol[:, q:] / scale, torch.zeros_like(scale))
    dlam = u.new_zeros(B, G.shape[-2]).scatter_add_(1, idx, dl)
    grad_F = dx
    grad_h = -dlam
    grad_G = dlam.unsqueeze(-1) * u.unsqueeze(1) + lam.unsqueeze(-1) * dx.unsqueeze(1)
    outer = dx.unsqueeze(-1) * u.unsqueeze(1)
    grad_H = 0.5 * (outer + outer.mT)
    return grad_H, grad_F, grad_G, grad_h


def _reduce(grad: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Sum a per-instance gradient over the batch where ``like`` was broadcast (leading size 1)."""
    if like.shape[0] == 1 and grad.shape[0] != 1:
        return grad.sum(0, keepdim=True)
    return grad


class QPFunction(torch.autograd.Function):
    """``u = argmin 1/2 u^T H u + F^T u  s.t.  G u <= h`` with the implicit KKT backward.

    ``QPFunction.apply(H, F, G, h, solver)`` with canonical shapes ``H`` (1 or B, q, q) symmetric positive
    definite, ``F`` (B, q), ``G`` (1 or B, m, q), ``h`` (1 or B, m), and ``solver`` a callable
    ``(H, F, G, h) -> CoreSolution``. Returns ``(u, multipliers, active_index, active_mask, status)``; only
    ``u`` is differentiable.
    """

    @staticmethod
    def forward(ctx, H, F, G, h, solver: Callable[..., CoreSolution]):
        sol = solver(H, F, G, h)
        ctx.save_for_backward(H, G, h, sol.u, sol.multipliers, sol.active_index, sol.active_mask, sol.solved)
        ctx.regularize = sol.regularize
        ctx.mark_non_differentiable(sol.multipliers, sol.active_index, sol.active_mask, sol.status)
        return sol.u, sol.multipliers, sol.active_index, sol.active_mask, sol.status

    @staticmethod
    def backward(ctx, grad_u, *unused):
        H, G, h, u, lam, idx, amask, solved = ctx.saved_tensors
        if grad_u is None:
            return None, None, None, None, None
        gH, gF, gG, gh = kkt_backward(H, G, u, lam, idx, amask, solved, grad_u, ctx.regularize)
        needs = ctx.needs_input_grad
        return (
            _reduce(gH, H) if needs[0] else None,
            gF if needs[1] else None,
            _reduce(gG, G) if needs[2] else None,
            _reduce(gh, h) if needs[3] else None,
            None,
        )
