"""Stateless BarrierNet QP: ``u* = argmin 1/2 (u - u_ref)^T H (u - u_ref)  s.t.  A u + c >= 0, lo <= u <= hi``."""

from __future__ import annotations

from typing import NamedTuple

import torch

from hocbf.errors import ShapeError
from hocbf.qp import solve_qp

__all__ = ["BarrierOutput", "barrier_qp"]


class BarrierOutput(NamedTuple):
    """Result of :func:`barrier_qp` / :class:`hocbf.nn.BarrierLayer` (batch ``B``, ``q`` controls, ``r`` rows).

    Attributes
    ----------
    u : torch.Tensor, shape (B, q)
        Safe control, differentiable with respect to everything it was computed from.
    status : torch.Tensor, shape (B,), int64
        :class:`hocbf.qp.Status` per instance.
    active : torch.Tensor, shape (B, r), bool
        Rows in the active set.
    multipliers : torch.Tensor, shape (B, r)
        Lagrange multipliers of the rows (``>= 0``).
    margins : torch.Tensor, shape (B, r)
        ``A u + c`` at the solution (``>= 0`` up to rounding when the instance is feasible); differentiable.
    slack : torch.Tensor, shape (B, r)
        Elastic slack of relaxed instances (zero elsewhere).
    """

    u: torch.Tensor
    status: torch.Tensor
    active: torch.Tensor
    multipliers: torch.Tensor
    margins: torch.Tensor
    slack: torch.Tensor


def barrier_qp(u_ref, A, c, H=None, lo=None, hi=None, *, method: str = "auto", infeasible: str = "relax",
               relax_weight: float = 1e6, solve_dtype: torch.dtype | None = None) -> BarrierOutput:
    """Project a reference control onto the safe set of CBF rows ``A u + c >= 0`` (paper eq. 9-10).

    Solves ``min 1/2 u^T H u + F^T u`` with ``F = -H u_ref``, ``G = -A``, ``h = c`` via
    :func:`hocbf.qp.solve_qp`, with its implicit KKT gradient.

    Parameters
    ----------
    u_ref : torch.Tensor, shape (B, q)
        Reference control (e.g. the network's head).
    A : torch.Tensor, shape (B, r, q)
        Row coefficients ``L_g L_f^{m-1} b`` (or broadcast, shape (r, q)).
    c : torch.Tensor, shape (B, r)
        Row offsets (or shape (r,)).
    H : torch.Tensor, optional, shape (q, q) or (B, q, q)
        Positive definite weight; identity by default.
    lo, hi : torch.Tensor, optional, shape (q,) or (B, q)
        Control bounds.
    method, infeasible, relax_weight, solve_dtype
        As in :func:`hocbf.qp.solve_qp`; here ``infeasible`` defaults to ``"relax"`` (training must not stop).

    Returns
    -------
    BarrierOutput

    Examples
    --------
    >>> import torch
    >>> out = barrier_qp(torch.tensor([[1.0, 1.0]]), torch.tensor([[[-1.0, -1.0]]]), torch.tensor([[1.0]]))
    >>> out.u
    tensor([[0.5000, 0.5000]])
    """
    if not isinstance(u_ref, torch.Tensor) or u_ref.dim() not in (1, 2):
        raise ShapeError(f"u_ref must be a tensor of shape (q,) or (B, q), got {getattr(u_ref, 'shape', type(u_ref))}")
    q = u_ref.shape[-1]
    A = torch.as_tensor(A, dtype=u_ref.dtype, device=u_ref.device)
    c = torch.as_tensor(c, dtype=u_ref.dtype, device=u_ref.device)
    if A.dim() not in (2, 3) or A.shape[-1] != q:
        raise ShapeError(f"A must have shape (r, {q}) or (B, r, {q}) to match u_ref, got {tuple(A.shape)}")
    if c.shape[-1:] != A.shape[-2:-1]:
        raise ShapeError(f"c must have shape ({A.shape[-2]},) or (B, {A.shape[-2]}) to match A, got {tuple(c.shape)}")
    if H is None:
        F = -u_ref
    else:
        H = torch.as_tensor(H, dtype=u_ref.dtype, device=u_ref.device)
        if H.shape[-2:] != (q, q):
            raise ShapeError(f"H must have shape ({q}, {q}) or (B, {q}, {q}), got {tuple(H.shape)}")
        F = -(H @ u_ref.unsqueeze(-1)).squeeze(-1)
    res = solve_qp(H, F, -A, c, lo=lo, hi=hi, method=method, infeasible=infeasible, relax_weight=relax_weight,
                   solve_dtype=solve_dtype)
    margins = (A @ res.u.unsqueeze(-1)).squeeze(-1) + c
    return BarrierOutput(res.u, res.status, res.active, res.multipliers, margins, res.slack)
