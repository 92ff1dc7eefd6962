"""Safety filter, one state at a time: the vehicle's 3-row QP with bounds, hocbf's filter vs a cvxpy re-solve.

The QP: ``min 1/2 |u - u_ref|^2  s.t.  A(x, theta) u + c(x, theta) >= 0`` (obstacle disk and two
lanes, ``examples.vehicle.model.driving_constraints()``), ``|a| <= 7 m/s^2``, ``|omega| <= 1 rad/s``.

Baseline: the same QP as a cvxpy ``Parameter`` problem (built once, DPP), re-solved with Clarabel for every
state after evaluating the rows with the ConstraintSet's CasADi Function. Each call of every method is timed
separately (``time.perf_counter``), medians are reported; the solution difference is the max over the states
of ``|u - u_cvxpy|_inf``. Run ``python -m benchmarks.safety_filter [--states 200 --rounds 5]``; results go to
``docs/results/benchmarks/SAFETY_FILTER_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from benchmarks import RESULTS_DIR
from examples.vehicle.constants import U_MAX, U_MIN
from examples.vehicle.model import driving_constraints
from hocbf._provenance import command_line, markdown_lines, run_info
from hocbf.filter import SafetyFilter

RESULTS = RESULTS_DIR / "SAFETY_FILTER_RESULTS.md"


def sample_states(cs, n: int, seed: int = 0):
    """``n`` feasible (state, params, u_ref) triples: ego near an obstacle on a gently curved road."""
    exact = SafetyFilter(cs, U_MIN, U_MAX, infeasible="flag")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x = rng.uniform([0, -1.5, -0.3, 2, -0.3], [30, 1.5, 0.3, 12, 0.3])       # s, d, mu, v, delta
        theta = rng.uniform([-0.01, 15, -6.5, 0.5, 0.5], [0.01, 40, 6.5, 3, 3])   # kappa, obs s, d, p1, p2
        u_ref = rng.normal(size=2) * [3.0, 0.5]
        if exact.filter(x, u_ref, theta)[1].optimal:
            out.append((x, theta, u_ref))
    return out


class CvxpyBaseline:
    """The filter QP as a plain cvxpy Parameter problem (what one would write without hocbf)."""

    def __init__(self, cs):
        import cvxpy as cp

        self.cp, self.fn = cp, cs.function
        self.u = cp.Variable(2)
        self.A, self.c, self.u_ref = cp.Parameter((3, 2)), cp.Parameter(3), cp.Parameter(2)
        cost = 0.5 * cp.sum_squares(self.u) - self.u_ref @ self.u       # = 1/2 |u - u_ref|^2 + const (DPP)
        cons = [self.A @ self.u + self.c >= 0, self.u >= U_MIN, self.u <= U_MAX]
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        assert self.problem.is_dpp()

    def __call__(self, x, theta, u_ref, solver="CLARABEL", **options):
        A, c, _ = self.fn(x, theta)
        self.A.value, self.c.value, self.u_ref.value = np.asarray(A), np.asarray(c).ravel(), u_ref
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.problem.solve(solver=solver, **options)
            except self.cp.error.SolverError:
                return None
        return self.u.value.copy() if self.problem.status == "optimal" else None

    def tight(self, x, theta, u_ref):
        """An accurate solve (OSQP, eps 1e-10, polished: exact on the active set), untimed."""
        return self(x, theta, u_ref, solver="OSQP", eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=100000)


def _time_calls(fn, samples, rounds: int):
    times, sols = [], []
    for x, theta, u_ref in samples[:10]:        # warm-up
        fn(x, theta, u_ref)
    for r in range(rounds):
        for x, theta, u_ref in samples:
            t0 = time.perf_counter()
            u = fn(x, theta, u_ref)
            times.append(time.perf_counter() - t0)
            if r == 0:
                sols.append(u)
    return float(np.median(times)), sols


def run(n_states: int, rounds: int) -> dict:
    cs = driving_constraints()
    samples = sample_states(cs, n_states)
    baseline = CvxpyBaseline(cs)
    methods = {
        "hocbf exact (compiled C)": SafetyFilter(cs, U_MIN, U_MAX, solver="exact"),
        "hocbf exact (CasADi VM, no compiler)": SafetyFilter(cs, U_MIN, U_MAX, solver="exact", compile=False),
        "hocbf casadi (daqp)": SafetyFilter(cs, U_MIN, U_MAX, solver="casadi"),
        "hocbf cvxpy (reference backend)": SafetyFilter(cs, U_MIN, U_MAX, solver="cvxpy"),
    }
    t_base, u_base = _time_calls(baseline, samples, rounds)
    u_tight = [baseline.tight(x, th, ur) for x, th, ur in samples]
    ok = [u is not None for u in u_base]
    ok_tight = [u is not None for u in u_tight]
    base_vs_tight = max(float(np.max(np.abs(u - ut))) for u, ut, a, b in zip(u_base, u_tight, ok, ok_tight) if a and b)
    rows = []
    for name, sf in methods.items():
        t, us = _time_calls(lambda x, th, ur, sf=sf: sf.filter(x, ur, th)[0], samples, rounds)
        diff = max(float(np.max(np.abs(u - ub))) for u, ub, good in zip(us, u_base, ok) if good)
        diff_tight = max(float(np.max(np.abs(u - ut))) for u, ut, good in zip(us, u_tight, ok_tight) if good)
        rows.append((name, t, t_base / t, diff, diff_tight))
    exact = methods["hocbf exact (compiled C)"]
    active = sum(bool(exact.filter(x, ur, th)[1].active.any() or exact.filter(x, ur, th)[1].active_bounds.any())
                 for x, th, ur in samples)
    fn = cs.function
    t_rows, _ = _time_calls(lambda x, th, ur: fn(x, th), samples, rounds)
    return {"rows": rows, "t_base": t_base, "t_rows": t_rows, "n": n_states, "rounds": rounds,
            "active": active, "failed": ok.count(False), "failed_tight": ok_tight.count(False),
            "base_vs_tight": base_vs_tight}


def report(res: dict, command: str) -> str:
    lines = [
        "# Safety filter benchmark: one state at a time",
        "",
        *markdown_lines(run_info(command, packages=("numpy", "casadi", "cvxpy", "clarabel"))),
        f"- Problem: vehicle layer model, `driving_constraints()` (obstacle disk + 2 lanes, dCBF penalties), "
        f"bounds |a| <= 7, |omega| <= 1, H = I; {res['n']} random feasible states ({res['active']} with an active "
        f"row or bound), each timed {res['rounds']} times; medians per call.",
        f"- Baseline: the same QP as a cvxpy Parameter problem (DPP, built once), rows evaluated with the CasADi "
        f"Function, Clarabel default settings: **{res['t_base'] * 1e6:.0f} us** per call "
        f"(the row evaluation alone: {res['t_rows'] * 1e6:.1f} us). Clarabel failed (no optimal status) on "
        f"{res['failed']} of {res['n']} states; those are left out of the differences.",
        "",
        "| method | median time per call (us) | speed-up vs cvxpy | max abs diff of u vs cvxpy (Clarabel) "
        "| max abs diff of u vs tight solve |",
        "|---|---:|---:|---:|---:|",
        f"| cvxpy Parameter problem, Clarabel (baseline) | {res['t_base'] * 1e6:.1f} | 1.0x | 0 "
        f"| {res['base_vs_tight']:.1e} |",
    ]
    for name, t, ratio, diff, diff_tight in res["rows"]:
        lines.append(f"| {name} | {t * 1e6:.1f} | {ratio:.1f}x | {diff:.1e} | {diff_tight:.1e} |")
    lines += [
        "",
        "Times include input validation, row evaluation and the `FilterResult` diagnostics. The tight solve is "
        "the same cvxpy problem solved by OSQP (eps 1e-10) with polishing, i.e. an exact solve on its active set "
        f"(untimed; it failed on {res['failed_tight']} states). The differences to the baseline are those of "
        "Clarabel's default tolerances.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--no-write", action="store_true", help="print only, do not write the results file")
    args = parser.parse_args(argv)
    res = run(args.states, args.rounds)
    text = report(res, command_line("python -m benchmarks.safety_filter", argv))
    print(text)
    if not args.no_write:
        RESULTS.write_text(text)
        print(f"written to {RESULTS}")


if __name__ == "__main__":
    main()
