"""Safety filter: the vehicle's 3-row QP with bounds, hocbf's filter and filter_batch vs a cvxpy re-solve.

The QP: ``min 1/2 |u - u_ref|^2  s.t.  A(x, theta) u + c(x, theta) >= 0`` (obstacle disk and two
lanes, ``examples.vehicle.model.driving_constraints()``), ``|a| <= 7 m/s^2``, ``|omega| <= 1 rad/s``.

Baseline: the same QP as a cvxpy ``Parameter`` problem (built once, DPP), re-solved with Clarabel for every
state after evaluating the rows with the ConstraintSet's CasADi Function. Single calls: each call of every method
is timed separately, wall (``perf_counter_ns``) and CPU (``process_time_ns``, this process only; read outside the
wall clock's window), p50 and p99; the exact filter with the parameters as an array and as the README's dict
(built before the call). Batches: ``filter_batch`` (relaxed
mode) over the feasible sample states and over states drawn the same way with no feasibility filter (a third of
them infeasible and relaxed), in states per second of process CPU time, side by side with the same batch's
relaxation one state at a time (the conic solves) and with the cvxpy baseline. The solution difference is the max
over the states of ``|u - u_cvxpy|_inf``. ``--against TREE`` (a checkout of another commit, e.g. from ``git
archive``) adds that tree's exact filter, measured by this script in a subprocess on the same states right after,
so two versions are compared at the same load. Run ``python -m benchmarks.safety_filter [--states 200 --rounds 5
--batch 100000 --against TREE --against-label NAME]``; results go to
``docs/results/benchmarks/SAFETY_FILTER_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from unittest import mock

import numpy as np

from benchmarks import RESULTS_DIR
from examples.vehicle.constants import U_MAX, U_MIN
from examples.vehicle.model import driving_constraints
from hocbf._provenance import command_line, markdown_lines, run_info
from hocbf.filter import SafetyFilter
from hocbf.qp import _general_c
from hocbf.qp.status import Status

RESULTS = RESULTS_DIR / "SAFETY_FILTER_RESULTS.md"


def draw_states(n: int, rng):
    """``(X, theta, U_ref)``, ``n`` each: ego near an obstacle on a gently curved road."""
    X = rng.uniform([0, -1.5, -0.3, 2, -0.3], [30, 1.5, 0.3, 12, 0.3], size=(n, 5))       # s, d, mu, v, delta
    theta = rng.uniform([-0.01, 15, -6.5, 0.5, 0.5], [0.01, 40, 6.5, 3, 3], size=(n, 5))  # kappa, obs s, d, p1, p2
    return X, theta, rng.normal(size=(n, 2)) * [3.0, 0.5]


def sample_states(cs, n: int, seed: int = 0):
    """``n`` feasible (state, params, u_ref) triples of :func:`draw_states`."""
    exact = SafetyFilter(cs, U_MIN, U_MAX, infeasible="flag")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x, theta, u_ref = (a[0] for a in draw_states(1, rng))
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
    """``(wall p50, wall p99, CPU p50, CPU p99)`` in seconds per call and the first round's solutions."""
    wall, cpu, sols = [], [], []
    for x, theta, u_ref in samples[:10]:        # warm-up
        fn(x, theta, u_ref)
    for r in range(rounds):
        for x, theta, u_ref in samples:
            # the CPU clock (a system call, ~0.35 us) is read outside the wall clock's window
            c0 = time.process_time_ns()
            t0 = time.perf_counter_ns()
            u = fn(x, theta, u_ref)
            t1 = time.perf_counter_ns()
            c1 = time.process_time_ns()
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
            if r == 0:
                sols.append(u)
    wall, cpu = np.array(wall) * 1e-9, np.array(cpu) * 1e-9
    return (*np.percentile(wall, [50, 99]), *np.percentile(cpu, [50, 99])), sols


def _caller(filter_fn):
    """``(x, params, u_ref) -> u`` of ``filter_fn``."""
    def call(x, params, u_ref):
        return filter_fn(x, u_ref, params)[0]

    return call


