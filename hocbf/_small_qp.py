"""Private: the exact active-set enumeration of DESIGN 3.3 as one branch-free CasADi SX graph.

For ``min 1/2 z^T P z + p^T z  s.t.  G z <= h`` with a constant positive definite ``P`` and few variables,
the optimum is the primal-feasible equality-constrained candidate of least objective among all active
sets of size ``<= nz``. Writing that as an SX expression (``if_else`` selects, no branches) gives a
function that CasADi can evaluate, differentiate and generate as plain C, with no solver library.
"""

from __future__ import annotations

from itertools import combinations
from math import comb

import casadi as ca
import numpy as np

__all__ = ["exact_qp_sx", "candidate_count"]

FEAS_TOL = 1e-9     #: violation allowed on a unit-normalised row (units of z), relative to 1 + |h|
TIE_TOL = 1e-12     #: an objective must beat the best one by this relative margin to replace it
DET_TOL = 1e-10     #: |det M| / prod(diag M) below this: the active rows are linearly dependent
_NORM_FLOOR = 1e-12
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
    Pinv = np.linalg.inv(P)
    Pinv = 0.5 * (Pinv + Pinv.T)
    norms = ca.sqrt(ca.sum2(G * G))
    scale = 1.0 / ca.fmax(norms, _NORM_FLOOR)
    Gn = G * ca.repmat(scale, 1, nz)
    hn = h * scale
    z0 = -ca.mtimes(ca.DM(Pinv), p)
    tol = FEAS_TOL * (1.0 + ca.fabs(hn))
    PinvGt = ca.mtimes(ca.DM(Pinv), Gn.T)         # (nz, r)
    gz0 = ca.mtimes(Gn, z0) - hn                  # (r, 1): residual of the unconstrained minimiser
    gram = ca.mtimes(Gn, PinvGt)                  # (r, r)

    def objective(z):
        return 0.5 * ca.mtimes(z.T, ca.mtimes(ca.DM(P), z)) + ca.mtimes(p.T, z)

    found = ca.if_else(ca.mmax(gz0 - tol) <= 0, 1, 0)
    best_z, best_obj = z0, ca.if_else(found, objective(z0), _BIG)
    best_active = ca.SX.zeros(r, 1)
    for k in range(1, min(nz, r) + 1):
        for S in combinations(range(r), k):
            if any(pair <= set(S) for pair in exclusive):
                continue
            idx = list(S)
            M = gram[idx, idx]
            adj, det = _inverse(M, k)
            diag = ca.SX(1)
            for i in range(k):
                diag = diag * M[i, i]
            if k == 1:
                valid = M[0, 0] > DET_TOL * float(np.trace(Pinv)) / nz
            else:
                valid = ca.fabs(det) > DET_TOL * diag
            lam = ca.mtimes(adj, gz0[idx]) / ca.if_else(valid, det, 1)
            z = z0 - ca.mtimes(PinvGt[:, idx], lam)
            feasible = ca.mmax(ca.mtimes(Gn, z) - hn - tol) <= 0
            obj = objective(z)
            better = ca.logic_and(valid, feasible)
            better = ca.logic_and(better, ca.logic_or(found == 0, obj < best_obj - TIE_TOL * (1 + ca.fabs(best_obj))))
            best_z = ca.if_else(better, z, best_z)
            best_obj = ca.if_else(better, obj, best_obj)
            ind = np.zeros((r, 1))
            ind[idx] = 1.0
            best_active = ca.if_else(better, ca.SX(ca.DM(ind)), best_active)
            found = ca.if_else(better, 1, found)
    return best_z, found, best_active
