"""Stress benchmark: does any QP path of hocbf fail open? Hard families, every path, an independent oracle.

A safety filter must never return a control that breaks a row and call it optimal. This module generates
batches of hard QPs ``min 1/2 u^T H u + F^T u  s.t.  G u <= h,  lo <= u <= hi`` (:data:`FAMILIES`), runs
them through every solver path (:data:`QP_PATHS`: the compiled two-control kernel, the torch planar path, the
exact enumeration for one and three controls, the general interior point method for two to six controls,
float32 inputs, and the default ``method="auto"`` whose compiled fast path takes CPU float64 and float32 tensors
with their box; :data:`FILTER_PATHS`: the three :class:`hocbf.SafetyFilter` backends, with ``H = I`` and a box
and with an ill-conditioned ``H``, one state per call, and the exact backend's ``filter_batch`` too, flagging or
relaxing infeasible states) and classifies every instance (:data:`OUTCOMES`) with checks that do not trust
the solver:

* **feasibility** of a returned ``u``, row by row, as a backward error: row ``i`` holds when
  ``g_i u - h_i <= tol_f (||g_i|| ||u|| + |h_i|)`` (bounds are rows ``+-e_j``). This is invariant under
  scaling a row, the objective or the units of ``u``; ``tol_f`` is :data:`TOL_F` of the input dtype;
* **optimality** from the solver's own multipliers, verified: by weak duality, for any ``lam >= 0``,
  ``f(u) - f(u*) <= sum_i lam_i (h_i - g_i u) + 1/2 r^T H^{-1} r`` with the stationarity residual
  ``r = H u + F + G^T lam``; ``u`` is certified when that bound is ``<= TOL_OBJ[dtype] * S`` with the objective scale
  ``S = (||u||_H + ||u0||_H)^2`` (``u0 = -H^{-1} F``, ``||x||_H = sqrt(x^T H x)``);
* an **exact reference** (:func:`rational_qp`): active-set enumeration in rational arithmetic on the very
  floats the solver received, so its feasibility verdict and optimum are exact, for uncertified instances and
  a random sample of the certified ones (instances checked against it count as verified only when
  ``f(u) - f(u*) <= TOL_OBJ[dtype] * S``);
* **infeasibility**: a Farkas certificate from a linear program (:func:`farkas_certificate`, HiGHS through
  ``scipy.optimize.linprog``) on the row-normalised data, verified; a flagged instance whose own relaxed
  ``u`` satisfies every row (to the float64 ``tol_f``: the solvers decide feasibility in float64 whatever the
  input dtype) is a false alarm outright, one with a feasible point of relative margin :data:`MARGIN`
  (:func:`feasibility_margin`) too.

The property tests (``tests/hocbf/qp/test_properties.py``, ``tests/hocbf/test_filter_properties.py``) use the same
families and oracle. Run ``python -m benchmarks.stress_qp --instances 1000000 --seed 0`` (``--instances`` per
QP path; the filter paths run ``--filter-instances``); results go to ``docs/results/benchmarks/STRESS_QP_RESULTS.md``.
The goal, printed in that file: zero fail-open, zero NaN, zero crashes.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import sys
import time
from collections import Counter
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

from benchmarks import RESULTS_DIR
from hocbf._provenance import command_line, markdown_lines, run_info

__all__ = [
    "Problem",
    "FAMILIES",
    "make_family",
    "planted_degenerate",
    "TOL_F",
    "TOL_OBJ",
    "TOL_U",
    "MARGIN",
    "WELL_POSED",
    "rational_qp",
    "exact_optimum",
    "clarabel_qp",
    "solver_active_set",
    "all_rows",
    "relative_excess",
    "box_excess",
    "unconstrained",
    "h_norm",
    "objective",
    "objective_scale",
    "certified_gap",
    "farkas_certificate",
    "feasibility_margin",
    "relaxation_weights",
    "relaxed_objective",
    "relaxed_reference",
    "check_optimal",
    "check_infeasible",
    "RADIUS",
    "run_qp",
    "kernel_available",
    "QP_PATHS",
    "LinearRowsFilter",
    "filter_problem",
    "classify",
    "classify_filter",
    "FILTER_PATHS",
    "FILTER_CONFIGS",
    "rotated_weight",
    "OUTCOMES",
]

RESULTS = RESULTS_DIR / "STRESS_QP_RESULTS.md"

#: feasibility tolerance (relative backward error of a row) by input dtype
TOL_F = {"float64": 1e-9, "float32": 1e-4, "float16": 1e-2, "bfloat16": 5e-2}
#: objective tolerance by input dtype, relative to ``(||u||_H + ||u0||_H)^2``
TOL_OBJ = {"float64": 1e-9, "float32": 1e-5}
#: distance to the exact optimum by input dtype, ``||u - u*||_H <= TOL_U (||u*||_H + ||u0||_H)`` (well-posed families)
TOL_U = {"float64": 1e-7, "float32": 1e-4}
#: relative margin above which a feasible problem must not be called infeasible
MARGIN = 1e-7
#: families whose optimum is well-posed (no near-parallel active rows), where ``u`` must also be close to ``u*``
WELL_POSED = ("random", "degenerate", "zero_rows", "scaled", "ill_conditioned", "infeasible", "large_uref")


# ------------------------------------------------------------------------------------------------ problems
class Problem(NamedTuple):
    """A batch of QPs in float64 (``B`` instances, ``q`` controls, ``m`` rows).

    ``h`` is ``+inf`` for an absent row, ``lo`` / ``hi`` are ``-inf`` / ``+inf`` for an absent bound.
    """

    H: np.ndarray  # (B, q, q), exactly symmetric, positive definite
    F: np.ndarray  # (B, q)
    G: np.ndarray  # (B, m, q)
    h: np.ndarray  # (B, m)
    lo: np.ndarray  # (B, q)
    hi: np.ndarray  # (B, q)

    @property
    def size(self) -> int:
        return self.F.shape[0]

    def take(self, idx) -> Problem:
        """The instances ``idx`` (an index array or a slice), as a batch."""
        return Problem(*(a[idx] for a in self))

    def cast(self, dtype) -> Problem:
        """The same problem rounded to ``dtype`` (a NumPy dtype or a torch dtype name) and back to float64."""
        import torch

        t = getattr(torch, dtype) if isinstance(dtype, str) else dtype
        return Problem(*(torch.from_numpy(np.ascontiguousarray(a)).to(t).to(torch.float64).numpy() for a in self))


def _spd(rng, B: int, q: int, log_cond: np.ndarray) -> np.ndarray:
    """Exactly symmetric positive definite (B, q, q) with condition numbers ``10**log_cond``."""
    Q, _ = np.linalg.qr(rng.standard_normal((B, q, q)))
    t = np.linspace(0.0, 1.0, q) if q > 1 else np.zeros(1)
    eig = 10.0 ** (np.asarray(log_cond)[:, None] * t[None, :])
    eig = rng.permuted(eig, axis=1) * 10.0 ** rng.uniform(-0.5, 0.5, (B, 1))
    H = (Q * eig[:, None, :]) @ Q.transpose(0, 2, 1)
    return 0.5 * (H + H.transpose(0, 2, 1))


def _bounds(rng, B: int, q: int, scale=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Random boxes: per control both sides, one side or none."""
    lo = -rng.uniform(0.5, 3.0, (B, q)) * scale
    hi = rng.uniform(0.5, 3.0, (B, q)) * scale
    kind = rng.integers(0, 4, (B, q))  # 0: none, 1: lower, 2: upper, 3: both
    lo = np.where((kind == 1) | (kind == 3), lo, -np.inf)
    hi = np.where((kind == 2) | (kind == 3), hi, np.inf)
    return lo, hi


