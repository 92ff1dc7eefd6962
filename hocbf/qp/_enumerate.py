"""Private: the exact active-set enumeration of a small QP as one branch-free CasADi SX graph.

For ``min 1/2 (z - z0)^T P (z - z0) + f^T z  s.t.  G z <= h`` with a positive definite ``P`` and few variables,
the optimum is the primal-feasible equality-constrained candidate of least objective among all active
sets of size ``<= nz``. Writing that as an SX expression (``if_else`` selects, no branches) gives a
function that CasADi can evaluate, differentiate and generate as plain C, with no solver library.

``P`` is a constant matrix, factorised once, or an SX expression (a state-dependent weight ``H(x, theta)``),
factorised inside the graph by the closed-form Cholesky of :func:`cholesky_sx`, which also flags a value that
is not positive definite; every guarantee below holds for either, since each is stated in terms of the factor.

Numerics, each chosen so that the answer does not depend on how the problem is scaled:

* a vertex (``nz`` active rows) is solved from the rows divided by their Euclidean norm, so its accuracy and its
  linear-dependence test (an angle between rows) do not depend on ``P``; a face (fewer rows) is the projection
  of the unconstrained minimiser in whitened coordinates ``y = L^T z`` (``P = L L^T``), where the objective is
  ``1/2 |y - y0|^2`` and each row is divided by its whitened norm (a unit-diagonal Gram matrix);
* each candidate is refined once on its active rows (the residual is recomputed from the candidate itself),
  so its rows hold to the rounding of the candidate, not of the unconstrained minimiser ``y0`` (which can be
  far away when ``u_ref`` is large); a face is refined once more on its Euclidean unit rows after ``z = W y``,
  whose rounding is relative to ``|W| |y|``, not to ``|z|``;
* feasibility is tested on rows divided by their Euclidean norm, with a tolerance relative to the row's own
  terms (``|h_i| + |G_i| |z|``, the rounding scale of ``G_i z - h_i``), never to ``y0`` or to another row:
  scaling a row, the units of ``z``, or moving ``u_ref`` changes no verdict;
* candidates are compared by ``|y - y0|^2``, computed without the cancellation of the objective's two terms.
"""

from __future__ import annotations

from itertools import combinations
from math import comb
from typing import NamedTuple

import casadi as ca
import numpy as np

__all__ = ["exact_qp_sx", "ExactQP", "cholesky_sx", "lower_inverse_sx", "candidate_count", "unit_rows", "FEAS_TOL",
           "PROPAGATION_TOL", "TIE_TOL", "DET_TOL", "PIVOT_TOL"]

FEAS_TOL = 5e-10    #: violation allowed on a unit row relative to its own terms, ``|h_i| + |G_i| |z|``
#: ... plus this much of the active general rows' terms: a vertex inherits their rounding, so a third row
#: through it (``u_2 <= 0`` at a vertex with ``u_2 = 0``) holds only to that
PROPAGATION_TOL = 1e-12
TIE_TOL = 1e-12     #: a candidate must be closer to ``y0`` by this relative margin to replace the best one
DET_TOL = 1e-10     #: whitened active rows with Gram determinant below this are taken as linearly dependent
#: a Cholesky pivot must exceed this much of its diagonal entry: a smaller one is within the rounding of the
#: elimination (a few ulps of ``P_jj``) and the matrix is not positive definite to float64's resolution
#: (semidefinite, indefinite, or ``cond(P)`` beyond about ``1 / PIVOT_TOL``)
PIVOT_TOL = 1e-13
_BIG = 1e300


