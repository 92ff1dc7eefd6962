"""Public entry point: batched, differentiable QP solve with per-instance status and infeasibility modes.

An infeasible instance is relaxed (``infeasible="flag"`` or ``"relax"``). By default every row of ``G`` gets a slack
with the quadratic penalty ``relax_weight/2 ||s||^2`` and the bounds stay hard. The relaxation options choose
otherwise: slack on chosen rows only (``relax_rows``), bounded slack (``max_slack``), the L1 exact penalty
(``relax_penalty="l1"``), and which side gives way (``relax_side``: the rows, or the bounds). A relaxation with
options is solved exactly by enumerating its partitions: for each set ``V`` of relaxed rows taken as violated, the
QP on the region where exactly those rows are violated is strictly convex (its penalty is linear or quadratic
there), and the relaxation's minimiser is the least objective over the partitions' minimisers; each is solved by
the exact (or general) method in one batch, and the chosen one carries its KKT gradient.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import numpy as np
import torch

from hocbf.errors import InfeasibleQPError, SolverError
from hocbf.qp import _general_c, _planar_c
from hocbf.qp._fused import FusedQP
from hocbf.qp._linalg import is_identity
from hocbf.qp._relax_choices import MESSAGES as CHOICES
from hocbf.qp._relax_choices import RELAX_PENALTIES, RELAX_SIDES, check_choices
from hocbf.qp._validate import MESSAGES as CHECKS
from hocbf.qp._validate import Canonical, canonicalize, cholesky_checked, format_indices
from hocbf.qp._whiten import default_tol
from hocbf.qp.exact import MAX_EXACT_CONTROLS, solve_exact
from hocbf.qp.general import solve_general
from hocbf.qp.kkt import CoreSolution, QPFunction
from hocbf.qp.planar import planar_backward, solve_planar
from hocbf.qp.status import QPResult, Status

__all__ = ["solve_qp", "METHODS", "INFEASIBLE_MODES", "RELAX_PENALTIES", "RELAX_SIDES", "MAX_RELAX_PARTITIONS",
           "MESSAGES"]

METHODS = ("auto", "exact", "general")
MAX_RELAX_RATIO = 1e10  #: cap of ``relax_weight ||g_i||^2 / lambda_min(H)`` in the relaxation (what float64 resolves)
#: caps tried in turn for the instances whose relaxed QP does not verify at the previous one
RELAX_RATIOS = (MAX_RELAX_RATIO, 1e7, 1e4)
INFEASIBLE_MODES = ("raise", "flag", "relax")
MAX_RELAX_PARTITIONS = 4096  #: most partitions (sets of violated rows) a relaxation with options enumerates

MESSAGES = {
    **CHOICES,
    "relax_rows": (
        "relax_rows must be a boolean mask of the {m} rows of G or a sequence of distinct row indices in [0, {m}), "
        "selecting at least one row; got {got}"
    ),
    "relax_rows_side": (
        "relax_rows chooses rows of G that give way; with relax_side='bounds' the bounds give way and every row stays "
        "hard: drop relax_rows (or use relax_side='rows')"
    ),
    "relax_no_bounds": "relax_side='bounds' needs bounds that can give way: pass lo and/or hi",
    "max_slack": (
        "max_slack must be a number > 0 (+inf: unbounded) or one per relaxed {what} ({count} of them), got {got}"
    ),
    "partitions": (
        "the relaxation would enumerate {count} partitions (the sets of violated ones among {p} relaxed rows or "
        "bounds); the limit is {limit}: relax fewer rows (relax_rows=...)"
    ),
}


def _planar_core(tol: float):
    def solver(H, F, G, h) -> CoreSolution:
        Hs, m = (None if is_identity(H) else H), G.shape[1]
        if _planar_c.available(F, G, h):  # the compiled loop (CPU float64)
            sol = _planar_c.solve_planar_c(Hs, F, G, h, tol)
            u, lam, idx, amask = sol.u, sol.multipliers, sol.active_index, sol.active_mask
            status = torch.where(sol.feasible, int(Status.OPTIMAL), int(Status.INFEASIBLE))

            def backward(sol, solved, grad_u, m):      # sol and solved: this call's own outputs
                return _planar_c.planar_backward_c(sol, solved, grad_u, m, trusted=True)
        else:
            with torch.inference_mode():  # less dispatch overhead; outputs are cloned into normal tensors below
                sol = solve_planar(Hs, F, G, h, tol)
                status = (~sol.feasible).to(torch.long) * int(Status.INFEASIBLE)
            u, lam, idx, amask, status = (t.clone() for t in (sol.u, sol.multipliers, sol.active_index,
                                                              sol.active_mask, status))
            backward = planar_backward
        return CoreSolution(u, lam, idx, amask, sol.feasible, status, None, 0.0,
                            lambda grad_u: backward(sol, sol.feasible, grad_u, m))

    return solver


def _exact_core(tol: float):
    def solver(H, F, G, h) -> CoreSolution:
        L = cholesky_checked(H)
        sol = solve_exact(L, F, G, h, tol)
        status = (~sol.feasible).to(torch.long) * int(Status.INFEASIBLE)
        return CoreSolution(sol.u, sol.multipliers, sol.active_index, sol.active_mask, sol.feasible, status, L, 0.0)

    return solver


def _general_core(tol: float, max_iter: int, detect_infeasible: bool = True):
    def solver(H, F, G, h) -> CoreSolution:
        if _general_c.available(H, F, G, h):  # the compiled dual active set (CPU float64)
            identity = is_identity(H)
            return _general_c.solve(H, F, G, h, tol, max_iter, identity, detect_infeasible)
        L = cholesky_checked(H)
        sol = solve_general(L, F, G, h, tol, max_iter, detect_infeasible=detect_infeasible)
        solved = sol.status != int(Status.INFEASIBLE)
        return CoreSolution(sol.u, sol.multipliers, sol.active_index, sol.active_mask, solved, sol.status, L,
                            sol.regularize)

    return solver


def _with_bounds(c: Canonical) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack ``G u <= h``, ``u <= hi``, ``-u <= -lo`` into one row set (1 or B leading dim)."""
    q = c.F.shape[1]
    Gs, hs = [c.G], [c.h]
    eye = torch.eye(q, dtype=c.F.dtype, device=c.F.device).unsqueeze(0)
    if c.hi is not None:
        Gs.append(eye), hs.append(c.hi)
    if c.lo is not None:
        Gs.append(-eye), hs.append(-c.lo)
    if len(Gs) == 1:
        return c.G, c.h
    bG = max(g.shape[0] for g in Gs)
    bh = max(x.shape[0] for x in hs)
    G = torch.cat([g.expand(bG, -1, -1) for g in Gs], 1)
    h = torch.cat([x.expand(bh, -1) for x in hs], 1)
    return G, h


