"""Exact QPs with two controls (the BarrierNet case), forward and backward, tuned for large CPU batches.

Same method and selection rule as :mod:`hocbf.qp.exact` (see there), specialised to ``q = 2``:

* whitening ``v = L^T u`` with the 2x2 Cholesky factor in closed form; the problem becomes the projection
  of ``v0`` onto the polygon ``{a_k x + b_k y <= c_k}`` with unit rows ``(a_k, b_k)``;
* candidates: ``v0``; the projection onto each line (multiplier ``r_i = a_i x0 + b_i y0 - c_i``); each vertex,
  computed on line ``i`` as ``c_i w_i + t w_i^perp`` with ``t = (c_j - K c_i) / det`` (``K = w_i . w_j``,
  ``det = w_i^perp . w_j``) so both rows hold to rounding even when nearly parallel; its multipliers are
  ``(r_i - K r_j) / det^2`` and ``(r_j - K r_i) / det^2``;
* every quantity is a contiguous ``(candidates, B)`` array (batch innermost): reductions over candidates and
  rows vectorise across the batch, and slow kernels (``where``/``argmin``/fancy indexing) stay off large arrays;
* only dual-feasible candidates can be optimal (about 5% of the pairs on random data), so for larger batches
  only those are row-checked, compacted across the batch; instances this does not settle (infeasible, or no
  candidate that holds every row to rounding) go through the full enumeration;
* the backward pass is the KKT solve of :mod:`hocbf.qp.kkt` in closed form for active sets of size 0, 1, 2.

On CPU in float64 :mod:`hocbf.qp._planar_c` runs the same method as a compiled loop (``planar_kernel.c``);
this module is the device- and dtype-agnostic implementation and the reference the kernel is tested against.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import torch

from hocbf.errors import NotPositiveDefiniteError
from hocbf.qp._validate import MESSAGES, format_indices
from hocbf.qp._whiten import rounding_tol

__all__ = ["PlanarSolution", "solve_planar", "planar_backward"]

_TIE_ULPS = 16.0  # excess below this many ulps of the candidate's scale counts as holding a row exactly
_NO = 1e30  # selection key of a candidate that is not eligible
_COMPACT_MIN_ROWS = 5  # below this many rows the full enumeration is cheaper than compaction
_COMPACT_MIN_BATCH = 128


class PlanarSolution(NamedTuple):
    """Forward result and what the backward pass needs (batch ``B``, ``m`` rows).

    Attributes
    ----------
    u : torch.Tensor, shape (B, 2)
        The minimiser (control units).
    multipliers : torch.Tensor, shape (B, m)
        KKT multiplier of each row of ``G u <= h``, in the rows' original scaling (zero for inactive rows).
    active_index : torch.Tensor, shape (B, 2), int64
        Rows of the active set, padded with 0.
    active_mask : torch.Tensor, shape (B, 2), bool
        Which entries of ``active_index`` are real rows.
    feasible : torch.Tensor, shape (B,), bool
        False where the QP is infeasible.
    factor : tuple or None
        What the backward pass of the same implementation reads of ``H``: here ``(L11, L21, L22)``, each of
        shape (Bh,), or None for ``H = I``; the compiled kernel (:mod:`hocbf.qp._planar_c`) keeps its C arrays,
        ``(factor, identity)`` with a factor of shape (nH, 3) and the identity flag.
    rows : tuple
        The whitened unit rows of the active slots ``(a1, b1, a2, b2)`` with their norms ``(n1, n2)``, each of
        shape (B,); the compiled kernel keeps one array of shape (B, 6).
    """

    u: torch.Tensor
    multipliers: torch.Tensor
    active_index: torch.Tensor
    active_mask: torch.Tensor
    feasible: torch.Tensor
    factor: tuple
    rows: tuple


class _Rows(NamedTuple):
    """Whitened polygon in batch-last layout."""

    a: torch.Tensor  # (m, B) unit row components (0 for unusable rows)
    b: torch.Tensor
    c: torch.Tensor  # (m, B) right-hand sides (0 for unusable rows)
    n: torch.Tensor  # (m, B) norms of the whitened rows (1 for zero rows)
    usable: torch.Tensor | None  # (m, B) bool, None when every row is usable
    zero_bad: torch.Tensor | None  # (B,) bool: a zero row with h < 0 (infeasible), None if none
    x0: torch.Tensor  # (B,)
    y0: torch.Tensor


@lru_cache(maxsize=64)
def _pair_rows(m: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices into the stacked ``[a; b; c; r]`` (4m rows) of rows ``i`` and ``j`` of every pair ``i < j``."""
    i, j = torch.triu_indices(m, m, offset=1, device=device)
    offsets = torch.arange(4, device=device).repeat_interleave(i.numel()) * m
    return (i.repeat(4) + offsets).contiguous(), (j.repeat(4) + offsets).contiguous()


