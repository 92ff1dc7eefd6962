"""Change of variables ``v = L^T u`` (``H = L L^T``) that turns the QP into a Euclidean projection.

``min 1/2 u^T H u + F^T u  s.t.  G u <= h`` becomes ``min 1/2 ||v - v0||^2  s.t.  Wn v <= hn`` with
``v0 = -L^{-1} F``, rows ``w_i = L^{-1} g_i`` scaled to unit length (``Wn``, ``hn = h / ||w_i||``), so every
tolerance below is a distance in the metric of ``H`` and is invariant to the scale of each row.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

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


def whiten(L: torch.Tensor, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor, tol: float) -> Whitened:
    """Whiten and normalise (trusted inputs).

    Parameters
    ----------
    L : torch.Tensor, shape (Bh, q, q)
        Lower Cholesky factor of ``H`` (``Bh`` is 1 or B).
    F : torch.Tensor, shape (B, q)
    G : torch.Tensor, shape (Bg, m, q)
    h : torch.Tensor, shape (Bh2, m)
        ``+inf`` marks a row that is absent.
    tol : float
        Relative tolerance; rows shorter than ``tol`` times the longest row are treated as zero.
    """
    v0 = -torch.linalg.solve_triangular(L, F.unsqueeze(-1), upper=False).squeeze(-1)
    W = torch.linalg.solve_triangular(L, G.mT, upper=False).mT
    norms = torch.linalg.vector_norm(W, dim=-1)
    longest = norms.amax(dim=-1, keepdim=True) if norms.shape[-1] else norms
    nonzero = (norms > tol * longest) & (norms > torch.finfo(norms.dtype).tiny)
    finite = torch.isfinite(h)
    usable = nonzero & finite
    safe = torch.where(nonzero, norms, torch.ones_like(norms))
    Wn = torch.where(nonzero.unsqueeze(-1), W / safe.unsqueeze(-1), torch.zeros_like(W))
    hn = torch.where(usable, h / safe, torch.zeros_like(h)) if h.numel() else h
    h_finite = torch.where(finite, h, torch.zeros_like(h))
    hscale = h_finite.abs().amax(dim=-1, keepdim=True) if h.shape[-1] else h_finite
    bad = (~nonzero) & finite & (h_finite < -tol * hscale)
    zero_row_violated = bad.any(dim=-1).expand(F.shape[0]) if bad.shape[-1] else F.new_zeros(F.shape[0], dtype=bool)
    return Whitened(v0, Wn, hn, safe, usable, zero_row_violated)


def unwhiten(L: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``u = L^{-T} v`` for ``v`` of shape (B, q)."""
    return torch.linalg.solve_triangular(L.mT, v.unsqueeze(-1), upper=True).squeeze(-1)
