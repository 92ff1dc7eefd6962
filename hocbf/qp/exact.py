"""Exact QP solution for up to three controls by enumerating active sets.

In whitened coordinates (see :mod:`hocbf.qp._whiten`) the QP is the Euclidean projection of ``v0`` onto
``{v : Wn v <= hn}`` with unit rows. Its solution is the equality-constrained projection onto the rows of some
active set ``S`` of at most ``q`` linearly independent rows. Every ``S`` with ``|S| <= q`` is a candidate,
computed in closed form with an orthonormal basis of the rows of ``S`` (Gram-Schmidt, applied twice), so the
rows of ``S`` hold to rounding even when they are nearly parallel (two controls: :mod:`hocbf.qp.planar`):

* ``|S| = 0``: ``v = v0``;  ``|S| = 1``: projection onto the hyperplane;
* ``|S| = 2, q = 3``: projection onto the line where two planes meet;  ``|S| = q``: the vertex.

Tests, with ``tol`` relative (default ``1000 eps``); each row is normalised by its own norm and tested at its own
rounding scale, so no decision depends on the scale of another row, of ``v0`` or of ``u_ref``. A ``tol`` looser
than the default loosens the primal test only: the dual and degeneracy tests stay at ``min(tol, 1000 eps)``, the
rounding level of the closed forms (at ``tol = 1e-2`` a dual test scaled by ``tol`` would accept a wrongly active
row whose multiplier is as large as the point):

* *primal feasible*: every row's excess ``w_k . v - hn_k <= tol * (|w_k| . |v|_parts + |hn_k|)``, with
  ``|v|_parts`` the componentwise magnitudes of the terms the candidate is built from (its rounding scale);
* *dual feasible*: multipliers ``>= -tol`` times (distance moved) / (conditioning of ``S``);
* *clean*: primal and dual feasible with every row held to 16 ulps of ``scale``.

The solution is the clean candidate with the least excess in bins of 4 ulps, then in candidate order
(smallest active set first: ties at degenerate vertices and weakly active rows go to the smallest set). If
rounding leaves no clean candidate: the primal and dual feasible one with the least excess, else the
primal-feasible one closest to ``v0``. No primal-feasible candidate means the QP is infeasible. Everything
is vectorised over the batch; the only data-dependent branches choose between code paths for the whole batch.
"""

from __future__ import annotations

import itertools
from functools import lru_cache
from typing import NamedTuple

import torch

from hocbf.qp._linalg import solve_lower, solve_upper_t, spd_solve
from hocbf.qp._whiten import Whitened, rounding_tol, whiten

__all__ = ["MAX_EXACT_CONTROLS", "ExactSolution", "solve_exact", "n_candidates"]

MAX_EXACT_CONTROLS = 3
_CHUNK_ELEMENTS = 1 << 21  # candidates x rows x batch handled per chunk (bounds memory at large batch)
_TIE_ULPS = 16  # excess below this many ulps (of the candidate's scale) counts as holding a row exactly


class ExactSolution(NamedTuple):
    """Output of :func:`solve_exact` (batch ``B``, ``q`` controls, ``m`` rows).

    Attributes
    ----------
    u : torch.Tensor, shape (B, q)
        The minimiser (control units).
    multipliers : torch.Tensor, shape (B, m)
        KKT multiplier of each row of ``G u <= h``, in the rows' original scaling (zero for inactive rows).
    active_index : torch.Tensor, shape (B, q), int64
        Row indices of the active set, padded with 0.
    active_mask : torch.Tensor, shape (B, q), bool
        Which entries of ``active_index`` are real rows (none where the QP is infeasible).
    feasible : torch.Tensor, shape (B,), bool
        False where no candidate satisfies the rows (the QP is infeasible).
    """

    u: torch.Tensor
    multipliers: torch.Tensor
    active_index: torch.Tensor
    active_mask: torch.Tensor
    feasible: torch.Tensor


@lru_cache(maxsize=64)
def _subsets(m: int, k: int) -> tuple[tuple[int, ...], ...]:
    return tuple(itertools.combinations(range(m), k))