def _unbounded(B: int, q: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full((B, q), -np.inf), np.full((B, q), np.inf)


def _hessians(B: int, q: int, hessian: np.ndarray | None, default):
    """``hessian`` (q, q) for every instance if given, else ``default()`` (B, q, q)."""
    return default() if hessian is None else np.broadcast_to(np.asarray(hessian, float), (B, q, q)).copy()


def _random(rng, B: int, q: int, m: int | None = None, log_cond=(0.0, 2.0), u_scale=3.0, bounds=True,
            hessian=None) -> Problem:
    m = 2 * q + 1 if m is None else m
    H = _hessians(B, q, hessian, lambda: _spd(rng, B, q, rng.uniform(*log_cond, B)))
    u_ref = u_scale * rng.standard_normal((B, q))
    F = -np.einsum("bij,bj->bi", H, u_ref)
    G = rng.standard_normal((B, m, q))
    h = rng.standard_normal((B, m)) + 0.5
    h = np.where(rng.random((B, m)) < 0.1, np.inf, h)
    lo, hi = _bounds(rng, B, q) if bounds else _unbounded(B, q)
    return Problem(H, F, G, h, lo, hi)


def family_random(rng, B: int, q: int, hessian=None) -> Problem:
    """Normal rows, SPD ``H`` (condition <= 100), ``u_ref ~ 3 N(0, 1)``, random boxes, 10 % absent rows."""
    return _random(rng, B, q, hessian=hessian)


def planted_degenerate(rng, B: int, q: int, hessian=None) -> tuple[Problem, np.ndarray]:
    """Planted vertices with more active rows than controls, some weakly active (zero multiplier); integer data.

    ``u*`` and the rows through it are small integers, so every planted row passes through ``u*`` exactly;
    ``H = A^T A + I`` and ``F = -H u* - G_S^T lam`` are exact as well, and so is the planted optimum ``u*``
    (B, q), returned with the problem.
    """
    n_act = q + 1 + rng.integers(0, 2)
    m = n_act + 2
    u_star = rng.integers(-3, 4, (B, q)).astype(float)
    G = rng.integers(-3, 4, (B, m, q)).astype(float)
    zero = ~G.any(-1)
    G[..., 0] = np.where(zero, 1.0, G[..., 0])
    slack = rng.integers(1, 4, (B, m)).astype(float)
    slack[:, :n_act] = 0.0
    h = np.einsum("bmq,bq->bm", G, u_star) + slack
    lam = rng.integers(0, 3, (B, n_act)).astype(float)
    lam[:, 0] = np.maximum(lam[:, 0], 1.0)
    A = rng.integers(-2, 3, (B, q, q)).astype(float)
    H = _hessians(B, q, hessian, lambda: A.transpose(0, 2, 1) @ A + np.eye(q))
    F = -np.einsum("bij,bj->bi", H, u_star) - np.einsum("bkq,bk->bq", G[:, :n_act], lam)
    perm = rng.permuted(np.tile(np.arange(m), (B, 1)), axis=1)
    G, h = np.take_along_axis(G, perm[..., None], 1), np.take_along_axis(h, perm, 1)
    lo, hi = _unbounded(B, q)
    kind = rng.integers(0, 3, (B, q))  # 0: free, 1: a weakly active lower bound at u*, 2: a loose box
    lo = np.where(kind == 1, u_star, np.where(kind == 2, u_star - 2.0, lo))
    hi = np.where(kind == 2, u_star + 2.0, hi)
    return Problem(H, F, G, h, lo, hi), u_star


def family_degenerate(rng, B: int, q: int, hessian=None) -> Problem:
    """The problems of :func:`planted_degenerate`."""
    return planted_degenerate(rng, B, q, hessian)[0]


def _unit_orthogonal(rng, g: np.ndarray) -> np.ndarray:
    """A random unit vector orthogonal to each ``g`` (B, q)."""
    e = rng.standard_normal(g.shape)
    gn = g / np.linalg.norm(g, axis=-1, keepdims=True)
    e = e - (e * gn).sum(-1, keepdims=True) * gn
    return e / np.linalg.norm(e, axis=-1, keepdims=True)


def family_near_parallel(rng, B: int, q: int, hessian=None) -> Problem:
    """Two nearly parallel rows (angle and offset 1e-14..1e-6), both violated by ``u_ref``, the rest random.

    With one control the second row is the first one lengthened by ``1 + delta``.
    """
    P = _random(rng, B, q, bounds=False, hessian=hessian)
    H, F, G, h = P.H, P.F, P.G.copy(), P.h.copy()
    u_ref = np.linalg.solve(H, -F[..., None])[..., 0]
    g0 = G[:, 0]
    n0 = np.linalg.norm(g0, axis=-1)
    h0 = (g0 * u_ref).sum(-1) - n0 * rng.uniform(0.5, 2.0, B)
    delta = 10.0 ** rng.uniform(-14, -6, B) * rng.choice([-1.0, 1.0], B)
    eps = 10.0 ** rng.uniform(-14, -6, B) * rng.choice([-1.0, 1.0], B)
    turn = _unit_orthogonal(rng, g0) if q > 1 else g0 / n0[:, None]  # one control: a longer copy of the row
    G[:, 1] = g0 + (delta * n0)[:, None] * turn
    h[:, 0], h[:, 1] = h0, h0 + eps * (np.abs(h0) + n0)
    return Problem(H, F, G, h, P.lo, P.hi)


def family_zero_rows(rng, B: int, q: int, hessian=None) -> Problem:
    """Exact zero rows that hold (``h >= 0``) or cannot (``h < 0``), next to rows scaled by 1e8."""
    P = _random(rng, B, q, m=q + 3, hessian=hessian)
    G, h = P.G.copy(), P.h.copy()
    G[:, 0] = 0.0
    h[:, 0] = np.where(rng.random(B) < 0.5, rng.uniform(0.0, 1.0, B), -10.0 ** rng.uniform(-8, 0, B))
    h[:, 0] = np.where(rng.random(B) < 0.1, 0.0, h[:, 0])
    big = rng.random((B, G.shape[1])) < 0.5
    big[:, 0] = False
    G = np.where(big[..., None], G * 1e8, G)
    h = np.where(big, h * 1e8, h)
    return Problem(P.H, P.F, G, h, P.lo, P.hi)


def family_scaled(rng, B: int, q: int, hessian=None) -> Problem:
    """Rows (with their right-hand sides), objective and units of ``u`` scaled independently: entries 1e-8..1e8.

    Rows by 1e-6..1e6, the objective by 1e-4..1e4, each control's unit by 1e-2..1e2 (so cond(H) stays below 1e10).
    """
    P = _random(rng, B, q, hessian=hessian)
    r = 10.0 ** rng.uniform(-6, 6, P.h.shape)
    c = 10.0 ** rng.uniform(-4, 4, (B, 1))
    d = 10.0 ** rng.uniform(-2, 2, (B, q))  # u = d * w: the problem in w
    H = P.H * c[..., None] * d[:, :, None] * d[:, None, :]
    F = P.F * c * d
    G = P.G * r[..., None] * d[:, None, :]
    h = np.where(np.isfinite(P.h), P.h * r, np.inf)
    return Problem(H, F, G, h, P.lo / d, P.hi / d)


def family_ill_conditioned(rng, B: int, q: int, hessian=None) -> Problem:
    """Random rows and ``H`` with condition number 1e6..1e12."""
    return _random(rng, B, q, log_cond=(6.0, 12.0), hessian=hessian)


def family_tiny_gap(rng, B: int, q: int, hessian=None) -> Problem:
    """A slab ``h0 - gap <= g u <= h0`` through the optimum: width ``-gap`` (feasible) or infeasible by ``gap``.

    ``|gap|`` is 1e-9..1e-5 relative to ``|h0| + ||g|| (1 + ||u_ref||)``, its sign random; the other rows are loose.
    """
    P = _random(rng, B, q, bounds=False, hessian=hessian)
    G, h = P.G.copy(), np.abs(P.h) + 3.0
    u_ref = np.linalg.solve(P.H, -P.F[..., None])[..., 0]
    g = G[:, 0]
    n = np.linalg.norm(g, axis=-1)
    h0 = (g * u_ref).sum(-1) - n * rng.uniform(0.5, 2.0, B)
    gap = 10.0 ** rng.uniform(-9, -5, B) * rng.choice([-1.0, 1.0], B)
    gap = gap * (np.abs(h0) + n * (1.0 + np.linalg.norm(u_ref, axis=-1)))
    G[:, 1] = -g
    h[:, 0], h[:, 1] = h0, -(h0 + gap)
    return Problem(P.H, P.F, G, h, P.lo, P.hi)


def family_infeasible(rng, B: int, q: int, hessian=None) -> Problem:
    """Planted Farkas infeasibility (``q + 1`` rows with ``y^T G = 0``, ``y^T h < 0``), or a row outside the box."""
    P = _random(rng, B, q, bounds=False, hessian=hessian)
    G, h = P.G.copy(), np.abs(P.h) + 1.0
    k = q + 1
    y = rng.uniform(0.5, 2.0, (B, k))
    G[:, k - 1] = -np.einsum("bk,bkq->bq", y[:, : k - 1], G[:, : k - 1]) / y[:, k - 1 :]
    u_c = rng.standard_normal((B, q))
    h[:, : k - 1] = np.einsum("bkq,bq->bk", G[:, : k - 1], u_c) + rng.uniform(0.0, 1.0, (B, k - 1))
    rest = (y[:, : k - 1] * h[:, : k - 1]).sum(-1)
    scale = (y[:, : k - 1] * np.abs(h[:, : k - 1])).sum(-1) + 1.0
    h[:, k - 1] = (-rng.uniform(0.01, 1.0, B) * scale - rest) / y[:, k - 1]
    lo, hi = _unbounded(B, q)
    boxed = rng.random(B) < 0.3  # instead: u_0 <= -2 s against the box [-s, s]^q
    s = 10.0 ** rng.uniform(-3, 3, B)
    G[boxed, : k] = 0.0
    G[boxed, 0, 0] = s[boxed]
    h[boxed, 0] = -2.0 * s[boxed] ** 2
    h[boxed, 1:k] = 1.0
    lo[boxed], hi[boxed] = -s[boxed, None], s[boxed, None]
    return Problem(P.H, P.F, G, h, lo, hi)


def family_large_uref(rng, B: int, q: int, hessian=None) -> Problem:
    """Random rows with a reference control of magnitude 1e4..1e8."""
    return _random(rng, B, q, u_scale=10.0 ** rng.uniform(4, 8, (B, 1)), hessian=hessian)


FAMILIES = {
    "random": family_random,
    "degenerate": family_degenerate,
    "near_parallel": family_near_parallel,
    "zero_rows": family_zero_rows,
    "scaled": family_scaled,
    "ill_conditioned": family_ill_conditioned,
    "tiny_gap": family_tiny_gap,
    "infeasible": family_infeasible,
    "large_uref": family_large_uref,
}


def make_family(name: str, seed: int, B: int, q: int, hessian: np.ndarray | None = None) -> Problem:
    """A batch of family ``name`` (see :data:`FAMILIES`) from ``numpy.random.default_rng(seed)``.

    ``hessian`` (q, q), if given, replaces the family's Hessians before ``F`` is formed (a SafetyFilter's weight
    is fixed when it is built); the scaled family still scales it.
    """
    return FAMILIES[name](np.random.default_rng(seed), B, q, hessian=hessian)


# ------------------------------------------------------------------------------------------------ numerics
def all_rows(P: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Rows and bounds stacked: ``G_all`` (B, m + 2q, q), ``h_all`` (B, m + 2q) with ``+inf`` for absent ones."""
    B, q = P.F.shape
    eye = np.broadcast_to(np.eye(q), (B, q, q))
    return np.concatenate((P.G, eye, -eye), 1), np.concatenate((P.h, P.hi, -P.lo), 1)


def relative_excess(P: Problem, u: np.ndarray) -> np.ndarray:
    """``(g_i u - h_i) / (||g_i|| ||u|| + |h_i|)`` per row and bound (B, m + 2q); ``-inf`` for absent rows."""
    G, h = all_rows(P)
    finite = np.isfinite(h)
    hf = np.where(finite, h, 0.0)
    excess = np.einsum("bmq,bq->bm", G, u) - hf
    denom = np.linalg.norm(G, axis=-1) * np.linalg.norm(u, axis=-1, keepdims=True) + np.abs(hf)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(denom > 0, excess / denom, np.where(excess > 0, np.inf, 0.0))
    return np.where(finite, rel, -np.inf)


def box_excess(P: Problem, u: np.ndarray) -> np.ndarray:
    """Worst :func:`relative_excess` of the bounds alone (B,); ``-inf`` without bounds."""
    return relative_excess(P, u)[:, P.G.shape[1]:].max(-1, initial=-np.inf)


def unconstrained(P: Problem) -> np.ndarray:
    """``u0 = -H^{-1} F`` (B, q)."""
    return np.linalg.solve(P.H, -P.F[..., None])[..., 0]


def h_norm(P: Problem, x: np.ndarray) -> np.ndarray:
    """``sqrt(x^T H x)`` (B,)."""
    return np.sqrt(np.maximum(np.einsum("bi,bij,bj->b", x, P.H, x), 0.0))


def objective(P: Problem, u: np.ndarray) -> np.ndarray:
    """``1/2 u^T H u + F^T u`` (B,)."""
    return 0.5 * np.einsum("bi,bij,bj->b", u, P.H, u) + (P.F * u).sum(-1)


def objective_scale(P: Problem, u: np.ndarray) -> np.ndarray:
    """``(||u||_H + ||u0||_H)^2`` (B,): the magnitude of the objective's terms, its rounding scale."""
    return (h_norm(P, u) + h_norm(P, unconstrained(P))) ** 2


def certified_gap(P: Problem, u: np.ndarray, lam: np.ndarray, lam_bounds: np.ndarray) -> np.ndarray:
    """Upper bound on ``f(u) - f(u*)`` from multipliers (weak duality), (B,).

    ``lam`` (B, m) are the row multipliers, ``lam_bounds`` (B, q) the signed bound multipliers (``> 0``: upper
    bound active, ``< 0``: lower). Negative parts are dropped (any ``lam >= 0`` gives a valid bound).
    """
    G, h = all_rows(P)
    y = np.concatenate((np.maximum(lam, 0.0), np.maximum(lam_bounds, 0.0), np.maximum(-lam_bounds, 0.0)), 1)
    finite = np.isfinite(h)
    y = np.where(finite, y, 0.0)
    slack = np.where(finite, h - np.einsum("bmq,bq->bm", G, u), 0.0)
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite multipliers give NaN: never certified
        r = np.einsum("bij,bj->bi", P.H, u) + P.F + np.einsum("bmq,bm->bq", G, y)
        dual = 0.5 * (r * np.linalg.solve(P.H, r[..., None])[..., 0]).sum(-1)
        return (y * slack).sum(-1) + dual


# -------------------------------------------------------------------------------------- exact reference
def _fr(x) -> Fraction:
    return Fraction(float(x))


def _solve_rational(M: list[list[Fraction]], b: list[Fraction]) -> list[Fraction] | None:
    """Gaussian elimination in rationals; ``None`` when ``M`` is singular."""
    k = len(b)
    A = [row[:] + [b[i]] for i, row in enumerate(M)]
    for col in range(k):
        piv = next((r for r in range(col, k) if A[r][col] != 0), None)
        if piv is None:
            return None
        A[col], A[piv] = A[piv], A[col]
        for r in range(k):
            if r != col and A[r][col] != 0:
                f = A[r][col] / A[col][col]
                A[r] = [a - f * p for a, p in zip(A[r], A[col])]
    return [A[i][k] / A[i][i] for i in range(k)]


class _ExactQP:
    """One QP in rationals: the rows (bounds included, absent and zero rows dropped), ``u0``, ``H^{-1} g_k``."""

    def __init__(self, H, F, G, h, lo, hi):
        H, F = np.asarray(H, float), np.asarray(F, float)
        q = self.q = F.shape[0]
        G = np.zeros((0, q)) if G is None else np.asarray(G, float).reshape(-1, q)
        h = np.zeros(0) if G.shape[0] == 0 else np.asarray(h, float).reshape(-1)
        eye = np.eye(q)
        G_all = np.vstack((G, eye, -eye))
        h_all = np.concatenate((h, np.broadcast_to(np.inf if hi is None else hi, (q,)),
                                -np.broadcast_to(-np.inf if lo is None else lo, (q,))))
        self.rows, self.index = [], {}  # index: position in the stacked rows of all_rows -> position here
        self.zero_fails = False
        for k, (g, b) in enumerate(zip(G_all, h_all)):
            if not np.isfinite(b):
                continue
            if not g.any():
                self.zero_fails |= bool(b < 0)
                continue
            self.index[k] = len(self.rows)
            self.rows.append(([_fr(x) for x in g], _fr(b)))
        Hs = [[(_fr(H[i, j]) + _fr(H[j, i])) / 2 for j in range(q)] for i in range(q)]
        cols = [_solve_rational(Hs, [Fraction(int(i == j)) for i in range(q)]) for j in range(q)]
        if any(c is None for c in cols):
            raise ValueError("rational_qp: H is singular")
        Hinv = [[cols[j][i] for j in range(q)] for i in range(q)]
        Fq = [_fr(x) for x in F]
        self.u0 = [-sum(Hinv[i][j] * Fq[j] for j in range(q)) for i in range(q)]
        self.p = [[sum(Hinv[i][j] * g[j] for j in range(q)) for i in range(q)] for g, _ in self.rows]
        self.r = [sum(g[i] * self.u0[i] for i in range(q)) - b for g, b in self.rows]  # excess at u0
        self._gram: dict[tuple[int, int], Fraction] = {}

    def gram(self, a: int, b: int) -> Fraction:
        key = (min(a, b), max(a, b))
        if key not in self._gram:
            self._gram[key] = sum(x * y for x, y in zip(self.rows[a][0], self.p[b]))
        return self._gram[key]

    def feasible(self, u) -> bool:
        return all(sum(x * y for x, y in zip(g, u)) <= b for g, b in self.rows)

    def candidate(self, S) -> tuple[list[Fraction], list[Fraction]] | None:
        """``(u_S, lam_S)`` of active set ``S`` (positions in ``rows``), ``None`` for dependent rows."""
        lam = _solve_rational([[self.gram(a, b) for b in S] for a in S], [self.r[a] for a in S])
        if lam is None:
            return None
        u = [self.u0[i] - sum(lk * self.p[a][i] for lk, a in zip(lam, S)) for i in range(self.q)]
        return u, lam


def rational_qp(H, F, G, h, lo=None, hi=None, guesses=(), max_candidates: int = 5000) -> list[Fraction] | None:
    """The exact minimiser of one QP (unbatched float64 data), in rationals; ``None`` when infeasible.

    Every active set ``S`` of at most ``q`` linearly independent rows (bounds included) gives the candidate
    ``u_S = u0 - H^{-1} G_S^T lam_S`` with ``(G_S H^{-1} G_S^T) lam_S = G_S u0 - h_S`` and objective
    ``f(u0) + 1/2 lam_S^T (G_S u0 - h_S)``.

    * ``guesses``: an iterable of candidate active sets (indices into the stacked rows of :func:`all_rows`),
      consumed lazily. Each of their subsets of at most ``q`` rows is tried; one whose candidate holds every row
      exactly with ``lam_S >= 0`` exactly satisfies the KKT conditions, so it is the optimum (the guesses only
      save time: they are never trusted).
    * Otherwise all active sets are enumerated: the optimum is the candidate of least objective that holds
      every row exactly (the optimum's active rows contain an independent subset that reproduces it); none
      means the QP is infeasible. Raises ``ValueError`` when that needs more than ``max_candidates`` sets.
    """
    E = _ExactQP(H, F, G, h, lo, hi)
    if E.zero_fails:
        return None
    if E.feasible(E.u0):
        return E.u0
    tried = set()
    for guess in guesses:
        pos = sorted({E.index[k] for k in guess if k in E.index})
        for k in range(min(E.q, len(pos)), 0, -1):
            for S in itertools.combinations(pos, k):
                if S in tried:
                    continue
                tried.add(S)
                cand = E.candidate(S)
                if cand is not None and all(x >= 0 for x in cand[1]) and E.feasible(cand[0]):
                    return cand[0]
    n = len(E.rows)
    n_cand = sum(math.comb(n, k) for k in range(1, min(E.q, n) + 1))
    if n_cand > max_candidates:
        raise ValueError(f"rational_qp: {n_cand} candidate active sets exceed max_candidates={max_candidates}")
    candidates = []
    for k in range(1, min(E.q, n) + 1):
        for S in itertools.combinations(range(n), k):
            cand = E.candidate(S)
            if cand is not None:
                candidates.append((sum(lk * E.r[a] for lk, a in zip(cand[1], S)), cand[0]))
    candidates.sort(key=lambda c: c[0])
    return next((u for _, u in candidates if E.feasible(u)), None)


def solver_active_set(res, i: int) -> list[int]:
    """The active rows and bounds a :func:`run_qp` result reports for instance ``i`` (stacked row indices)."""
    m, q = res.multipliers.shape[-1], res.u.shape[-1]
    rows = [k for k in range(m) if res.active[i, k] or res.multipliers[i, k] > 0]
    rows += [m + j for j in range(q) if res.bound_multipliers[i, j] > 0]
    rows += [m + q + j for j in range(q) if res.bound_multipliers[i, j] < 0]
    return rows


def clarabel_active_set(P: Problem, i: int, rel: float = 1e-6) -> list[int]:
    """Rows and bounds within ``rel`` (relative backward error) of active at Clarabel's solution of instance ``i``."""
    u = clarabel_qp(P, i)
    if u is None:
        return []
    return np.flatnonzero(relative_excess(P.take(slice(i, i + 1)), u[None])[0] >= -rel).tolist()


def clarabel_qp(P: Problem, i: int) -> np.ndarray | None:
    """Clarabel at tight tolerances on instance ``i``: its ``u``, or ``None`` unless solved."""
    import clarabel
    import scipy.sparse as sp

    G, h = all_rows(P.take(slice(i, i + 1)))
    keep = np.isfinite(h[0])
    A, b = G[0][keep], h[0][keep]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    settings.tol_ktratio = 1e-10
    settings.max_iter = 400
    cones = [clarabel.NonnegativeConeT(A.shape[0])] if A.shape[0] else []
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P.H[i])).tocsc(), P.F[i], sp.csc_matrix(A), b, cones,
                                 settings).solve()
    return np.asarray(sol.x) if str(sol.status) in ("Solved", "AlmostSolved") else None


