"""Public entry point: batched, differentiable QP solve with per-instance status and infeasibility modes."""

from __future__ import annotations

import math

import torch

from hocbf.errors import InfeasibleQPError, SolverError
from hocbf.qp import _general_c, _planar_c
from hocbf.qp._linalg import is_identity
from hocbf.qp._validate import MESSAGES, Canonical, canonicalize, cholesky_checked, format_indices
from hocbf.qp._whiten import default_tol
from hocbf.qp.exact import MAX_EXACT_CONTROLS, solve_exact
from hocbf.qp.general import solve_general
from hocbf.qp.kkt import CoreSolution, QPFunction
from hocbf.qp.planar import planar_backward, solve_planar
from hocbf.qp.status import QPResult, Status

__all__ = ["solve_qp", "METHODS", "INFEASIBLE_MODES"]

METHODS = ("auto", "exact", "general")
MAX_RELAX_RATIO = 1e10  #: cap of ``relax_weight ||g_i||^2 / lambda_min(H)`` in the relaxation (what float64 resolves)
#: caps tried in turn for the instances whose relaxed QP does not verify at the previous one
RELAX_RATIOS = (MAX_RELAX_RATIO, 1e7, 1e4)
INFEASIBLE_MODES = ("raise", "flag", "relax")


def _planar_core(tol: float):
    def solver(H, F, G, h) -> CoreSolution:
        Hs, m = (None if is_identity(H) else H), G.shape[1]
        if _planar_c.available(F, G, h):  # the compiled loop (CPU float64)
            sol = _planar_c.solve_planar_c(Hs, F, G, h, tol)
            u, lam, idx, amask = sol.u, sol.multipliers, sol.active_index, sol.active_mask
            status = torch.where(sol.feasible, int(Status.OPTIMAL), int(Status.INFEASIBLE))
            backward = _planar_c.planar_backward_c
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
            return _general_c.solve(H, F, G, h, tol, max_iter, is_identity(H), detect_infeasible)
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


def _working_dtype(dtype: torch.dtype, method: str) -> torch.dtype:
    """The dtype QPs are solved in: half precision (float16, bfloat16) is solved in float32, and the general
    method always in float64; the result is cast back.

    At ``1000 eps`` of a half-precision type every tolerance would be ~0.1-1 relative, enough to call any QP
    feasible. The general method's interior point works at the scale of the whole problem: in float32, with
    ``|u_ref|`` far above the rows' scale, its rounding alone can break a row. The exact methods build every
    candidate from the rows themselves and keep the requested precision (at least float32).
    """
    if method == "general" and dtype != torch.float64:
        return torch.float64
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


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
        raise ValueError(MESSAGES["method"].format(got=method))
    if method == "exact" and q > MAX_EXACT_CONTROLS:
        raise ValueError(MESSAGES["exact_q"].format(max=MAX_EXACT_CONTROLS, q=q))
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