def n_candidates(q: int, m: int) -> int:
    """Number of active sets enumerated for ``q`` controls and ``m`` rows.

    Parameters
    ----------
    q : int
        Number of controls (at most :data:`MAX_EXACT_CONTROLS` for :func:`solve_exact`).
    m : int
        Number of rows of ``G u <= h``.

    Returns
    -------
    int
        ``sum_{k <= min(q, m)} C(m, k)``: every subset of at most ``q`` rows, the empty set included.
    """
    return sum(len(_subsets(m, k)) for k in range(min(q, m) + 1))


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _safe(det: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    return torch.where(ok, det, torch.ones_like(det))


def _off(x: torch.Tensor, basis) -> torch.Tensor:
    """The part of ``x`` orthogonal to the orthonormal ``basis`` (Gram-Schmidt applied twice).

    A candidate written as (point of its active rows) + (this part) holds its active rows to the rounding of its
    own scale, however far ``v0`` is. A part within a few ulps of ``|x|`` is the rounding residue of ``x`` lying
    in the span of the basis (with one control, always): it is exactly 0.
    """
    p = x
    for _ in range(2):
        for e in basis:
            p = p - _dot(p, e).unsqueeze(-1) * e
    eps = torch.finfo(x.dtype).eps
    residue = torch.linalg.vector_norm(p, dim=-1, keepdim=True) <= 4 * eps * torch.linalg.vector_norm(x, dim=-1,
                                                                                                      keepdim=True)
    return torch.where(residue, torch.zeros_like(p), p)


def _off_rounding(off: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The magnitude of :func:`_off` ``(x, ...)`` as a rounding scale: ``|off| + eps |x|``.

    Where ``x`` lies (nearly) in the span of the basis, ``off`` is itself a rounding residue of the scale of ``x``
    and points anywhere, also along the active rows; ``eps |x|`` is the rounding of the subtraction that made it.
    """
    return off.abs() + torch.finfo(x.dtype).eps * x.abs()


def _candidates(k: int, q: int, wh: Whitened, r: torch.Tensor, v0n: torch.Tensor, idx: torch.Tensor, tol: float):
    """Candidates with active sets of size ``k`` (any ``q`` for ``k <= 1``, ``q = 3`` for ``k = 2, 3``).

    Returns homogeneous points ``X`` (B, C, q + 1) (the point is ``X[..., :q] / X[..., q]``, last entry
    > 0), the componentwise magnitudes of the terms each point is built from (B, C, q: its rounding scale),
    validity ``ok`` (B, C), dual feasibility ``dual`` (B, C) and the distance moved from ``v0`` (B, C); ``tol`` is
    the relative tolerance of the dual and degeneracy tests.
    """
    v0, Wn, hn, usable = wh.v0, wh.Wn, wh.hn, wh.usable
    B = v0.shape[0]
    C = idx.shape[0]
    x0 = v0.unsqueeze(1)  # (B, 1, q)
    if k == 0:
        X = torch.cat((x0, v0.new_ones(B, 1, 1)), -1)
        true = v0.new_ones(B, 1, dtype=torch.bool)
        return X, x0.abs(), true, true, v0.new_zeros(B, 1)
    if k == 1:  # projection onto each hyperplane (all rows, in order) as hn_i w_i + (v0 off w_i); multiplier r_i
        on, off = hn.unsqueeze(-1) * Wn, _off(x0, (Wn,))
        X = torch.cat(((on + off).expand(B, C, q), torch.ones_like(r).unsqueeze(-1)), -1)
        dual = r >= -tol * (v0n + hn.abs())
        return X, (on.abs() + _off_rounding(off, x0)).expand(B, C, q), usable.expand(B, C), dual, r.abs()
    ok = usable[:, idx[:, 0]]
    for j in range(1, k):
        ok = ok & usable[:, idx[:, j]]
    w = [Wn[:, idx[:, j], :] for j in range(k)]  # each (Bw, C, q)
    b = [hn[:, idx[:, j]] for j in range(k)]  # each (Bh, C)
    # Orthonormal basis of the active rows (Gram-Schmidt, twice), coordinates of v in it, back substitution
    # for the multipliers: residuals of the active rows stay at rounding level even for nearly parallel rows.
    e1 = w[0]
    u2 = w[1] - _dot(w[1], e1).unsqueeze(-1) * e1
    u2 = u2 - _dot(u2, e1).unsqueeze(-1) * e1
    s2 = torch.linalg.vector_norm(u2, dim=-1)
    ok = ok & (s2 > tol)
    e2 = u2 / _safe(s2, ok).unsqueeze(-1)
    K12 = _dot(w[1], e1)
    y1 = b[0]
    y2 = (b[1] - K12 * y1) / _safe(s2, ok)
    if k == 2 and q == 3:  # projection onto the line where two planes meet
        z1 = y1 - _dot(e1, x0)
        z2 = y2 - _dot(e2, x0)
        off = _off(x0, (e1, e2))
        parts = (y1.unsqueeze(-1) * e1, y2.unsqueeze(-1) * e2, _off_rounding(off, x0))
        v = parts[0] + parts[1] + off
        mu1, mu2 = -z1, -z2  # coordinates of v0 - v
        lam2 = mu2 / _safe(s2, ok)
        lam = torch.stack((mu1 - K12 * lam2, lam2), -1)
        det = s2
    elif k == 3 and q == 3:  # vertex of three planes
        p1, p2 = _dot(w[2], e1), _dot(w[2], e2)
        u3 = w[2] - p1.unsqueeze(-1) * e1 - p2.unsqueeze(-1) * e2
        u3 = u3 - _dot(u3, e1).unsqueeze(-1) * e1 - _dot(u3, e2).unsqueeze(-1) * e2
        s3 = torch.linalg.vector_norm(u3, dim=-1)
        ok = ok & (s3 > tol)
        e3 = u3 / _safe(s3, ok).unsqueeze(-1)
        y3 = (b[2] - p1 * y1 - p2 * y2) / _safe(s3, ok)
        parts = (y1.unsqueeze(-1) * e1, y2.unsqueeze(-1) * e2, y3.unsqueeze(-1) * e3)
        v = parts[0] + parts[1] + parts[2]
        e = x0 - v
        mu1, mu2, mu3 = _dot(e, e1), _dot(e, e2), _dot(e, e3)
        lam3 = mu3 / _safe(s3, ok)
        lam2 = (mu2 - p2 * lam3) / _safe(s2, ok)
        lam = torch.stack((mu1 - K12 * lam2 - p1 * lam3, lam2, lam3), -1)
        det = s2 * s3
    else:  # pragma: no cover - guarded by solve_exact
        raise AssertionError(f"no closed form for k={k}, q={q}")
    ok = ok.expand(B, C)
    okx = ok.unsqueeze(-1)
    v = torch.where(okx, v.expand(B, C, q), x0)
    mag = torch.where(okx, sum(p_.abs() for p_ in parts).expand(B, C, q), x0.abs())
    moved = torch.linalg.vector_norm(v - x0, dim=-1)
    vn = torch.linalg.vector_norm(v, dim=-1)
    dscale = tol * (v0n + vn + moved) / torch.clamp(det.abs(), min=tol)
    dual = (lam >= -dscale.unsqueeze(-1)).all(dim=-1)
    return torch.cat((v, torch.ones_like(vn).unsqueeze(-1)), -1), mag, ok, dual, moved


def _select(wh: Whitened, tables, tol: float):
    """Pick the solution candidate of each instance (one chunk of the batch)."""
    v0, Wn, hn, usable = wh.v0, wh.Wn, wh.hn, wh.usable
    B, q = v0.shape
    big = torch.finfo(v0.dtype).max / 16
    r = (Wn @ v0.unsqueeze(-1)).squeeze(-1) - hn  # (B, m): row excess at v0
    v0n = torch.linalg.vector_norm(v0, dim=-1, keepdim=True)
    rounding = rounding_tol(tol, v0.dtype)
    Xs, mags, oks, duals, dists = [], [], [], [], []
    for k, idx in enumerate(tables):
        X, mag, ok, dual, moved = _candidates(k, q, wh, r, v0n, idx, rounding)
        Xs.append(X), mags.append(mag), oks.append(ok), duals.append(dual), dists.append(moved)
    X, mag, ok = torch.cat(Xs, 1), torch.cat(mags, 1), torch.cat(oks, 1)
    dual, rho = torch.cat(duals, 1), torch.cat(dists, 1)
    # Row excess w_k . v - hn_k of every candidate in one matmul with homogeneous rows [w_k, -hn_k], each row
    # relative to its own rounding scale |w_k| . mag + |hn_k| at the candidate (mag: the magnitudes of the terms
    # the candidate is built from), never the scale of another row or of v0.
    if Wn.shape[-2]:
        far = torch.where(usable, hn, torch.full_like(hn, big))  # unusable rows never bind
        rows_h = torch.cat((Wn.expand(*hn.shape, q), -far.unsqueeze(-1)), -1)
        rows_abs = torch.cat((Wn.abs().expand(*hn.shape, q), far.abs().unsqueeze(-1)), -1)
        scale = torch.clamp(rows_abs @ torch.cat((mag, torch.ones_like(mag[..., :1])), -1).mT,
                            min=torch.finfo(v0.dtype).tiny)
        excess = ((rows_h @ X.mT) / scale).amax(-2)
    else:
        excess = v0.new_zeros(B, X.shape[1])
    P = ok & (excess <= tol)
    KKT = P & dual
    # Preference: KKT candidates that hold every row to rounding level, smallest active set first (ties at
    # degenerate vertices / weakly active rows); else the KKT candidate with the least excess; else the
    # primal-feasible candidate closest to v0 (rounding left no KKT candidate).
    ulps = excess / torch.finfo(v0.dtype).eps
    clean = KKT & (ulps <= _TIE_ULPS)
    C = X.shape[1]
    # within the clean ones, bins of 4 ulps of excess come first (a near-parallel row violated by 11 ulps loses
    # to the vertex that holds it exactly), then the candidate order (smallest active set first)
    bins = torch.clamp(torch.floor(ulps * 0.25), min=0.0, max=_TIE_ULPS / 4)
    key = torch.where(clean, bins * C + torch.arange(C, device=v0.device, dtype=bins.dtype), torch.full_like(bins, 1e9))
    choice = torch.argmin(key, dim=1)
    has_clean = clean.any(dim=1)
    if not bool(has_clean.all()):
        inf = torch.full_like(excess, float("inf"))
        least = torch.argmin(torch.where(KKT, excess, inf), dim=1)
        closest = torch.argmin(torch.where(P, rho, inf), dim=1)
        choice = torch.where(has_clean, choice, torch.where(KKT.any(dim=1), least, closest))
    feasible = P.any(dim=1) & ~wh.zero_row_violated
    Xc = torch.gather(X, 1, choice.view(B, 1, 1).expand(B, 1, q + 1)).squeeze(1)
    v = torch.where(feasible.unsqueeze(-1), Xc[:, :q] / Xc[:, q:], v0)
    return v, r, choice, feasible


def _multipliers(wh: Whitened, r: torch.Tensor, idx: torch.Tensor, amask: torch.Tensor) -> torch.Tensor:
    """Multipliers (B, k) of the chosen active sets: ``(W_S W_S^T) lam = r_S`` (unit rows)."""
    B, k = idx.shape
    q = wh.v0.shape[1]
    Ws = torch.gather(wh.Wn.expand(B, -1, -1), 1, idx.unsqueeze(-1).expand(B, k, q)) * amask.unsqueeze(-1)
    K = Ws @ Ws.mT + torch.diag_embed((~amask).to(Ws.dtype))
    rs = torch.gather(r, 1, idx) * amask
    return spd_solve(K, rs) * amask


@lru_cache(maxsize=64)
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


def _rows(t: torch.Tensor | None, sl: slice) -> torch.Tensor | None:
    return t if t is None or t.shape[0] == 1 else t[sl]


def solve_exact(L: torch.Tensor, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor, tol: float) -> ExactSolution:
    """Solve a batch of QPs with ``q <= 3`` exactly (trusted, canonical inputs).

    Parameters
    ----------
    L : torch.Tensor or None, shape (1 or B, q, q)
        Lower Cholesky factor of ``H`` (``None``: ``H = I``).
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
    if m == 0:
        u = solve_upper_t(L, solve_lower(L, -F))
        empty = torch.zeros(B, 0, dtype=torch.long, device=F.device)
        feasible = torch.ones(B, dtype=torch.bool, device=F.device)
        return ExactSolution(u, F.new_zeros(B, 0), empty, empty.bool(), feasible)
    per_k, flat, mask = _tables(q, m, F.device)
    C = flat.shape[0]
    chunk = max(64, _CHUNK_ELEMENTS // max(1, C * max(m, 1)))
    vs, lams, choices, feas = [], [], [], []
    for start in range(0, B, chunk):
        sl = slice(start, min(B, start + chunk))
        wh = whiten(_rows(L, sl), F[sl], _rows(G, sl), _rows(h, sl))
        v, r, choice, feasible = _select(wh, per_k, tol)
        idx, amask = flat.index_select(0, choice), mask.index_select(0, choice) & feasible.unsqueeze(-1)
        lam = _multipliers(wh, r, idx, amask)
        lam = lam / torch.gather(wh.norms.expand(v.shape[0], -1), 1, idx)
        vs.append(v), lams.append(lam), choices.append(choice), feas.append(feasible)
    v, lam, choice, feasible = (torch.cat(t, 0) if len(t) > 1 else t[0] for t in (vs, lams, choices, feas))
    idx, amask = flat.index_select(0, choice), mask.index_select(0, choice) & feasible.unsqueeze(-1)
    multipliers = F.new_zeros(B, m).scatter_add_(1, idx, lam)
    return ExactSolution(solve_upper_t(L, v), multipliers, idx, amask, feasible)
