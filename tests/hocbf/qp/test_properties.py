"""Property suite: no path of ``hocbf.qp.solve_qp`` fails open.

Every path is forced explicitly: the compiled two-control kernel (CPU float64), the torch planar path (the kernel
switched off by patching ``hocbf.qp._planar_c.available``), the exact enumeration for one and three controls,
the general interior point method for two to six controls, and the elastic relaxation. The problems come from
the hard families of :mod:`benchmarks.stress_qp` (random, degenerate vertices, nearly parallel rows, zero rows
next to large rows, entries 1e-8..1e8, cond(H) up to 1e12, infeasibility gaps of 1e-9..1e-5, planted
infeasibility, ``|u_ref|`` up to 1e8); hypothesis draws the seed of each batch.

Tolerances (all scale-invariant; the oracle is :mod:`benchmarks.stress_qp`, independent of hocbf):

* a row holds when ``g_i u - h_i <= tol_f (||g_i|| ||u|| + |h_i|)`` (bounds are the rows ``+-e_j``), i.e.
  ``tol_f ||g_i|| scale_i`` with ``scale_i = ||u|| + |h_i| / ||g_i||``: ``u`` satisfies exactly a row whose data
  moved by a relative ``tol_f``. ``tol_f = 1e-9`` for float64 inputs, ``1e-4`` for float32, ``1e-2`` for
  float16 and ``5e-2`` for bfloat16;
* ``OPTIMAL`` is optimal when ``f(u) - f(u*) <= 1e-9 (||u||_H + ||u0||_H)^2`` (``u0 = -H^{-1} F``,
  ``||x||_H = sqrt(x^T H x)``, the rounding scale of the objective; float32: ``1e-5``), with ``u*`` the exact
  optimum computed in rational arithmetic from the very floats the solver received; on families whose optimum
  is well-posed (not nearly parallel active rows, not thin slabs) also ``||u - u*||_H <= 1e-7 (||u*||_H +
  ||u0||_H)`` (float32: ``1e-4``);
* ``INFEASIBLE`` needs a Farkas certificate found by an LP (``scipy.optimize.linprog``) on the row-normalised
  data and verified: ``hn^T y < 0`` with every ``u`` of norm below ``1e6 max |hn|`` excluded; a
  problem with a feasible point of relative margin ``1e-7`` is never ``INFEASIBLE``.

The default variants run one derandomized example (a batch of 8 instances) per case on a subset of the paths
and families; the ``slow`` variants run 30 examples on every combination. The last tests check the oracle itself.
"""

from __future__ import annotations

import functools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given

from benchmarks.stress_qp import (
    FAMILIES,
    MARGIN,
    QP_PATHS,
    TOL_F,
    TOL_U,
    WELL_POSED,
    Problem,
    box_excess,
    certified_gap,
    check_infeasible,
    check_optimal,
    farkas_certificate,
    feasibility_margin,
    h_norm,
    kernel_available,
    make_family,
    objective,
    objective_scale,
    planted_degenerate,
    rational_qp,
    relative_excess,
    relaxation_weights,
    relaxed_objective,
    relaxed_reference,
    run_qp,
    unconstrained,
)
from hocbf.errors import HocbfError, InfeasibleQPError, SolverError
from hocbf.qp import Status
from tests.hocbf._properties import SEEDS, cases

BATCH = 8

PATH_CASES = [("c-kernel", 2), ("torch-planar", 2), ("exact", 1), ("exact", 3)] + [("general", q) for q in range(2, 7)]
FAST_PATHS = {("c-kernel", 2), ("torch-planar", 2), ("exact", 1), ("exact", 3), ("general", 2), ("general", 6)}

#: (test, *combination[, "slow"]) -> the bug it still finds (xfail, strict); "slow" alone marks the slow variant
KNOWN_FAILURES: dict[tuple, str] = {}
NO_KERNEL = pytest.mark.skipif(not kernel_available(), reason="no C compiler: the two-control kernel is not built")