def _working_dtype(requested: torch.dtype | None, method: str) -> torch.dtype:
    """The dtype QPs are solved in (the result is cast back to the inputs' dtype).

    By default (``requested`` None) every QP is solved in float64: in float32 the feasibility tolerance
    ``1000 eps`` is 1.2e-4 relative, so a returned control could break a row by that much and a QP infeasible by
    less would be called feasible. A ``requested`` float32 is honoured by the exact methods (their candidates are
    built from the rows themselves); half precision (float16, bfloat16) is solved in float32 at least (at
    ``1000 eps`` of a half-precision type every QP would look feasible), and the general method always in float64
    (its interior point works at the scale of the whole problem: with ``|u_ref|`` far above the rows' scale, its
    rounding alone can break a row in float32).
    """
    if requested is None or method == "general":
        return torch.float64
    return torch.float32 if requested in (torch.float16, torch.bfloat16) else requested


def _verified(status: torch.Tensor, u: torch.Tensor, H: torch.Tensor, F: torch.Tensor, G: torch.Tensor,
              h: torch.Tensor, tol: float) -> torch.Tensor:
    """Demote ``OPTIMAL`` instances whose ``u`` breaks a row to ``INACCURATE`` (the last line of defence).

    Each row of ``G u <= h`` (bounds included) is checked in the original coordinates against the rounding scale
    of its evaluation: ``g_i . u - h_i <= tol * (||g_i|| (||u|| + ||F|| / max_j H_jj) + |h_i|)``; rows with
    ``h_i = +inf`` are absent. The test is invariant to the scale of each row and of the problem, never relative
    to another row. It is a backstop against gross errors (a wrong active set, a diverged iterate); the solvers'
    own feasibility decisions are made per row at the candidate's own rounding scale, independent of ``u_ref``.
    """
    finite_u = torch.isfinite(u).all(-1)
    if G.shape[1] == 0:
        holds = finite_u
    else:
        present = torch.isfinite(h)
        hf = torch.where(present, h, torch.zeros_like(h))
        excess = (G @ u.unsqueeze(-1)).squeeze(-1) - hf
        # ||g_i|| (||u|| + ||F|| / max H_jj), not |g_i| . |u|: each entry of a computed u carries the rounding of the
        # whole vector, and of the data it was computed from (the unconstrained minimiser's scale)
        u_scale = torch.linalg.vector_norm(u, dim=-1, keepdim=True) + torch.linalg.vector_norm(
            F, dim=-1, keepdim=True) / torch.diagonal(H, dim1=-2, dim2=-1).abs().amax(-1, keepdim=True)
        bound = tol * (torch.linalg.vector_norm(G, dim=-1) * u_scale + hf.abs())
        holds = ((excess <= bound) | ~present).all(-1) & finite_u
    unverified = (status == int(Status.OPTIMAL)) & ~holds
    if bool(unverified.any()):
        status = torch.where(unverified, torch.full_like(status, int(Status.INACCURATE)), status)
    return status


def _empty_result(c: Canonical, m: int, dtype: torch.dtype) -> QPResult:
    """The result of a batch of zero instances (every output with a leading dimension 0)."""
    q = c.F.shape[1]
    zeros = c.F.new_zeros
    return QPResult(zeros(0, q, dtype=dtype), torch.zeros(0, dtype=torch.long, device=c.F.device),
                    torch.zeros(0, m, dtype=torch.bool, device=c.F.device), zeros(0, m, dtype=dtype),
                    zeros(0, q, dtype=dtype), zeros(0, m, dtype=dtype))


def _pick_method(method: str, q: int) -> str:
    if method not in METHODS:
        raise ValueError(CHECKS["method"].format(got=method))
    if method == "exact" and q > MAX_EXACT_CONTROLS:
        raise ValueError(CHECKS["exact_q"].format(max=MAX_EXACT_CONTROLS, q=q))
    if method == "auto":
        return "exact" if q <= MAX_EXACT_CONTROLS else "general"
    return method


def _split_rows(lam: torch.Tensor, c: Canonical, m: int) -> tuple[torch.Tensor, torch.Tensor]:
    q = c.F.shape[1]
    rows = lam[:, :m]
    bound = lam.new_zeros(lam.shape[0], q)
    offset = m
    if c.hi is not None:
        bound = bound + lam[:, offset : offset + q]
        offset += q
    if c.lo is not None:
        bound = bound - lam[:, offset : offset + q]
    return rows, bound


def _take(c: Canonical, idx: torch.Tensor):
    """``(H, F, G, h, lo, hi)`` of instances ``idx`` (broadcast inputs expanded first)."""

    def take(t):
        return None if t is None else (t.expand(c.F.shape[0], *t.shape[1:]) if t.shape[0] == 1 else t)[idx]

    return take(c.H), c.F[idx], take(c.G), take(c.h), take(c.lo), take(c.hi)


def _weight_ratios(c: Canonical, idx: torch.Tensor, weight) -> torch.Tensor:
    """``weight ||g_i||^2 / lambda_min(H)`` per instance ``idx`` and row (n, m); ``weight`` a number or (n, m)."""
    H, _, G, *_ = (t.to(torch.float64) for t in _take(c, idx)[:3])
    lam_min = torch.linalg.eigvalsh(0.5 * (H + H.mT))[:, :1]
    return weight * (G * G).sum(-1) / lam_min