@lru_cache(maxsize=64)
def _slot_table(m: int, device) -> torch.Tensor:
    """(C, 2) row indices of the active set of every candidate, padded with 0."""
    i, j = torch.triu_indices(m, m, offset=1, device=device)
    zeros = torch.zeros(1 + m, dtype=torch.long, device=device)
    first = torch.cat((zeros[:1], torch.arange(m, device=device), i))
    second = torch.cat((zeros, j))
    return torch.stack((first, second), -1)


def _factor(H: torch.Tensor | None):
    """Closed-form Cholesky ``H = L L^T`` of (Bh, 2, 2): ``(L11, L21, L22)`` and a positive-definite mask."""
    if H is None:
        return None, None
    h00, h11 = H[:, 0, 0], H[:, 1, 1]
    h10 = 0.5 * (H[:, 1, 0] + H[:, 0, 1])  # only the symmetric part of H matters
    l11 = torch.sqrt(h00)  # NaN for h00 < 0: caught by ``ok``
    l21 = h10 / l11
    d = torch.addcmul(h11, l21, l21, value=-1.0)
    ok = (d > 1e-14 * torch.maximum(h00, h11)) & (h00 > 0)
    return (l11, l21, torch.sqrt(d)), ok


def _whiten(factor, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor) -> _Rows:
    B, m = F.shape[0], G.shape[-2]
    f0, f1 = F[:, 0], F[:, 1]
    g0, g1 = G[..., 0].t(), G[..., 1].t()  # (m, Bg)
    if factor is None:
        x0, y0, wa, wb = -f0, -f1, g0, g1
    else:
        l11, l21, l22 = factor
        x0 = -f0 / l11
        y0 = -(f1 + l21 * x0) / l22
        wa = g0 / l11
        wb = (g1 - l21 * wa) / l22
    n = torch.hypot(wa, wb)
    x0, y0 = x0.expand(B).contiguous(), y0.expand(B).contiguous()
    if m == 0:
        empty = F.new_zeros(0, B)
        return _Rows(empty, empty, empty, empty, None, None, x0, y0)
    nonzero = n > torch.finfo(n.dtype).tiny  # each row is normalised by its own norm: only zero rows drop out
    hT = h.t()
    finite = bool(torch.isfinite(hT).all())
    all_nonzero = bool(nonzero.all())
    if all_nonzero:
        inv = 1.0 / n
        a, b = (wa * inv).expand(m, B).contiguous(), (wb * inv).expand(m, B).contiguous()
        c = (hT * inv).expand(m, B).contiguous() if finite else None
    else:
        n = torch.where(nonzero, n, torch.ones_like(n))
        a = (wa * nonzero / n).expand(m, B).contiguous()
        b = (wb * nonzero / n).expand(m, B).contiguous()
        c = None
    usable = None
    zero_bad = None
    if c is None:
        usable_t = (nonzero & torch.isfinite(hT)).expand(m, B)
        c = torch.where(usable_t, hT / n, torch.zeros((), dtype=n.dtype, device=n.device)).expand(m, B).contiguous()
        usable = usable_t.contiguous()
        if not all_nonzero:  # rows 0 u <= h: feasible iff h >= 0, whatever the other rows' scale
            zero_bad = ((~nonzero) & (hT < 0)).any(0).expand(B)
    return _Rows(a, b, c, n.expand(m, B), usable, zero_bad, x0, y0)