def _with_dicts(samples, names):
    """The samples with their parameters as dicts by ``names`` (built before the calls are timed, as a controller
    holds its parameters)."""
    return [(x, dict(zip(names, theta.tolist())), u_ref) for x, theta, u_ref in samples]


def _states_per_second(sf, X, theta, U_ref, repeats: int = 3):
    """``(states per CPU second (best of repeats), result)`` of ``sf.filter_batch``."""
    sf.filter_batch(X[:100], U_ref[:100], theta[:100])          # compiles on first use (cached on disk)
    best, res = np.inf, None
    for _ in range(repeats):
        c0 = time.process_time()
        _, res = sf.filter_batch(X, U_ref, theta)
        best = min(best, time.process_time() - c0)
    return X.shape[0] / best, res


def run_batches(cs, samples, n: int, n_slow: int) -> list:
    """Rows ``(name, states/s, share relaxed, states)`` of the batch table."""
    sf = SafetyFilter(cs, U_MIN, U_MAX, infeasible="relax")
    reps = -(-n // len(samples))
    feasible = [np.concatenate([np.array([s[i] for s in samples])] * reps)[:n] for i in range(3)]
    drawn = draw_states(n, np.random.default_rng(1))
    rows = []
    for label, (X, theta, U_ref) in (("feasible sample states", feasible), ("drawn states", drawn)):
        rate, res = _states_per_second(sf, X, theta, U_ref)
        rows.append((f"filter_batch, {label}", rate, res.count(Status.RELAXED) / n, n))
    X, theta, U_ref = (a[:n_slow] for a in drawn)
    with mock.patch.object(_general_c, "available", lambda *tensors: False):   # no kernel: one state at a time
        one_by_one = SafetyFilter(cs, U_MIN, U_MAX, infeasible="relax")
    rate, res = _states_per_second(one_by_one, X, theta, U_ref, repeats=1)
    rows.append(("filter_batch, drawn states, relaxation one state at a time (conic solves)", rate,
                 res.count(Status.RELAXED) / n_slow, n_slow))
    return rows


def run(n_states: int, rounds: int, n_batch: int) -> dict:
    cs = driving_constraints()
    samples = sample_states(cs, n_states)
    baseline = CvxpyBaseline(cs)
    exact = SafetyFilter(cs, U_MIN, U_MAX, solver="exact")
    methods = {
        "hocbf exact (compiled C)": exact.filter,
        "hocbf exact (compiled C), params as a dict": exact.filter,
        "hocbf exact (CasADi VM, no compiler)": SafetyFilter(cs, U_MIN, U_MAX, solver="exact", compile=False).filter,
        "hocbf casadi (daqp)": SafetyFilter(cs, U_MIN, U_MAX, solver="casadi").filter,
        "hocbf cvxpy (reference backend)": SafetyFilter(cs, U_MIN, U_MAX, solver="cvxpy").filter,
    }
    t_base, u_base = _time_calls(baseline, samples, rounds)
    u_tight = [baseline.tight(x, th, ur) for x, th, ur in samples]
    ok = [u is not None for u in u_base]
    ok_tight = [u is not None for u in u_tight]
    base_vs_tight = max(float(np.max(np.abs(u - ut))) for u, ut, a, b in zip(u_base, u_tight, ok, ok_tight) if a and b)
    rows = []
    for name, fn in methods.items():
        t, us = _time_calls(_caller(fn), _with_dicts(samples, exact.param_names) if "dict" in name else samples,
                            rounds)
        diff = max(float(np.max(np.abs(u - ub))) for u, ub, good in zip(us, u_base, ok) if good)
        diff_tight = max(float(np.max(np.abs(u - ut))) for u, ut, good in zip(us, u_tight, ok_tight) if good)
        rows.append((name, t, t_base[0] / t[0], diff, diff_tight))
    active = sum(bool(res.active.any() or res.active_bounds.any())
                 for res in (exact.filter(x, ur, th)[1] for x, th, ur in samples))
    fn = cs.function
    t_rows, _ = _time_calls(lambda x, th, ur: fn(x, th), samples, rounds)
    batches = run_batches(cs, samples, n_batch, max(n_batch // 50, 200))
    return {"rows": rows, "t_base": t_base, "t_rows": t_rows, "n": n_states, "rounds": rounds,
            "active": active, "failed": ok.count(False), "failed_tight": ok_tight.count(False),
            "base_vs_tight": base_vs_tight, "batches": batches}


def exact_only(n_states: int, rounds: int, n_batch: int) -> dict:
    """The exact filter's single-call timings (array and dict params) and batch rates (feasible states,
    ``n_batch``; drawn states, ``n_batch // 50``): what :func:`against` measures in another source tree."""
    cs = driving_constraints()
    samples = sample_states(cs, n_states)
    exact = SafetyFilter(cs, U_MIN, U_MAX, solver="exact")
    single = {label: _time_calls(_caller(exact.filter), calls, rounds)[0]
              for label, calls in (("array", samples), ("dict", _with_dicts(samples, exact.param_names)))}
    sf = SafetyFilter(cs, U_MIN, U_MAX, infeasible="relax")
    reps = -(-n_batch // len(samples))
    feasible = [np.concatenate([np.array([s[i] for s in samples])] * reps)[:n_batch] for i in range(3)]
    n_slow = max(n_batch // 50, 200)
    drawn = [a[:n_slow] for a in draw_states(n_batch, np.random.default_rng(1))]
    batches = []
    for label, (X, theta, U_ref), repeats in (("feasible sample states", feasible, 3), ("drawn states", drawn, 1)):
        rate, res = _states_per_second(sf, X, theta, U_ref, repeats)
        batches.append((label, rate, res.count(Status.RELAXED) / X.shape[0], X.shape[0]))
    return {"single": single, "batches": batches}


def against(tree: str, n_states: int, rounds: int, n_batch: int) -> dict:
    """:func:`exact_only` run by this script in a subprocess whose ``hocbf`` (and ``examples``) come from ``tree``,
    a checkout of another commit: the two versions side by side on the same machine at the same load."""
    env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--exact-only", "--states", str(n_states),
                          "--rounds", str(rounds), "--batch", str(n_batch)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def report(res: dict, command: str) -> str:
    t_base = res["t_base"]
    lines = [
        "# Safety filter benchmark: single calls and batches",
        "",
        *markdown_lines(run_info(command, packages=("numpy", "casadi", "cvxpy", "clarabel", "torch"))),
        f"- Problem: vehicle layer model, `driving_constraints()` (obstacle disk + 2 lanes, dCBF penalties), "
        f"bounds |a| <= 7, |omega| <= 1, H = I; {res['n']} random feasible states ({res['active']} with an active "
        f"row or bound), each timed {res['rounds']} times.",
        f"- Baseline: the same QP as a cvxpy Parameter problem (DPP, built once), rows evaluated with the CasADi "
        f"Function, Clarabel default settings: **{t_base[0] * 1e6:.0f} us** per call (wall p50; the row "
        f"evaluation alone: {res['t_rows'][0] * 1e6:.1f} us). Clarabel failed (no optimal status) on "
        f"{res['failed']} of {res['n']} states; those are left out of the differences.",
        "- The CPUs are shared (see the load average above): wall times include time descheduled, CPU times "
        "(`process_time_ns`, this process) do not, but both carry the contention of the other processes.",
        "",
        "## Single calls (`filter`)",
        "",
        "| method | wall p50 (us) | wall p99 (us) | CPU p50 (us) | CPU p99 (us) | speed-up vs cvxpy (wall p50) "
        "| max abs diff of u vs cvxpy (Clarabel) | max abs diff of u vs tight solve |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        f"| cvxpy Parameter problem, Clarabel (baseline) | {t_base[0] * 1e6:.1f} | {t_base[1] * 1e6:.1f} "
        f"| {t_base[2] * 1e6:.1f} | {t_base[3] * 1e6:.1f} | 1.0x | 0 | {res['base_vs_tight']:.1e} |",
    ]
    for name, t, ratio, diff, diff_tight in res["rows"]:
        lines.append(f"| {name} | {t[0] * 1e6:.1f} | {t[1] * 1e6:.1f} | {t[2] * 1e6:.1f} | {t[3] * 1e6:.1f} "
                     f"| {ratio:.1f}x | {diff:.1e} | {diff_tight:.1e} |")
    lines += [
        "",
        "Times include input validation, row evaluation and the `FilterResult` diagnostics; the dict row passes "
        "`params={name: value}` as the README does. The tight solve is the same cvxpy problem solved by OSQP "
        f"(eps 1e-10) with polishing, i.e. an exact solve on its active set (untimed; it failed on "
        f"{res['failed_tight']} states). The differences to the baseline are those of Clarabel's default "
        "tolerances.",
        "",
        "## Batches (`filter_batch`, `infeasible=\"relax\"`)",
        "",
        "| method | states | share relaxed | states per CPU second | speed-up vs cvxpy |",
        "|---|---:|---:|---:|---:|",
        f"| cvxpy Parameter problem, Clarabel, one state per call (baseline, CPU p50 above) | {res['n']} | 0 % "
        f"| {1 / t_base[2]:,.0f} | 1.0x |",
    ]
    for name, rate, share, n in res["batches"]:
        lines.append(f"| {name} | {n} | {share * 100:.1f} % | {rate:,.0f} | {rate * t_base[2]:,.0f}x |")
    lines += [
        "",
        "The feasible sample states are the single-call states repeated; the drawn states come from the same "
        "distribution without the feasibility filter. Relaxed states are solved together by the compiled dual "
        "active-set kernel (`hocbf.qp._general_c`); the last row is the same batch with that kernel switched off, "
        "each relaxed state then going through the conic solves one by one (as before). States per second are of "
        "process CPU time, best of 3 calls (1 for the last row).",
        "",
    ]
    if res.get("against"):
        label, other = res["against"]
        lines += [
            "",
            f"## Side by side with {label}",
            "",
            f"The exact filter of {label} (its `hocbf` and `examples`, run by this script in a subprocess right "
            "after the rows above, same states), against this tree's rows above:",
            "",
            "| tree | call | wall p50 (us) | wall p99 (us) | CPU p50 (us) | CPU p99 (us) |",
            "|---|---|---:|---:|---:|---:|",
        ]
        ours = {"array": res["rows"][0][1], "dict": res["rows"][1][1]}
        for tree, single in (("this tree", ours), (label, other["single"])):
            for call, t in single.items():
                lines.append(f"| {tree} | `filter`, params as {'an array' if call == 'array' else 'a dict'} "
                             f"| {t[0] * 1e6:.1f} | {t[1] * 1e6:.1f} | {t[2] * 1e6:.1f} | {t[3] * 1e6:.1f} |")
        lines += ["", "| tree | batch | states | share relaxed | states per CPU second |", "|---|---|---:|---:|---:|"]
        for name, rate, share, n in other["batches"]:
            lines.append(f"| {label} | filter_batch, {name} | {n} | {share * 100:.1f} % | {rate:,.0f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--batch", type=int, default=100000, help="states of each filter_batch call")
    parser.add_argument("--no-write", action="store_true", help="print only, do not write the results file")
    parser.add_argument("--against", default="", help="a source tree of another commit to measure side by side")
    parser.add_argument("--against-label", default="", help="its name in the report (default: the path)")
    parser.add_argument("--exact-only", action="store_true", help=argparse.SUPPRESS)   # the --against subprocess
    args = parser.parse_args(argv)
    if args.exact_only:
        print(json.dumps(exact_only(args.states, args.rounds, args.batch)))
        return
    res = run(args.states, args.rounds, args.batch)
    if args.against:
        res["against"] = (args.against_label or args.against, against(args.against, args.states, args.rounds,
                                                                      args.batch))
    text = report(res, command_line("python -m benchmarks.safety_filter", argv))
    print(text)
    if not args.no_write:
        RESULTS.write_text(text)
        print(f"written to {RESULTS}")


if __name__ == "__main__":
    main()