def _capped_weights(c: Canonical, idx: torch.Tensor, weight: float) -> torch.Tensor:
    """Per-row weights (n, m) of the relaxation: ``weight``, capped where ``weight ||g_i||^2 / lambda_min(H)``
    exceeds :data:`MAX_RELAX_RATIO` (there the slack barely moves the row in the metric of ``H`` and the relaxed QP
    is numerically degenerate; the cap keeps the least-violation point to about ``1 / MAX_RELAX_RATIO`` relative,
    all that float64 resolves, and deterministic)."""
    return weight / torch.clamp(_weight_ratios(c, idx, weight) / MAX_RELAX_RATIO, min=1.0)


def _relax_capped(c: Canonical, idx: torch.Tensor, weight: float, tol: float, max_iter: int):
    """:func:`_relax` with the weights of :func:`_capped_weights`; the instances whose relaxed QP does not verify
    are solved again with all their weights divided by one factor, so that the largest ratio is each of the smaller
    caps of :data:`RELAX_RATIOS` in turn (the rows keep their relative weights; a least-violation QP can be too
    degenerate to verify at 1e10)."""
    weights = _capped_weights(c, idx, weight)
    out = list(_relax(c, idx, weights, tol, max_iter))
    for cap in RELAX_RATIOS[1:]:
        retry = (out[-1] != Status.OPTIMAL).nonzero().flatten()
        if not retry.numel():
            break
        w = weights[retry]
        largest = _weight_ratios(c, idx[retry], w).amax(-1, keepdim=True)
        again = _relax(c, idx[retry], w * torch.clamp(cap / largest, max=1.0), tol, max_iter)
        solved = again[-1] == Status.OPTIMAL
        out = [o.index_put((retry[solved],), a[solved]) for o, a in zip(out, again)]
    return out


def _relax(c: Canonical, idx: torch.Tensor, weight, tol: float, max_iter: int):
    """Elastic relaxation of instances ``idx``: rows of G get a slack ``s`` with cost ``weight/2 ||s||^2``
    (``weight`` a number, or per-row weights of shape (n, m))."""
    n, q = idx.numel(), c.F.shape[1]
    m = c.G.shape[1]
    dtype = c.F.dtype
    # the relaxation is solved in float64: it is rare, and badly scaled in lower precision (large slack)
    H, F, G, h, lo, hi = (None if t is None else t.to(torch.float64) for t in _take(c, idx))
    if isinstance(weight, torch.Tensor):
        weight = weight.to(torch.float64)
    tol = min(tol, default_tol(torch.float64))
    # slack s = sigma * t with sigma = sqrt(mean diag H / weight): the augmented Hessian has the scale of H
    # whatever relax_weight and the scale of H are (a small H or a large weight stays positive definite)
    h_scale = torch.diagonal(H, dim1=-2, dim2=-1).mean(-1, keepdim=True)  # (n, 1), > 0 for a positive definite H
    sigma = torch.sqrt(h_scale / weight).expand(n, m)
    zeros = F.new_zeros(n, q, m)
    slack_block = torch.diag_embed(h_scale.expand(n, m))
    Haug = torch.cat((torch.cat((H, zeros), -1), torch.cat((zeros.mT, slack_block), -1)), 1)
    Faug = torch.cat((F, F.new_zeros(n, m)), 1)
    Gaug = torch.cat((G, -torch.diag_embed(sigma)), -1)
    Gfull, hfull = Gaug, h
    if hi is not None or lo is not None:
        Gb, hb = _with_bounds(Canonical(H, F, G.new_zeros(n, 0, q), h.new_zeros(n, 0), lo, hi, True))
        Gb = torch.cat((Gb, Gb.new_zeros(Gb.shape[0], Gb.shape[1], m)), -1)
        Gfull = torch.cat((Gaug, Gb.expand(n, -1, -1)), 1)
        hfull = torch.cat((h, hb.expand(n, -1)), 1)
    w, lam, idx_k, amask_k, status = QPFunction.apply(Haug, Faug, Gfull, hfull,
                                                        _general_core(tol, max_iter, detect_infeasible=False))
    active = _active_rows(idx_k, amask_k, Gfull.shape[1])[:, :m]
    slack = torch.clamp(w[:, q:].detach() * sigma.detach(), min=0.0)
    # the bounds are hard in the relaxation: the interior point meets them to its tolerance only, so the point
    # is clamped into the box (a clamped coordinate sits on its bound, where the bound takes the gradient)
    u = w[:, :q]
    if lo is not None:
        u = torch.clamp(u, min=lo.expand(n, q))
    if hi is not None:
        u = torch.clamp(u, max=hi.expand(n, q))
    return u.to(dtype), slack.to(dtype), lam[:, :m].to(dtype), lam[:, m:].to(dtype), active, status


class _Relaxation(NamedTuple):
    """A relaxation with options, resolved against one problem's rows (``G`` then the bounds, as stacked)."""

    rows: tuple[int, ...]                 # the rows that give way, indices into [G; hi; lo]
    exclusive: tuple[tuple[int, int], ...]  # positions in ``rows`` that cannot both be violated (two sides of a box)
    l1: bool
    max_slack: torch.Tensor | None        # (p,) bound of each relaxed row's slack; None: unbounded
    partitions: torch.Tensor              # (P, p) bool: each set of violated rows


