"""Batched QP solver for larger problems: primal-dual interior point, then an exact active-set re-solve.

Works in the whitened coordinates of :mod:`hocbf.qp._whiten` (``H`` becomes the identity, rows have unit
length). A Mehrotra predictor-corrector interior point method runs on the whole batch (instances that have
converged are frozen) until the residuals and the complementarity gap reach ``ip_tol``, or a Farkas
certificate ``y >= 0, Wn^T y ~ 0, hn^T y < 0`` proves an instance infeasible. The active set is then
identified as the rows with ``z_i > s_i`` and the equality-constrained problem on it is re-solved exactly
(a regularised KKT solve with iterative refinement, so dependent rows at degenerate vertices stay finite).
If the re-solved point violates a row or has a negative multiplier, the active set is corrected (add
violated rows, drop negative ones) and re-solved, up to ``polish_rounds`` times. An instance whose
re-solve cannot be verified keeps the interior point iterate and is reported ``INACCURATE``.

Every test is scale-invariant: the whitened problem is divided by its data scale ``max(||v0||, max |hn_i|)``, so
tolerances are absolute in units of the problem (``tol * (1 + ||v||)`` for the rows), and a re-solved point more
than ``1 / tol`` data scales away is never verified (its rounding error would reach the data scale itself). An
instance is declared infeasible when the interior point's multipliers give ``y >= 0`` with ``hn . y < 0`` and
``||Wn^T y|| <= |hn . y| sqrt(tol)``: then no feasible point lies within ``tol**-0.5`` data scales.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from hocbf.qp._whiten import unwhiten, whiten
from hocbf.qp.status import Status

__all__ = ["GeneralSolution", "solve_general", "compress"]


class GeneralSolution(NamedTuple):
    """Output of :func:`solve_general` (batch ``B``, ``q`` controls, ``m`` rows, ``k`` active slots).

    Attributes
    ----------
    u : torch.Tensor, shape (B, q)
        The minimiser (control units), verified where ``status`` is ``OPTIMAL``; the last interior-point iterate
        where it is ``INACCURATE``; the unconstrained minimiser where it is ``INFEASIBLE``.
    multipliers : torch.Tensor, shape (B, m)
        KKT multiplier of each row of ``G u <= h``, in the rows' original scaling (zero for inactive rows).
    active_index : torch.Tensor, shape (B, k), int64
        Row indices of the active set (see :func:`compress`), padded.
    active_mask : torch.Tensor, shape (B, k), bool
        Which entries of ``active_index`` are real rows.
    status : torch.Tensor, shape (B,), int64
        A :class:`hocbf.qp.status.Status` code per instance: ``OPTIMAL``, ``INFEASIBLE`` or ``INACCURATE``.
    iterations : int
        Interior-point iterations run for the batch.
    regularize : float
        Relative regularisation for the backward solve (:func:`hocbf.qp.kkt.kkt_backward`), dimensionless.
    """

    u: torch.Tensor
    multipliers: torch.Tensor
    active_index: torch.Tensor
    active_mask: torch.Tensor
    status: torch.Tensor
    iterations: int
    regularize: float


def compress(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices of the ``True`` entries of ``mask`` per instance, padded, with ``k`` the largest count.

    Parameters
    ----------
    mask : torch.Tensor, shape (B, m), bool
        Which rows of each instance are selected (e.g. active).

    Returns
    -------
    index : torch.Tensor, shape (B, k), int64
        The selected rows first, in row order, then padding.
    real : torch.Tensor, shape (B, k), bool
        Which entries of ``index`` are selected rows (False on padding).
    """
    k = int(mask.sum(dim=1).max()) if mask.numel() else 0
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)[:, :k]
    return order, torch.gather(mask, 1, order)


def _max_step(x: torch.Tensor, dx: torch.Tensor) -> torch.Tensor:
    """Largest ``a`` in (0, 1] with ``x + a dx >= 0`` per instance (x > 0)."""
    if not x.shape[-1]:
        return x.new_ones(x.shape[0])
    ratio = torch.where(dx < 0, -x / dx, float("inf"))  # the unselected branch may hold inf/NaN: never used
    return torch.clamp(ratio.amin(dim=-1), max=1.0)