def _common(R: _Rows, tol: float):
    """Row excess at v0 and the per-pair quantities shared by both selection paths.

    The multiplier sign tolerances are per candidate: ``rt * (|v0| + |c_i|)`` for row ``i`` and ``rt * (|v0| +
    |c_i| + |c_j|)`` for the pair ``(i, j)``, the rounding scale of ``r_i = w_i . v0 - c_i`` (never the scale of
    rows that are not in the candidate's active set), with ``rt = min(tol, 1000 eps)``: a ``tol`` looser than the
    default loosens the primal test only, never the dual and degeneracy tests of the closed forms.
    """
    a, b, c, x0, y0 = R.a, R.b, R.c, R.x0, R.y0
    m, B = a.shape
    P_ = m * (m - 1) // 2
    r = torch.addcmul(torch.addcmul(-c, a, x0), b, y0)  # row excess at v0 = single-row multiplier
    t = torch.addcmul(a * y0, b, x0, value=-1.0)  # coordinate of v0 along each line (w_i^perp . v0)
    n0 = torch.hypot(x0, y0)
    Ii, Jj = _pair_rows(m, a.device)
    S = torch.cat((a, b, c, r), 0)
    Si, Sj = S.index_select(0, Ii), S.index_select(0, Jj)
    pi = (Si[:P_], Si[P_ : 2 * P_], Si[2 * P_ : 3 * P_], Si[3 * P_ :])  # a_i, b_i, c_i, r_i
    pj = (Sj[:P_], Sj[P_ : 2 * P_], Sj[2 * P_ : 3 * P_], Sj[3 * P_ :])
    rt = rounding_tol(tol, a.dtype)
    mtol = (rt * (n0 + c.abs()), rt * (n0 + pi[2].abs() + pj[2].abs()))  # (m, B), (P, B)
    det = torch.addcmul(pi[0] * pj[1], pi[1], pj[0], value=-1.0)
    K = torch.addcmul(pi[0] * pj[0], pi[1], pj[1])
    okp = det.abs() > rt
    if R.usable is not None:
        i, j = torch.triu_indices(m, m, offset=1, device=a.device)
        okp = okp & R.usable.index_select(0, i) & R.usable.index_select(0, j)
    lo_p = torch.minimum(torch.addcmul(pi[3], K, pj[3], value=-1.0), torch.addcmul(pj[3], K, pi[3], value=-1.0))
    return r, t, mtol, pi, pj, det, K, okp, lo_p, S


def _row_scale(a, b, c, MX, MY):
    """Rounding scale ``|a_k| MX + |b_k| MY + |c_k|`` of row ``k``'s excess at a candidate built from terms of
    magnitudes ``(MX, MY)`` (broadcast); never below the smallest normal number."""
    return torch.clamp(a.abs() * MX + b.abs() * MY + c.abs(), min=torch.finfo(a.dtype).tiny)


