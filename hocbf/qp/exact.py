"""Exact QP solution for up to three controls by enumerating active sets (DESIGN 3.3).

In whitened coordinates (see :mod:`hocbf.qp._whiten`) the QP is the Euclidean projection of ``v0`` onto
``{v : Wn v <= hn}``. Its solution is the equality-constrained projection onto the rows of some active set
``S`` of at most ``q`` linearly independent rows. Every ``S`` with ``|S| <= q`` is a candidate, computed in
closed form (geometric formulas that keep the conditioning of nearly parallel rows at ``1/sin(angle)``):

* ``|S| = 0``: ``v = v0``;
* ``|S| = 1``: projection onto the hyperplane;
* ``|S| = q``: the vertex ``Wn_S v = hn_S`` by Cramer's rule (cross products for ``q = 3``);
* ``|S| = 2, q = 3``: projection onto the line of intersection of two planes.

A candidate is *primal feasible* when every row holds to ``tol * (|hn_j| + ||v||)``, *dual feasible* when its
multipliers are ``>= -tol`` (scaled by the distance moved over the candidate's determinant). The solution is
the first candidate that is both (candidates are ordered by the size of ``S``, so ties at degenerate vertices
and weakly active rows go to the smallest active set); if rounding leaves none, the primal-feasible candidate
closest to ``v0``. No primal-feasible candidate means the QP is infeasible. Everything is vectorised over the
batch with no data-dependent branches.
"""

from __future__ import annotations

import itertools
from functools import lru_cache
from typing import NamedTuple

import torch

from hocbf.qp._whiten import Whitened, unwhiten, whiten

__all__ = ["MAX_EXACT_CONTROLS", "ExactSolution", "solve_exact", "n_candidates"]

MAX_EXACT_CONTROLS = 3
_CHUNK_ELEMENTS = 1 << 21  # candidates x rows x batch handled per chunk (bounds memory at large batch)


class ExactSolution(NamedTuple):
    """Output of :func:`solve_exact` (batch ``B``, ``q`` controls, ``m`` rows)."""

    u: torch.Tensor  # (B, q)
    multipliers: torch.Tensor  # (B, m), original row scaling
    active_index: torch.Tensor  # (B, q) int64 row indices of the active set, padded with 0
    active_mask: torch.Tensor  # (B, q) bool, which entries of active_index are real
    feasible: torch.Tensor  # (B,) bool


@lru_cache(maxsize=64)
def _subsets(m: int, k: int) -> tuple[tuple[int, ...], ...]:
    return tuple(itertools.combinations(range(m), k))


