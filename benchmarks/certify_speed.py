"""Certification speed: the compiled kernels against their NumPy twins, and one process against two.

* **Interval kernel**: the enclosures :func:`feasibility.certify` evaluates on the vehicle (the natural form of the
  rows of ``driving_constraints()`` with the deployed feasibility CBF, and the centred form's Jacobian program)
  over the same random sub-boxes of the operating region, compiled kernel against the NumPy evaluator
  (``HOCBF_INTERVAL_KERNEL`` switched in process), median of 5 calls. The enclosures are compared bit for bit.
* **All kernels**: :func:`feasibility.certify` on that region under a cell budget, one process, with every compiled
  kernel (interval evaluation and sums, the witnesses' LP and multipliers) against their NumPy twins
  (``HOCBF_INTERVAL_KERNEL=numpy``, ``HOCBF_WITNESS_KERNEL=numpy``): wall time, and whether the certificates agree
  leaf for leaf.
* **Workers**: :func:`feasibility.certify` on that region under a cell budget (not a time limit), ``workers=1``
  against ``workers=2``: wall time, and whether the certificates agree leaf for leaf.

Run ``python -m benchmarks.certify_speed``; results go to ``docs/results/benchmarks/CERTIFY_SPEED_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import feasibility as fz
from benchmarks import RESULTS_DIR
from benchmarks.certify import VEHICLE_BATCH, VEHICLE_FOCUS
from hocbf._provenance import command_line, markdown_lines, run_info

RESULTS = RESULTS_DIR / "CERTIFY_SPEED_RESULTS.md"
#: the operating region of the last certify benchmark (``benchmarks.certify.vehicle_operating_region``)
RANGES = {"s": (-31.46, 46.49), "d": (-2.0, 1.298), "mu": (-0.3261, 0.2729), "v": (0.541, 7.035),
          "delta": (-0.3384, 0.4592)}


def vehicle_problem():
    """The vehicle's rows, region (over :data:`RANGES`) and box, as :func:`benchmarks.certify.vehicle_problem`."""
    from benchmarks.certify import vehicle_problem as rows_region_box

    return rows_region_box(RANGES)


def _timed(program, args, rounds: int = 5):
    """Median seconds of ``rounds`` calls ``program(*args)``, and the last call's enclosures."""
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        result = program(*args)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def time_kernel(boxes: int = 8192, seed: int = 0) -> list[dict]:
    """Seconds per call of each enclosure program, compiled and NumPy, and whether they agree bit for bit."""
    from feasibility._rows import as_constraint_set
    from feasibility.claims import build_claim

    rows, region, box = vehicle_problem()
    cs = as_constraint_set(rows)
    res = region.resolve(cs.system.state_names, cs.param_names)
    claim = build_claim("feasible", cs, box, res.names, res.lo, res.hi, {"scope": "safe"})
    enc = claim.enclosure
    rng = np.random.default_rng(seed)
    width = (res.hi - res.lo) * 2.0 ** -rng.integers(2, 6, (boxes, res.lo.size))
    lo = res.lo + (res.hi - res.lo - width) * rng.random((boxes, res.lo.size))
    hi = lo + width
    sigma = np.zeros((boxes, enc.n_lifted))
    out = []
    for name, program, args in (("natural form", enc._natural, ([lo], [hi])),
                                ("centred form's Jacobian", enc._jac, ([lo, sigma - 1.0], [hi, sigma + 1.0]))):
        kernel = program._kernel_program()
        compiled_s, compiled = _timed(program, args)
        program._compiled = None                                             # the NumPy evaluator
        numpy_s, reference = _timed(program, args)
        program._compiled = kernel
        same = all(np.array_equal(a, b, equal_nan=True) for x, y in zip(compiled, reference) for a, b in zip(x, y))
        out.append({"program": name, "instructions": program.function.n_instructions(), "compiled_s": compiled_s,
                    "numpy_s": numpy_s, "identical": same, "boxes": boxes, "kernel": kernel is not None})
    return out


def _same(one, two) -> bool:
    """Whether two certificates agree leaf for leaf (tree, verdicts, witness kinds and numbers, counterexamples)."""
    return (all(np.array_equal(getattr(one, f), getattr(two, f)) for f in ("tree", "verdict", "kind", "index"))
            and all(np.array_equal(a, b) for a, b in zip(one.witness, two.witness))
            and [c.point.tolist() for c in one.counterexamples] == [c.point.tolist() for c in two.counterexamples])


def _certify(max_cells: int, workers: int):
    """The vehicle's certificate under a cell budget, and its wall time (s)."""
    rows, region, box = vehicle_problem()
    t0 = time.perf_counter()
    cert = fz.certify(rows, region, box=box, time_limit=3600.0, max_cells=max_cells, refute_depth=14,
                      batch=VEHICLE_BATCH, focus=VEHICLE_FOCUS, workers=workers)
    return cert, time.perf_counter() - t0