_cases = functools.partial(cases, known_failures=KNOWN_FAILURES,
                           marks=lambda combo: [NO_KERNEL] if combo[0] == "c-kernel" else [])


def _fast_path(combo) -> bool:
    """The default variant's paths; six-control general solves are the slowest, so only on three families."""
    if tuple(combo[:2]) == ("general", 6) and len(combo) > 2:
        return combo[2] in ("random", "scaled", "large_uref")
    return tuple(combo[:2]) in FAST_PATHS


def _fast_small(combo) -> bool:
    """The fast paths without the six-control general method (the slowest solve)."""
    return _fast_path(combo) and tuple(combo[:2]) != ("general", 6)


def _method(path):
    method, kernel, _, _ = QP_PATHS[path]
    return method, kernel


def _solve(path, P, dtype="float64", **options):
    method, kernel = _method(path)
    return run_qp(P, method, kernel, dtype, **options)


# ------------------------------------------------------------------------------------------------- checks
def instance_violations(P: Problem, res, i: int, family: str, path: str, dtype: str = "float64") -> list[str]:
    """What is wrong with instance ``i`` of a batch solved on ``path`` with ``infeasible="flag"`` (empty when sound).

    ``INACCURATE`` fails closed; on an exact path (an enumeration, which decides every instance) it is still wrong
    where a point with relative margin ``MARGIN`` holds every row.
    """
    st_i, u = int(res.status[i]), res.u[i]
    if not np.isfinite(u).all():
        return [f"status {Status(st_i).name} with non-finite u={u.tolist()}"]
    found = []
    if st_i == Status.OPTIMAL:
        why = check_optimal(P, i, u, dtype, well_posed=family in WELL_POSED, res=res)
        found += [f"OPTIMAL: {why}"] if why else []
    elif st_i == Status.INFEASIBLE:
        why = check_infeasible(P, i)
        found += [f"INFEASIBLE: {why}"] if why else []
        if box_excess(P.take(slice(i, i + 1)), u[None])[0] > TOL_F[dtype]:
            found.append(f"the relaxed u={u.tolist()} leaves the box [{P.lo[i]}, {P.hi[i]}] (it is hard)")
    elif st_i == Status.INACCURATE:
        margin = feasibility_margin(P, i) if _method(path)[0] == "exact" else -np.inf
        if margin >= MARGIN:
            found.append(f"INACCURATE from an exact path, yet a point with relative margin {margin:.2e} holds all rows")
    else:
        found.append(f"status {Status(st_i).name} in infeasible='flag' mode")
    return found


def soundness_violations(P: Problem, res, family: str, path: str, dtype: str = "float64") -> list[str]:
    """Every broken property of a solved batch (``infeasible="flag"``), one line per instance and property."""
    return [f"[{i}] {why}" for i in range(P.size) for why in instance_violations(P, res, i, family, path, dtype)]


def _describe(path, q, family, seed, P, found) -> str:
    lines = [f"{path} q={q} family={family} seed={seed}: {len(found)} violation(s)"] + found[:6]
    if found[0].startswith("["):
        i = int(found[0][1 : found[0].index("]")])
        lines.append("first instance: " + "; ".join(f"{k}={getattr(P, k)[i].tolist()}" for k in Problem._fields))
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("path,q,family,budget", _cases("sound", ((p, q, f) for p, q in PATH_CASES for f in FAMILIES),
                                                        _fast_path))
def test_optimal_is_feasible_and_optimal_and_infeasible_is_certified(path, q, family, budget):
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P = make_family(family, seed, BATCH, q)
        try:
            found = soundness_violations(P, _solve(path, P), family, path)
        except HocbfError as exc:  # fails closed, but infeasible="flag" promises a status for every instance
            found = [f"infeasible='flag' raised {type(exc).__name__}: {exc}"]
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


