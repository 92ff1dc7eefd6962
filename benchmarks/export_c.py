"""The exported C filter, timed from C, next to the Python ``SafetyFilter.filter`` call on the same states.

Filters: the vehicle's 3-row QP (``examples.vehicle.model.driving_constraints()``: obstacle disk and two lanes,
``|a| <= 7``, ``|omega| <= 1``, ``infeasible="relax"``) and Ames' ACC CLF-CBF-QP (one control, one CLF). Each
is exported with :func:`hocbf.export.export_c`, compiled ``-std=c99 -O2 -Wall -Wextra -Werror`` and run by its
harness (:func:`hocbf.export.run_c`): every call of ``<prefix>_step`` is timed separately with
``clock_gettime(CLOCK_MONOTONIC)`` (the clock pair itself included) over ``--repeats`` passes of ``--states``
states; the Python ``filter`` call (compiled exact solver, input validation and diagnostics included) is timed
per call with ``time.perf_counter`` over ``--python-rounds`` passes. Feasible states (optimal) and infeasible
ones (the relaxation) are timed apart. Run ``python -m benchmarks.export_c [--states 2000 --repeats 50]``;
results go to ``docs/results/benchmarks/EXPORT_C_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks import RESULTS_DIR
from benchmarks.safety_filter import sample_states
from examples.vehicle.constants import U_MAX, U_MIN
from examples.vehicle.model import driving_constraints
from hocbf._provenance import command_line, markdown_lines, run_info
from hocbf.errors import InfeasibleQPError
from hocbf.export import STRICT_FLAGS, export_c, run_c
from hocbf.filter import SafetyFilter
from hocbf.models import ames_acc

__all__ = ["RESULTS", "GOAL_S", "vehicle_states", "acc_states", "time_python", "run", "report", "main"]

RESULTS = RESULTS_DIR / "EXPORT_C_RESULTS.md"
GOAL_S = 2e-6  #: target median per call of the vehicle's exported filter (s)


def vehicle_states(n: int, seed: int = 0):
    """``n`` feasible vehicle states (those of ``benchmarks.safety_filter``) and ``n // 10`` infeasible ones."""
    feasible = sample_states(driving_constraints(), n, seed)
    probe = SafetyFilter(driving_constraints(), U_MIN, U_MAX, infeasible="flag")
    rng = np.random.default_rng(seed + 1)
    infeasible = []
    while len(infeasible) < max(n // 10, 1):
        x = rng.uniform([0, -2.2, -0.3, 2, -0.3], [30, 2.2, 0.3, 12, 0.3])
        theta = rng.uniform([-0.01, 10, -6.5, 0.5, 0.5], [0.01, 40, 6.5, 3, 3])
        u_ref = rng.normal(size=2) * [3.0, 0.5]
        if probe.filter(x, u_ref, theta)[1].status == "infeasible":
            infeasible.append((x, theta, u_ref))
    return feasible, infeasible


def acc_states(sf: SafetyFilter, n: int, seed: int = 0):
    """``n`` feasible ACC states (gap 40-150 m, speed 10-30 m/s, reference force around zero); no infeasible ones."""
    rng = np.random.default_rng(seed)
    states = []
    while len(states) < n:
        x, u_ref = np.array([0.0, rng.uniform(10, 30), rng.uniform(40, 150)]), rng.normal(0.0, 2000.0, 1)
        try:
            sf.filter(x, u_ref)
        except InfeasibleQPError:
            continue
        states.append((x, np.zeros(0), u_ref))
    return states, []


def time_python(sf: SafetyFilter, states, rounds: int) -> np.ndarray:
    """Wall time (s) of every ``sf.filter`` call over ``rounds`` passes (after a warm-up pass)."""
    times = []
    for r in range(rounds + 1):
        for x, theta, u_ref in states:
            t0 = time.perf_counter()
            sf.filter(x, u_ref, theta)
            if r:
                times.append(time.perf_counter() - t0)
    return np.array(times)


def _arrays(states):
    return [np.array([s[i] for s in states]) for i in (0, 2, 1)]          # x, u_ref, theta


def _stats(times: np.ndarray) -> tuple[float, float]:
    return float(np.median(times)), float(np.percentile(times, 99))


def run(n_states: int, repeats: int, python_rounds: int) -> list[dict]:
    """One row per filter and kind of state: C and Python medians and p99s, the largest control difference."""
    model = ames_acc()
    acc = SafetyFilter(model.constraints, model.u_min, model.u_max, H=model.H, clf=model.clf)
    cases = [
        ("vehicle 3-row QP (2 controls, relax)", SafetyFilter(driving_constraints(), U_MIN, U_MAX, infeasible="relax"),
         vehicle_states(n_states)),
        ("ACC CLF-CBF-QP (1 control, 1 CLF)", acc, acc_states(acc, n_states)),
    ]
    rows = []
    for name, sf, (feasible, infeasible) in cases:
        lib = export_c(sf, prefix="bench")
        for kind, states in (("optimal", feasible), ("relaxed", infeasible)):
            if not states:
                continue
            x, u_ref, theta = _arrays(states)
            out = run_c(lib, x, u_ref, theta, repeats=repeats, flags=STRICT_FLAGS)
            results = [sf.filter(xi, ui, ti) for xi, ti, ui in states]
            u_py = np.array([u for u, _ in results])
            statuses = {str(res.status) for _, res in results}
            python = time_python(sf, states, python_rounds)
            rows.append({"filter": name, "kind": kind, "states": len(states), "c_calls": out.times.size,
                         "c": _stats(out.times.ravel()), "python_calls": python.size, "python": _stats(python),
                         "diff": float(np.max(np.abs(out.u - u_py))), "statuses": sorted(statuses),
                         "relax_candidates": lib.relax_candidates})
    return rows


def report(rows: list[dict], command: str) -> str:
    vehicle = next(r for r in rows if r["kind"] == "optimal" and r["filter"].startswith("vehicle"))
    verdict = "met" if vehicle["c"][0] <= GOAL_S else "not met"
    lines = [
        "# Exported C safety filter: time per call from C, next to the Python filter",
        "",
        *markdown_lines(run_info(command, packages=("numpy", "casadi"))),
        "- C: `hocbf.export.export_c`, compiled `" + " ".join(STRICT_FLAGS) + "`, each `<prefix>_step` call timed "
        "with `clock_gettime(CLOCK_MONOTONIC)` (the clock pair included) in one harness process; Python: "
        "`SafetyFilter.filter` (compiled exact solver; validation, row evaluation and `FilterResult` included), "
        "each call timed with `time.perf_counter`.",
        f"- Goal: median <= {GOAL_S * 1e6:.0f} us for the vehicle's 3-row QP: **{verdict}** "
        f"({vehicle['c'][0] * 1e6:.2f} us).",
        "",
        "| filter | states | C calls | C median (us) | C p99 (us) | Python calls | Python median (us) "
        "| Python p99 (us) | speed-up (median) | max abs diff of u |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['filter']} | {r['states']} {'/'.join(r['statuses'])} | {r['c_calls']} | {r['c'][0] * 1e6:.2f} | "
            f"{r['c'][1] * 1e6:.2f} | {r['python_calls']} | {r['python'][0] * 1e6:.1f} | {r['python'][1] * 1e6:.1f} "
            f"| {r['python'][0] / r['c'][0]:.0f}x | {r['diff']:.1e} |")
    relaxed = [r for r in rows if r["kind"] == "relaxed"]
    lines += [
        "",
        "The optimal states are feasible QPs (status `optimal` in both); the relaxed ones are infeasible QPs, where "
        "the C library solves the elastic relaxation by enumerating "
        + ", ".join(f"{r['relax_candidates']} candidates" for r in relaxed)
        + " (sets of violated rows times the bound sides of the controls) and Python calls its conic solvers. "
        "The control difference is the largest over the states and the controls, C against Python.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=2000, help="feasible states per filter")
    parser.add_argument("--repeats", type=int, default=50, help="timed passes of the C harness over the states")
    parser.add_argument("--python-rounds", type=int, default=5, help="timed passes of the Python filter")
    parser.add_argument("--no-write", action="store_true", help="print only, do not write the results file")
    args = parser.parse_args(argv)
    rows = run(args.states, args.repeats, args.python_rounds)
    text = report(rows, command_line("python -m benchmarks.export_c", argv))
    print(text)
    if not args.no_write:
        RESULTS.write_text(text)
        print(f"written to {RESULTS}")


if __name__ == "__main__":
    main()