def _run_row(label: str, cert, seconds: float) -> dict:
    """A certify run's figures for :func:`_certificate_table`."""
    return {"label": label, "seconds": seconds, "cells": cert.stats["cells_assessed"], "certified": cert.certified,
            "refuted": cert.refuted, "unknown": cert.unknown}


def time_kernels(max_cells: int = 150_000) -> list[dict]:
    """:func:`feasibility.certify` on the vehicle under a cell budget, one process, kernels on and off."""
    import os

    from feasibility import _witness_c
    from hocbf import _interval_c

    names = ("HOCBF_INTERVAL_KERNEL", "HOCBF_WITNESS_KERNEL")
    saved = {name: os.environ.get(name) for name in names}
    out, certs = [], []
    for label, mode in (("compiled kernels", "c"), ("NumPy twins", "numpy")):
        os.environ.update(dict.fromkeys(names, mode))
        _interval_c._functions.cache_clear()
        _witness_c._functions.cache_clear()
        _interval_c.available(), _witness_c.available()          # built (or loaded) before the clock starts
        try:
            cert, seconds = _certify(max_cells, 1)
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
            _interval_c._functions.cache_clear()
            _witness_c._functions.cache_clear()
        certs.append(cert)
        out.append(_run_row(label, cert, seconds))
    for row in out:
        row["same_certificate"] = _same(*certs)
    return out


def time_workers(max_cells: int = 200_000) -> list[dict]:
    """:func:`feasibility.certify` on the vehicle under a cell budget with one and two processes."""
    out, certs = [], {}
    for workers in (1, 2):
        cert, seconds = _certify(max_cells, workers)
        certs[workers] = cert
        out.append(_run_row(str(cert.stats["workers"]), cert, seconds))
    for row in out:
        row["same_certificate"] = _same(certs[1], certs[2])
    return out


def _certificate_table(first: str, rows: list[dict]) -> list[str]:
    """Markdown table of certify runs (``label``, wall, cells, verdict fractions, same certificate), one per row."""
    lines = [f"| {first} | wall (s) | cells assessed | certified | refuted | unknown | same certificate |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r['seconds']:.1f} | {r['cells']} | {100 * r['certified']:.2f} % | "
                     f"{100 * r['refuted']:.2f} % | {100 * r['unknown']:.2f} % | {r['same_certificate']} |")
    return lines


def report(kernel: list[dict], kernels: list[dict], workers: list[dict], info: dict) -> str:
    """The results file (markdown)."""
    lines = ["# Certification speed: compiled kernels, one and two processes", "", *markdown_lines(info), "",
             "## Interval kernel (vehicle rows with the deployed feasibility CBF)", "",
             "| program | instructions | boxes | compiled (s) | NumPy (s) | speed-up | enclosures identical |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for k in kernel:
        lines.append(f"| {k['program']} | {k['instructions']} | {k['boxes']} | {k['compiled_s']:.4f} | "
                     f"{k['numpy_s']:.4f} | {k['numpy_s'] / k['compiled_s']:.2f}x | {k['identical']} |")
    if not all(k["kernel"] for k in kernel):
        lines += ["", "The compiled kernel was not available in this run: both columns are the NumPy evaluator."]
    lines += ["", "Median of 5 calls each; the sub-boxes are random, 1/4 to 1/32 of the region per coordinate.", "",
              "## Every compiled kernel against its NumPy twin (`certify`, one process, cell budget)", "",
              *_certificate_table("evaluation", kernels),
              "", f"Speed-up of the kernels: {kernels[1]['seconds'] / kernels[0]['seconds']:.2f}x (interval "
              "evaluation and sums, the witnesses' LP and multipliers; tree, verdicts, witnesses and "
              "counterexamples compared).", "",
              "## One process against two (`certify(..., workers=N)`, cell budget)", "",
              *_certificate_table("processes", workers)]
    lines += ["", f"Speed-up of two processes: {workers[0]['seconds'] / workers[1]['seconds']:.2f}x on the 2 cores "
              "(tree, verdicts, witnesses and counterexamples compared).", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run both measurements and write :data:`RESULTS`; returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-cells", type=int, default=200_000, help="cell budget of the workers comparison")
    parser.add_argument("--kernel-cells", type=int, default=150_000, help="cell budget of the kernels comparison")
    parser.add_argument("--no-write", action="store_true", help="print only, do not write the results file")
    args = parser.parse_args(argv)
    info = run_info(command_line("python -m benchmarks.certify_speed", argv),
                    packages=("numpy", "scipy", "casadi"))
    text = report(time_kernel(), time_kernels(args.kernel_cells), time_workers(args.max_cells), info)
    print(text)
    if not args.no_write:
        RESULTS.write_text(text)
        print(f"written to {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