def _same_answer(P: Problem, Q: Problem, family: str, path: str, what: str) -> list[str]:
    """Instances where ``P`` and its transform ``Q`` get different statuses or (optimal) solutions.

    Each line says which of the two answers breaks a property (:func:`instance_violations`), if either does. An
    OPTIMAL / INFEASIBLE pair where both answers are sound is a borderline instance (infeasible, yet feasible to
    tolerance) and is not counted; a change to or from INACCURATE is.
    """
    a, b = _solve(path, P), _solve(path, Q)
    found = []
    scale = h_norm(P, a.u) + h_norm(P, unconstrained(P))
    dist = h_norm(P, a.u - b.u)
    decided = {int(Status.OPTIMAL), int(Status.INFEASIBLE)}
    for i in range(P.size):
        if a.status[i] != b.status[i]:
            line = f"[{i}] {what}: status {Status(int(a.status[i])).name} -> {Status(int(b.status[i])).name}"
        elif a.status[i] == Status.OPTIMAL and not dist[i] <= TOL_U["float64"] * scale[i]:
            line = f"[{i}] {what}: u moved by {dist[i]:.3e} (H-norm) from {a.u[i].tolist()} to {b.u[i].tolist()}"
        else:
            continue
        wrong = [instance_violations(X, r, i, family, path) for X, r in ((P, a), (Q, b))]
        if {int(a.status[i]), int(b.status[i])} == decided and not any(wrong):
            continue  # a verified certificate and a point holding every row to tolerance: a borderline instance
        blame = [f"{name}: {'; '.join(w) or 'sound'}" for name, w in zip(("original", "transformed"), wrong)]
        found.append(f"{line} ({', '.join(blame)})")
    return found


INVARIANCE_FAMILIES = ("random", "degenerate")
INVARIANCE_CASES = [(p, q, f) for p, q in PATH_CASES for f in INVARIANCE_FAMILIES]


def _fast_invariance(combo) -> bool:
    return _fast_small(combo) and combo[2] == "random"


def _fast_invariance_few(combo) -> bool:
    """Duplicated rows and objective scaling: one path per method in the default variant."""
    return _fast_invariance(combo) and tuple(combo[:2]) in (("c-kernel", 2), ("exact", 3), ("general", 2))


@pytest.mark.parametrize("path,q,family,budget", _cases("rows", INVARIANCE_CASES, _fast_invariance))
def test_invariant_under_row_scaling(path, q, family, budget):
    """Each row and its right-hand side multiplied by its own factor in 1e-12..1e12: same status, same u."""
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        rng = np.random.default_rng(seed)
        P = make_family(family, seed, BATCH, q)
        r = 10.0 ** rng.uniform(-12, 12, P.h.shape)
        Q = P._replace(G=P.G * r[..., None], h=np.where(np.isfinite(P.h), P.h * r, np.inf))
        found = _same_answer(P, Q, family, path, "rows scaled by 1e-12..1e12")
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


@pytest.mark.parametrize("path,q,family,budget", _cases("dup", INVARIANCE_CASES, _fast_invariance_few))
def test_invariant_under_duplicated_rows(path, q, family, budget):
    """Every row repeated (once exactly, once scaled by a power of two): same status, same u."""
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        rng = np.random.default_rng(seed)
        P = make_family(family, seed, BATCH, q)
        s = 2.0 ** rng.integers(-30, 31, P.h.shape)
        Q = P._replace(G=np.concatenate((P.G, P.G, P.G * s[..., None]), 1),
                       h=np.concatenate((P.h, P.h, np.where(np.isfinite(P.h), P.h * s, np.inf)), 1))
        found = _same_answer(P, Q, family, path, "rows duplicated")
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


@pytest.mark.parametrize("path,q,family,budget", _cases("obj", INVARIANCE_CASES, _fast_invariance_few))
def test_invariant_under_objective_scaling(path, q, family, budget):
    """``H`` and ``F`` multiplied by one factor in 1e-12..1e12: same status, same u."""
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        rng = np.random.default_rng(seed)
        P = make_family(family, seed, BATCH, q)
        c = 10.0 ** rng.uniform(-12, 12, (P.size, 1))
        Q = P._replace(H=P.H * c[..., None], F=P.F * c)
        found = _same_answer(P, Q, family, path, "objective scaled by 1e-12..1e12")
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