def _choose_full(R: _Rows, tol: float, common):
    """Evaluate every candidate of every instance; returns ``(choice, feasible)``."""
    a, b, c, x0, y0 = R.a, R.b, R.c, R.x0, R.y0
    m, B = a.shape
    dtype, device = a.dtype, a.device
    eps = torch.finfo(dtype).eps
    r, t_line, mtol, pi, pj, det, K, okp, lo_p, _ = common
    C = 1 + m + pi[0].shape[0]
    all_ok = bool(okp.all())
    if all_ok:
        t = torch.addcmul(pj[2], K, pi[2], value=-1.0) / det
    else:  # invalid pairs get a finite placeholder point and are masked out
        okf = okp.to(dtype)
        t = torch.addcmul(pj[2], K, pi[2], value=-1.0) / (det + (1.0 - okf)) * okf
    # projections and vertices are computed on their line i as c_i w_i + t w_i^perp: the rows of the active set
    # hold to the rounding of the candidate's own scale, whatever the distance from v0
    X = torch.cat((x0.unsqueeze(0), torch.addcmul(c * a, t_line, b, value=-1.0),
                   torch.addcmul(pi[2] * pi[0], t, pi[1], value=-1.0)))
    Y = torch.cat((y0.unsqueeze(0), torch.addcmul(c * b, t_line, a), torch.addcmul(pi[2] * pi[1], t, pi[0])))
    dual = torch.cat((torch.ones(1, B, dtype=torch.bool, device=device), r >= -mtol[0],
                      lo_p >= -mtol[1] * det.abs()))
    c_far = c if R.usable is None else torch.where(R.usable, c, torch.finfo(dtype).max / 16)
    E = torch.addcmul(-c_far.unsqueeze(1), a.unsqueeze(1), X.unsqueeze(0))  # (m, C, B)
    E = torch.addcmul(E, b.unsqueeze(1), Y.unsqueeze(0))
    # magnitudes of the terms each candidate is built from (c_i w_i and t w_i^perp): its rounding, componentwise
    ci_a, ci_b = (pi[2] * pi[0]).abs(), (pi[2] * pi[1]).abs()
    MX = torch.cat((x0.abs().unsqueeze(0), (c * a).abs() + (t_line * b).abs(), ci_a + (t * pi[1]).abs()))
    MY = torch.cat((y0.abs().unsqueeze(0), (c * b).abs() + (t_line * a).abs(), ci_b + (t * pi[0]).abs()))
    rel = (E / _row_scale(a.unsqueeze(1), b.unsqueeze(1), c_far.unsqueeze(1), MX.unsqueeze(0),
                          MY.unsqueeze(0))).amax(0)  # (C, B): worst excess relative to each row's rounding
    P = rel <= tol
    if not (R.usable is None and all_ok):
        us = torch.ones(m, B, dtype=torch.bool, device=device) if R.usable is None else R.usable
        P = P & torch.cat((torch.ones(1, B, dtype=torch.bool, device=device), us, okp))
    KKT = P & dual
    clean = KKT & (rel <= _TIE_ULPS * eps)
    # key = (4-ulp bin) * C + index over clean candidates; its minimum decodes to the choice
    bins = torch.floor(torch.clamp(rel, min=0.0, max=_TIE_ULPS * eps) * (0.25 / eps))
    cidx = torch.arange(C, dtype=dtype, device=device).unsqueeze(1)
    key = bins * C + cidx + (~clean).to(dtype) * _NO
    best = key.amin(0)
    has_clean = best < _NO
    choice = torch.remainder(best, C).to(torch.long)
    feasible = P.any(0)
    if not bool(has_clean.all()):  # rounding left no clean KKT candidate: least excess, else closest
        inf = torch.full_like(rel, float("inf"))
        least = torch.argmin(torch.where(KKT, rel, inf), dim=0)
        closest = torch.argmin(torch.where(P, torch.hypot(X - x0, Y - y0), inf), dim=0)
        choice = torch.where(has_clean, choice, torch.where(KKT.any(0), least, closest))
    return choice, feasible