class ExactQP(NamedTuple):
    """The outputs of :func:`exact_qp_sx` (SX expressions).

    Attributes
    ----------
    z : casadi.SX, shape (nz, 1)
        Minimiser (the unconstrained minimiser when no candidate is feasible).
    found : casadi.SX, scalar
        1 when a feasible candidate exists (the QP is feasible), else 0.
    active : casadi.SX, shape (r, 1)
        Indicator of the chosen active set.
    positive_definite : casadi.SX, scalar
        1 when ``P`` passed the pivot test of :func:`cholesky_sx` (constant 1 for a constant ``P``); where it is
        0 the other outputs are finite but meaningless.
    z_free : casadi.SX, shape (nz, 1)
        The unconstrained minimiser ``z0 - P^-1 f``.
    """

    z: ca.SX
    found: ca.SX
    active: ca.SX
    positive_definite: ca.SX
    z_free: ca.SX


def candidate_count(n_rows: int, nz: int) -> int:
    """Upper bound on the number of active sets enumerated (``sum_k C(rows, k)``, ``k <= nz``)."""
    return sum(comb(n_rows, k) for k in range(min(nz, n_rows) + 1))


def _inverse(M: ca.SX, k: int) -> tuple[ca.SX, ca.SX]:
    """``(adj(M), det(M))`` for a small square matrix, closed form."""
    if k == 1:
        return ca.SX.ones(1, 1), M[0, 0]
    if k == 2:
        adj = ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0]))
        return adj, M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = ca.det(M)
    return ca.inv_minor(M) * det, det


