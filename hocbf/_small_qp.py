"""Private: the exact active-set enumeration of a small QP as one branch-free CasADi SX graph.

For ``min 1/2 z^T P z + p^T z  s.t.  G z <= h`` with a constant positive definite ``P`` and few variables,
the optimum is the primal-feasible equality-constrained candidate of least objective among all active
sets of size ``<= nz``. Writing that as an SX expression (``if_else`` selects, no branches) gives a
function that CasADi can evaluate, differentiate and generate as plain C, with no solver library.

Numerics, each chosen so that the answer does not depend on how the problem is scaled:

* the candidates are computed in whitened coordinates ``y = L^T z`` (``P = L L^T``), where the objective is
  ``1/2 |y - y0|^2`` and each row is divided by its whitened norm: the Gram matrix of an active set has a unit
  diagonal, so its linear-dependence test is an angle between rows whatever ``P``'s conditioning;
* each candidate is refined once on its active rows (the residual is recomputed from the candidate itself),
  so its rows hold to the rounding of the candidate, not of the unconstrained minimiser ``y0`` (which can be
  far away when ``u_ref`` is large);
* feasibility is tested on rows divided by their Euclidean norm, with a tolerance relative to the row's own
  terms (``|h_i| + |G_i| |z|``, the rounding scale of ``G_i z - h_i``), never to ``y0`` or to another row:
  scaling a row, the units of ``z``, or moving ``u_ref`` changes no verdict;
* candidates are compared by ``|y - y0|^2``, computed without the cancellation of the objective's two terms.
"""

from __future__ import annotations

from itertools import combinations
from math import comb

import casadi as ca
import numpy as np

__all__ = ["exact_qp_sx", "candidate_count", "unit_rows", "FEAS_TOL", "TIE_TOL", "DET_TOL"]

FEAS_TOL = 1e-9     #: violation allowed on a unit row relative to its own terms, ``|h_i| + |G_i| |z|``
TIE_TOL = 1e-12     #: a candidate must be closer to ``y0`` by this relative margin to replace the best one
DET_TOL = 1e-10     #: whitened active rows with Gram determinant below this are taken as linearly dependent
_BIG = 1e300


def candidate_count(n_rows: int, nz: int) -> int:
    """Upper bound on the number of active sets enumerated (``sum_k C(rows, k)``, ``k <= nz``)."""
    return sum(comb(n_rows, k) for k in range(min(nz, n_rows) + 1))


def _inverse(M: ca.SX, k: int) -> tuple[ca.SX, ca.SX]:
    """``(adj(M), det(M))`` for a small symmetric matrix, closed form."""
    if k == 1:
        return ca.SX.ones(1, 1), M[0, 0]
    if k == 2:
        adj = ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0]))
        return adj, M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = ca.det(M)
    return ca.inv_minor(M) * det, det


def unit_rows(G, h) -> tuple:
    """``(G_i / |G_i|, h_i / |G_i|)`` per row (SX or MX); a zero row stays ``(0, h_i)``.

    The norm is taken of the row divided by its largest entry, so rows of 1e-200 or 1e200 neither underflow
    nor overflow.
    """
    rows, cols = [], []
    for i in range(G.shape[0]):
        g = G[i, :]
        big = ca.mmax(ca.fabs(g))
        safe = ca.if_else(big > 0, big, 1)
        norm = safe * ca.sqrt(ca.sumsqr(g / safe))
        scale = ca.if_else(big > 0, 1 / norm, 1)
        rows.append(g * scale)
        cols.append(h[i] * scale)
    return ca.vertcat(*rows), ca.vertcat(*cols)


def exact_qp_sx(P: np.ndarray, p: ca.SX, G: ca.SX, h: ca.SX, exclusive: set[frozenset[int]] = frozenset()
                ) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Symbolic exact solution of a small strictly convex QP.

    Parameters
    ----------
    P : ndarray, shape (nz, nz)
        Constant symmetric positive definite Hessian.
    p : casadi.SX, shape (nz, 1)
        Linear term.
    G : casadi.SX, shape (r, nz)
        Inequality rows ``G z <= h``.
    h : casadi.SX, shape (r, 1)
    exclusive : set of frozenset of int
        Pairs of rows that can never be active together (e.g. the lower and upper bound of one variable).

    Returns
    -------
    z : casadi.SX, shape (nz, 1)
        Minimiser (the unconstrained minimiser when no candidate is feasible).
    found : casadi.SX, scalar
        1 when a feasible candidate exists (the QP is feasible), else 0.
    active : casadi.SX, shape (r, 1)
        Indicator of the chosen active set.
    """
    nz, r = P.shape[0], G.shape[0]
    L = np.linalg.cholesky(0.5 * (P + P.T))
    W = ca.sparsify(ca.DM(np.linalg.inv(L).T))    # z = W y (diagonal when P is)
    y0 = -ca.mtimes(W.T, p)                       # unconstrained minimiser, whitened
    Gw, hw = unit_rows(ca.mtimes(G, W), h)        # whitened unit rows: Gw y <= hw
    Ge, he = unit_rows(G, h)                      # Euclidean unit rows: feasibility is judged on these
    gram = ca.mtimes(Gw, Gw.T)                    # (r, r), unit diagonal (zero for a zero row)
    gy0 = ca.mtimes(Gw, y0) - hw                  # (r, 1): residual of the unconstrained minimiser

    limit = he + FEAS_TOL * ca.fabs(he)           # a zero row 0 <= h_i needs h_i >= 0
    abs_Ge = FEAS_TOL * ca.fabs(Ge)

    def feasible(y):
        z = ca.mtimes(W, y)
        return ca.mmax(ca.mtimes(Ge, z) - ca.mtimes(abs_Ge, ca.fabs(z)) - limit) <= 0

    found = ca.if_else(feasible(y0), 1, 0)
    best_y, best_d = y0, ca.if_else(found, 0, _BIG)
    best_active = ca.SX.zeros(r, 1)
    for k in range(1, min(nz, r) + 1):
        for S in combinations(range(r), k):
            if any(pair <= set(S) for pair in exclusive):
                continue
            idx = list(S)
            M = gram[idx, idx]
            adj, det = _inverse(M, k)
            valid = M[0, 0] > 0.5 if k == 1 else ca.fabs(det) > DET_TOL
            inv_det = 1 / ca.if_else(valid, det, 1)
            GS = Gw[idx, :]
            y = y0 - ca.mtimes(GS.T, ca.mtimes(adj, gy0[idx]) * inv_det)
            residual = ca.mtimes(GS, y) - hw[idx]         # from y itself: free of y0's rounding
            y = y - ca.mtimes(GS.T, ca.mtimes(adj, residual) * inv_det)
            d = ca.sumsqr(y - y0)
            better = ca.logic_and(valid, feasible(y))
            better = ca.logic_and(better, ca.logic_or(found == 0, d < best_d * (1 - TIE_TOL)))
            best_y = ca.if_else(better, y, best_y)
            best_d = ca.if_else(better, d, best_d)
            ind = np.zeros((r, 1))
            ind[idx] = 1.0
            best_active = ca.if_else(better, ca.SX(ca.DM(ind)), best_active)
            found = ca.if_else(better, 1, found)
    return ca.mtimes(W, best_y), found, best_active