def _choose_compact(R: _Rows, tol: float, common):
    """Row-check only the dual-feasible candidates; returns ``(choice, settled)``."""
    a, b, c, x0, y0 = R.a, R.b, R.c, R.x0, R.y0
    m, B = a.shape
    dtype, device = a.dtype, a.device
    eps = torch.finfo(dtype).eps
    r, t_line, mtol, pi, pj, det, K, okp, lo_p, _ = common
    P_ = pi[0].shape[0]
    C = 1 + m + P_
    D = torch.cat((torch.ones(1, B, dtype=torch.bool, device=device), r >= -mtol[0],
                   okp & (lo_p >= -mtol[1] * det.abs())))
    cand, inst = D.nonzero(as_tuple=True)
    is_s = (cand >= 1) & (cand <= m)
    is_p = cand > m
    flat_s = torch.clamp(cand - 1, 0, m - 1) * B + inst
    flat_p = torch.clamp(cand - (m + 1), 0, P_ - 1) * B + inst
    ts, cs, as_, bs = (t_.reshape(-1).index_select(0, flat_s) for t_ in (t_line, c, a, b))
    x0n, y0n = x0.index_select(0, inst), y0.index_select(0, inst)
    g = [t_.reshape(-1).index_select(0, flat_p) for t_ in (pi[0], pi[1], pi[2], pj[2], K, det)]
    t = torch.addcmul(g[3], g[4], g[2], value=-1.0) / torch.where(is_p, g[5], torch.ones_like(g[5]))
    X = torch.where(is_p, torch.addcmul(g[2] * g[0], t, g[1], value=-1.0),
                    torch.where(is_s, torch.addcmul(cs * as_, ts, bs, value=-1.0), x0n))
    Ys = torch.addcmul(cs * bs, ts, as_)
    Y = torch.where(is_p, torch.addcmul(g[2] * g[1], t, g[0]), torch.where(is_s, Ys, y0n))
    MX = torch.where(is_p, (g[2] * g[0]).abs() + (t * g[1]).abs(),
                     torch.where(is_s, (cs * as_).abs() + (ts * bs).abs(), x0n.abs()))
    MY = torch.where(is_p, (g[2] * g[1]).abs() + (t * g[0]).abs(),
                     torch.where(is_s, (cs * bs).abs() + (ts * as_).abs(), y0n.abs()))
    rows = torch.cat((a.t(), b.t(), -c.t()), -1).index_select(0, inst)  # (N, 3m): rows of each candidate's instance
    E = torch.addcmul(rows[:, 2 * m :], rows[:, :m], X.unsqueeze(-1))
    E = torch.addcmul(E, rows[:, m : 2 * m], Y.unsqueeze(-1))
    rel = (E / _row_scale(rows[:, :m], rows[:, m : 2 * m], rows[:, 2 * m :], MX.unsqueeze(-1),
                          MY.unsqueeze(-1))).amax(-1)
    clean = rel <= _TIE_ULPS * eps
    bins = torch.floor(torch.clamp(rel, min=0.0, max=_TIE_ULPS * eps) * (0.25 / eps))
    key = bins * C + cand.to(dtype) + (~clean).to(dtype) * _NO
    best = torch.full((B,), 2 * _NO, dtype=dtype, device=device).scatter_reduce_(0, inst, key, "amin")
    settled = best < _NO
    return torch.remainder(best, C).to(torch.long) * settled, settled


def _restrict(R: _Rows, rest: torch.Tensor) -> _Rows:
    return _Rows(*(None if t_ is None else t_.index_select(-1, rest) for t_ in R))


def _select(R: _Rows, tol: float):
    """``(choice, feasible)`` of every instance; exact, with the tie rule of :mod:`hocbf.qp.exact`."""
    m, B = R.a.shape
    if m == 0:
        ones = torch.ones(B, dtype=torch.bool, device=R.x0.device)
        return torch.zeros(B, dtype=torch.long, device=R.x0.device), ones, None
    common = _common(R, tol)
    if m < _COMPACT_MIN_ROWS or B < _COMPACT_MIN_BATCH or R.usable is not None:
        choice, feasible = _choose_full(R, tol, common)
    else:
        choice, settled = _choose_compact(R, tol, common)
        feasible = settled
        if not bool(settled.all()):  # infeasible or delicate instances: full enumeration for those only
            rest = (~settled).nonzero().flatten()
            sub = _restrict(R, rest)
            c_r, f_r = _choose_full(sub, tol, _common(sub, tol))
            choice = choice.index_copy(0, rest, c_r)
            feasible = feasible.index_copy(0, rest, f_r)
    if R.zero_bad is not None:
        feasible = feasible & ~R.zero_bad
    return choice, feasible, common