def _refined_solve(E: ca.SX, e: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(E^-1 e, valid)`` for square unit rows ``E``, refined once from the residual; invalid when dependent."""
    adj, det = _inverse(E, E.shape[0])
    valid = ca.fabs(det) > DET_TOL
    inv_det = 1 / ca.if_else(valid, det, 1)
    z = ca.mtimes(adj, e) * inv_det
    return z - ca.mtimes(adj, ca.mtimes(E, z) - e) * inv_det, valid


def _projection(M: ca.SX, GS: ca.SX, hS: ca.SX, gS: ca.SX, y0: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(y, valid)``: ``y0`` projected onto ``GS y = hS`` (whitened unit rows, Gram ``M``, residual ``gS`` at y0).

    The projection is refined once from the residual at ``y`` itself, free of the rounding of a far ``y0``.
    """
    k = M.shape[0]
    adj, det = _inverse(M, k)
    valid = M[0, 0] > 0.5 if k == 1 else ca.fabs(det) > DET_TOL
    inv_det = 1 / ca.if_else(valid, det, 1)
    y = y0 - ca.mtimes(GS.T, ca.mtimes(adj, gS) * inv_det)
    return y - ca.mtimes(GS.T, ca.mtimes(adj, ca.mtimes(GS, y) - hS) * inv_det), valid


def _onto_rows(M: ca.SX, GS: ca.SX, hS: ca.SX, z: ca.SX) -> ca.SX:
    """``z`` moved onto ``GS z = hS`` (Euclidean unit rows, Gram ``M``) by the minimum-norm correction.

    A face is found in whitened coordinates, and ``z = W y`` rounds relative to ``|W| |y|``, which a coupled
    ``P`` makes much larger than ``|z|``: a row through a small ``z`` (a wall the state sits on) then keeps a
    residue of the size of ``z`` itself and is judged broken. The correction leaves only the rounding of the row's
    own terms; dependent rows (Gram determinant below :data:`DET_TOL`) keep ``z``.
    """
    k = M.shape[0]
    adj, det = _inverse(M, k)
    valid = M[0, 0] > 0.5 if k == 1 else ca.fabs(det) > DET_TOL
    step = ca.mtimes(GS.T, ca.mtimes(adj, ca.mtimes(GS, z) - hS) / ca.if_else(valid, det, 1))
    return ca.if_else(valid, z - step, z)


def cholesky_sx(P: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(L, positive_definite)``: the lower Cholesky factor of the symmetric part of a small SX matrix, closed form.

    The elimination is unrolled (``n^3 / 6`` operations; structural zeros, such as the blocks of a block-diagonal
    ``P``, stay zeros). ``positive_definite`` is 1 when every pivot exceeds :data:`PIVOT_TOL` times its diagonal
    entry; where it is 0 the failing pivots are replaced by 1, so that ``L`` stays finite and the graph never
    divides by zero (the caller must not use the result then). NaN entries give 0.

    Parameters
    ----------
    P : casadi.SX, shape (n, n)
        Only its symmetric part ``(P + P^T) / 2`` is used.
    """
    n = P.shape[0]
    S = 0.5 * (P + P.T)
    L = [[ca.SX(0)] * n for _ in range(n)]
    ok = ca.SX(1)
    for j in range(n):
        pivot = S[j, j] - sum((L[j][k] ** 2 for k in range(j)), ca.SX(0))
        good = pivot > PIVOT_TOL * ca.fabs(S[j, j])
        ok = ca.logic_and(ok, good)
        L[j][j] = ca.sqrt(ca.if_else(good, pivot, 1))
        for i in range(j + 1, n):
            L[i][j] = (S[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    return ca.vertcat(*[ca.horzcat(*row) for row in L]), ok


def lower_inverse_sx(L: ca.SX) -> ca.SX:
    """The inverse of a lower-triangular SX matrix with nonzero diagonal, by unrolled forward substitution.

    Parameters
    ----------
    L : casadi.SX, shape (n, n)
        Lower triangular (entries above the diagonal are ignored).
    """
    n = L.shape[0]
    M = [[ca.SX(0)] * n for _ in range(n)]
    for j in range(n):
        M[j][j] = 1 / L[j, j]
        for i in range(j + 1, n):
            M[i][j] = -sum((L[i, k] * M[k][j] for k in range(j, i)), ca.SX(0)) / L[i, i]
    return ca.vertcat(*[ca.horzcat(*row) for row in M])


def unit_rows(G, h) -> tuple:
    """``(G_i / |G_i|, h_i / |G_i|)`` per row (SX or MX); a zero row becomes ``(0, sign(h_i))``.

    The norm is taken of the row divided by its largest entry, so rows of 1e-200 or 1e200 neither underflow
    nor overflow; a zero row keeps only what decides it (``0 <= h_i`` holds iff ``h_i >= 0``).
    """
    rows, cols = [], []
    for i in range(G.shape[0]):
        g = G[i, :]
        big = ca.mmax(ca.fabs(g))
        safe = ca.if_else(big > 0, big, 1)
        norm = safe * ca.sqrt(ca.sumsqr(g / safe))
        scale = ca.if_else(big > 0, 1 / norm, 1 / ca.if_else(h[i] != 0, ca.fabs(h[i]), 1))
        rows.append(g * scale)
        cols.append(h[i] * scale)
    return ca.vertcat(*rows), ca.vertcat(*cols)


def exact_qp_sx(P, z0: ca.SX, G: ca.SX, h: ca.SX, exclusive: set[frozenset[int]] = frozenset(),
                general: int | None = None, f: ca.SX | None = None) -> ExactQP:
    """Symbolic exact solution of a small strictly convex QP ``min 1/2 (z - z0)^T P (z - z0) + f^T z, G z <= h``.

    Parameters
    ----------
    P : ndarray or casadi.SX, shape (nz, nz)
        Symmetric positive definite Hessian: a constant (factorised here, once), or an SX expression of the
        Function's inputs (factorised in the graph by :func:`cholesky_sx`, which flags a value that is not
        positive definite).
    z0 : casadi.SX, shape (nz, 1)
        The reference point of the quadratic term (the linear term is ``-P z0 + f``; passing ``z0`` spares the
        cancellation of forming ``P z0`` when it is large along a weak direction of an ill-conditioned ``P``).
    G : casadi.SX, shape (r, nz)
        Inequality rows ``G z <= h``.
    h : casadi.SX, shape (r, 1)
    exclusive : set of frozenset of int
        Pairs of rows that can never be active together (e.g. the lower and upper bound of one variable).
    general : int, optional
        The first ``general`` rows are general, the others bounds (unit rows, whose rounding reaches another
        row only through its own ``|G_i| |z|``). Default: all rows are general.
    f : casadi.SX, shape (nz, 1), optional
        A linear term beyond ``-P z0``. It enters whitened, ``y0 = L^T z0 - L^-1 f`` (``P = L L^T``), so the
        unconstrained minimiser is never formed through ``P^-1``.

    Returns
    -------
    ExactQP
        The minimiser, the feasibility and positive-definiteness flags, the active set and the unconstrained
        minimiser.
    """
    nz, r = P.shape[0], G.shape[0]
    if isinstance(P, ca.SX):
        L, positive_definite = cholesky_sx(P)
        Linv = lower_inverse_sx(L)
        Lt, W = L.T, Linv.T                       # y = L^T z, z = W y
    else:
        L = np.linalg.cholesky(0.5 * (P + P.T))
        Lt = ca.sparsify(ca.DM(L.T))              # y = L^T z
        W = ca.sparsify(ca.DM(np.linalg.inv(L).T))    # z = W y (diagonal when P is)
        positive_definite = ca.SX(1)
    y0 = ca.mtimes(Lt, z0)                        # unconstrained minimiser, whitened
    if f is not None:
        y0 = y0 - ca.mtimes(W.T, f)
        z0 = ca.mtimes(W, y0)
    Gw, hw = unit_rows(ca.mtimes(G, W), h)        # whitened unit rows: Gw y <= hw
    Ge, he = unit_rows(G, h)                      # Euclidean unit rows: feasibility is judged on these
    gram = ca.mtimes(Gw, Gw.T)                    # (r, r), unit diagonal (zero for a zero row)
    gy0 = ca.mtimes(Gw, y0) - hw                  # (r, 1): residual of the unconstrained minimiser
    gram_e = ca.mtimes(Ge, Ge.T)                  # (r, r): of the Euclidean unit rows

    general = r if general is None else general
    abs_he, abs_Ge = ca.fabs(he), ca.fabs(Ge)

    def feasible(z, S=()):
        """Every unit row holds to ``FEAS_TOL`` of its terms plus ``PROPAGATION_TOL`` of the active rows' terms."""
        terms = abs_he + ca.mtimes(abs_Ge, ca.fabs(z))            # rounding scale of each G_i z - h_i
        inherited = [terms[i] for i in S if i < general]
        slack = FEAS_TOL * terms + (PROPAGATION_TOL * ca.mmax(ca.vertcat(*inherited)) if inherited else 0)
        return ca.mmax(ca.mtimes(Ge, z) - he - slack) <= 0      # a zero row 0 <= h_i needs h_i >= 0

    found = ca.if_else(feasible(z0), 1, 0)
    best_z, best_d = z0, ca.if_else(found, 0, _BIG)
    best_active = ca.SX.zeros(r, 1)
    for k in range(1, min(nz, r) + 1):
        for S in combinations(range(r), k):
            if any(pair <= set(S) for pair in exclusive):
                continue
            idx = list(S)
            if k == nz:     # a vertex: solved from the unit rows themselves, whatever the conditioning of P
                z, valid = _refined_solve(Ge[idx, :], he[idx])
                y = ca.mtimes(Lt, z)
            else:           # a face: the P-projection of z0, in whitened coordinates
                y, valid = _projection(gram[idx, idx], Gw[idx, :], hw[idx], gy0[idx], y0)
                z = _onto_rows(gram_e[idx, idx], Ge[idx, :], he[idx], ca.mtimes(W, y))
            d = ca.sumsqr(y - y0)
            better = ca.logic_and(valid, feasible(z, S))
            better = ca.logic_and(better, ca.logic_or(found == 0, d < best_d * (1 - TIE_TOL)))
            best_z = ca.if_else(better, z, best_z)
            best_d = ca.if_else(better, d, best_d)
            ind = np.zeros((r, 1))
            ind[idx] = 1.0
            best_active = ca.if_else(better, ca.SX(ca.DM(ind)), best_active)
            found = ca.if_else(better, 1, found)
    return ExactQP(best_z, found, best_active, positive_definite, z0)