def _fast_path(H, F, G, h, tol: float | None, max_iter: int) -> QPResult | None:
    """:func:`solve_qp` for canonical CPU float64 tensors through the compiled kernels, with few tensor operations.

    The inputs' finiteness is checked and the final check of :func:`_verified` is applied in C (the same formula).
    Returns None, and the validating path runs instead, for anything else: other types, dtypes, devices or
    shapes, an input that is not finite, or any instance that is not a verified optimum (the validating path
    then raises, flags or relaxes it, as the caller asked).
    """
    inputs = _fast_inputs(H, F, G, h)
    if inputs is None:
        return None
    H, F, G, h, batched = inputs
    q = F.shape[1]
    kernel = _planar_c.available(F) if q == 2 else _general_c.available(F)
    if not kernel or not _general_c.clean_c(H, F, G, h):
        return None
    tol = default_tol(torch.float64) if tol is None else float(tol)
    core = _planar_core(tol) if q == 2 else _general_core(tol, max_iter)
    Hf = torch.eye(q, dtype=torch.float64).unsqueeze(0) if H is None else H
    u, lam, idx_k, amask_k, status = QPFunction.apply(Hf, F, G, h, core)
    status, others = _general_c.verified_c(status, u.detach(), H, F, G, h, tol)
    if others:
        return None
    B, m = lam.shape
    result = QPResult(u, status, _active_rows(idx_k, amask_k, m), lam, lam.new_zeros(B, q), lam.new_zeros(B, m))
    return result if batched else QPResult(*(t.squeeze(0) for t in result))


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
        The relaxation is solved in float64. Feasible instances are always solved exactly as posed.
    relax_weight : float
        Weight of the squared violation in the relaxation (absolute, in units of the objective).
    tol : float, optional
        Relative tolerance of feasibility and degeneracy tests (default ``1000 * eps`` of the solve dtype).
    solve_dtype : torch.dtype, optional
        Solve in this dtype (e.g. ``torch.float64`` for float32 inputs); ``u`` is cast back. Half precision
        (float16, bfloat16; inputs or ``solve_dtype``) is always solved in float32: at half precision every
        tolerance would be too coarse to tell a feasible QP from an infeasible one; the general method always
        solves in float64.
    max_iter : int
        Iteration limit of the interior point method (general method and relaxation), and of the active-set
        changes per instance of the compiled general method (CPU float64).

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
        raise ValueError(MESSAGES["infeasible_mode"].format(got=infeasible))
    if not (isinstance(relax_weight, (int, float)) and math.isfinite(relax_weight) and relax_weight > 0):
        raise ValueError(MESSAGES["relax_weight"].format(got=relax_weight))
    if tol is not None and not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise ValueError(MESSAGES["tol"].format(got=tol))
    if lo is None and hi is None and method == "auto" and solve_dtype in (None, torch.float64):
        fast = _fast_path(H, F, G, h, tol, max_iter)
        if fast is not None:
            return fast
    c = canonicalize(H, F, G, h, lo, hi)
    out_dtype = c.F.dtype
    B, q = c.F.shape
    m = c.G.shape[1]
    chosen = _pick_method(method, q)
    work_dtype = _working_dtype(out_dtype if solve_dtype is None else solve_dtype, chosen)
    if work_dtype != out_dtype:
        c = Canonical(*(None if t is None else t.to(work_dtype) for t in c[:6]), c.batched)
    if B == 0:
        return _empty_result(c, m, out_dtype)
    tol = default_tol(c.F.dtype) if tol is None else float(tol)
    if chosen == "exact":
        core = _planar_core(tol) if q == 2 else _exact_core(tol)
    else:
        core = _general_core(tol, max_iter)
    Gf, hf = _with_bounds(c)
    u, lam, idx_k, amask_k, status = QPFunction.apply(c.H, c.F, Gf, hf, core)
    status = _verified(status, u.detach(), c.H, c.F, Gf, hf, tol)
    lam_rows, lam_bounds = _split_rows(lam, c, m)
    active = _active_rows(idx_k, amask_k, Gf.shape[1])[:, :m]
    slack = lam_rows.new_zeros(B, m)
    bad = status == Status.INFEASIBLE
    if infeasible == "raise":
        if bad.any():
            raise InfeasibleQPError(MESSAGES["infeasible"].format(count=int(bad.sum()), batch=B,
                                                                  which=format_indices(bad)))
        inacc = status == Status.INACCURATE
        if inacc.any():
            raise SolverError(MESSAGES["inaccurate"].format(count=int(inacc.sum()), batch=B,
                                                            which=format_indices(inacc)))
    elif bad.any():
        idx = bad.nonzero().flatten()
        u_r, s_r, lam_r, lam_b, act_r, st_r = _relax_capped(c, idx, float(relax_weight), tol, max_iter)
        u = u.index_put((idx,), u_r)
        slack = slack.index_put((idx,), s_r)
        lam_rows = lam_rows.index_put((idx,), lam_r)
        _, lam_bb = _split_rows(torch.cat((lam_r, lam_b), 1), c, m)
        lam_bounds = lam_bounds.index_put((idx,), lam_bb)
        active = active.index_put((idx,), act_r)
        label = Status.RELAXED if infeasible == "relax" else Status.INFEASIBLE
        new = torch.where(st_r == Status.OPTIMAL, int(label), int(Status.INACCURATE)).to(status.dtype)
        status = status.index_put((idx,), new)
    if out_dtype != u.dtype:
        u = u.to(out_dtype)
        lam_rows, lam_bounds, slack = lam_rows.to(out_dtype), lam_bounds.to(out_dtype), slack.to(out_dtype)
    result = QPResult(u, status, active, lam_rows, lam_bounds, slack)
    if not c.batched:
        result = QPResult(*(t.squeeze(0) for t in result))
    return result