def n_candidates(q: int, m: int) -> int:
    """Number of active sets enumerated for ``q`` controls and ``m`` rows."""
    return sum(len(_subsets(m, k)) for k in range(min(q, m) + 1))


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(a, b, dim=-1)


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _safe(det: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    return torch.where(ok, det, torch.ones_like(det))


def _candidates(k: int, q: int, v0, Wn, hn, usable, idx, tol):
    """Candidate points ``v`` (B, C, q), multipliers (B, C, k), validity (B, C), dual scale (B, C)."""
    B = v0.shape[0]
    if k == 0:
        v = v0.unsqueeze(1)
        return v, v0.new_zeros(B, 1, 0), v0.new_ones(B, 1, dtype=torch.bool), v0.new_ones(B, 1)
    w = [Wn[:, idx[:, j], :] for j in range(k)]  # each (Bw, C, q)
    b = [hn[:, idx[:, j]] for j in range(k)]  # each (Bh, C)
    ok = usable[:, idx[:, 0]]
    for j in range(1, k):
        ok = ok & usable[:, idx[:, j]]
    x0 = v0.unsqueeze(1)  # (B, 1, q)
    if k == 1:
        r = _dot(w[0], x0) - b[0]  # (B, C)
        v = x0 - r.unsqueeze(-1) * w[0]
        lam = r.unsqueeze(-1)
        det = torch.ones_like(r)
    elif k == 2 and q == 2:
        (a0, a1), (c0, c1) = w[0].unbind(-1), w[1].unbind(-1)
        det = a0 * c1 - a1 * c0
        ok = ok & (det.abs() > tol)
        d = _safe(det, ok)
        v = torch.stack(((b[0] * c1 - b[1] * a1) / d, (a0 * b[1] - c0 * b[0]) / d), dim=-1)
        e0, e1 = (x0 - v).unbind(-1)
        lam = torch.stack(((e0 * c1 - e1 * c0) / d, (a0 * e1 - a1 * e0) / d), dim=-1)
    elif k == 2 and q == 3:
        n = _cross(w[0], w[1])
        nn = _dot(n, n)
        det = nn.sqrt()
        ok = ok & (det > tol)
        nn = _safe(nn, ok).unsqueeze(-1)
        p = _cross(b[0].unsqueeze(-1) * w[1] - b[1].unsqueeze(-1) * w[0], n) / nn
        v = p + n * (_dot(n, x0 - p).unsqueeze(-1) / nn)
        e = x0 - v
        lam = torch.stack((_dot(_cross(e, w[1]), n), _dot(_cross(w[0], e), n)), dim=-1) / nn
    elif k == 3 and q == 3:
        c12, c20, c01 = _cross(w[1], w[2]), _cross(w[2], w[0]), _cross(w[0], w[1])
        det = _dot(w[0], c12)
        ok = ok & (det.abs() > tol)
        d = _safe(det, ok).unsqueeze(-1)
        v = (b[0].unsqueeze(-1) * c12 + b[1].unsqueeze(-1) * c20 + b[2].unsqueeze(-1) * c01) / d
        e = x0 - v
        lam = torch.stack((_dot(e, c12), _dot(e, c20), _dot(e, c01)), dim=-1) / d
    else:  # pragma: no cover - guarded by solve_exact
        raise AssertionError(f"no closed form for k={k}, q={q}")
    v = torch.where(ok.unsqueeze(-1), v, x0.expand_as(v))
    lam = torch.where(ok.unsqueeze(-1), lam, torch.zeros_like(lam))
    return v, lam, ok.expand(B, -1), det.abs().expand(B, -1)


def _select(wh: Whitened, tables, tol: float):
    """Pick the solution candidate for each instance of one chunk."""
    v0, Wn, hn, usable = wh.v0, wh.Wn, wh.hn, wh.usable
    B, q = v0.shape
    vs, lams, primal, dual, dist = [], [], [], [], []
    v0n = torch.linalg.vector_norm(v0, dim=-1, keepdim=True)  # (B, 1)
    for k, idx in enumerate(tables):
        v, lam, ok, det = _candidates(k, q, v0, Wn, hn, usable, idx, tol)
        slack = v @ Wn.mT - hn.unsqueeze(1)  # (B, C, m): row value minus bound, <= 0 when satisfied
        vn = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
        thresh = tol * (hn.abs().unsqueeze(1) + vn)
        good = (slack <= thresh) | ~usable.unsqueeze(1)
        p = ok & good.all(dim=-1)
        moved = torch.linalg.vector_norm(v - v0.unsqueeze(1), dim=-1)
        dscale = tol * (v0n + vn.squeeze(-1) + moved) / torch.clamp(det, min=tol)
        d = (lam >= -dscale.unsqueeze(-1)).all(dim=-1) if k else torch.ones_like(p)
        lam_pad = torch.nn.functional.pad(lam, (0, q - k))
        vs.append(v), lams.append(lam_pad), primal.append(p), dual.append(p & d), dist.append(moved)
    V, LAM = torch.cat(vs, 1), torch.cat(lams, 1)
    P, KKT, rho = torch.cat(primal, 1), torch.cat(dual, 1), torch.cat(dist, 1)
    first_kkt = torch.argmax(KKT.to(torch.int8), dim=1)  # first True: smallest active set
    closest = torch.argmin(torch.where(P, rho, torch.full_like(rho, float("inf"))), dim=1)
    choice = torch.where(KKT.any(dim=1), first_kkt, closest)
    rows = torch.arange(B, device=v0.device)
    feasible = P.any(dim=1) & ~wh.zero_row_violated
    v = torch.where(feasible.unsqueeze(-1), V[rows, choice], v0)
    return v, LAM[rows, choice], choice, feasible


def _tables(q: int, m: int, device) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """Index tables per active-set size and the padded (C, q) table of all candidates."""
    per_k, flat, mask = [], [], []
    for k in range(min(q, m) + 1):
        subsets = _subsets(m, k)
        per_k.append(torch.tensor(subsets, dtype=torch.long, device=device).reshape(len(subsets), k))
        for s in subsets:
            flat.append(list(s) + [0] * (q - k))
            mask.append([True] * k + [False] * (q - k))
    return per_k, torch.tensor(flat, dtype=torch.long, device=device), torch.tensor(mask, device=device)


def _rows(t: torch.Tensor, sl: slice) -> torch.Tensor:
    return t if t.shape[0] == 1 else t[sl]


def solve_exact(L: torch.Tensor, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor, tol: float) -> ExactSolution:
    """Solve a batch of QPs with ``q <= 3`` exactly (trusted, canonical inputs).

    Parameters
    ----------
    L : torch.Tensor, shape (1 or B, q, q)
        Lower Cholesky factor of ``H``.
    F : torch.Tensor, shape (B, q)
    G : torch.Tensor, shape (1 or B, m, q)
    h : torch.Tensor, shape (1 or B, m)
        ``+inf`` entries are absent rows.
    tol : float
        Relative tolerance (see :func:`hocbf.qp._whiten.default_tol`).

    Returns
    -------
    ExactSolution
    """
    B, q = F.shape
    m = G.shape[-2]
    if q > MAX_EXACT_CONTROLS:
        raise ValueError(f"the exact method handles at most {MAX_EXACT_CONTROLS} controls, got {q}")
    per_k, flat, mask = _tables(q, m, F.device)
    C = flat.shape[0]
    chunk = max(1, _CHUNK_ELEMENTS // max(1, C * max(m, 1)))
    vs, lams, choices, feas = [], [], [], []
    for start in range(0, B, chunk):
        sl = slice(start, min(B, start + chunk))
        wh = whiten(_rows(L, sl), F[sl], _rows(G, sl), _rows(h, sl), tol)
        v, lam, choice, feasible = _select(wh, per_k, tol)
        idx = flat[choice]
        scale = torch.gather(wh.norms.expand(v.shape[0], -1), 1, idx)
        vs.append(v), lams.append(lam / scale), choices.append(choice), feas.append(feasible)
    v, lam, choice, feasible = (torch.cat(t, 0) for t in (vs, lams, choices, feas))
    idx, amask = flat[choice], mask[choice]
    lam = torch.where(amask & feasible.unsqueeze(-1), lam, torch.zeros_like(lam))
    amask = amask & feasible.unsqueeze(-1)
    multipliers = F.new_zeros(B, m).scatter_add_(1, idx, lam)
    return ExactSolution(unwhiten(L, v), multipliers, idx, amask, feasible)
