"""Implicit differentiation of a QP at its active set, as a ``torch.autograd.Function`` (Amos and Kolter, OptNet, 2017).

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
from torch.autograd.function import once_differentiable

from hocbf.qp._linalg import solve_lower, solve_upper_t, spd_solve

__all__ = ["CoreSolution", "QPFunction", "kkt_backward"]


class CoreSolution(NamedTuple):
    """What a core solver returns to :class:`QPFunction` (batch ``B``, ``q`` controls, ``m`` rows, ``k`` slots).

    Attributes
    ----------
    u : torch.Tensor, shape (B, q)
        The solution (control units).
    multipliers : torch.Tensor, shape (B, m)
        KKT multiplier of each row of ``G u <= h``.
    active_index : torch.Tensor, shape (B, k), int64
        Row indices of the active set; padding entries arbitrary.
    active_mask : torch.Tensor, shape (B, k), bool
        Which entries of ``active_index`` are real rows.
    solved : torch.Tensor, shape (B,), bool
        Where ``u`` is an optimum (gradients flow there; elsewhere they are zero).
    status : torch.Tensor, shape (B,), int64
        A :class:`hocbf.qp.status.Status` code per instance.
    chol : torch.Tensor or None, shape (1 or B, q, q)
        Lower Cholesky factor of ``H``; None for ``H = I``.
    regularize : float
        Relative regularisation of the backward solve (0: the active rows are independent).
    backward : callable or None
        ``grad_u -> (grad_H, grad_F, grad_G, grad_h)`` per instance, used instead of :func:`kkt_backward`;
        None to use :func:`kkt_backward`.
    """

    u: torch.Tensor
    multipliers: torch.Tensor
    active_index: torch.Tensor
    active_mask: torch.Tensor
    solved: torch.Tensor
    status: torch.Tensor
    chol: torch.Tensor | None
    regularize: float
    backward: Callable | None = None


def kkt_backward(L, G, u, lam, idx, amask, solved, grad_u, regularize: float = 0.0):
    """Gradients of ``L`` with respect to ``(H, F, G, h)`` given ``grad_u = dL/du``.

    Uses the Schur complement of the KKT matrix with ``H = L L^T``: with ``y = L^{-1} g`` and the active
    rows whitened, ``W_A = G_A L^{-T}`` (scaled to unit rows), ``(W_A W_A^T) dlam = -W_A y`` and
    ``dx = -L^{-T} (y + W_A^T dlam)``.

    Parameters
    ----------
    L : torch.Tensor or None, shape (1 or B, q, q)
        Lower Cholesky factor of ``H`` (``None``: ``H = I``).
    G : torch.Tensor, shape (1 or B, m, q)
    u : torch.Tensor, shape (B, q)
    lam : torch.Tensor, shape (B, m)
    idx, amask : torch.Tensor, shape (B, k)
        Active rows (indices into ``G``) and which slots are real.
    solved : torch.Tensor, shape (B,), bool
        Instances whose gradient is propagated (others get zero).
    grad_u : torch.Tensor, shape (B, q)
    regularize : float
        ``> 0`` adds ``regularize * I`` to the (unit-diagonal) Gram matrix of the active rows and refines
        twice against the unregularised system; needed when active rows may be linearly dependent.

    Returns
    -------
    tuple of torch.Tensor
        ``grad_H`` (B, q, q), ``grad_F`` (B, q), ``grad_G`` (B, m, q), ``grad_h`` (B, m), per instance.
    """
    B, q = u.shape
    k = idx.shape[1]
    g = grad_u * solved.unsqueeze(-1)
    y = solve_lower(L, g)
    if k:
        Gs = torch.gather(G.expand(B, -1, -1), 1, idx.unsqueeze(-1).expand(B, k, q))
        Ws = solve_lower(L, Gs)
        norms = torch.linalg.vector_norm(Ws, dim=-1)
        live = amask & (norms > 0)
        scale = norms + (~live)  # 1 on padding slots
        Ws = Ws * (live / scale).unsqueeze(-1)
        K0 = Ws @ Ws.mT + torch.diag_embed((~live).to(u.dtype))
        rhs = (Ws @ y.unsqueeze(-1)).squeeze(-1)
        if regularize > 0:
            K = K0 + regularize * torch.eye(k, dtype=u.dtype, device=u.device)
            t = spd_solve(K, rhs)
            for _ in range(2):
                t = t + spd_solve(K, rhs - (K0 @ t.unsqueeze(-1)).squeeze(-1))
        else:
            t = spd_solve(K0, rhs)
        t = t * live
        dx = -solve_upper_t(L, y - (Ws.mT @ t.unsqueeze(-1)).squeeze(-1))
        dlam = u.new_zeros(B, G.shape[-2]).scatter_add_(1, idx, -t / scale)
    else:
        dx = -solve_upper_t(L, y)
        dlam = u.new_zeros(B, G.shape[-2])
    grad_F = dx
    grad_h = -dlam
    grad_G = dlam.unsqueeze(-1) * u.unsqueeze(1) + lam.unsqueeze(-1) * dx.unsqueeze(1)
    outer = dx.unsqueeze(-1) * u.unsqueeze(1)
    grad_H = 0.5 * (outer + outer.mT)
    return grad_H, grad_F, grad_G, grad_h


def _reduce(grad: torch.Tensor, lead: int) -> torch.Tensor:
    """Sum a per-instance gradient over the batch where the input was broadcast (leading size 1)."""
    if lead == 1 and grad.shape[0] != 1:
        return grad.sum(0, keepdim=True)
    return grad


class QPFunction(torch.autograd.Function):
    """``u = argmin 1/2 u^T H u + F^T u  s.t.  G u <= h`` with the implicit KKT backward.

    ``QPFunction.apply(H, F, G, h, solver)`` with canonical shapes ``H`` (1 or B, q, q) symmetric positive
    definite, ``F`` (B, q), ``G`` (1 or B, m, q), ``h`` (1 or B, m), and ``solver`` a callable
    ``(H, F, G, h) -> CoreSolution``. Returns ``(u, multipliers, active_index, active_mask, status)``; only
    ``u`` is differentiable, to first order: a second derivative through the backward raises
    (``torch.autograd.function.once_differentiable``) instead of coming back incomplete.
    """

    @staticmethod
    def forward(ctx, H, F, G, h, solver: Callable[..., CoreSolution]):
        """Solve the batch with ``solver`` and keep what the backward pass needs.

        Parameters
        ----------
        ctx : torch.autograd.function.FunctionCtx
            The autograd context (passed by ``apply``).
        H : torch.Tensor, shape (1 or B, q, q)
            Symmetric positive definite cost matrix.
        F : torch.Tensor, shape (B, q)
            Linear cost.
        G : torch.Tensor, shape (1 or B, m, q)
            Row coefficients of ``G u <= h``.
        h : torch.Tensor, shape (1 or B, m)
            Right-hand sides of ``G u <= h``.
        solver : callable
            ``(H, F, G, h) -> CoreSolution``.

        Returns
        -------
        tuple of torch.Tensor
            ``(u, multipliers, active_index, active_mask, status)`` as in :class:`CoreSolution`; only ``u`` is
            differentiable.
        """
        sol = solver(H, F, G, h)
        ctx.lead = (H.shape[0], G.shape[0], h.shape[0])
        ctx.custom = sol.backward
        if sol.backward is None:
            ctx.save_for_backward(G, sol.chol, sol.u, sol.multipliers, sol.active_index, sol.active_mask, sol.solved)
            ctx.regularize = sol.regularize
        ctx.mark_non_differentiable(sol.multipliers, sol.active_index, sol.active_mask, sol.status)
        return sol.u, sol.multipliers, sol.active_index, sol.active_mask, sol.status

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_u, *unused):
        """Gradients with respect to ``(H, F, G, h)`` from ``grad_u`` (the solver gets none).

        Parameters
        ----------
        ctx : torch.autograd.function.FunctionCtx
            The context filled by :meth:`forward`.
        grad_u : torch.Tensor or None, shape (B, q)
            ``dL/du``; None gives no gradients.
        *unused
            Gradients of the non-differentiable outputs (ignored).

        Returns
        -------
        tuple
            ``(grad_H, grad_F, grad_G, grad_h, None)``, each None where its input needs no gradient; inputs
            broadcast over the batch get the sum over the batch.
        """
        if grad_u is None:
            return None, None, None, None, None
        if ctx.custom is not None:
            gH, gF, gG, gh = ctx.custom(grad_u)
        else:
            G, L, u, lam, idx, amask, solved = ctx.saved_tensors
            gH, gF, gG, gh = kkt_backward(L, G, u, lam, idx, amask, solved, grad_u, ctx.regularize)
        needs = ctx.needs_input_grad
        nH, nG, nh = ctx.lead
        return (
            _reduce(gH, nH) if needs[0] else None,
            gF if needs[1] else None,
            _reduce(gG, nG) if needs[2] else None,
            _reduce(gh, nh) if needs[3] else None,
            None,
        )
