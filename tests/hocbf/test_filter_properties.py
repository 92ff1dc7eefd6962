"""Property suite: no :class:`hocbf.SafetyFilter` backend fails open.

The filter is built on the planar single integrator ``x' = u`` whose rows are set through parameters
(:class:`benchmarks.stress_qp.LinearRowsFilter`: at ``x = 0`` row ``i`` is ``a_i . u + d_i >= 0``, so the QP is
``G u <= h`` with ``G = -A``, ``h = d``, padded with the row ``0 u + 1 >= 0``). Each backend (``"exact"``, the
compiled enumeration; ``"casadi"``, daqp; ``"cvxpy"``) is run on two weights: ``H = I`` with the box
``|u_j| <= 3``, and an ill-conditioned ``H`` (condition number 1e10) without bounds. The problems are the
two-control families of :mod:`benchmarks.stress_qp` with the filter's weight and box; hypothesis draws the seed.

Tolerances (scale-invariant; the oracle is :mod:`benchmarks.stress_qp`, independent of hocbf):

* a row (or bound) holds when ``g_i u - h_i <= 1e-9 (||g_i|| ||u|| + |h_i|)``: a relative backward error;
* ``"optimal"`` is optimal when ``f(u) - f(u*) <= 1e-9 (||u||_H + ||u_ref||_H)^2`` for the exact optimum ``u*``
  (rational arithmetic on the floats the filter received) and, on the well-posed families, when
  ``||u - u*||_H <= 1e-7 (||u*||_H + ||u_ref||_H)``;
* ``"infeasible"`` / ``"relaxed"`` / :class:`~hocbf.errors.InfeasibleQPError` need a verified Farkas certificate
  (an LP, ``scipy.optimize.linprog``); a problem with a feasible point of relative margin 1e-7 is never infeasible;
  the relaxed control stays in the box and minimises the documented elastic problem (against Clarabel).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given

from benchmarks.stress_qp import (
    FAMILIES,
    FILTER_CONFIGS,
    TOL_F,
    TOL_U,
    WELL_POSED,
    LinearRowsFilter,
    box_excess,
    check_infeasible,
    check_optimal,
    filter_problem,
    h_norm,
    make_family,
    objective_scale,
    relaxation_weights,
    relaxed_objective,
    relaxed_reference,
)
from hocbf.errors import HocbfError, InfeasibleQPError
from hocbf.filter import SOLVERS
from tests.hocbf._properties import SEEDS, cases

N_ROWS = 6
BATCH = 6
RELAX_WEIGHT = 1e6


_CVXPY_RAISES = ("cvxpy backend, cond(H) = 1e10: SolverError in flag mode (OSQP user_limit, 'optimal, failing the "
                 "final check', Clarabel unbounded)")
_CVXPY_FALSE_ALARM = "cvxpy backend, cond(H) = 1e10: 'infeasible' although a point with margin 0.23 holds every row"
#: (test, *combination[, "slow"]) -> the bug it still finds (xfail, strict); "slow" alone marks the slow variant
KNOWN_FAILURES: dict[tuple, str] = {
    ("sound", "casadi", "ill", "degenerate", "slow"): "daqp, cond(H) = 1e10: SolverError in flag mode (its answer "
                                                      "breaks rows by 6e-8..2.5e-7 of their norm)",
    ("sound", "casadi", "ill", "near_parallel", "slow"): "daqp, cond(H) = 1e10: 'optimal' objective 1.3e-6 (relative) "
                                                         "above the exact optimum",
    ("sound", "casadi", "ill", "infeasible", "slow"): "daqp, cond(H) = 1e10: its 'optimal' answer breaks a row by "
                                                      "3e3, qpoases stops at its iteration limit: 'infeasible' "
                                                      "although a point with margin 3.3e-3 holds every row",
    ("sound", "casadi", "ill", "scaled", "slow"): "daqp, cond(H) = 1e10: 'infeasible' although a point with margin "
                                                  "1.5e-6 holds every row",
    ("sound", "casadi", "ill", "large_uref", "slow"): "daqp, cond(H) = 1e10, |u_ref| ~ 1e8: 'optimal' u = (4.4, 1.5) "
                                                      "against u* = (-1.26, -1.23)",
    ("sound", "cvxpy", "box", "degenerate", "slow"): "cvxpy backend: SolverError in flag mode at a degenerate vertex "
                                                     "('optimal, failing the final check')",
    ("sound", "cvxpy", "ill", "random", "slow"): _CVXPY_FALSE_ALARM,
    ("sound", "cvxpy", "ill", "ill_conditioned", "slow"): _CVXPY_FALSE_ALARM,
    ("sound", "cvxpy", "ill", "scaled", "slow"): "cvxpy backend, cond(H) = 1e10: 'infeasible' although a point with "
                                                 "margin 1.5e-6 holds every row",
    ("sound", "cvxpy", "ill", "zero_rows", "slow"): "cvxpy backend, cond(H) = 1e10: 'infeasible' although a point "
                                                    "with margin 3.9e-2 holds every row",
    ("sound", "cvxpy", "ill", "degenerate", "slow"): _CVXPY_RAISES,
    ("sound", "cvxpy", "ill", "near_parallel", "slow"): _CVXPY_RAISES,
    ("sound", "cvxpy", "ill", "tiny_gap", "slow"): _CVXPY_RAISES,
    ("sound", "cvxpy", "ill", "large_uref", "slow"): _CVXPY_RAISES,
}


_cases = functools.partial(cases, known_failures=KNOWN_FAILURES)


_FILTERS: dict[tuple, LinearRowsFilter] = {}


def _filter(solver: str, config: str, mode: str = "flag") -> LinearRowsFilter:
    """One filter per (backend, configuration, infeasibility mode), built on first use (compiling takes seconds)."""
    key = (solver, config, mode)
    if key not in _FILTERS:
        H, lo, hi = FILTER_CONFIGS[config]
        _FILTERS[key] = LinearRowsFilter(N_ROWS, solver, H=H, u_min=lo, u_max=hi, infeasible=mode,
                                         relax_weight=RELAX_WEIGHT)
    return _FILTERS[key]


def _problem(family: str, seed: int, config: str):
    H, lo, hi = FILTER_CONFIGS[config]
    return filter_problem(make_family(family, seed, BATCH, 2, hessian=H), H, lo, hi)


def _describe(solver, config, family, seed, P, u_ref, found) -> str:
    lines = [f"filter {solver} ({config}) family={family} seed={seed}: {len(found)} violation(s)"] + found[:6]
    i = int(found[0][1 : found[0].index("]")])
    lines.append(f"first instance: G={P.G[i].tolist()}; h={P.h[i].tolist()}; u_ref={u_ref[i].tolist()}; "
                 f"H={P.H[i].tolist()}; box=[{P.lo[i].tolist()}, {P.hi[i].tolist()}]")
    return "\n".join(lines)


def _distance(P, i: int, a: np.ndarray, b: np.ndarray, u_ref: np.ndarray) -> float:
    """``||a - b||_H / (||a||_H + ||u_ref||_H)`` for instance ``i``."""
    one = P.take(slice(i, i + 1))
    scale = float(h_norm(one, a[None])[0] + h_norm(one, u_ref[i : i + 1])[0])
    return float(h_norm(one, (a - b)[None])[0]) / max(scale, np.finfo(float).tiny)


SOUND_COMBOS = [(s, c, f) for s in SOLVERS for c in FILTER_CONFIGS for f in FAMILIES]


def _result_violations(P, i, res, family) -> list[str]:
    """What is wrong with one ``FilterResult`` of instance ``i`` (flag or relax mode)."""
    found = []
    u = res.u
    margins = -P.G[i] @ u + P.h[i]
    if not np.isfinite(u).all():
        return [f"[{i}] status {res.status!r} with non-finite u={u.tolist()}"]
    rounding = 1e-13 * float((np.abs(P.G[i]) @ np.abs(u)).max(initial=0.0))     # of A u itself (|u| ~ 1e8)
    if not np.allclose(res.margins[: P.G.shape[1]], margins, rtol=1e-9,
                       atol=1e-9 * (1 + np.abs(P.h[i]).max()) + rounding):
        found.append(f"[{i}] reported margins {res.margins.tolist()} differ from A u + c = {margins.tolist()}")
    if res.status == "optimal":
        why = check_optimal(P, i, u, well_posed=family in WELL_POSED)
        if why:
            found.append(f"[{i}] optimal: {why}")
        return found
    why = check_infeasible(P, i)
    if why:
        found.append(f"[{i}] {res.status}: {why}")
    if box_excess(P.take(slice(i, i + 1)), u[None])[0] > TOL_F["float64"]:
        found.append(f"[{i}] {res.status} u={u.tolist()} leaves the box (the box is hard)")
    return found


@pytest.mark.parametrize("solver,config,family,budget", _cases("sound", SOUND_COMBOS))
def test_filter_optimal_is_feasible_and_optimal_and_infeasible_is_certified(solver, config, family, budget):
    flt = _filter(solver, config)

    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P, u_ref = _problem(family, seed, config)
        found = []
        for i in range(P.size):
            try:
                _, res = flt.solve(P.G[i], P.h[i], u_ref[i])
            except HocbfError as exc:  # fails closed, but infeasible="flag" promises a status
                found.append(f"[{i}] infeasible='flag' raised {type(exc).__name__}: {exc}")
                continue
            found += _result_violations(P, i, res, family)
        assert not found, _describe(solver, config, family, seed, P, u_ref, found)

    prop()


RELAX_FAMILIES = ("infeasible", "tiny_gap", "zero_rows")
#: two cvxpy problems (flag and relax filters) solve the relaxation iteratively: the same point to this relative
#: H-norm distance (the interior point's accuracy there); the other backends are deterministic and must agree exactly
CVXPY_RELAX_TOL = 1e-6


@pytest.mark.parametrize("solver,family,budget", _cases("modes", [(s, f) for s in SOLVERS for f in RELAX_FAMILIES],
                                                         lambda c: c[1] == "infeasible"))
def test_filter_modes_relaxation_and_raise(solver, family, budget):
    """``raise`` raises exactly on infeasible states; ``relax`` returns the elastic problem's minimiser (Clarabel)
    inside the box, the same point ``flag`` labels ``"infeasible"`` (to :data:`CVXPY_RELAX_TOL` for cvxpy)."""
    flag, relax, strict = (_filter(solver, "box", mode) for mode in ("flag", "relax", "raise"))

    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P, u_ref = _problem(family, seed, "box")
        found = []
        for i in range(P.size):
            _, r_flag = flag.solve(P.G[i], P.h[i], u_ref[i])
            _, r_relax = relax.solve(P.G[i], P.h[i], u_ref[i])
            expected = {"optimal": "optimal", "infeasible": "relaxed"}[r_flag.status]
            if r_relax.status != expected:
                found.append(f"[{i}] flag says {r_flag.status!r}, relax says {r_relax.status!r}")
            elif _distance(P, i, r_flag.u, r_relax.u, u_ref) > (CVXPY_RELAX_TOL if solver == "cvxpy" else 0.0):
                found.append(f"[{i}] flag and relax return different u: {r_flag.u.tolist()} / {r_relax.u.tolist()}")
            try:
                _, r_raise = strict.solve(P.G[i], P.h[i], u_ref[i])
            except InfeasibleQPError:
                if r_flag.status == "optimal":
                    found.append(f"[{i}] infeasible='raise' raised on a state flag mode solves")
            else:
                if r_flag.status != "optimal":
                    found.append(f"[{i}] infeasible='raise' returned {r_raise.status!r} on an infeasible state")
            found += _result_violations(P, i, r_relax, family)
            if r_relax.status != "relaxed":
                continue
            w = relaxation_weights(P.take(slice(i, i + 1)), RELAX_WEIGHT)
            ref = relaxed_reference(P, i, w[0])
            if ref is None:
                continue
            one = P.take(slice(i, i + 1))
            J, J_ref = (float(relaxed_objective(one, x[None], w)[0]) for x in (r_relax.u, ref))
            scale = float(objective_scale(one, ref[None])[0]) + abs(J_ref)
            if J - J_ref > 1e-7 * scale:
                found.append(f"[{i}] relaxed u={r_relax.u.tolist()} is not the relaxation's minimiser: J(u) - J(ref) "
                             f"= {J - J_ref:.3e} (scale {scale:.3e}), ref={ref.tolist()}")
        assert not found, _describe(solver, "box", family, seed, P, u_ref, found)

    prop()


@pytest.mark.parametrize("solver,config,budget", _cases("rows", [(s, c) for s in SOLVERS for c in FILTER_CONFIGS]))
def test_filter_invariant_under_row_scaling(solver, config, budget):
    """Each row's parameters ``(a_i, d_i)`` multiplied by its own factor in 1e-12..1e12: same status, same u."""
    flt = _filter(solver, config)

    @budget
    @given(seed=SEEDS)
    def prop(seed):
        P, u_ref = _problem("random", seed, config)
        r = 10.0 ** np.random.default_rng(seed).uniform(-12, 12, P.h.shape)
        Q = P._replace(G=P.G * r[..., None], h=P.h * r)
        found = []
        for i in range(P.size):
            _, a = flt.solve(P.G[i], P.h[i], u_ref[i])
            _, b = flt.solve(Q.G[i], Q.h[i], u_ref[i])
            dist = _distance(P, i, a.u, b.u, u_ref)
            if a.status != b.status:
                line = f"[{i}] rows scaled: status {a.status!r} -> {b.status!r}"
            elif a.status == "optimal" and not dist <= TOL_U["float64"]:
                line = f"[{i}] rows scaled: u moved by {dist:.3e} (relative) from {a.u.tolist()} to {b.u.tolist()}"
            else:
                continue
            blame = [f"{name}: {'; '.join(_result_violations(X, i, res, 'random')) or 'sound'}"
                     for name, X, res in (("original", P, a), ("scaled", Q, b))]
            found.append(f"{line} ({', '.join(blame)})")
        assert not found, _describe(solver, config, "random", seed, P, u_ref, found)

    prop()


@pytest.mark.parametrize("mode", ["flag", "relax"])
@pytest.mark.parametrize("config", list(FILTER_CONFIGS))
def test_the_stress_benchmarks_batch_call_gives_the_single_calls_answers(config, mode):
    # the stress benchmark's filter_batch paths classify the same controls and statuses as one call per state
    flt = _filter("exact", config, mode)
    for family in ("random", "tiny_gap", "infeasible"):
        P, u_ref = _problem(family, 7, config)
        _, batch = flt.solve_batch(P.G, P.h, u_ref)
        for i in range(P.size):
            _, one = flt.solve(P.G[i], P.h[i], u_ref[i])
            assert batch.status[i] == one.status, (family, i)
            np.testing.assert_allclose(batch.u[i], one.u, rtol=0, atol=1e-12 * (1 + np.abs(one.u).max()))