BATCH_FAMILIES = ("random", "degenerate", "near_parallel")
BATCH_COMBOS = [(p, q, f) for p, q in PATH_CASES for f in BATCH_FAMILIES]


@pytest.mark.parametrize("path,q,family,budget", _cases("batch", BATCH_COMBOS,
                                                        lambda c: c[:3] in (("c-kernel", 2, "degenerate"),
                                                                            ("torch-planar", 2, "degenerate"),
                                                                            ("exact", 3, "random"))))
def test_a_large_batch_is_sound_and_each_instance_is_independent_of_it(path, q, family, budget):
    """A batch of 160 (the planar path compacts candidates from 128 instances and 5 rows on): eight of its
    instances are sound and equal to their single-instance solves."""
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P = make_family(family, seed, 160, q)
        whole = _solve(path, P)
        found = []
        for i in np.random.default_rng(seed).choice(P.size, 8, replace=False):
            found += [f"[{i}] in a batch of 160: {why}" for why in instance_violations(P, whole, i, family, path)]
            one = P.take(slice(i, i + 1))
            alone = _solve(path, one)
            dist = h_norm(one, alone.u - whole.u[i : i + 1])[0]
            scale = h_norm(one, alone.u)[0] + h_norm(one, unconstrained(one))[0]
            if alone.status[0] != whole.status[i] or not dist <= TOL_U["float64"] * scale:
                found.append(f"[{i}] alone: {Status(int(alone.status[0])).name} u={alone.u[0].tolist()}; in the "
                             f"batch: {Status(int(whole.status[i])).name} u={whole.u[i].tolist()}")
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


# ------------------------------------------------------------------------------------------------- dtypes
DTYPE_CASES = [("torch-planar", 2), ("exact", 1), ("exact", 3), ("general", 2), ("general", 4)]
DTYPE_FAMILIES = ("random", "degenerate", "large_uref", "infeasible")
DTYPE_COMBOS = [(p, q, f) for p, q in DTYPE_CASES for f in DTYPE_FAMILIES]


@pytest.mark.parametrize("path,q,family,budget", _cases("f32", DTYPE_COMBOS, lambda c: c[2] in ("random", "large_uref")
                                                        and c[:2] in (("torch-planar", 2), ("exact", 3))))
def test_float32_inputs_are_sound(path, q, family, budget):
    """float32 data (the problem is the float32-rounded one): the same properties with float32 tolerances."""
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P = make_family(family, seed, BATCH, q).cast("float32")
        try:
            res = _solve(path, P, "float32")
        except HocbfError:
            return  # a clear error from the package (e.g. H not positive definite in float32) fails closed
        found = soundness_violations(P, res, family, path, "float32")
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


@pytest.mark.parametrize("dtype", ["float16", "bfloat16"])
@pytest.mark.parametrize("path,q,budget", _cases("half", DTYPE_CASES, lambda c: c != ("general", 4)))
def test_half_precision_is_refused_or_sound(path, q, dtype, budget):
    """float16 / bfloat16 inputs: a clear error naming the dtype, or an answer that holds every row.

    A clear error is a :class:`~hocbf.errors.HocbfError`, or a ``TypeError`` / ``ValueError`` whose message names
    the dtype; a torch kernel's own ``RuntimeError`` is not one.
    """
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P = make_family("random", seed, 32, q).cast(dtype)
        try:
            res = _solve(path, P, dtype)
        except (HocbfError, TypeError, ValueError) as exc:
            assert isinstance(exc, HocbfError) or any(n in str(exc).lower() for n in (dtype, "half")), exc
            return
        rel = relative_excess(P, np.nan_to_num(res.u, nan=0.0)).max(-1)
        optimal = res.status == Status.OPTIMAL
        bad = optimal & ~(np.isfinite(res.u).all(-1) & (rel <= TOL_F[dtype]))
        i = int(np.argmax(bad))
        assert not bad.any(), (f"{bad.sum()} of {optimal.sum()} OPTIMAL {dtype} instances break a row, e.g. [{i}]: "
                               f"u={res.u[i].tolist()}, relative excess {rel[i]:.3g}; "
                               + "; ".join(f"{k}={getattr(P, k)[i].tolist()}" for k in Problem._fields))

    prop()


