"""Independent references for the QP tests: a tight Clarabel solve, planted problems and a KKT certificate.

A helper module, not a test module: the QP tests import it, and
``test_reference.py`` checks the helpers themselves (the reference must be trustworthy before it judges the solver).
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

__all__ = ["clarabel_qp", "planted_qp", "kkt_residuals", "random_spd"]


def clarabel_qp(H, F, G=None, h=None, lo=None, hi=None, tol=1e-12):
    """Solve one QP with Clarabel at tight tolerances; returns ``(u, status)`` with ``u=None`` unless ``Solved``.

    Only ``Solved`` is a reference: ``AlmostSolved`` (reduced accuracy), ``MaxIterations``, ``InsufficientProgress``
    and the like give ``u=None`` with that status, so a caller tells "infeasible" (``"Infeasible" in status``) from
    "no evidence" (any other status with ``u=None``) and skips or redraws the instance instead of comparing.
    """
    H, F = np.asarray(H, float), np.asarray(F, float)
    q = F.shape[0]
    rows, rhs = [], []
    if G is not None and len(G):
        G, h = np.asarray(G, float), np.asarray(h, float)
        keep = np.isfinite(h)
        rows.append(G[keep]), rhs.append(h[keep])
    for bound, sign in ((hi, 1.0), (lo, -1.0)):
        if bound is not None:
            bound = np.broadcast_to(np.asarray(bound, float), (q,))
            keep = np.isfinite(bound)
            rows.append(sign * np.eye(q)[keep]), rhs.append(sign * bound[keep])
    A = np.vstack(rows) if rows else np.zeros((0, q))
    b = np.concatenate(rhs) if rhs else np.zeros(0)
    P = sp.triu(sp.csc_matrix(0.5 * (H + H.T))).tocsc()
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    settings.tol_ktratio = 1e-10
    settings.tol_infeas_abs = settings.tol_infeas_rel = 1e-10
    settings.max_iter = 300
    cones = [clarabel.NonnegativeConeT(A.shape[0])] if A.shape[0] else []
    solution = clarabel.DefaultSolver(P, F, sp.csc_matrix(A), b, cones, settings).solve()
    status = str(solution.status)
    return (np.array(solution.x) if status == "Solved" else None), status


def random_spd(rng, q, cond=10.0):
    """Random symmetric positive definite matrix with the given condition number."""
    Q, _ = np.linalg.qr(rng.standard_normal((q, q)))
    eig = np.logspace(0.0, np.log10(cond), q)
    rng.shuffle(eig)
    return (Q * eig) @ Q.T


def planted_qp(rng, q, m, n_active, cond=10.0, weak=0, scale=1.0):
    """A QP whose solution, multipliers and active set are known by construction.

    The first ``n_active`` rows (then ``weak`` rows with zero multiplier and zero slack) pass through
    ``u_star``; the others have positive slack. Rows are shuffled. Returns ``(H, F, G, h, u_star, lam, active)``
    with ``active`` marking the strictly active rows (``lam > 0``).
    """
    H = random_spd(rng, q, cond)
    u_star = scale * rng.standard_normal(q)
    G = rng.standard_normal((m, q))
    lam = np.zeros(m)
    lam[:n_active] = rng.uniform(0.5, 2.0, n_active)
    slack = rng.uniform(0.1, 1.0, m)
    slack[: n_active + weak] = 0.0
    h = G @ u_star + slack
    F = -H @ u_star - G.T @ lam
    perm = rng.permutation(m)
    return H, F, G[perm], h[perm], u_star, lam[perm], lam[perm] > 0


def kkt_residuals(H, F, G, h, u, lam):
    """Worst primal violation, negative multiplier, stationarity and complementarity residuals (scaled)."""
    H, F, G, h, u, lam = (np.asarray(t, float) for t in (H, F, G, h, u, lam))
    keep = np.isfinite(h)
    G, h, lam = G[keep], h[keep], lam[keep]
    scale = 1.0 + np.abs(F).max() + np.abs(H).max() * np.abs(u).max()
    slack = h - G @ u
    return {
        "primal": max(0.0, -slack.min()) if len(h) else 0.0,
        "dual": max(0.0, -lam.min()) if len(h) else 0.0,
        "stationarity": np.abs(H @ u + F + G.T @ lam).max() / scale,
        "complementarity": np.abs(lam * slack).max() / scale if len(h) else 0.0,
    }
