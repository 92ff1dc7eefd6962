"""Batched evaluation of the vehicle obstacle HOCBF row: generated torch vs hand-written torch vs CasADi map.

The hand-written formula is the closed form of the reference BarrierNet driving code, written out by hand.
Run from the repository root: ``python -m benchmarks.constraint_eval [--quick]``; writes
``docs/results/benchmarks/CONSTRAINT_EVAL_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import os
import time
from functools import partial

import numpy as np
import torch

from benchmarks import RESULTS_DIR
from examples.vehicle.constants import DISK_RADIUS, L_F, L_R
from examples.vehicle.model import layer_model, obstacle_barrier
from hocbf import ConstraintSet
from hocbf._provenance import command_line, markdown_lines, run_info

RESULTS = RESULTS_DIR / "CONSTRAINT_EVAL_RESULTS.md"
LRF = L_R / (L_R + L_F)


def hand_written_row(x: torch.Tensor, theta: torch.Tensor, radius: float):
    """The reference closed form: returns A (B, 2), c (B,). theta = (kappa, s_obs, d_obs, p1, p2)."""
    s, d, mu, v, delta = x.unbind(-1)
    kappa, s_obs, d_obs, p1, p2 = theta.unbind(-1)
    tan_delta = torch.tan(delta)
    beta = torch.atan(LRF * tan_delta)
    C, S = torch.cos(mu + beta), torch.sin(mu + beta)
    D = 1 - d * kappa
    ds, dd = s - s_obs, d - d_obs
    b = ds**2 + dd**2 - radius**2
    mu_dot = v / L_R * torch.sin(beta) - kappa * v * C / D
    b_dot = 2 * ds * v * C / D + 2 * dd * v * S
    lf2b = (2 * (v * C / D) ** 2 + 2 * (v * S) ** 2 - 2 * ds * v * S * mu_dot / D
            + 2 * ds * kappa * v**2 * S * C / D**2 + 2 * dd * v * C * mu_dot)
    dbeta = LRF / torch.cos(delta) ** 2 / (1 + (LRF * tan_delta) ** 2)
    A = torch.stack([2 * ds * C / D + 2 * dd * S, (-2 * ds * v * S / D + 2 * dd * v * C) * dbeta], -1)
    return A, lf2b + (p1 + p2) * b_dot + p1 * p2 * b


def random_batch(batch: int, rng: np.random.Generator):
    x = rng.uniform([0, -2, -0.5, 0, -0.75], [50, 2, 0.5, 15, 0.75], (batch, 5))
    theta = np.column_stack([rng.uniform(-0.05, 0.05, batch), rng.uniform(0, 50, batch), rng.uniform(-7, 7, batch),
                             rng.uniform(0.1, 4, (batch, 2))])
    return x, theta


def _rel_err(got: torch.Tensor, ref: torch.Tensor) -> float:
    """max |got - ref| / max(1, |ref|): the float64 round-off scale for values up to ~1e4."""
    return float(((got - ref).abs() / ref.abs().clamp(min=1.0)).max())


def paired_medians(fns, repeats: int) -> list[float]:
    """Median wall time of each callable, run round-robin so that all see the same machine load."""
    for fn in fns:
        fn()
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, acc in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def run(batches, repeats):
    cs = ConstraintSet([obstacle_barrier(layer_model())])
    gen, cmap = cs.evaluator("torch"), cs.evaluator("casadi")
    rng = np.random.default_rng(0)
    rows = []
    for batch in batches:
        x, theta = random_batch(batch, rng)
        xt, tt = torch.tensor(x), torch.tensor(theta)
        out = gen(xt, tt)
        A_h, c_h = hand_written_row(xt, tt, DISK_RADIUS)
        ref = cmap(x, theta)
        err_hand = max(_rel_err(out["A"][:, 0], A_h), _rel_err(out["c"][:, 0], c_h))
        err_map = max(_rel_err(out["A"], torch.tensor(ref["A"])), _rel_err(out["c"], torch.tensor(ref["c"])))
        reps = repeats if batch < 10_000 else max(5, repeats // 10)
        calls = [partial(gen, xt, tt), partial(hand_written_row, xt, tt, DISK_RADIUS), partial(cmap, x, theta)]
        t_gen, t_hand, t_map = paired_medians(calls, reps)
        rows.append((batch, t_gen, t_hand, t_map, err_hand, err_map))
        print(f"B={batch:6d}  generated {t_gen * 1e3:8.3f} ms  hand {t_hand * 1e3:8.3f} ms  "
              f"casadi map {t_map * 1e3:8.3f} ms  gen/hand {t_gen / t_hand:5.2f}  err {max(err_hand, err_map):.1e}")
    return rows


def write(rows, command):
    lines = [
        "# Constraint evaluation benchmark",
        "",
        *markdown_lines(run_info(command, packages=("torch", "numpy", "casadi"))),
        f"- setting: {torch.get_num_threads()} torch threads, float64, CPU; load average (1, 5, 15 min) "
        f"{os.getloadavg()} on a shared machine: absolute times vary, the calls are timed round-robin so the ratios "
        "compare like with like",
        "",
        "Vehicle obstacle HOCBF row (A: (B, 2), c: (B,)), median wall time per batched call.",
        "",
        "| batch | generated torch (ms) | hand-written torch (ms) | CasADi map (ms) | generated / hand | "
        "generated / map | max rel. diff |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for batch, t_gen, t_hand, t_map, e1, e2 in rows:
        lines.append(f"| {batch} | {t_gen * 1e3:.3f} | {t_hand * 1e3:.3f} | {t_map * 1e3:.3f} | "
                     f"{t_gen / t_hand:.2f} | {t_gen / t_map:.3f} | {max(e1, e2):.1e} |")
    lines += ["", "max rel. diff = max |generated - reference| / max(1, |reference|) against both the hand-written",
              "formula and CasADi map."]
    RESULTS.write_text("\n".join(lines) + "\n")
    print(f"wrote {RESULTS}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no results file")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (1 by default: OpenMP spinning on a shared 2-core box is erratic)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = run([1, 1024, 65536], repeats=20 if args.quick else 200)
    if not args.quick:
        write(rows, command_line("python -m benchmarks.constraint_eval", argv))


if __name__ == "__main__":
    main()
