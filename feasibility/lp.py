"""Small batched linear programs: the feasibility margins of ``A u + c >= 0, u_min <= u <= u_max``.

Both margins are LPs ``max t s.t. G [u; t] <= h`` in ``q + 1`` variables whose feasible set is pointed and
bounded above in ``t``, so the optimum is a vertex: for ``q <= 3`` every vertex (a choice of ``q + 1`` active
constraints) is computed at once for the whole batch and the best feasible one kept (exact, vectorised,
branch-free, like the exact QP of :mod:`hocbf.qp.exact`). Larger ``q`` falls back to HiGHS (``scipy.optimize.linprog``)
one instance at a time.

* **slack margin** ``s*(x) = max_{u in box} min_i w_i (a_i u + c_i)`` (units of the rows times ``w``): the QP is
  feasible iff ``s* >= 0``; for one row with ``w = 1`` it equals the feasibility constraint ``b_F``.
* **Chebyshev margin** ``r*``: the radius of the largest ball inside the feasible set in box-normalised
  coordinates ``u = mid + half * s`` (dimensionless; 1 = the whole box, < 0: infeasible, ``-inf``: a row with
  ``a = 0`` and ``c < 0``).
"""

from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from feasibility._witness_c import enumerate_vertices
from hocbf.interval import sum_in_order

__all__ = ["max_t_lp", "slack_margin", "slack_multipliers", "chebyshev_margin", "MAX_ENUMERATED_CONTROLS"]

MAX_ENUMERATED_CONTROLS = 3
_CHUNK = 1 << 22
_REL_TOL = 1e-9


@lru_cache(maxsize=64)
def _subsets(m: int, d: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(m), d)), dtype=int)


@lru_cache(maxsize=64)
def _box_subsets(r: int, q: int) -> np.ndarray:
    """The active sets worth solving in the slack LP of ``r`` rows and a ``q``-box (constraints: the rows, then the
    ``q`` upper and the ``q`` lower faces): ``q + 1`` constraints with at least one row (the box faces alone leave
    ``t`` free) and never both faces of one control (parallel: singular)."""
    keep = [s for s in itertools.combinations(range(r + 2 * q), q + 1)
            if min(s) < r and not any(r + j in s and r + q + j in s for j in range(q))]
    return np.array(keep, dtype=int).reshape(-1, q + 1)