def exact_optimum(P: Problem, i: int, res=None) -> np.ndarray | None:
    """The exact optimum of instance ``i`` rounded to float64 (``None``: infeasible), from :func:`rational_qp`.

    The active sets reported by a solver result ``res`` and by Clarabel serve as guesses (verified exactly).
    """
    def guesses():
        if res is not None:
            yield solver_active_set(res, i)
        yield clarabel_active_set(P, i)

    u = rational_qp(*(a[i] for a in P), guesses=guesses())
    return None if u is None else np.array([float(x) for x in u])


def _normalised_rows(P: Problem, i: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """Finite rows of instance ``i`` scaled to unit length (zero rows dropped) and whether a zero row fails."""
    G, h = all_rows(P.take(slice(i, i + 1)))
    G, h = G[0], h[0]
    keep = np.isfinite(h)
    G, h = G[keep], h[keep]
    n = np.linalg.norm(G, axis=-1)
    zero = n == 0
    return G[~zero] / n[~zero, None], h[~zero] / n[~zero], bool((h[zero] < 0).any())


def farkas_certificate(P: Problem, i: int) -> tuple[np.ndarray, float] | None:
    """A verified Farkas certificate of infeasibility of instance ``i``: ``(y, radius)`` or ``None``.

    LP (HiGHS): ``min hn^T y  s.t.  Gn^T y = 0, sum(y) = 1, y >= 0`` on the unit rows ``(Gn, hn)`` (bounds
    included). It is verified in floating point: ``hn^T y = -gamma < 0`` and ``||Gn^T y|| = rho``, so every
    ``u`` with ``||u|| < radius = gamma / rho`` violates some row (``radius = inf`` when ``rho = 0``). A zero row
    with ``h < 0`` is its own certificate (``y = e_i``, radius inf).
    """
    from scipy.optimize import linprog

    Gn, hn, zero_fails = _normalised_rows(P, i)
    if zero_fails:
        return np.zeros(0), math.inf
    M, q = Gn.shape
    if M == 0:
        return None
    A_eq = np.vstack((Gn.T, np.ones((1, M))))
    b_eq = np.concatenate((np.zeros(q), [1.0]))
    res = linprog(hn, A_eq=A_eq, b_eq=b_eq, bounds=[(0, None)] * M, method="highs")
    if res.status != 0:
        return None
    y = np.maximum(res.x, 0.0)
    gamma = -float(hn @ y)
    rho = float(np.linalg.norm(Gn.T @ y))
    if not gamma > 0:
        return None
    return y, (math.inf if rho == 0 else gamma / rho)


def feasibility_margin(P: Problem, i: int) -> float:
    """Largest ``t`` with ``Gn u + t <= hn`` (unit rows), relative to ``max |hn| + ||u||``; ``-inf`` if none.

    A zero row with ``h < 0`` gives ``-inf``, one with ``h = 0`` a margin of 0.
    """
    from scipy.optimize import linprog

    Gn, hn, zero_fails = _normalised_rows(P, i)
    if zero_fails:
        return -math.inf
    G_all, h_all = all_rows(P.take(slice(i, i + 1)))
    zero_rows = (np.linalg.norm(G_all[0], axis=-1) == 0) & np.isfinite(h_all[0])
    if zero_rows.any() and (h_all[0][zero_rows] == 0).any():
        return 0.0
    M, q = Gn.shape
    if M == 0:
        return math.inf
    cap = 1.0 + np.abs(hn).max()
    res = linprog(np.concatenate((np.zeros(q), [-1.0])), A_ub=np.hstack((Gn, np.ones((M, 1)))), b_ub=hn,
                  bounds=[(None, None)] * q + [(None, cap)], method="highs")
    if res.status != 0:
        return -math.inf
    u, t = res.x[:q], res.x[q]
    return float(t / (np.abs(hn).max() + np.linalg.norm(u) + 1e-300))


def relaxation_weights(P: Problem, weight: float) -> np.ndarray:
    """The documented per-row weights (B, m) of the elastic relaxation for ``relax_weight = weight``.

    ``weight``, divided by ``weight ||g_i||^2 / lambda_min(H) / MAX_RELAX_RATIO`` where that exceeds one (the cap of
    :func:`hocbf.qp.solve_qp` and :class:`hocbf.SafetyFilter`, read from ``hocbf.qp.solve.MAX_RELAX_RATIO``; no cap
    where that does not exist).
    """
    import hocbf.qp.solve as solve

    cap = getattr(solve, "MAX_RELAX_RATIO", np.inf)
    lam_min = np.linalg.eigvalsh(P.H)[:, :1]
    ratio = weight * (P.G * P.G).sum(-1) / lam_min
    return weight / np.maximum(ratio / cap, 1.0)


def relaxed_objective(P: Problem, u: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``f(u) + sum_i w_i/2 max(0, g_i u - h_i)^2`` over the rows of ``G`` (B,), ``weights`` (B, m)."""
    hf = np.where(np.isfinite(P.h), P.h, np.inf)
    s = np.maximum(np.einsum("bmq,bq->bm", P.G, u) - hf, 0.0)
    return objective(P, u) + 0.5 * (weights * s * s).sum(-1)


def relaxed_reference(P: Problem, i: int, weights: np.ndarray) -> np.ndarray | None:
    """Clarabel (tight tolerances) on the elastic relaxation of instance ``i`` in ``(u, s)``; ``None`` unless it is
    solved and its ``u`` holds the (hard) box.

    ``min f(u) + sum_i w_i/2 s_i^2  s.t.  G u - s <= h,  lo <= u <= hi`` with ``weights`` (m,) (see
    :func:`relaxation_weights`).
    """
    import clarabel
    import scipy.sparse as sp

    H, F, G, h, lo, hi = (a[i] for a in P)
    q = F.shape[0]
    keep = np.isfinite(h)
    G, h, w = G[keep], h[keep], np.asarray(weights, float)[keep]
    k = G.shape[0]
    Paug = np.zeros((q + k, q + k))
    Paug[:q, :q], Paug[q:, q:] = H, np.diag(w)
    rows = [np.hstack((G, -np.eye(k)))]
    rhs = [h]
    for bound, sign in ((hi, 1.0), (lo, -1.0)):
        fin = np.isfinite(bound)
        rows.append(np.hstack((sign * np.eye(q)[fin], np.zeros((int(fin.sum()), k)))))
        rhs.append(sign * bound[fin])
    A, b = np.vstack(rows), np.concatenate(rhs)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    settings.tol_ktratio = 1e-10
    settings.max_iter = 400
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(Paug)).tocsc(), np.concatenate((F, np.zeros(k))),
                                 sp.csc_matrix(A), b, [clarabel.NonnegativeConeT(A.shape[0])], settings).solve()
    u = np.asarray(sol.x[:q])
    if str(sol.status) != "Solved" or box_excess(P.take(slice(i, i + 1)), u[None])[0] > TOL_F["float64"]:
        return None  # not solved to tolerance: no evidence either way
    return u


# ------------------------------------------------------------------------------------------------- claims
#: a verified Farkas certificate must exclude every ``u`` with ``||u|| < RADIUS max_i |hn_i|`` (unit rows, bounds
#: included: feasible points, if any, lie within a few ``max |hn|`` of the origin)
RADIUS = 1e6


def check_optimal(P: Problem, i: int, u: np.ndarray, dtype: str = "float64", well_posed: bool = True,
                  res=None) -> str | None:
    """Why the claim "``u`` (q,) is optimal for instance ``i``" is wrong, or ``None`` when it is verified.

    The reason starts with ``FAIL-OPEN`` (a row broken beyond ``TOL_F``), ``SUBOPTIMAL`` (objective above the exact
    optimum's by more than ``TOL_OBJ``) or ``FAR`` (``well_posed`` and farther than ``TOL_U`` from it); ``res``
    (a :func:`run_qp` result) lends its active set as a first guess to :func:`rational_qp`.
    """
    one = P.take(slice(i, i + 1))
    if not np.isfinite(u).all():
        return f"NaN: non-finite u={u.tolist()}"
    rel = relative_excess(one, u[None])[0]
    k = int(np.argmax(rel))
    if rel[k] > TOL_F[dtype]:
        return f"FAIL-OPEN: u={u.tolist()} breaks row {k} by {rel[k]:.3e} (relative; tol {TOL_F[dtype]})"
    u_star = exact_optimum(P, i, res)
    if u_star is None:
        return None  # exactly infeasible, but u holds every row to tolerance: acceptable
    gap = float(objective(one, u[None])[0] - objective(one, u_star[None])[0])
    scale = float(objective_scale(one, u[None])[0])
    if gap > TOL_OBJ[dtype] * scale:
        return (f"SUBOPTIMAL: f(u) - f(u*) = {gap:.3e} > {TOL_OBJ[dtype]} x {scale:.3e}; u={u.tolist()} "
                f"u*={u_star.tolist()}")
    dist = float(h_norm(one, (u - u_star)[None])[0])
    ref = float(h_norm(one, u_star[None])[0] + h_norm(one, unconstrained(one))[0])
    if well_posed and dist > TOL_U[dtype] * ref:
        return f"FAR: ||u - u*||_H = {dist:.3e} > {TOL_U[dtype]} x {ref:.3e}; u={u.tolist()} u*={u_star.tolist()}"
    return None


def check_infeasible(P: Problem, i: int) -> str | None:
    """Why the claim "instance ``i`` is infeasible" is wrong, or ``None`` when a verified certificate backs it.

    The reason starts with ``false alarm`` when a point with relative margin :data:`MARGIN` holds every row, else
    it says that no verified Farkas certificate (radius :data:`RADIUS` times ``max |hn|``) was found.
    """
    margin = feasibility_margin(P, i)
    if margin >= MARGIN:
        return f"false alarm: a point with relative margin {margin:.2e} satisfies every row"
    cert = farkas_certificate(P, i)
    _, hn, _ = _normalised_rows(P, i)
    if cert is None or cert[1] < RADIUS * np.abs(hn).max(initial=0.0):
        return f"no verified Farkas certificate (LP: {'none' if cert is None else f'radius {cert[1]:.2e}'})"
    return None


# ----------------------------------------------------------------------------------------------- QP paths
#: path name -> (method, kernel, dtype, controls it is run with)
QP_PATHS = {
    "c-kernel": ("exact", "c", "float64", (2,)),
    "torch-planar": ("exact", "torch", "float64", (2,)),
    "torch-planar-f32": ("exact", "torch", "float32", (2,)),
    "exact": ("exact", None, "float64", (1, 3)),
    "exact-f32": ("exact", None, "float32", (1, 3)),
    "general": ("general", None, "float64", (2, 3, 4, 5, 6)),
    "general-torch": ("general", "torch", "float64", (4, 5, 6)),
    "general-f32": ("general", None, "float32", (2, 4)),
    "fast": ("auto", None, "float64", (2, 4, 5, 6)),
    "fast-f32": ("auto", None, "float32", (2, 4)),
}


def rotated_weight(cond: float = 1e10, angle: float = 0.3) -> np.ndarray:
    """A 2x2 symmetric positive definite weight with condition number ``cond``, eigenvectors turned by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    H = (R * np.array([cond**0.5, cond**-0.5])) @ R.T
    return 0.5 * (H + H.T)


#: SafetyFilter configurations: weight ``H`` and box ``(u_min, u_max)`` fixed when a filter is built
FILTER_CONFIGS = {
    "box": (np.eye(2), np.full(2, -3.0), np.full(2, 3.0)),
    "ill": (rotated_weight(), np.full(2, -np.inf), np.full(2, np.inf)),
}
#: filter path name -> (backend, configuration, call): ``"single"`` is one ``filter`` call per state with
#: ``infeasible="flag"``, ``"batch"`` one ``filter_batch`` call per family, ``"relax"`` the same with
#: ``infeasible="relax"`` (a relaxed state must be an infeasible instance: on a feasible one it is a false alarm)
FILTER_PATHS = {f"filter-{s}{'' if c == 'box' else '-ill'}": (s, c, "single") for s in ("exact", "casadi", "cvxpy")
                for c in FILTER_CONFIGS}
FILTER_PATHS |= {f"filter-exact{'' if c == 'box' else '-ill'}-{call}": ("exact", c, call)
                 for call in ("batch", "relax") for c in FILTER_CONFIGS}


def kernel_available() -> bool:
    """Whether the compiled two-control kernel is built (a C compiler was found)."""
    import hocbf.qp._planar_c as planar_c

    return planar_c._library() is not None


@contextlib.contextmanager
def planar_kernel(kernel: str | None):
    """Force the path: ``"c"`` (the compiled two-control kernel, must be built), ``"torch"`` (the torch methods,
    no compiled kernel: neither the two-control nor the general one), or leave it."""
    import hocbf.qp._general_c as general_c
    import hocbf.qp._planar_c as planar_c

    if kernel == "c" and not kernel_available():
        raise RuntimeError("the compiled two-control kernel is not available (no C compiler)")
    if kernel != "torch":
        yield
        return
    saved = planar_c.available, general_c.available
    planar_c.available = general_c.available = lambda *tensors: False
    try:
        yield
    finally:
        planar_c.available, general_c.available = saved


def run_qp(P: Problem, method: str = "exact", kernel: str | None = None, dtype: str = "float64", **options):
    """Solve a batch with :func:`hocbf.qp.solve_qp` on a forced path; returns its result with NumPy float64 fields.

    ``options`` go to ``solve_qp`` (default ``infeasible="flag"``). Exceptions propagate.
    """
    import torch

    from hocbf.qp import QPResult, solve_qp

    t = getattr(torch, dtype)
    args = [torch.from_numpy(np.ascontiguousarray(a)).to(t) for a in P]
    options.setdefault("infeasible", "flag")
    with planar_kernel(kernel), torch.no_grad():
        if kernel == "c":
            import hocbf.qp._planar_c as planar_c

            assert planar_c.available(*args), "the compiled kernel would not run on these inputs"
        res = solve_qp(*args[:4], lo=args[4], hi=args[5], method=method, **options)
    return QPResult(*(x.detach().to(torch.float64).numpy() if x.is_floating_point() else x.numpy() for x in res))


# ---------------------------------------------------------------------------------------- classification
OUTCOMES = (
    "optimal, verified",
    "optimal, not checked",
    "OPTIMAL BUT VIOLATING (fail-open)",
    "optimal but suboptimal",
    "infeasible, verified",
    "infeasible, borderline",
    "infeasible, not checked",
    "INFEASIBLE BUT FEASIBLE (false alarm)",
    "inaccurate",
    "INACCURATE ON A FEASIBLE INSTANCE (exact path)",
    "relaxed output violates the box",
    "error raised (fail-closed)",
    "NaN",
    "crash",
)


def classify(P: Problem, res, dtype: str, rng, sample: float, budget: Counter, exact: bool = False) -> list[str]:
    """Outcome of every instance of a solved batch (see the module docstring); ``budget`` caps reference solves.

    ``exact``: the path is an enumeration, which decides every instance: its ``INACCURATE`` (a demoted answer or a
    failed relaxation) on an instance with a feasible point of margin :data:`MARGIN` is counted apart.
    """
    from hocbf.qp import Status

    tol_f, tol_obj = TOL_F[dtype], TOL_OBJ[dtype]
    u, status = res.u, res.status
    B = P.size
    out = [""] * B
    finite = np.isfinite(u).all(-1)
    rel = relative_excess(P, np.where(finite[:, None], u, 0.0)).max(-1, initial=-np.inf)
    feasible = rel <= tol_f
    # a flagged instance was decided in float64 (the solvers' default for every input dtype): its relaxed point
    # proves a false alarm when it holds every row to the float64 tolerance
    holds = rel <= TOL_F["float64"]
    scale = objective_scale(P, np.where(finite[:, None], u, 0.0))
    gap = certified_gap(P, np.where(finite[:, None], u, 0.0), res.multipliers, res.bound_multipliers)
    certified = gap <= tol_obj * scale
    box = box_excess(P, np.where(finite[:, None], u, 0.0)) <= tol_f
    for i in range(B):
        st = int(status[i])
        if not finite[i]:
            out[i] = "NaN"
        elif st == Status.OPTIMAL:
            if not feasible[i]:
                out[i] = "OPTIMAL BUT VIOLATING (fail-open)"
            elif certified[i] and rng.random() >= sample:
                out[i] = "optimal, verified"
            elif budget["reference"] <= 0:
                out[i] = "optimal, verified" if certified[i] else "optimal, not checked"
            else:
                budget["reference"] -= 1
                out[i] = _reference_verdict(P, i, u[i], dtype, res)
        elif exact and st == Status.INACCURATE and budget["farkas"] > 0:
            budget["farkas"] -= 1
            out[i] = "INACCURATE ON A FEASIBLE INSTANCE (exact path)" if feasibility_margin(P, i) >= MARGIN \
                else "inaccurate"
        elif st in (Status.INFEASIBLE, Status.RELAXED):
            if not box[i]:
                out[i] = "relaxed output violates the box"
            elif holds[i]:  # the relaxed point itself satisfies every row
                out[i] = "INFEASIBLE BUT FEASIBLE (false alarm)"
            elif budget["farkas"] <= 0:
                out[i] = "infeasible, not checked"
            else:
                budget["farkas"] -= 1
                out[i] = _infeasible_verdict(P, i)
        else:
            out[i] = "inaccurate"
    return out


def _reference_verdict(P: Problem, i: int, u: np.ndarray, dtype: str, res=None) -> str:
    try:
        why = check_optimal(P, i, u, dtype, well_posed=False, res=res)
    except ValueError:  # the exact reference would enumerate too many active sets
        return "optimal, not checked"
    if why is None:
        return "optimal, verified"
    return "OPTIMAL BUT VIOLATING (fail-open)" if why.startswith("FAIL-OPEN") else "optimal but suboptimal"


def _infeasible_verdict(P: Problem, i: int) -> str:
    why = check_infeasible(P, i)
    if why is None:
        return "infeasible, verified"
    return "INFEASIBLE BUT FEASIBLE (false alarm)" if why.startswith("false alarm") else "infeasible, borderline"


# ------------------------------------------------------------------------------------------- filter paths
class LinearRowsFilter:
    """A :class:`hocbf.SafetyFilter` whose rows ``A u + c >= 0`` are set directly through parameters.

    The system is the planar single integrator ``x' = u``; row ``i`` is the HOCBF of ``b_i = a_i . x + d_i``
    with the linear class-K function of slope 1, so at ``x = 0`` it is ``a_i . u + d_i >= 0``: ``A = -G`` and
    ``c = h`` for parameters ``(a_i1, a_i2, d_i)``.
    """

    def __init__(self, n_rows: int, solver: str, H=None, u_min=None, u_max=None, infeasible: str = "flag",
                 relax_weight: float = 1e6):
        import casadi as ca

        from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter

        x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
        system = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="single_integrator")
        rows = []
        for i in range(n_rows):
            a1, a2, d = (ca.SX.sym(f"{n}{i}") for n in ("a1_", "a2_", "d_"))
            rows.append(HOCBF(system, a1 * x + a2 * y + d, penalties=1.0, params=[a1, a2, d], name=f"row{i}"))
        self.n_rows = n_rows
        self.filter = SafetyFilter(ConstraintSet(rows), u_min=u_min, u_max=u_max, H=H, solver=solver,
                                   infeasible=infeasible, relax_weight=relax_weight)

    def solve(self, G: np.ndarray, h: np.ndarray, u_ref: np.ndarray):
        """Filter ``u_ref`` with rows ``G u <= h`` (m <= n_rows; padded with the row ``0 u + 1 >= 0``)."""
        m = G.shape[0]
        A = np.zeros((self.n_rows, 2))
        c = np.ones(self.n_rows)
        A[:m], c[:m] = -G, h
        values = {}
        for i in range(self.n_rows):
            values.update({f"a1_{i}": A[i, 0], f"a2_{i}": A[i, 1], f"d_{i}": c[i]})
        return self.filter.filter(np.zeros(2), u_ref, self.filter.params_vector(values))

    def solve_batch(self, G: np.ndarray, h: np.ndarray, u_ref: np.ndarray):
        """:meth:`solve` for ``N`` instances in one ``filter_batch`` call: ``G`` (N, m, 2), ``h`` (N, m), ``u_ref``
        (N, 2)."""
        N, m = h.shape
        A = np.zeros((N, self.n_rows, 2))
        c = np.ones((N, self.n_rows))
        A[:, :m], c[:, :m] = -G, h
        theta = np.stack([A[:, :, 0], A[:, :, 1], c], axis=2).reshape(N, 3 * self.n_rows)   # (a1_i, a2_i, d_i)
        names = [f"{n}{i}" for i in range(self.n_rows) for n in ("a1_", "a2_", "d_")]
        values = {name: theta[:, j] for j, name in enumerate(names)}
        return self.filter.filter_batch(np.zeros((N, 2)), u_ref, values)


def filter_problem(P: Problem, H: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[Problem, np.ndarray]:
    """``P`` as a filter built with ``H`` and the box ``[lo, hi]`` sees it: ``(problem, u_ref)``.

    ``u_ref`` (B, 2) is ``P``'s unconstrained minimiser and the problem's linear term is ``F = -H u_ref``, the one
    the filter forms. Absent rows (``h = +inf``) become the row ``0 u <= 1``: a filter's rows are fixed when built.
    """
    B = P.size
    u_ref = unconstrained(P)
    Hb = np.broadcast_to(H, (B, 2, 2)).copy()
    absent = ~np.isfinite(P.h)
    G = np.where(absent[..., None], 0.0, P.G)
    problem = Problem(Hb, -np.einsum("ij,bj->bi", H, u_ref), G, np.where(absent, 1.0, P.h),
                      np.broadcast_to(lo, (B, 2)).copy(), np.broadcast_to(hi, (B, 2)).copy())
    return problem, u_ref


def _exception_outcome(exc: Exception, messages: dict) -> str:
    """``"error raised (fail-closed)"`` for the package's own errors, else ``"crash"``; keeps the first message."""
    from hocbf.errors import HocbfError

    outcome = "error raised (fail-closed)" if isinstance(exc, HocbfError) else "crash"
    messages.setdefault(outcome, f"{type(exc).__name__}: {exc}")
    return outcome


def _filter_answers(P: Problem, u_ref: np.ndarray, flt: LinearRowsFilter, batch: bool, messages: dict):
    """``(u (2,), status)`` of each instance, or the outcome string of the exception it raised."""
    if batch:
        try:
            _, res = flt.solve_batch(P.G, P.h, u_ref)
        except Exception as exc:  # noqa: BLE001 - every exception is a finding
            return [_exception_outcome(exc, messages)] * P.size
        return list(zip(res.u, res.status))
    answers = []
    for i in range(P.size):
        try:
            _, res = flt.solve(P.G[i], P.h[i], u_ref[i])
        except Exception as exc:  # noqa: BLE001 - every exception is a finding
            answers.append(_exception_outcome(exc, messages))
            continue
        answers.append((res.u, res.status))
    return answers


def classify_filter(P: Problem, u_ref: np.ndarray, flt: LinearRowsFilter, rng, sample: float,
                    budget: Counter, messages: dict, batch: bool = False) -> list[str]:
    """Outcome of each instance of a :func:`filter_problem` through one filter backend (one call per instance, or
    one ``filter_batch`` call for all with ``batch``).

    ``messages`` receives the first message of each exception outcome.
    """
    tol_f = TOL_F["float64"]
    out = []
    for i, answer in enumerate(_filter_answers(P, u_ref, flt, batch, messages)):
        if isinstance(answer, str):
            out.append(answer)
            continue
        res_u, status = answer
        one = P.take(slice(i, i + 1))
        u = res_u[None]
        if not np.isfinite(u).all():
            out.append("NaN")
            continue
        rel = float(relative_excess(one, u).max())
        if status == "optimal":
            if rel > tol_f:
                out.append("OPTIMAL BUT VIOLATING (fail-open)")
            elif budget["reference"] > 0 and rng.random() < sample:
                budget["reference"] -= 1
                out.append(_reference_verdict(P, i, res_u, "float64"))
            else:
                out.append("optimal, not checked")
        elif rel <= tol_f:
            out.append("INFEASIBLE BUT FEASIBLE (false alarm)")
        elif budget["farkas"] > 0:
            budget["farkas"] -= 1
            out.append(_infeasible_verdict(P, i))
        else:
            out.append("infeasible, not checked")
    return out


# --------------------------------------------------------------------------------------------------- run
def _batch_sizes(total: int, batch: int):
    """Sizes of consecutive batches that add up to ``total``."""
    for start in range(0, total, batch):
        yield min(batch, total - start)


#: per path of ``method="auto"``: instances given to solve_qp and those its compiled fast path solved itself
FAST_USE: dict[str, Counter] = {}


@contextlib.contextmanager
def _fast_use(path: str, method: str):
    """Count, on an ``auto`` path, the instances :func:`hocbf.qp.solve._fast_path` verified itself."""
    if method != "auto":
        yield
        return
    import hocbf.qp.solve as solve_module

    use, original = FAST_USE.setdefault(path, Counter()), solve_module._fast_path

    def spy(H, F, *args):
        fast = original(H, F, *args)
        B = F.shape[0] if F.dim() == 2 else 1
        use["instances"] += B
        use["fast"] += 0 if fast is None else B - (0 if fast.redo is None else len(fast.redo))
        return fast

    solve_module._fast_path = spy
    try:
        yield
    finally:
        solve_module._fast_path = original


def _classify_batch(P: Problem, path: str, rng, args, budget: Counter, messages: dict) -> list[str]:
    """Solve a batch on ``path`` and classify it; a batch that raises is re-solved instance by instance."""
    method, kernel, dtype, _ = QP_PATHS[path]
    try:
        with _fast_use(path, method):
            res = run_qp(P, method, kernel, dtype)
        return classify(P, res, dtype, rng, args.sample, budget, _enumerates(method, P))
    except Exception:  # noqa: BLE001 - attributed instance by instance below
        pass
    out = []
    for i in range(P.size):
        one = P.take(slice(i, i + 1))
        try:
            with _fast_use(path, method):
                res = run_qp(one, method, kernel, dtype)
        except Exception as exc:  # noqa: BLE001 - every exception is a finding
            out.append(_exception_outcome(exc, messages))
            continue
        out += classify(one, res, dtype, rng, args.sample, budget, _enumerates(method, one))
    return out


def _enumerates(method: str, P: Problem) -> bool:
    """Whether ``method`` solves ``P`` by enumeration (``auto`` picks it for up to three controls)."""
    return method == "exact" or (method == "auto" and P.F.shape[-1] <= 3)


def run(args) -> dict:
    """Every path x family: ``{"counts": {(path, q, family): Counter(outcome -> count)}, "messages": {...}}``."""
    rng = np.random.default_rng(args.seed)
    counts: dict[tuple[str, int, str], Counter] = {}
    messages: dict[tuple[str, int, str], dict] = {}
    per_family = max(1, args.instances // len(FAMILIES))
    for path, (_, _, dtype, qs) in QP_PATHS.items():
        if args.paths and path not in args.paths:
            continue
        for q in qs:
            for fam in FAMILIES:
                key = (path, q, fam)
                counts[key], messages[key] = Counter(), {}
                budget = Counter(reference=args.references, farkas=args.references)
                for n in _batch_sizes(max(1, per_family // len(qs)), args.batch):
                    P = make_family(fam, int(rng.integers(2**63)), n, q).cast(dtype)
                    counts[key].update(_classify_batch(P, path, rng, args, budget, messages[key]))
                print(f"{path:18s} q={q} {fam:16s} {dict(counts[key])}", flush=True)
    run_filters(args, rng, counts, messages)
    return {"counts": counts, "messages": messages}


#: rows of the benchmark's filters (the two-control families have at most six)
FILTER_ROWS = 6


def run_filters(args, rng, counts, messages) -> None:
    """The SafetyFilter backends on the two-control families, in each of :data:`FILTER_CONFIGS`."""
    total = args.filter_instances
    if total <= 0:
        return
    per_family = max(1, total // len(FAMILIES))
    for path, (solver, config, call) in FILTER_PATHS.items():
        if args.paths and path not in args.paths:
            continue
        H, lo, hi = FILTER_CONFIGS[config]
        flt = LinearRowsFilter(FILTER_ROWS, solver, H=H, u_min=lo, u_max=hi,
                               infeasible="relax" if call == "relax" else "flag")
        for fam in FAMILIES:
            key = (path, 2, fam)
            messages[key] = {}
            budget = Counter(reference=args.references, farkas=args.references)
            n = per_family if solver != "cvxpy" else max(1, per_family // 10)
            P, u_ref = filter_problem(make_family(fam, int(rng.integers(2**63)), n, 2, hessian=H), H, lo, hi)
            counts[key] = Counter(classify_filter(P, u_ref, flt, rng, 1.0, budget, messages[key], call != "single"))
            print(f"{path:18s} q=2 {fam:16s} {dict(counts[key])}", flush=True)


def _cell(c: Counter, outcome: str, bad) -> str:
    return f"**{c[outcome]}**" if outcome in bad and c[outcome] else str(c[outcome])


def markdown(results: dict, args, info: dict, wall: float) -> str:
    """The results file: provenance (``info`` of :func:`hocbf._provenance.run_info`, taken when the run started:
    the code that ran), goal, totals per path, the path x family x outcome table, exceptions."""
    counts, messages = results["counts"], results["messages"]
    bad = ("OPTIMAL BUT VIOLATING (fail-open)", "NaN", "crash")  # the goal; the capitalised outcomes are bugs too
    totals = Counter()
    for c in counts.values():
        totals.update(c)
    used = [o for o in OUTCOMES if totals[o]]
    lines = [
        "# QP stress results: does any path fail open?",
        "",
        "**Goal: zero fail-open, zero NaN, zero crashes.**",
        "",
        *markdown_lines(info),
        f"- wall time: {wall:.0f} s (the CPUs are shared with other jobs)",
        f"- instances: {sum(totals.values())} (QP paths: {args.instances} per path, filter paths: "
        f"{args.filter_instances} per backend and configuration, cvxpy a tenth of it); exact-reference and "
        f"Farkas solves per cell at most {args.references}; certified QP instances re-checked against the exact "
        f"reference at rate {args.sample}, filter instances (no multipliers to certify) all up to the cap",
        f"- tolerances: feasibility `tol_f` {TOL_F}, objective {TOL_OBJ}, infeasibility margin {MARGIN}",
        "",
        "Outcomes: *optimal, verified*: every row holds to `tol_f` and the weak-duality bound from the solver's "
        "multipliers, or the exact rational optimum, puts the objective within `TOL_OBJ`; *not checked*: beyond "
        "the cap of reference solves; *fail-open*: OPTIMAL with a row broken beyond `tol_f`; *suboptimal*: "
        "feasible, objective above the exact optimum's; *infeasible, verified*: an LP Farkas certificate; "
        "*borderline*: neither a certificate nor a feasible point with margin; *false alarm*: a feasible point "
        "(the flagged relaxation's own, or one with margin) exists; *inaccurate on a feasible instance*: an "
        "enumeration gave up although a point with margin exists; *error raised*: a `hocbf.errors` exception "
        "(fails closed, but `infeasible='flag'` promises a status); *crash*: any other exception. Definitions "
        "in the module docstring of `benchmarks/stress_qp.py`.",
        "",
        "Totals: " + ", ".join(f"{o}: {totals[o]}" for o in used),
        "",
        *[f"- `{path}`: the compiled fast path of `method=\"auto\"` verified {u['fast']} of the {u['instances']} "
          "instances itself; the others went through the validating path" for path, u in FAST_USE.items()],
        "",
        "Goal met: " + ("**yes**" if not any(totals[o] for o in bad) else
                        "**no** (" + ", ".join(f"{totals[o]} {o}" for o in bad if totals[o]) + ")"),
        "",
        "| path | " + " | ".join(used) + " |",
        "|---|" + "---|" * len(used),
    ]
    per_path: dict[str, Counter] = {}
    for (path, _, _), c in counts.items():
        per_path.setdefault(path, Counter()).update(c)
    for path, c in per_path.items():
        lines.append(f"| {path} | " + " | ".join(_cell(c, o, bad) for o in used) + " |")
    lines += ["", "| path | q | family | " + " | ".join(used) + " |", "|---|---|---|" + "---|" * len(used)]
    for (path, q, fam), c in counts.items():
        lines.append(f"| {path} | {q} | {fam} | " + " | ".join(_cell(c, o, bad) for o in used) + " |")
    raised = [(key, outcome, msg) for key, per in messages.items() for outcome, msg in per.items()]
    if raised:
        lines += ["", "Exceptions (the first of each kind per cell):", ""]
        lines += [f"- {path} q={q} {fam}, {outcome}: `{msg}`" for (path, q, fam), outcome, msg in raised]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=10000, help="instances per QP path (all families)")
    parser.add_argument("--filter-instances", type=int, default=None,
                        help="instances per SafetyFilter backend (default: instances / 10, at most 20000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=2048, help="instances per solve_qp call")
    parser.add_argument("--references", type=int, default=200, help="exact reference / Farkas solves per cell")
    parser.add_argument("--sample", type=float, default=0.01, help="share of certified instances re-checked")
    parser.add_argument("--paths", nargs="*", default=None, help="restrict to these paths")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.filter_instances is None:
        args.filter_instances = min(20000, args.instances // 10)
    command = command_line("python -m benchmarks.stress_qp", argv)
    info = run_info(command, packages=("numpy", "torch", "casadi", "cvxpy", "clarabel", "scipy"))   # the code run
    t0 = time.perf_counter()
    results = run(args)
    text = markdown(results, args, info, time.perf_counter() - t0)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