# ----------------------------------------------------------------------------------------------- relaxation
RELAX_FAMILIES = ("infeasible", "tiny_gap", "zero_rows")
RELAX_COMBOS = [(p, q, f) for p, q in PATH_CASES for f in RELAX_FAMILIES]
RELAX_WEIGHT = 1e6


@pytest.mark.parametrize("path,q,family,budget", _cases("relax", RELAX_COMBOS,
                                                        lambda c: _fast_small(c) and c[2] == "infeasible"))
def test_relaxation_solves_the_documented_problem_and_modes_agree(path, q, family, budget):
    """``relax``: RELAXED only where the QP is infeasible, inside the box, the minimiser of the documented elastic
    problem with its documented (capped) row weights, against Clarabel on ``(u, s)``; ``flag`` returns the same
    points labelled INFEASIBLE; ``raise`` raises exactly when an instance is infeasible; feasible instances are
    identical in every mode."""
    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P = make_family(family, seed, BATCH, q)
        flag = _solve(path, P, infeasible="flag")
        relax = _solve(path, P, infeasible="relax", relax_weight=RELAX_WEIGHT)
        found = []
        expect = {Status.OPTIMAL: Status.OPTIMAL, Status.INFEASIBLE: Status.RELAXED,
                  Status.INACCURATE: Status.INACCURATE}
        for i in range(P.size):
            if expect[Status(int(flag.status[i]))] != relax.status[i]:
                found.append(f"[{i}] flag says {Status(int(flag.status[i])).name}, relax says "
                             f"{Status(int(relax.status[i])).name}")
            elif not np.array_equal(flag.u[i], relax.u[i]):
                found.append(f"[{i}] flag and relax return different u: {flag.u[i].tolist()} / {relax.u[i].tolist()}")
            if relax.status[i] != Status.RELAXED:
                continue
            why = check_infeasible(P, i)
            if why:
                found.append(f"[{i}] RELAXED: {why}")
            u = relax.u[i]
            one = P.take(slice(i, i + 1))
            if not (np.isfinite(u).all() and box_excess(one, u[None])[0] <= TOL_F["float64"]):
                found.append(f"[{i}] RELAXED u={u.tolist()} leaves the box [{P.lo[i]}, {P.hi[i]}] (the box is hard)")
                continue
            w = relaxation_weights(P.take(slice(i, i + 1)), RELAX_WEIGHT)
            ref = relaxed_reference(P, i, w[0])
            if ref is None:
                continue
            J, J_ref = (float(relaxed_objective(one, x[None], w)[0]) for x in (u, ref))
            scale = float(objective_scale(one, ref[None])[0]) + abs(J_ref)
            if J - J_ref > 1e-7 * scale:
                found.append(f"[{i}] RELAXED u={u.tolist()} is not the relaxation's minimiser: J(u) - J(ref) = "
                             f"{J - J_ref:.3e} (scale {scale:.3e}), ref={ref.tolist()}")
        expected = (InfeasibleQPError if (flag.status == Status.INFEASIBLE).any() else
                    SolverError if (flag.status == Status.INACCURATE).any() else None)
        try:
            raised = _solve(path, P, infeasible="raise")
        except (InfeasibleQPError, SolverError) as exc:
            if type(exc) is not expected:
                found.append(f"infeasible='raise' raised {type(exc).__name__}, expected {expected}")
        else:
            if expected is not None:
                found.append(f"infeasible='raise' returned although flag mode reports {expected.__name__}")
            elif not np.array_equal(raised.u, flag.u):
                found.append("infeasible='raise' and 'flag' return different u on a feasible batch")
        assert not found, _describe(path, q, family, seed, P, found)

    prop()