def solve_planar(H: torch.Tensor | None, F: torch.Tensor, G: torch.Tensor, h: torch.Tensor, tol: float):
    """Solve a batch of two-control QPs exactly (trusted, canonical inputs).

    Parameters
    ----------
    H : torch.Tensor or None, shape (1 or B, 2, 2)
        Symmetric positive definite Hessian (``None``: identity).
    F : torch.Tensor, shape (B, 2)
    G : torch.Tensor, shape (1 or B, m, 2)
    h : torch.Tensor, shape (1 or B, m)
        ``+inf`` entries are absent rows.
    tol : float
        Relative tolerance (see :func:`hocbf.qp._whiten.default_tol`).

    Returns
    -------
    PlanarSolution

    Raises
    ------
    ValueError
        ``H`` is not positive definite (naming the instances).
    """
    B, m = F.shape[0], G.shape[-2]
    factor, pd = _factor(H)
    if pd is not None and not bool(pd.all()):
        raise NotPositiveDefiniteError(MESSAGES["not_pd"].format(which=format_indices(~pd)))
    R = _whiten(factor, F, G, h)
    choice, feasible, common = _select(R, tol)
    table = _slot_table(m, F.device) if m else torch.zeros(1, 2, dtype=torch.long, device=F.device)
    idx = table.index_select(0, choice)  # (B, 2)
    k1 = (choice >= 1) & feasible
    k2 = (choice > m) & feasible
    amask = torch.stack((k1, k2), -1)
    x0, y0 = R.x0, R.y0
    if m:
        S = common[-1]  # [a; b; c; r] (4m, B)
        sel = idx.t()  # (2, B)
        g8 = S.gather(0, torch.cat((sel, sel + m, sel + 2 * m, sel + 3 * m)))  # (8, B)
        gn = R.n.gather(0, sel)
        a1, a2, b1, b2 = g8[0], g8[1], g8[2], g8[3]
        gc, gr = g8[4:6], g8[6:8]
        single = k1 & ~k2
        det = torch.addcmul(a1 * b2, b1, a2, value=-1.0)
        dsafe = torch.where(k2, det, torch.ones_like(det))
        K = torch.addcmul(a1 * a2, b1, b2)
        t = torch.addcmul(gc[1], K, gc[0], value=-1.0) / dsafe
        t = torch.where(k2, t, torch.addcmul(a1 * y0, b1, x0, value=-1.0))  # one row: v0's coordinate on it
        vx = torch.where(k1, torch.addcmul(gc[0] * a1, t, b1, value=-1.0), x0)
        vy = torch.where(k1, torch.addcmul(gc[0] * b1, t, a1), y0)
        inv = k2 / (dsafe * dsafe)
        lam1 = gr[0] * single + torch.addcmul(gr[0], K, gr[1], value=-1.0) * inv
        lam2 = torch.addcmul(gr[1], K, gr[0], value=-1.0) * inv
        lam = torch.stack((lam1, lam2), -1) / gn.t()
        multipliers = F.new_zeros(B, m).scatter_add_(1, idx, lam)
        rows = (a1 * k1, b1 * k1, a2 * k2, b2 * k2, gn[0], gn[1])
    else:
        vx, vy = x0, y0
        multipliers = F.new_zeros(B, 0)
        rows = (x0 * 0, x0 * 0, x0 * 0, x0 * 0, x0 * 0 + 1, x0 * 0 + 1)
    u = _unwhiten(factor, vx, vy)
    return PlanarSolution(u, multipliers, idx, amask, feasible, factor, rows)


