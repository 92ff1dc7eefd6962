"""Small dense linear algebra for batches of tiny matrices.

For ``q <= 3`` the Cholesky factorisation and triangular solves are unrolled into elementwise tensor
operations, which for batches of 2x2 / 3x3 systems is many times faster than the batched LAPACK calls;
larger ``q`` use ``torch.linalg``. Leading dimensions broadcast: ``L`` is (Bh, q, q) and a right-hand side
is (B, q) or (B, m, q) (a stack of ``m`` vectors per instance). ``L = None`` stands for the identity.
"""

from __future__ import annotations

import torch

__all__ = ["UNROLL_MAX", "cholesky", "is_identity", "solve_lower", "solve_upper_t", "spd_solve"]

UNROLL_MAX = 3


def _expand(L: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """View ``L`` (Bh, q, q) so it broadcasts against ``X`` (B, ..., q) over the middle dims."""
    return L.reshape(L.shape[0], *([1] * (X.dim() - 2)), *L.shape[-2:])


def cholesky(H: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Lower Cholesky factor of ``H`` (B, q, q) and a (B,) mask of instances that are positive definite."""
    q = H.shape[-1]
    if q > UNROLL_MAX:
        L, info = torch.linalg.cholesky_ex(H)
        diag2 = L.diagonal(dim1=-2, dim2=-1) ** 2
        scale = H.diagonal(dim1=-2, dim2=-1).abs().amax(-1, keepdim=True)
        return L, (info == 0) & (diag2 > 1e-14 * scale).all(-1)
    tiny = torch.finfo(H.dtype).tiny
    cols: list[list[torch.Tensor | None]] = [[None] * q for _ in range(q)]
    ok = torch.ones(H.shape[:-2], dtype=torch.bool, device=H.device)
    scale = H.diagonal(dim1=-2, dim2=-1).abs().amax(-1)
    for j in range(q):
        d = H[..., j, j]
        for k in range(j):
            d = d - cols[j][k] ** 2
        ok = ok & (d > 1e-14 * scale) & (d > tiny)
        ljj = torch.sqrt(torch.clamp(d, min=tiny))
        cols[j][j] = ljj
        for i in range(j + 1, q):
            s = H[..., i, j]
            for k in range(j):
                s = s - cols[i][k] * cols[j][k]
            cols[i][j] = s / ljj
    zero = torch.zeros_like(H[..., 0, 0])
    L = torch.stack([torch.stack([cols[i][j] if j <= i else zero for j in range(q)], -1) for i in range(q)], -2)
    return L, ok


def is_identity(H: torch.Tensor) -> bool:
    """True for a single (1, q, q) identity matrix (``H = I``: the factor is passed as ``None``)."""
    return H.shape[0] == 1 and torch.equal(H[0], torch.eye(H.shape[-1], dtype=H.dtype, device=H.device))


def solve_lower(L: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``L^{-1} x`` for every vector ``x`` along the last dim of ``X`` (B, q) or (B, m, q)."""
    if L is None:  # H = I
        return X
    q = L.shape[-1]
    if q > UNROLL_MAX:
        if X.dim() == 2:
            return torch.linalg.solve_triangular(L, X.unsqueeze(-1), upper=False).squeeze(-1)
        return torch.linalg.solve_triangular(L, X.mT, upper=False).mT
    Lx = _expand(L, X)
    out: list[torch.Tensor] = []
    for i in range(q):
        acc = X[..., i]
        for j in range(i):
            acc = acc - Lx[..., i, j] * out[j]
        out.append(acc / Lx[..., i, i])
    return torch.stack(out, -1)


def solve_upper_t(L: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``L^{-T} x`` for every vector ``x`` along the last dim of ``X`` (B, q) or (B, m, q)."""
    if L is None:  # H = I
        return X
    q = L.shape[-1]
    if q > UNROLL_MAX:
        if X.dim() == 2:
            return torch.linalg.solve_triangular(L.mT, X.unsqueeze(-1), upper=True).squeeze(-1)
        return torch.linalg.solve_triangular(L.mT, X.mT, upper=True).mT
    Lx = _expand(L, X)
    out: list[torch.Tensor | None] = [None] * q
    for i in reversed(range(q)):
        acc = X[..., i]
        for j in range(i + 1, q):
            acc = acc - Lx[..., j, i] * out[j]
        out[i] = acc / Lx[..., i, i]
    return torch.stack(out, -1)


def spd_solve(K: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve ``K x = b`` for symmetric positive definite ``K`` (B, k, k), ``b`` (B, k)."""
    L, _ = cholesky(K)
    return solve_upper_t(L, solve_lower(L, b))