def _relaxation(relax_rows, penalty: str, max_slack, side: str, c: Canonical) -> _Relaxation | None:
    """The relaxation options, checked against the rows and bounds of ``c``; None for the default relaxation."""
    check_choices(penalty, side)
    if relax_rows is None and penalty == "l2" and max_slack is None and side == "rows":
        return None
    m, q = c.G.shape[1], c.F.shape[1]
    if side == "bounds":
        if relax_rows is not None:
            raise ValueError(MESSAGES["relax_rows_side"])
        blocks = [b for b in (c.hi, c.lo) if b is not None]
        if not blocks:
            raise ValueError(MESSAGES["relax_no_bounds"])
        rows = tuple(range(m, m + q * len(blocks)))
        exclusive = tuple((j, q + j) for j in range(q)) if len(blocks) == 2 else ()
        what = "control (both of its bounds)"
    else:
        rows = _chosen_rows(range(m) if relax_rows is None else relax_rows, m)
        exclusive, what = (), "row"
    p = len(rows)
    slack = None
    if max_slack is not None:
        values = np.asarray(max_slack, dtype=float)
        count = q if side == "bounds" else p
        values = np.full(count, float(values)) if values.ndim == 0 else values
        if values.shape != (count,) or not np.all(values > 0):
            raise ValueError(MESSAGES["max_slack"].format(what=what, count=count, got=max_slack))
        values = np.tile(values, p // count)                   # a control's value serves both of its bounds
        slack = torch.as_tensor(values.copy(), dtype=torch.float64, device=c.F.device)
    count = 2**p if not exclusive else 3**len(exclusive) * 2 ** (p - 2 * len(exclusive))
    if count > MAX_RELAX_PARTITIONS:
        raise ValueError(MESSAGES["partitions"].format(count=count, p=p, limit=MAX_RELAX_PARTITIONS))
    bits = (torch.arange(2**p, device=c.F.device)[:, None] >> torch.arange(p, device=c.F.device)) & 1 > 0
    for a, b in exclusive:
        bits = bits[~(bits[:, a] & bits[:, b])]
    return _Relaxation(rows, exclusive, penalty == "l1", slack, bits)


def _chosen_rows(relax_rows, m: int) -> tuple[int, ...]:
    """Row indices from a boolean mask (m,) or a sequence of distinct indices in [0, m)."""
    values = relax_rows.detach().cpu().numpy() if isinstance(relax_rows, torch.Tensor) else np.asarray(
        list(relax_rows) if isinstance(relax_rows, range) else relax_rows)
    if values.dtype == bool and values.shape == (m,):
        rows = tuple(int(i) for i in np.nonzero(values)[0])
    elif values.ndim == 1 and values.dtype.kind in "iu":
        rows = tuple(int(i) for i in values)
    else:
        rows = ()
    if not rows or len(set(rows)) != len(rows) or not all(0 <= i < m for i in rows):
        raise ValueError(MESSAGES["relax_rows"].format(m=m, got=relax_rows))
    return rows


def _solve_rows(H, F, G, h, chosen: str, tol: float, max_iter: int):
    """``(u, multipliers, active index, active mask, status)`` of the posed QPs ``G u <= h``, verified."""
    q = F.shape[1]
    if chosen == "exact":
        core = _planar_core(tol) if q == 2 else _exact_core(tol)
    else:
        core = _general_core(tol, max_iter)
    u, lam, idx_k, amask_k, status = QPFunction.apply(H, F, G, h, core)
    return u, lam, idx_k, amask_k, _verified(status, u.detach(), H, F, G, h, tol)


def _relax_partitions(c: Canonical, idx: torch.Tensor, spec: _Relaxation, weight: float, tol: float, max_iter: int,
                      chosen: str):
    """The relaxation with options of instances ``idx``, exactly: the least objective over its partitions.

    For the relaxed rows ``R`` (of ``[G; hi; lo]``), violation ``t_i = g_i u - h_i`` and penalty ``pen(t) = weight
    t`` (L1) or ``weight_i / 2 t^2`` (L2, weights capped as in the default relaxation), the relaxation is
    ``min 1/2 u^T H u + F^T u + sum_{i in R} pen(max(0, t_i))`` over the other rows (hard) and ``t_i <= max_slack_i``.
    On the region where exactly the rows ``V`` are violated the objective is quadratic: the partition's QP has
    ``H + sum_V w_i g_i g_i^T`` and ``F - sum_V w_i h_i g_i`` (L2) or ``F + weight sum_V g_i`` (L1), the rows of
    ``V`` flipped (``t_i >= 0``) and capped, the others kept. Every partition's region lies in the relaxation's
    feasible set and their union covers it, so the partition minimiser of least objective is the relaxation's.
    Returns what :func:`_relax` returns, with status ``OPTIMAL`` where the relaxation was solved and
    ``INFEASIBLE`` where it has no point (hard rows in conflict, slack bounds too tight): there the default
    relaxation's point is returned (or ``INACCURATE`` when that does not verify).
    """
    n, m, q = idx.numel(), c.G.shape[1], c.F.shape[1]
    dtype = c.F.dtype
    H, F, G, h, lo, hi = (None if t is None else t.to(torch.float64) for t in _take(c, idx))
    Gf, hf = _with_bounds(Canonical(H, F, G, h, lo, hi, True))
    Gf, hf = Gf.expand(n, -1, -1), hf.expand(n, -1)
    mf = Gf.shape[1]
    rows = torch.tensor(spec.rows, device=Gf.device)
    V = spec.partitions.to(torch.float64)                            # (P, p)
    P, p = V.shape
    violated = spec.partitions
    gR, hR = Gf[:, rows], hf[:, rows]                               # (n, p, q), (n, p)
    present = torch.isfinite(hR)
    hR0 = torch.where(present, hR, torch.zeros_like(hR))
    sign = torch.ones(P, mf, dtype=torch.float64, device=Gf.device)
    sign[:, rows] = 1.0 - 2.0 * V
    Gp = sign[None, :, :, None] * Gf[:, None]                        # (n, P, mf, q): violated rows flipped
    hp = torch.where(sign[None] > 0, hf[:, None], -torch.where(torch.isfinite(hf), hf, torch.zeros_like(hf))[:, None])
    invalid = (violated[None] & ~present[:, None]).any(-1)          # an absent bound cannot be violated
    if spec.max_slack is not None:
        cap = torch.where(violated[None], hR[:, None] + spec.max_slack, torch.full_like(hR[:, None], math.inf))
        Gp = torch.cat((Gp, gR[:, None].expand(n, P, p, q)), 2)
        hp = torch.cat((hp, cap.expand(n, P, p)), 2)
    if spec.l1:
        w = torch.full_like(hR, float(weight))
        Hp = H[:, None].expand(n, P, q, q)
        Fp = F[:, None] + weight * torch.einsum("Pp,npq->nPq", V, gR)
    else:
        lam_min = torch.linalg.eigvalsh(0.5 * (H + H.mT))[:, :1]
        w = weight / torch.clamp(weight * (gR * gR).sum(-1) / lam_min / MAX_RELAX_RATIO, min=1.0)
        Hp = H[:, None] + torch.einsum("Pp,np,npq,npr->nPqr", V, w, gR, gR)
        Fp = F[:, None] - torch.einsum("Pp,np,npq->nPq", V, w * hR0, gR)
    flat = (Hp.reshape(n * P, q, q), Fp.reshape(n * P, q), Gp.reshape(n * P, -1, q), hp.reshape(n * P, -1))
    u, lam, idx_k, amask_k, status = _solve_rows(*flat, chosen, min(tol, default_tol(torch.float64)), max_iter)
    ok = (status == int(Status.OPTIMAL)).reshape(n, P) & ~invalid
    uu = u.detach().reshape(n, P, q)
    t = torch.einsum("npq,nPq->nPp", gR, uu) - hR[:, None]           # -inf on an absent bound
    excess = torch.clamp(t, min=0.0)
    penalty = w[:, None] * excess if spec.l1 else 0.5 * w[:, None] * excess**2
    objective = (0.5 * torch.einsum("nPq,nqr,nPr->nP", uu, H, uu) + torch.einsum("nPq,nq->nP", uu, F)
                 + penalty.sum(-1))
    objective = torch.where(ok, objective, torch.full_like(objective, math.inf))
    best = objective.argmin(-1)
    solved = ok.any(-1)
    chosen_rows = torch.arange(n, device=Gf.device) * P + best
    u_best, lam_best = u[chosen_rows], lam[chosen_rows]
    taken, t_best = violated[best], t[torch.arange(n), best]
    rate = w if spec.l1 else w * torch.clamp(t_best, min=0.0)        # d pen / dt on a violated row
    capped = lam_best[:, mf:] if spec.max_slack is not None else 0.0
    mult = lam_best[:, :mf].clone()
    mult[:, rows] = torch.where(taken, rate - lam_best[:, rows] + capped, lam_best[:, rows])
    active = _active_rows(idx_k[chosen_rows], amask_k[chosen_rows], flat[2].shape[1])[:, :mf]
    active[:, rows] |= taken
    slack = u_best.new_zeros(n, m)
    in_g = rows < m
    slack[:, rows[in_g]] = torch.clamp(t_best[:, in_g], min=0.0).to(slack.dtype)
    if lo is not None and spec.rows[0] < m:        # rows give way, the box is hard: remove its rounding
        u_best = torch.maximum(u_best, lo.expand(n, q))
    if hi is not None and spec.rows[0] < m:
        u_best = torch.minimum(u_best, hi.expand(n, q))
    status = torch.where(solved, int(Status.OPTIMAL), int(Status.INFEASIBLE)).to(torch.long)
    out = [u_best, slack, mult[:, :m], mult[:, m:], active[:, :m], status]
    fallback = (~solved).nonzero().flatten()
    if fallback.numel():                           # no point of the relaxation: the default relaxation's, flagged
        again = _relax_capped(c, idx[fallback], float(weight), tol, max_iter)
        again[-1] = torch.where(again[-1] == int(Status.OPTIMAL), int(Status.INFEASIBLE),
                                int(Status.INACCURATE)).to(torch.long)
        out = [o.index_put((fallback,), a.to(o.dtype)) for o, a in zip(out, again)]
    return [o.to(dtype) for o in out[:4]] + out[4:]


def _active_rows(idx: torch.Tensor, amask: torch.Tensor, m: int) -> torch.Tensor:
    """Boolean (B, m) active-row mask from padded indices (B, k) and their validity mask."""
    out = torch.zeros(idx.shape[0], m, dtype=torch.long, device=idx.device)
    if m == 0 or idx.shape[1] == 0:
        return out > 0
    return out.scatter_add_(1, idx, amask.long()) > 0


def _fast_inputs(H, F, G, h):
    """``(H or None, F, G, h, batched)`` with leading batch dimensions, when every input is a contiguous CPU
    float64 tensor whose shape :func:`solve_qp` accepts without broadcasting other than a leading 1, and the
    compiled kernels cover ``q`` (2, or 4 and more); else None (the validating path decides)."""
    T, f64 = torch.Tensor, torch.float64
    if not (type(F) is T and type(G) is T and type(h) is T and (H is None or type(H) is T)):
        return None
    if not (F.dtype is f64 and G.dtype is f64 and h.dtype is f64 and (H is None or H.dtype is f64)):
        return None
    if not (F.is_cpu and G.is_cpu and h.is_cpu and (H is None or H.is_cpu)):
        return None
    batched = F.dim() == 2
    if batched:
        B, q = F.shape
    elif F.dim() == 1 and G.dim() == 2 and h.dim() == 1 and (H is None or H.dim() == 2):
        B, q = 1, F.shape[0]
        F = F.unsqueeze(0)
    else:
        return None
    if not (q == 2 or q > MAX_EXACT_CONTROLS) or B == 0 or G.dim() not in (2, 3) or h.dim() not in (1, 2):
        return None
    G = G if G.dim() == 3 else G.unsqueeze(0)
    h = h if h.dim() == 2 else h.unsqueeze(0)
    m = G.shape[1]
    if m == 0 or G.shape[0] not in (1, B) or G.shape[2] != q or h.shape[0] not in (1, B) or h.shape[1] != m:
        return None
    if H is not None:
        H = H if H.dim() == 3 else H.unsqueeze(0)
        if H.dim() != 3 or H.shape[0] not in (1, B) or H.shape[1:] != (q, q) or not H.is_contiguous():
            return None
    if not (F.is_contiguous() and G.is_contiguous() and h.is_contiguous()):
        return None
    return H, F, G, h, batched


def _fast_bounds(lo, hi, B: int, q: int, batched: bool) -> tuple | None:
    """``(lo, hi)`` of the fast path, each None or (1 or B, q), when every given bound is a contiguous CPU float64
    tensor of shape (q,), or (1, q) or (B, q) in a batched call, and no ``lo`` exceeds its ``hi``; else None (the
    validating path decides, and reports a crossed box however little it is crossed)."""
    out = []
    for b in (lo, hi):
        if b is None:
            out.append(None)
            continue
        if not (type(b) is torch.Tensor and b.dtype is torch.float64 and b.is_cpu and b.is_contiguous()):
            return None
        if b.dim() != 1 and not batched:          # a 2-D bound makes the call batched
            return None
        b = b.unsqueeze(0) if b.dim() == 1 else b
        if b.dim() != 2 or b.shape[0] not in (1, B) or b.shape[1] != q:
            return None
        out.append(b)
    if out[0] is not None and out[1] is not None and bool((out[0] > out[1]).any()):
        return None
    return tuple(out)


class _Fast(NamedTuple):
    """What :func:`_fast_path` solved: the result, the instances it did not verify (None: every one), and the
    canonical inputs ``(H, F, G, h, lo, hi)`` (leading size 1 or B) those are taken from."""

    result: QPResult
    redo: torch.Tensor | None
    inputs: tuple


def _fast_path(H, F, G, h, tol: float | None, max_iter: int, lo=None, hi=None) -> _Fast | None:
    """:func:`solve_qp` for canonical CPU float64 tensors through the compiled kernels, with few tensor operations.

    The inputs' finiteness is checked and the final check of :func:`_verified` is applied in C (the same formula),
    both in the solve's own compiled call (:class:`~hocbf.qp._fused.FusedQP`, one call each way, an input shared by
    the batch given the sum of its gradients in C). A box ``lo <= u <= hi`` becomes rows, stacked as the
    validating path stacks them. Returns None, and the validating path runs instead, for
    anything else: other types, dtypes, devices or shapes, an input that is not finite, a Hessian that is not
    positive definite, or an unbatched or wholly unverified batch. The instances that are not verified optima
    are named in ``redo``: the caller solves them again through the validating path (which flags or relaxes
    them as asked), or runs it on the whole batch (to raise). float32 inputs are solved in float64 and the result
    cast back, as the validating path does by default.
    """
    single = type(F) is torch.Tensor and F.dtype is torch.float32
    if single:                                      # differentiable casts; mixed dtypes take the validating path
        given = [t for t in (H, G, h, lo, hi) if t is not None]
        if not all(type(t) is torch.Tensor and t.dtype is torch.float32 for t in given):
            return None
        H, F, G, h, lo, hi = (None if t is None else t.double() for t in (H, F, G, h, lo, hi))
    inputs = _fast_inputs(H, F, G, h)
    if inputs is None:
        return None
    H, F, G, h, batched = inputs
    B, q = F.shape
    m = G.shape[1]
    box = None
    if lo is not None or hi is not None:
        bounds = _fast_bounds(lo, hi, B, q, batched)
        if bounds is None:
            return None
        lo, hi = bounds
        box = Canonical(H, F, G, h, lo, hi, True)
    Gf, hf = (G, h) if box is None else _with_bounds(box)
    tol = default_tol(torch.float64) if tol is None else float(tol)
    if q == 2:
        kernel, solve = _planar_c, partial(_planar_c.fused_solve, tol=tol)
    else:
        kernel, solve = _general_c, partial(_general_c.fused_solve, tol=tol, max_steps=max_iter)
    if not kernel.available(F):
        return None
    u, lam, active, ok, others = FusedQP.apply(H, F, Gf, hf, solve)     # one compiled call each way
    if others < 0 or (others and (others == B or not batched)):
        return None
    status = torch.zeros(B, dtype=torch.long)                          # Status.OPTIMAL
    if others:                                                          # the unverified ones, until validated
        status = torch.where(ok, int(Status.OPTIMAL), int(Status.INACCURATE))
    if box is None:
        result = QPResult(u, status, active, lam, lam.new_zeros(B, q), lam.new_zeros(B, m))
    else:
        rows, bound = _split_rows(lam, box, m)
        result = QPResult(u, status, active[:, :m], rows, bound, lam.new_zeros(B, m))
    if single:
        result = QPResult(*(t.float() if t.is_floating_point() else t for t in result))
    if not batched:
        result = QPResult(*(t.squeeze(0) for t in result))
    return _Fast(result, (~ok).nonzero().flatten() if others else None, (H, F, G, h, lo, hi))


def _instances(inputs: tuple, idx: torch.Tensor) -> tuple:
    """The instances ``idx`` of canonical inputs (those of leading size 1 are shared, and stay so)."""
    B = inputs[1].shape[0]
    return tuple(t if t is None or t.shape[0] != B else t[idx] for t in inputs)


def solve_qp(
    H,
    F,
    G=None,
    h=None,
    *,
    lo=None,
    hi=None,
    method: str = "auto",
    infeasible: str = "raise",
    relax_weight: float = 1e6,
    tol: float | None = None,
    solve_dtype: torch.dtype | None = None,
    max_iter: int = 50,
    relax_rows=None,
    relax_penalty: str = "l2",
    max_slack=None,
    relax_side: str = "rows",
) -> QPResult:
    """Solve ``min 1/2 u^T H u + F^T u  s.t.  G u <= h, lo <= u <= hi`` for a batch, differentiably.

    Parameters
    ----------
    H : array_like or None, shape (q, q) or (B, q, q)
        Symmetric positive definite Hessian (only its symmetric part is used). ``None`` means identity.
    F : array_like, shape (q,) or (B, q)
        Linear term. In a BarrierNet, ``F = -H u_ref``.
    G : array_like or None, shape (m, q) or (B, m, q)
        Inequality rows. For rows written ``A u + c >= 0`` pass ``G = -A``, ``h = c``.
    h : array_like or None, shape (m,) or (B, m)
        Right-hand sides; ``+inf`` marks an absent row (useful to pad a variable number of rows).
    lo, hi : array_like or None, shape (), (q,) or (B, q)
        Box bounds (``-inf`` / ``+inf`` entries mean unbounded); they become extra rows.
    method : {"auto", "exact", "general"}
        ``"exact"``: active-set enumeration, ``q <= 3`` (:mod:`hocbf.qp.exact`); ``"general"``: interior point
        plus exact active-set re-solve (:mod:`hocbf.qp.general`), on CPU in float64 a compiled dual active-set
        method whose unverified instances go to the interior point (:mod:`hocbf.qp._general_c`); ``"auto"`` picks
        exact for ``q <= 3``. Every path runs on any device (torch), the compiled ones on CPU in float64 only.
    infeasible : {"raise", "flag", "relax"}
        What to do with infeasible instances. ``"raise"``: :class:`~hocbf.errors.InfeasibleQPError` naming
        them (and :class:`~hocbf.errors.SolverError` for unverified ``INACCURATE`` instances). ``"flag"`` and
        ``"relax"`` both return, for each infeasible instance, the solution of the elastic relaxation

        ``min_{u,s} 1/2 u^T H u + F^T u + relax_weight/2 ||s||^2  s.t.  G u - s <= h,  lo <= u <= hi``

        (equivalently the objective plus ``relax_weight/2 * sum_i max(0, g_i^T u - h_i)^2``; the box stays
        hard), differentiable through its own KKT system; ``"flag"`` reports them as ``INFEASIBLE``,
        ``"relax"`` as ``RELAXED``. Each row's weight is capped where ``relax_weight ||g_i||^2 /
        lambda_min(H)`` exceeds :data:`MAX_RELAX_RATIO` (as :class:`~hocbf.SafetyFilter` does: beyond it float64
        does not resolve the weighted problem); an instance whose relaxed QP does not verify is solved again with
        its weights divided by one factor, down to the smaller caps of :data:`RELAX_RATIOS` (a least-violation
        problem can be too degenerate to verify at 1e10); one that verifies at none of them is ``INACCURATE``.
        The relaxation is solved in float64. Feasible instances are always solved exactly as posed. The options
        below pose another relaxation (see Notes).
    relax_weight : float
        Weight of the violation in the relaxation (absolute, in units of the objective): of its square with the
        L2 penalty, of the violation itself with the L1 penalty.
    tol : float, optional
        Relative tolerance of feasibility and degeneracy tests (default ``1000 * eps`` of the solve dtype).
    solve_dtype : torch.dtype, optional
        The dtype the QPs are solved in; ``u`` and the other outputs are cast back to the inputs' dtype. Default
        float64 whatever the inputs' dtype: each returned row then holds to float64 rounding (plus the final cast)
        and infeasibility is decided in float64. ``torch.float32`` (faster on some GPUs) is honoured by the exact
        methods, with their float32 tolerance ``1000 eps`` = 1.2e-4 relative: a returned row can break by that
        much, and a QP infeasible by less can be called feasible. Half precision is solved in float32 at least (at
        half precision every tolerance would be too coarse to tell a feasible QP from an infeasible one); the
        general method always solves in float64.
    max_iter : int
        Iteration limit of the interior point method (general method and relaxation), and of the active-set
        changes per instance of the compiled general method (CPU float64).
    relax_rows : array_like of bool, shape (m,), or sequence of int, optional
        The rows of ``G`` that may give way in the relaxation (a mask or their indices); the others stay hard.
        Default: every row.
    relax_penalty : {"l2", "l1"}
        Penalty of each slack: ``relax_weight/2 s^2`` (default) or the exact penalty ``relax_weight s``.
    max_slack : float or array_like, shape (p,) or (q,), optional
        Bound ``s_i <= max_slack_i`` of each slack, ``> 0`` (``+inf``: unbounded): one number for all, one per
        relaxed row in order, or with ``relax_side="bounds"`` one per control (both of its bounds).
    relax_side : {"rows", "bounds"}
        What gives way: the rows (default; the box stays hard) or the bounds (every row stays hard, ``u`` may leave
        the box by the slack, in control units).

    Returns
    -------
    QPResult
        ``u`` (B, q) differentiable; ``status`` (B,); ``active`` and ``multipliers`` (B, m) for the rows of
        ``G``; ``bound_multipliers`` (B, q); ``slack`` (B, m). Unbatched inputs give unbatched outputs.

    Raises
    ------
    ShapeError, NonFiniteInputError, TypeError, ValueError
        Malformed input (messages name the argument); ``ValueError`` also for ``H`` not positive definite,
        ``lo > hi`` and unknown options.
    InfeasibleQPError, SolverError
        In ``infeasible="raise"`` mode.

    Notes
    -----
    ``OPTIMAL`` is only reported for a ``u`` that satisfies every row and bound to its own rounding scale,
    ``g_i . u - h_i <= tol * (||g_i|| (||u|| + ||F|| / max_j H_jj) + |h_i|)``, checked in the original
    coordinates after the solve (the scale of the point and of the unconstrained minimiser); an
    instance that fails this check is ``INACCURATE``. Every feasibility and activity decision normalises each row
    by its own norm, so scaling a row (or the whole problem) does not change the status or the solution.

    Gradients are the implicit KKT gradients at the identified active set (:mod:`hocbf.qp.kkt`); inputs
    broadcast over the batch receive the sum of the per-instance gradients.

    **Relaxation options.** With any of ``relax_rows``, ``max_slack``, ``relax_penalty="l1"`` or
    ``relax_side="bounds"``, an infeasible instance solves

    ``min_{u,s} 1/2 u^T H u + F^T u + sum_{i in R} pen(s_i)  s.t.  g_i u - s_i <= h_i,  0 <= s_i <= max_slack_i
    (i in R),  g_j u <= h_j (the other rows and bounds)``,

    where ``R`` is the relaxed set (the chosen rows of ``G``, or the bounds) and ``pen(s) = relax_weight/2 s^2``
    (L2, each row's weight capped as above) or ``relax_weight s`` (L1). It is solved exactly, by enumerating the
    partitions of ``R`` into violated and satisfied rows (at most :data:`MAX_RELAX_PARTITIONS`): on each the
    problem is a strictly convex QP, solved by ``method``, and the least objective wins; its KKT gradient is the
    relaxation's. The L1 penalty is exact: where the QP with the rows of ``R`` hard is feasible and
    ``relax_weight`` exceeds the largest multiplier of those rows, its solution is the relaxation's (no row of
    ``R`` gives way that need not), so only the rows that must give way get slack. Status: ``RELAXED``
    (``"relax"``) or ``INFEASIBLE`` (``"flag"``) with that point; ``INFEASIBLE`` in either mode when the
    relaxation itself has no point (the hard rows conflict, or ``max_slack`` is too small), with the point of the
    default relaxation (every row, L2, box hard) as a documented fallback; ``INACCURATE`` if that does not verify.
    ``slack`` holds the slack of the relaxed rows of ``G`` (zero on hard rows and, with ``relax_side="bounds"``,
    everywhere: the box's violation is ``u - hi`` or ``lo - u`` where positive).

    Examples
    --------
    >>> import torch
    >>> from hocbf.qp import solve_qp
    >>> H, F = torch.eye(2, dtype=torch.float64), torch.tensor([-1.0, -1.0], dtype=torch.float64)
    >>> G, h = torch.tensor([[1.0, 1.0]], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64)
    >>> solve_qp(H, F, G, h).u
    tensor([0.5000, 0.5000], dtype=torch.float64)
    """
    if infeasible not in INFEASIBLE_MODES:
        raise ValueError(CHECKS["infeasible_mode"].format(got=infeasible))
    if not (isinstance(relax_weight, (int, float)) and math.isfinite(relax_weight) and relax_weight > 0):
        raise ValueError(CHECKS["relax_weight"].format(got=relax_weight))
    if tol is not None and not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise ValueError(CHECKS["tol"].format(got=tol))
    options = not (relax_rows is None and relax_penalty == "l2" and max_slack is None and relax_side == "rows")
    fast = None
    if method == "auto" and solve_dtype in (None, torch.float64) and not options:
        fast = _fast_path(H, F, G, h, tol, max_iter, lo, hi)
        if fast is not None and fast.redo is None:
            return fast.result
    settings = (method, infeasible, float(relax_weight), tol, solve_dtype, max_iter, relax_rows, relax_penalty,
                max_slack, relax_side)
    if fast is not None and infeasible != "raise":             # only the unverified instances, validated
        again = _validated(*_instances(fast.inputs, fast.redo), *settings)
        return QPResult(*(t.index_put((fast.redo,), a.to(t.dtype)) for t, a in zip(fast.result, again)))
    return _validated(H, F, G, h, lo, hi, *settings)


def _validated(H, F, G, h, lo, hi, method, infeasible, relax_weight, tol, solve_dtype, max_iter, relax_rows,
               relax_penalty, max_slack, relax_side) -> QPResult:
    """:func:`solve_qp` through the validating path (its arguments in order, checked by it)."""
    c = canonicalize(H, F, G, h, lo, hi)
    spec = _relaxation(relax_rows, relax_penalty, max_slack, relax_side, c)
    out_dtype = c.F.dtype
    B, q = c.F.shape
    m = c.G.shape[1]
    chosen = _pick_method(method, q)
    work_dtype = _working_dtype(solve_dtype, chosen)
    if work_dtype != out_dtype:
        c = Canonical(*(None if t is None else t.to(work_dtype) for t in c[:6]), c.batched)
    if B == 0:
        return _empty_result(c, m, out_dtype)
    tol = default_tol(c.F.dtype) if tol is None else float(tol)
    Gf, hf = _with_bounds(c)
    u, lam, idx_k, amask_k, status = _solve_rows(c.H, c.F, Gf, hf, chosen, tol, max_iter)
    lam_rows, lam_bounds = _split_rows(lam, c, m)
    active = _active_rows(idx_k, amask_k, Gf.shape[1])[:, :m]
    slack = lam_rows.new_zeros(B, m)
    bad = status == Status.INFEASIBLE
    if infeasible == "raise":
        if bad.any():
            raise InfeasibleQPError(CHECKS["infeasible"].format(count=int(bad.sum()), batch=B,
                                                                  which=format_indices(bad)))
        inacc = status == Status.INACCURATE
        if inacc.any():
            raise SolverError(CHECKS["inaccurate"].format(count=int(inacc.sum()), batch=B,
                                                            which=format_indices(inacc)))
    elif bad.any():
        idx = bad.nonzero().flatten()
        if spec is None:
            u_r, s_r, lam_r, lam_b, act_r, st_r = _relax_capped(c, idx, float(relax_weight), tol, max_iter)
        else:
            u_r, s_r, lam_r, lam_b, act_r, st_r = _relax_partitions(c, idx, spec, float(relax_weight), tol,
                                                                    max_iter, chosen)
        u = u.index_put((idx,), u_r)
        slack = slack.index_put((idx,), s_r)
        lam_rows = lam_rows.index_put((idx,), lam_r)
        _, lam_bb = _split_rows(torch.cat((lam_r, lam_b), 1), c, m)
        lam_bounds = lam_bounds.index_put((idx,), lam_bb)
        active = active.index_put((idx,), act_r)
        label = Status.RELAXED if infeasible == "relax" else Status.INFEASIBLE
        kept = int(Status.INFEASIBLE) if spec is not None else int(Status.INACCURATE)     # a fallback stays flagged
        new = torch.where(st_r == Status.OPTIMAL, int(label),
                          torch.where(st_r == kept, kept, int(Status.INACCURATE))).to(status.dtype)
        status = status.index_put((idx,), new)
    if out_dtype != u.dtype:
        u = u.to(out_dtype)
        lam_rows, lam_bounds, slack = lam_rows.to(out_dtype), lam_bounds.to(out_dtype), slack.to(out_dtype)
    result = QPResult(u, status, active, lam_rows, lam_bounds, slack)
    if not c.batched:
        result = QPResult(*(t.squeeze(0) for t in result))
    return result