def max_t_lp(G: np.ndarray, h: np.ndarray, subsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``max t s.t. G v <= h`` for ``v = (u, t)``, batched.

    Parameters
    ----------
    G : numpy.ndarray, shape (N, m, d)
        Constraint matrices; the last column multiplies ``t``. The LP must be pointed and bounded above in ``t``
        (true for the margins of this module).
    h : numpy.ndarray, shape (N, m)
    subsets : numpy.ndarray, shape (C, d), optional
        The active sets to try (default every choice of ``d`` constraints); leaving out only sets that are singular
        for every instance keeps the result.

    Returns
    -------
    t : numpy.ndarray, shape (N,)
        Optimal ``t``; ``-inf`` where no vertex is feasible (the LP is infeasible for every ``t``).
    v : numpy.ndarray, shape (N, d)
        A maximiser (NaN where ``t = -inf``).
    """
    G, h = np.asarray(G, dtype=float), np.asarray(h, dtype=float)
    n, m, d = G.shape
    if d - 1 > MAX_ENUMERATED_CONTROLS:
        return _max_t_highs(G, h)
    subsets = _subsets(m, d) if subsets is None else subsets
    if subsets.size == 0:
        return np.full(n, -np.inf), np.full((n, d), np.nan)
    done = enumerate_vertices(G, h, subsets)
    if done is not None:
        return done[:2]
    per_point = subsets.shape[0] * m * d
    step = max(1, _CHUNK // max(per_point, 1))
    t_out, v_out = np.empty(n), np.empty((n, d))
    for start in range(0, n, step):
        sl = slice(start, min(n, start + step))
        t_out[sl], v_out[sl], _ = _enumerate_numpy(G[sl], h[sl], subsets)
    return t_out, v_out


def slack_multipliers(A: np.ndarray, c: np.ndarray, u_min: np.ndarray, u_max: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The slack margin and the LP's dual multipliers of the rows at the optimal vertex, batched.

    Where the margin ``t < 0`` the multipliers ``y >= 0`` (sum 1) are a Farkas certificate of the rows with the
    box: ``sup_{u in box} y^T (A u + c) = t < 0``. They are only a candidate: check it before relying on it.

    Parameters
    ----------
    A : numpy.ndarray, shape (N, R, q)
    c : numpy.ndarray, shape (N, R)
    u_min, u_max : numpy.ndarray, shape (q,)

    Returns
    -------
    t : numpy.ndarray, shape (N,)
    y : numpy.ndarray, shape (N, R)
        NaN where no vertex is optimal, the vertex is degenerate (a negative multiplier), or ``q > 3``.
    """
    A, c = np.asarray(A, dtype=float), np.asarray(c, dtype=float)
    n, r, q = A.shape
    if q > MAX_ENUMERATED_CONTROLS:
        return slack_margin(A, c, u_min, u_max)[0], np.full((n, r), np.nan)
    eye = np.eye(q)
    G = np.concatenate([
        np.concatenate([-A, np.ones((n, r, 1))], axis=2),
        np.broadcast_to(np.concatenate([eye, np.zeros((q, 1))], axis=1), (n, q, q + 1)),
        np.broadcast_to(np.concatenate([-eye, np.zeros((q, 1))], axis=1), (n, q, q + 1)),
    ], axis=1)
    h = np.concatenate([c, np.broadcast_to(u_max, (n, q)), np.broadcast_to(-u_min, (n, q))], axis=1)
    subsets = _box_subsets(r, q)
    t, _, best = _enumerate(G, h, subsets)
    S = subsets[best]                                                     # (N, q + 1) active constraints
    Gs = np.take_along_axis(G, S[..., None], axis=1)                      # (N, q + 1, q + 1)
    e_t = np.zeros((n, q + 1))
    e_t[:, -1] = 1.0
    _, y_s = _solve_small(np.swapaxes(Gs, 1, 2), e_t)                     # G_S^T y_S = e_t
    y = np.zeros((n, r + 2 * q))
    np.put_along_axis(y, S, y_s, axis=1)
    valid = np.isfinite(t) & np.all(y_s >= -1e-12, axis=1)
    return t, np.where(valid[:, None], np.maximum(y[:, :r], 0.0), np.nan)


def _enumerate(G, h, subsets):
    """``(t, v, best)`` over the active sets ``subsets``: the compiled kernel where it applies, else NumPy."""
    done = enumerate_vertices(G, h, subsets)
    return done if done is not None else _enumerate_numpy(G, h, subsets)


def _enumerate_numpy(G, h, subsets):
    n, m, d = G.shape
    Gs = G[:, subsets, :]                                    # (n, C, d, d)
    hs = h[:, subsets]                                       # (n, C, d)
    row_norms = np.sqrt(sum_in_order(G * G))     # (n, m), summed as the kernel does
    norms = row_norms[:, subsets].prod(axis=-1)              # (n, C)
    det, v = _solve_small(Gs, hs)
    regular = np.abs(det) > 1e-12 * np.maximum(norms, 1e-300)
    resid = sum_in_order(v[:, :, None, :] * G[:, None, :, :]) - h[:, None, :]   # (n, C, m)
    scale = 1.0 + np.abs(h)[:, None, :] + row_norms[:, None, :] * np.sqrt(sum_in_order(v * v))[..., None]
    feasible = regular & np.all(resid <= _REL_TOL * scale, axis=-1)
    t = np.where(feasible, v[..., -1], -np.inf)
    best = np.argmax(t, axis=1)
    t_best = t[np.arange(n), best]
    v_best = v[np.arange(n), best]
    v_best[~np.isfinite(t_best)] = np.nan
    return t_best, v_best, best


def _solve_small(M, b):
    """Determinants and solutions of batched ``M v = b`` (M (..., d, d)); Cramer's rule for d <= 3 (fast and
    branch-free), LAPACK beyond. Singular systems give a zero determinant and a finite placeholder solution."""
    d = M.shape[-1]
    if d == 2:
        a, bb, c, e = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
        det = a * e - bb * c
        safe = np.where(det != 0, det, 1.0)
        v = np.stack([(b[..., 0] * e - bb * b[..., 1]) / safe, (a * b[..., 1] - c * b[..., 0]) / safe], axis=-1)
        return det, v
    if d == 3:
        c0 = np.cross(M[..., 1, :], M[..., 2, :])
        c1 = np.cross(M[..., 2, :], M[..., 0, :])
        c2 = np.cross(M[..., 0, :], M[..., 1, :])
        det = sum_in_order(M[..., 0, :] * c0)
        safe = np.where(det != 0, det, 1.0)
        v = (c0 * b[..., 0:1] + c1 * b[..., 1:2] + c2 * b[..., 2:3]) / safe[..., None]
        return det, v
    det = np.linalg.det(M)
    eye = np.eye(d)
    v = np.linalg.solve(np.where((np.abs(det) > 0)[..., None, None], M, eye), b[..., None])[..., 0]
    return det, v


def _max_t_highs(G, h):
    from scipy.optimize import linprog

    n, m, d = G.shape
    t_out, v_out = np.full(n, -np.inf), np.full((n, d), np.nan)
    cost = np.zeros(d)
    cost[-1] = -1.0
    for i in range(n):
        res = linprog(cost, A_ub=G[i], b_ub=h[i], bounds=[(None, None)] * d, method="highs")
        if res.status == 0:
            t_out[i], v_out[i] = res.x[-1], res.x
    return t_out, v_out


def slack_margin(A: np.ndarray, c: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                 weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``max_{u in box} min_i w_i (a_i u + c_i)`` and a maximiser, batched.

    Parameters
    ----------
    A : numpy.ndarray, shape (N, R, q)
    c : numpy.ndarray, shape (N, R)
    u_min, u_max : numpy.ndarray, shape (q,)
    weights : numpy.ndarray, shape (R,) or (N, R), optional
        Positive row weights ``w`` (default 1), shared or one set per instance.

    Returns
    -------
    margin : numpy.ndarray, shape (N,)
    u : numpy.ndarray, shape (N, q)
    """
    A, c = np.asarray(A, dtype=float), np.asarray(c, dtype=float)
    n, r, q = A.shape
    w = np.broadcast_to(np.ones(r) if weights is None else np.asarray(weights, dtype=float), (n, r))
    eye = np.eye(q)
    G = np.concatenate([
        np.concatenate([-w[:, :, None] * A, np.ones((n, r, 1))], axis=2),
        np.broadcast_to(np.concatenate([eye, np.zeros((q, 1))], axis=1), (n, q, q + 1)),
        np.broadcast_to(np.concatenate([-eye, np.zeros((q, 1))], axis=1), (n, q, q + 1)),
    ], axis=1)
    hvec = np.concatenate([w * c, np.broadcast_to(u_max, (n, q)), np.broadcast_to(-u_min, (n, q))], axis=1)
    t, v = max_t_lp(G, hvec, _box_subsets(r, q) if q <= MAX_ENUMERATED_CONTROLS else None)
    return t, v[:, :q]


def chebyshev_margin(A: np.ndarray, c: np.ndarray, u_min: np.ndarray, u_max: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev radius (box-normalised, dimensionless) and centre ``u`` (control units), batched.

    Parameters
    ----------
    A : numpy.ndarray, shape (N, R, q)
    c : numpy.ndarray, shape (N, R)
    u_min, u_max : numpy.ndarray, shape (q,)

    Returns
    -------
    radius : numpy.ndarray, shape (N,)
        At most 1 (the box itself).
    centre : numpy.ndarray, shape (N, q)
    """
    A, c = np.asarray(A, dtype=float), np.asarray(c, dtype=float)
    n, r, q = A.shape
    mid, half = 0.5 * (u_min + u_max), 0.5 * (u_max - u_min)
    a_s = A * half                                          # rows in s-coordinates
    c_s = c + A @ mid                                       # (n, r)
    eye = np.eye(q)
    G = np.concatenate([
        np.concatenate([-a_s, np.linalg.norm(a_s, axis=-1, keepdims=True)], axis=2),
        np.broadcast_to(np.concatenate([eye, np.ones((q, 1))], axis=1), (n, q, q + 1)),
        np.broadcast_to(np.concatenate([-eye, np.ones((q, 1))], axis=1), (n, q, q + 1)),
    ], axis=1)
    hvec = np.concatenate([c_s, np.ones((n, 2 * q))], axis=1)
    t, v = max_t_lp(G, hvec)
    return t, mid + half * v[:, :q]