# ----------------------------------------------------------------------------------------------- the oracle
def test_rational_reference_is_exact_on_planted_and_hand_derived_optima():
    """Planted integer vertices (more active rows than controls, weakly active ones) come back exactly."""
    for q in (1, 2, 3):
        P, u_star = planted_degenerate(np.random.default_rng(11), 6, q)
        for i in range(P.size):
            assert rational_qp(*(a[i] for a in P)) == [Fraction(int(x)) for x in u_star[i]], (q, i)
    # min 1/2 |u|^2 - u1 - u2  s.t.  u1 + u2 <= 1: u = (1/2, 1/2); with u1 <= 1/4 the vertex (1/4, 3/4)
    assert rational_qp(np.eye(2), [-1.0, -1.0], [[1.0, 1.0]], [1.0]) == [Fraction(1, 2), Fraction(1, 2)]
    assert rational_qp(np.eye(2), [-1.0, -1.0], [[1.0, 1.0]], [1.0], hi=[0.25, np.inf]) == [Fraction(1, 4),
                                                                                          Fraction(3, 4)]
    assert rational_qp([[1.0]], [0.0], [[1.0], [-1.0]], [-1.0, -1.0]) is None  # u <= -1 and u >= 1
    assert rational_qp([[1.0]], [0.0], [[0.0]], [-1e-300]) is None  # 0 u <= -1e-300
    assert rational_qp([[1.0]], [0.0], [[1e-300]], [-1e-300]) == [Fraction(-1)]  # a tiny row, not a zero row


def test_oracle_rejects_wrong_claims_and_verifies_right_ones():
    """A point moved off the optimum is caught (fail-open or suboptimal); certificates and margins are right."""
    P, u_star = planted_degenerate(np.random.default_rng(5), 4, 2)
    for i in range(P.size):
        assert check_optimal(P, i, u_star[i]) is None
        one = P.take(slice(i, i + 1))
        G, h = P.G[i], P.h[i]
        out = u_star[i] + 1e-6 * G[np.argmin(h - G @ u_star[i])]  # across the most active row
        assert check_optimal(P, i, out).startswith("FAIL-OPEN")
        inside = u_star[i] - 1e-3 * (G[np.isclose(G @ u_star[i], h)]).sum(0)  # into the feasible set
        if relative_excess(one, inside[None]).max() <= 0:
            assert check_optimal(P, i, inside).startswith("SUBOPTIMAL")
    # u <= -1 and u >= 1 (gap 2), and the slab 1 - 1e-9 <= u <= 1 (feasible, width 1e-9)
    gap = Problem(np.ones((1, 1, 1)), np.zeros((1, 1)), np.array([[[1.0], [-1.0]]]), np.array([[-1.0, -1.0]]),
                  np.full((1, 1), -np.inf), np.full((1, 1), np.inf))
    assert check_infeasible(gap, 0) is None
    slab = gap._replace(h=np.array([[1.0, -(1.0 - 1e-9)]]))
    assert farkas_certificate(slab, 0) is None and 0 < feasibility_margin(slab, 0) < MARGIN
    wide = gap._replace(h=np.array([[1.0, 1.0]]))
    assert check_infeasible(wide, 0).startswith("false alarm")
    # the weak-duality bound is tight at the optimum with its multipliers and bounds the gap from above elsewhere
    H, F = np.eye(2)[None], np.array([[-1.0, -1.0]])
    Q = Problem(H, F, np.array([[[1.0, 1.0]]]), np.array([[1.0]]), np.full((1, 2), -np.inf), np.full((1, 2), np.inf))
    assert certified_gap(Q, np.array([[0.5, 0.5]]), np.array([[0.5]]), np.zeros((1, 2)))[0] == 0.0
    u = np.array([[0.3, 0.5]])
    true_gap = objective(Q, u)[0] - objective(Q, np.array([[0.5, 0.5]]))[0]
    assert certified_gap(Q, u, np.array([[0.5]]), np.zeros((1, 2)))[0] >= true_gap > 0