def _unwhiten(factor, vx: torch.Tensor, vy: torch.Tensor) -> torch.Tensor:
    """``u = L^{-T} v``."""
    if factor is None:
        return torch.stack((vx, vy), -1)
    l11, l21, l22 = factor
    u1 = vy / l22
    return torch.stack(((vx - l21 * u1) / l11, u1), -1)


def planar_backward(sol: PlanarSolution, solved: torch.Tensor, grad_u: torch.Tensor, m: int):
    """Per-instance gradients ``(grad_H, grad_F, grad_G, grad_h)`` of :func:`solve_planar` (see :mod:`kkt`).

    With ``y = L^{-1} g`` and unit whitened active rows ``w``: no active row, ``dx = -L^{-T} y``; one,
    ``dx = -L^{-T} (y - (w . y) w)`` and ``dlam = -(w . y) / n``; two (a vertex), ``dx = 0`` and
    ``dlam = -W_A^{-T} y / n``.

    Parameters
    ----------
    sol : PlanarSolution
        The forward result of :func:`solve_planar` (its factor and active rows).
    solved : torch.Tensor, shape (B,), bool
        Instances whose gradient is propagated (others get zero).
    grad_u : torch.Tensor, shape (B, 2)
        ``dL/du``.
    m : int
        Number of rows of ``G`` (width of ``grad_G`` and ``grad_h``).

    Returns
    -------
    tuple of torch.Tensor
        ``grad_H`` (B, 2, 2), ``grad_F`` (B, 2), ``grad_G`` (B, m, 2), ``grad_h`` (B, m), per instance.
    """
    g = grad_u * solved.unsqueeze(-1)
    g0, g1 = g[:, 0], g[:, 1]
    factor = sol.factor
    if factor is None:
        y0, y1 = g0, g1
    else:
        l11, l21, l22 = factor
        y0 = g0 / l11
        y1 = (g1 - l21 * y0) / l22
    a1, b1, a2, b2, n1, n2 = sol.rows
    k1, k2 = sol.active_mask[:, 0], sol.active_mask[:, 1]
    s = torch.addcmul(a1 * y0, b1, y1)
    det = torch.addcmul(a1 * b2, b1, a2, value=-1.0)
    dsafe = torch.where(k2, det, torch.ones_like(det))
    one = k1 & ~k2
    # W_A^T dl = -y for a vertex (Cramer), dl = -(w . y) for one row
    dl1 = torch.where(k2, torch.addcmul(y1 * a2, y0, b2, value=-1.0) / dsafe, -s * one)
    dl2 = torch.where(k2, torch.addcmul(y0 * b1, y1, a1, value=-1.0) / dsafe, torch.zeros_like(s))
    keep = ~k2
    p0 = (y0 - s * a1 * one) * keep
    p1 = (y1 - s * b1 * one) * keep
    if factor is None:
        dx1, dx0 = -p1, -p0
    else:
        dx1 = -p1 / l22
        dx0 = -(p0 + l21 * dx1) / l11
    dx = torch.stack((dx0, dx1), -1)
    dlam_slots = torch.stack((dl1 / n1, dl2 / n2), -1) * sol.active_mask
    dlam = g.new_zeros(g.shape[0], m)
    if m:
        dlam = dlam.scatter_add_(1, sol.active_index, dlam_slots)
    u, lam = sol.u, sol.multipliers
    grad_G = dlam.unsqueeze(-1) * u.unsqueeze(1) + lam.unsqueeze(-1) * dx.unsqueeze(1)
    outer = dx.unsqueeze(-1) * u.unsqueeze(1)
    return 0.5 * (outer + outer.mT), dx, grad_G, -dlam