def _interior_point(v0, Wn, hn, ip_tol: float, max_iter: int, horizon: float, detect_infeasible: bool = True):
    """Mehrotra predictor-corrector on ``min 1/2||v - v0||^2 s.t. Wn v <= hn`` (all rows usable).

    Instances leave the working set as soon as they converge or are proven infeasible, so a few slow
    instances do not make the whole batch iterate.
    """
    B, m, q = Wn.shape
    eye = torch.eye(q, dtype=v0.dtype, device=v0.device)
    Wt = Wn.mT
    # Initial point: minimiser of 1/2||v - v0||^2 + 1/2||s||^2 with Wn v + s = hn, shifted inside.
    M = eye + Wt @ Wn
    v = torch.cholesky_solve((v0 + (Wt @ hn.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1), torch.linalg.cholesky(M))
    v = v.squeeze(-1)
    s = hn - (Wn @ v.unsqueeze(-1)).squeeze(-1)
    z = -s.clone()
    s = s + torch.clamp(1.0 - s.amin(-1, keepdim=True), min=0.0) if m else s
    z = z + torch.clamp(1.0 - z.amin(-1, keepdim=True), min=0.0) if m else z
    scale_d = 1.0 + v0.abs().amax(-1)
    scale_p = 1.0 + hn.abs().amax(-1) if m else torch.ones_like(scale_d)
    out_v, out_s, out_z = v.clone(), s.clone(), z.clone()
    converged = torch.zeros(B, dtype=torch.bool, device=v0.device)
    infeasible = torch.zeros_like(converged)
    work = torch.arange(B, device=v0.device)
    tiny = torch.finfo(v0.dtype).tiny
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - iteration count reported
        rd = v - v0 + (Wt @ z.unsqueeze(-1)).squeeze(-1)
        rp = (Wn @ v.unsqueeze(-1)).squeeze(-1) + s - hn
        mu = (s * z).sum(-1) / max(m, 1)
        sd = scale_d + (z.amax(-1) if m else 0.0)
        gap_scale = 1.0 + 0.5 * ((v - v0) ** 2).sum(-1)
        conv = (rd.abs().amax(-1) <= ip_tol * sd) & (mu * max(m, 1) <= ip_tol * gap_scale)
        farkas = torch.zeros_like(conv)
        if m:
            conv = conv & (rp.abs().amax(-1) <= ip_tol * scale_p)
        if m and detect_infeasible:
            # y >= 0 with hn . y < 0 proves every feasible point has ||v|| >= |hn . y| / ||Wn^T y||: declared
            # infeasible once no feasible point lies within `horizon` data scales
            y = z / z.sum(-1, keepdim=True)
            gap = -(hn * y).sum(-1)
            farkas = (torch.linalg.vector_norm(Wt @ y.unsqueeze(-1), dim=(-2, -1)) * horizon <= gap) & (
                gap > ip_tol**0.5
            ) & ~conv
        done = conv | farkas
        if bool(done.any()):  # record the finished instances and drop them from the working set
            fin = done.nonzero().flatten()
            rows = work.index_select(0, fin)
            out_v.index_copy_(0, rows, v.index_select(0, fin))
            out_s.index_copy_(0, rows, s.index_select(0, fin))
            out_z.index_copy_(0, rows, z.index_select(0, fin))
            converged.index_copy_(0, rows, conv.index_select(0, fin))
            infeasible.index_copy_(0, rows, farkas.index_select(0, fin))
            left = (~done).nonzero().flatten()
            if left.numel() == 0:
                work = left
                break
            work = work.index_select(0, left)
            v, s, z, v0, Wn, Wt, hn = (t.index_select(0, left) for t in (v, s, z, v0, Wn, Wt, hn))
            rd, rp, mu, scale_d, scale_p = (t.index_select(0, left) for t in (rd, rp, mu, scale_d, scale_p))
        D = z / s
        chol, _ = torch.linalg.cholesky_ex(eye + Wt @ (D.unsqueeze(-1) * Wn))

        def direction(rc, rd=rd, rp=rp, chol=chol, s=s, z=z, Wn=Wn, Wt=Wt):
            rhs = -rd - (Wt @ ((rc + z * rp) / s).unsqueeze(-1)).squeeze(-1)
            dv = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
            ds = -rp - (Wn @ dv.unsqueeze(-1)).squeeze(-1)
            dz = (rc - z * ds) / s
            return dv, ds, dz

        dv_a, ds_a, dz_a = direction(-s * z)
        a_aff = torch.minimum(_max_step(s, ds_a), _max_step(z, dz_a)).unsqueeze(-1)
        mu_aff = ((s + a_aff * ds_a) * (z + a_aff * dz_a)).sum(-1) / max(m, 1)
        sigma = (mu_aff / torch.clamp(mu, min=tiny)).clamp(0.0, 1.0) ** 3
        dv, ds, dz = direction((sigma * mu).unsqueeze(-1) - s * z - ds_a * dz_a)
        alpha = (0.99 * torch.minimum(_max_step(s, ds), _max_step(z, dz))).unsqueeze(-1)
        finite = torch.isfinite(dv).all(-1) & torch.isfinite(ds).all(-1) & torch.isfinite(dz).all(-1)
        keep = (~finite).unsqueeze(-1)  # a failed factorisation keeps its iterate
        v = torch.where(keep, v, v + alpha * dv)
        s = torch.where(keep, s, torch.clamp(s + alpha * ds, min=tiny))
        z = torch.where(keep, z, torch.clamp(z + alpha * dz, min=tiny))
    if work.numel():  # not finished within max_iter: keep the last iterate
        out_v.index_copy_(0, work, v)
        out_s.index_copy_(0, work, s)
        out_z.index_copy_(0, work, z)
    return out_v, out_s, out_z, converged, infeasible, it


def _active_rows(Wn, hn, idx, amask) -> tuple[torch.Tensor, torch.Tensor]:
    """The active rows ``W_A`` (B, k, q) and right-hand sides ``h_A`` (B, k), zero in the padded slots."""
    B, _, q = Wn.shape
    k = idx.shape[1]
    Ws = torch.gather(Wn, 1, idx.unsqueeze(-1).expand(B, k, q)) * amask.unsqueeze(-1)
    return Ws, torch.gather(hn, 1, idx) * amask


def _onto_active(v0, Wn, hn, idx, amask, vp):
    """The projection of ``v0`` (B, q) onto the active rows ``W_A v = h_A``, to the rounding of the rows themselves.

    With ``W_A = U S V^T`` (singular values below ``sqrt(eps)`` of the largest count as zero), the projection is
    ``pinv(W_A) h_A + N^T N v0``, ``N`` the rows of ``V^T`` of the zero singular values. At a vertex (the active
    rows span R^q) ``N`` is empty and ``h_A = 0`` gives exactly ``v = 0``; elsewhere the part of ``v0`` kept lies
    along ``N`` itself, so the rows hold it to the rounding of its own size (``v0`` minus its part along the rows
    keeps a residue of the size of ``v0``, as large as the point itself at a homogeneous point). The regularised
    refinement ``vp`` (B, q) is replaced only where the projection is finite, within ``sqrt(eps)`` of it (in units
    of the data scale: a rounding correction, not the other point that treating weakly independent rows, such as
    the relaxation's heavily weighted slacks, as dependent would give) and satisfies the active rows at least as
    closely as ``vp`` does.
    """
    B, q = vp.shape
    if idx.shape[1] == 0:
        return vp
    Ws, hs = _active_rows(Wn, hn, idx, amask)
    _, sv, Vh = torch.linalg.svd(Ws, full_matrices=True)
    sv = torch.cat((sv, sv.new_zeros(B, max(q - sv.shape[1], 0))), 1)[:, :q]
    null = (sv <= torch.finfo(vp.dtype).eps ** 0.5 * sv[:, :1]).to(vp.dtype)       # (B, q): rows of Vh off W_A
    kept = (Vh.mT @ ((Vh @ v0.unsqueeze(-1)) * null.unsqueeze(-1))).squeeze(-1)
    rtol = torch.finfo(vp.dtype).eps ** 0.5
    proj = kept + (torch.linalg.pinv(Ws, rtol=rtol) @ hs.unsqueeze(-1)).squeeze(-1)

    def residual(v):
        return ((Ws @ v.unsqueeze(-1)).squeeze(-1) - hs).abs().amax(-1)

    near = torch.linalg.vector_norm(proj - vp, dim=-1) <= rtol * (torch.linalg.vector_norm(vp, dim=-1) + 1.0)
    take = torch.isfinite(proj).all(-1) & near & (residual(proj) <= residual(vp))
    return torch.where(take.unsqueeze(-1), proj, vp)


def _equality_projection(v0, Wn, hn, idx, amask, delta: float, v_init, z_init):
    """Exact projection of ``v0`` onto ``{Wn_A v = hn_A}`` by refinement from the interior point iterate.

    Each step solves the regularised KKT system ``[[I, W_A^T], [W_A, -delta I]]`` for the residual of the
    exact one, starting from ``(v_init, z_init)``: a proximal-point iteration, so when the active rows are
    dependent (degenerate vertex) the multipliers stay near the (non-negative) interior point ones instead of
    jumping to the minimum-norm solution.
    """
    B, q = v0.shape
    Ws, hs = _active_rows(Wn, hn, idx, amask)
    eye = torch.eye(q, dtype=v0.dtype, device=v0.device).expand(B, q, q)
    K0 = torch.cat((torch.cat((eye, Ws.mT), -1), torch.cat((Ws, torch.diag_embed((~amask).to(v0.dtype))), -1)), 1)
    K = K0 - torch.diag_embed(torch.cat((v0.new_zeros(B, q), delta * amask.to(v0.dtype)), 1))
    rhs = torch.cat((v0, hs), 1).unsqueeze(-1)
    LU, piv = torch.linalg.lu_factor(K)
    sol = torch.cat((v_init, torch.gather(z_init, 1, idx) * amask), 1).unsqueeze(-1)
    for _ in range(4):
        sol = sol + torch.linalg.lu_solve(LU, piv, rhs - K0 @ sol)
    sol = sol.squeeze(-1)
    return sol[:, :q], sol[:, q:] * amask


def solve_general(L, F, G, h, tol: float, max_iter: int = 50, polish_rounds: int = 3,
                  detect_infeasible: bool = True) -> GeneralSolution:
    """Solve a batch of QPs of any size (trusted, canonical inputs).

    Parameters
    ----------
    L : torch.Tensor or None, shape (1 or B, q, q)
        Lower Cholesky factor of ``H`` (``None``: ``H = I``).
    F : torch.Tensor, shape (B, q)
    G : torch.Tensor, shape (1 or B, m, q)
    h : torch.Tensor, shape (1 or B, m)
        ``+inf`` entries are absent rows.
    tol : float
        Relative tolerance of the verification of the re-solved point.
    max_iter : int
        Interior point iteration limit.
    polish_rounds : int
        Active-set corrections after the first exact re-solve.
    detect_infeasible : bool
        Look for Farkas certificates (``False`` for problems feasible by construction, such as the elastic
        relaxation: an ill-conditioned feasible problem can look like an infeasible one).

    Returns
    -------
    GeneralSolution
    """
    B, q = F.shape
    m = G.shape[-2]
    eps = torch.finfo(F.dtype).eps
    ip_tol = max(tol, eps**0.5)
    delta = eps**0.7
    wh = whiten(L, F, G, h)
    usable = wh.usable.expand(B, m)
    Wn = wh.Wn.expand(B, m, q)
    hn = torch.where(usable, wh.hn.expand(B, m), torch.zeros_like(wh.hn.expand(B, m)))
    Wn = Wn * usable.unsqueeze(-1)
    # unit data scale: v0 and the right-hand sides divided by the largest of them, so that every test below is
    # absolute in units of the problem's own scale (invariant to scaling u, H or any row)
    scale = torch.maximum(torch.linalg.vector_norm(wh.v0, dim=-1), hn.abs().amax(-1) if m else wh.v0.new_zeros(B))
    no_data = scale <= torch.finfo(F.dtype).tiny  # v0 = 0 and every hn = 0: v = 0 is the exact solution
    scale = torch.where(no_data, torch.ones_like(scale), scale).unsqueeze(-1)
    v0, hn = wh.v0 / scale, hn / scale
    hn = torch.where(usable, hn, torch.ones_like(hn))
    v_cap = 1.0 / tol  # beyond this many data scales a point's rounding error reaches the data scale itself
    v, s, z, converged, infeasible, iters = _interior_point(v0, Wn, hn, ip_tol, max_iter, tol**-0.5, detect_infeasible)
    infeasible = infeasible | wh.zero_row_violated
    active = (z > s) & usable
    ok = torch.zeros(B, dtype=torch.bool, device=F.device)
    v_best, lam_best = v.clone(), torch.where(active, z, torch.zeros_like(z))
    act_best = active.clone()
    for _ in range(polish_rounds + 1):
        idx, amask = compress(active)
        vp, lam_s = _equality_projection(v0, Wn, hn, idx, amask, delta, v, z)
        # onto the active rows and every other row the point holds with equality (a degenerate vertex the interior
        # point's active set misses): the optimum lies on all of them, so it is also their projection of v0
        held = ((Wn @ vp.unsqueeze(-1)).squeeze(-1) - hn).abs() <= tol * (1.0 + torch.linalg.vector_norm(
            vp, dim=-1, keepdim=True))
        vp = _onto_active(v0, Wn, hn, *compress(active | (held & usable)), vp)
        lam = torch.zeros_like(z).scatter_add_(1, idx, lam_s)
        vn = torch.linalg.vector_norm(vp, dim=-1, keepdim=True)
        viol = (Wn @ vp.unsqueeze(-1)).squeeze(-1) - hn
        thresh = tol * (1.0 + vn)  # data scale 1 plus the rounding of the point's own size
        p_ok = ((viol <= thresh) | ~usable).all(-1)
        dtol = tol * (1.0 + vn + torch.linalg.vector_norm(vp - v0, dim=-1, keepdim=True))
        d_ok = ((lam >= -dtol) | ~active).all(-1)
        bounded = vn.squeeze(-1) <= v_cap
        new_ok = p_ok & d_ok & bounded & ~ok & ~infeasible & torch.isfinite(vp).all(-1)
        v_best = torch.where(new_ok.unsqueeze(-1), vp, v_best)
        lam_best = torch.where(new_ok.unsqueeze(-1), lam, lam_best)
        act_best = torch.where(new_ok.unsqueeze(-1), active, act_best)
        ok = ok | new_ok
        if bool((ok | infeasible).all()):
            break
        active = torch.where(ok.unsqueeze(-1), active, ((active & (lam >= -dtol)) | (viol > thresh)) & usable)
    status = torch.full((B,), int(Status.INACCURATE), dtype=torch.long, device=F.device)
    status = torch.where(ok, torch.full_like(status, int(Status.OPTIMAL)), status)
    status = torch.where(infeasible & ~ok, torch.full_like(status, int(Status.INFEASIBLE)), status)
    trivial = no_data & ~wh.zero_row_violated
    status = torch.where(trivial, torch.full_like(status, int(Status.OPTIMAL)), status)
    v_best = torch.where(trivial.unsqueeze(-1), torch.zeros_like(v_best), v_best)
    act_best = act_best & ~trivial.unsqueeze(-1)
    v_best = torch.where((status == Status.INFEASIBLE).unsqueeze(-1), v0, v_best) * scale
    act_best = act_best & (status != Status.INFEASIBLE).unsqueeze(-1)
    lam_best = torch.where(act_best, lam_best, torch.zeros_like(lam_best)) * scale / wh.norms.expand(B, m)
    idx, amask = compress(act_best)
    return GeneralSolution(unwhiten(L, v_best), lam_best, idx, amask, status, iters, delta)
