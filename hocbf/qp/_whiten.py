"""Change of variables ``v = L^T u`` (``H = L L^T``) that turns the QP into a Euclidean projection.

``min 1/2 u^T H u + F^T u  s.t.  G u <= h`` becomes ``min 1/2 ||v - v0||^2  s.t.  Wn v <= hn`` with
``v0 = -L^{-1} F``, rows ``w_i = L^{-1} g_i`` scaled to unit length (``Wn``, ``hn = h / ||w_i||``), so every
tolerance below is a distance in the metric of ``H`` and is invariant to the scale of each row.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from hocbf.qp._linalg import solve_lower, solve_upper_t

__all__ = ["Whitened", "whiten", "unwhiten", "default_tol"]


class Whitened(NamedTuple):
    """The projection problem; leading dims broadcast against the batch ``B``."""

    v0: torch.Tensor  # (B, q) unconstrained minimiser in v-space
    Wn: torch.Tensor  # (Bw, m, q) unit rows (zero for unusable rows)
    hn: torch.Tensor  # (Bh, m) scaled right-hand sides (zero for unusable rows)
    norms: torch.Tensor  # (Bw, m) ||L^{-1} g_i|| (one for unusable rows)
    usable: torch.Tensor  # (Bu, m) bool: row can be active (non-zero and finite h)
    zero_row_violated: torch.Tensor  # (B,) bool: a zero row with h < 0 makes the instance infeasible


def default_tol(dtype: torch.dtype) -> float:
    """Relative tolerance used for feasibility, dual feasibility and degeneracy: ``1000 * eps``."""
    return 1e3 * torch.finfo(dtype).eps


def rounding_tol(tol: float, dtype: torch.dtype) -> float:
    """The relative tolerance of the closed forms' dual and degeneracy tests: ``min(tol, default_tol(dtype))``.

    A ``tol`` looser than the default loosens the primal test only; the dual and degeneracy tests stay at the
    rounding level, or a loose ``tol`` would accept a wrongly active row (a multiplier as large as the point) or
    drop a vertex of nearly parallel rows. The C kernel of the two-control method applies the same rule.
    """
    return min(tol, default_tol(dtype))


def whiten(L: torch.Tensor, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor) -> Whitened:
    """Whiten and normalise (trusted inputs).

    Parameters
    ----------
    L : torch.Tensor or None, shape (Bh, q, q)
        Lower Cholesky factor of ``H`` (``Bh`` is 1 or B); ``None`` for ``H = I``.
    F : torch.Tensor, shape (B, q)
    G : torch.Tensor, shape (Bg, m, q)
    h : torch.Tensor, shape (Bh2, m)
        ``+inf`` marks a row that is absent.
    """
    v0 = -solve_lower(L, F)  # no-ops for H = I (the BarrierNet default)
    W = solve_lower(L, G)
    norms = torch.linalg.vector_norm(W, dim=-1)
    m = norms.shape[-1]
    nonzero = norms > torch.finfo(norms.dtype).tiny  # each row is normalised by its own norm: only zero rows drop
    usable = nonzero & torch.isfinite(h)
    safe = torch.where(nonzero, norms, torch.ones_like(norms))
    Wn = W * (nonzero / safe).unsqueeze(-1)
    if bool(usable.all()):
        hn = h / safe
    else:
        hn = torch.where(usable, h / safe, torch.zeros_like(h))
    zero_row_violated = F.new_zeros(F.shape[0], dtype=torch.bool)
    if m and not bool(nonzero.all()):  # rows 0 u <= h: feasible iff h >= 0, whatever the other rows' scale
        zero_row_violated = ((~nonzero) & (h < 0)).any(dim=-1).expand(F.shape[0])
    return Whitened(v0, Wn, hn, safe, usable, zero_row_violated)


def unwhiten(L: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``u = L^{-T} v`` for ``v`` of shape (B, q)."""
    return solve_upper_t(L, v)
