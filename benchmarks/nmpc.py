"""NMPC expert: fast path (fatrop on the stage-ordered, expanded SX problem) vs a plain Opti + IPOPT formulation.

Variants: the expert's default fast path (fatrop, NLP functions generated as C and compiled once, cached), the
same uncompiled (CasADi virtual machine), IPOPT on the same expanded SX problem, and the baseline written the
plain way with ``casadi.Opti`` (MX graph, not expanded) and IPOPT.

Both formulations are built from the same named stage Functions (:func:`examples.vehicle.expert.nmpc.stage_functions`),
so they pose the same problem: same variables, dynamics, cost, constraints and bounds. The benchmark runs the
same seeded closed-loop episodes with each solver as the expert's engine (every solve warm-started from the
shifted previous solution) and reports the median and p95 wall time per solve, the speed-up, and how far the
closed-loop trajectories of the two solvers drift apart.

Run from the repository root: ``python -m benchmarks.nmpc --episodes 10 --steps 120 --out
docs/results/benchmarks/NMPC_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

from examples.vehicle.expert.nmpc import NMPC, VIOLATION_TOL, NMPCSolution, SolveStatus
from examples.vehicle.expert.nmpc_expert import NMPCExpert
from examples.vehicle.sim.scenarios import sample_scenarios
from examples.vehicle.sim.simulate import simulate
from hocbf._provenance import command_line, markdown_lines, run_info

_NX, _NU = 7, 2


class OptiNMPC(NMPC):
    """The same NMPC written the plain way: ``casadi.Opti`` (MX, not expanded) and IPOPT, warm-started primal."""

    def __init__(self, config=None, max_iter: int = 200):
        super().__init__(config, solver="ipopt", fallback=None, max_iter=max_iter)
        cfg, st = self.config, self.stage
        N, nd = cfg.horizon, cfg.n_disks
        opti = ca.Opti()
        X, U = opti.variable(_NX, N + 1), opti.variable(_NU + nd, N)
        x0, kappa, stage_p = opti.parameter(_NX), opti.parameter(N), opti.parameter(1 + 3 * nd)
        xlb, xub, ulb, uub = (ca.DM(b) for b in st["bounds"])
        p_lo, p_hi = (ca.DM(b) for b in st["path_bounds"])
        t_lo, t_hi = (ca.DM(b) for b in st["terminal_path_bounds"])
        J = 0
        opti.subject_to(X[:, 0] == x0)
        for k in range(N):
            opti.subject_to(X[:, k + 1] == st["step"](X[:, k], U[:_NU, k], kappa[k]))
            opti.subject_to(opti.bounded(ulb, U[:, k], uub))
            if k > 0:
                opti.subject_to(opti.bounded(p_lo, st["path"](X[:, k], U[:, k], stage_p), p_hi))
                opti.subject_to(opti.bounded(xlb, X[:, k], xub))
            J += st["cost"](X[:, k], U[:, k], stage_p)
        opti.subject_to(opti.bounded(t_lo, st["terminal_path"](X[:, N], stage_p), t_hi))
        opti.subject_to(opti.bounded(xlb, X[:, N], xub))
        J += st["terminal_cost"](X[:, N], stage_p)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False, "error_on_fail": False},
                    {"print_level": 0, "sb": "yes", "max_iter": max_iter})
        self._opti, self._vars = opti, (X, U, x0, kappa, stage_p)

    def solve(self, x0, disks=None, kappa=0.0, v_ref: float = 6.0, guess=None) -> NMPCSolution:
        x0 = self._check_x0(x0)
        p = self.parameters(kappa, disks if disks is not None else np.zeros((0, 3)), v_ref)
        N = self.config.horizon
        guess = self.initial_guess(x0, p[:N]) if guess is None else np.asarray(guess, dtype=float)
        guess = guess.copy()
        guess[:_NX] = x0
        X, U, x0_p, kappa_p, stage_p = self._vars
        opti = self._opti
        opti.set_value(x0_p, x0)
        opti.set_value(kappa_p, p[:N])
        opti.set_value(stage_p, p[N:])
        body = guess[: N * self._stride].reshape(N, self._stride)
        opti.set_initial(X, np.vstack([body[:, :_NX], guess[N * self._stride:]]).T)
        opti.set_initial(U, body[:, _NX:].T)
        start = time.perf_counter()
        try:
            sol = opti.solve()
            stats = sol.stats()
            Xv, Uv = np.asarray(sol.value(X)), np.asarray(sol.value(U)).reshape(_NU + self.config.n_disks, N)
        except RuntimeError:
            stats = opti.stats()
            Xv, Uv = np.asarray(opti.debug.value(X)), np.asarray(opti.debug.value(U))
        elapsed = time.perf_counter() - start
        w = self._pack(Xv.T, Uv.T)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:_NX] = ubx[:_NX] = x0
        violation = self._violation(w, p, lbx, ubx)
        ok = bool(stats.get("success", False)) and violation <= VIOLATION_TOL
        status = SolveStatus(ok, "opti-ipopt", str(stats.get("return_status", "")), int(stats.get("iter_count", -1)),
                             elapsed, violation, False)
        return NMPCSolution(Uv[:_NU, 0].copy(), Xv.T.copy(), Uv[:_NU].T.copy(), status)


class _OptiExpert(NMPCExpert):
    """:class:`NMPCExpert` driving :class:`OptiNMPC`."""

    def _make(self, n_disks: int):
        if self._mpc is None or self._mpc.config.n_disks != n_disks:
            from dataclasses import replace

            self._mpc = OptiNMPC(replace(self._base, n_disks=n_disks))
        return self._mpc


def _timed(ctrl):
    """Wrap the controller's NMPC ``solve`` to record the CPU time of every call (less sensitive to load)."""
    mpc, cpu = ctrl.nmpc, []
    solve = mpc.solve

    def timed(*args, **kwargs):
        start = time.thread_time()
        out = solve(*args, **kwargs)
        cpu.append(time.thread_time() - start)
        return out

    mpc.solve = timed
    return cpu


def run(episodes: int, steps: int, seed: int) -> dict:
    scenarios = sample_scenarios(episodes, seed)
    out = {}
    for name, ctrl in (("fast (fatrop, compiled C)", NMPCExpert(solver="fatrop", fallback="ipopt", compiled=True)),
                       ("fast (fatrop, expanded SX)", NMPCExpert(solver="fatrop", fallback="ipopt")),
                       ("fast (ipopt, expanded SX)", NMPCExpert(solver="ipopt", fallback=None)),
                       ("plain Opti + IPOPT", _OptiExpert(fallback=None))):
        ctrl.reset(scenarios)                  # builds the NMPC for these disk slots; simulate's reset keeps it
        cpu = _timed(ctrl)
        traj = simulate(scenarios, ctrl, steps=steps, progress=False)
        t = traj.solve_time[np.isfinite(traj.solve_time)]
        codes = traj.status[traj.status >= 0]
        out[name] = {"traj": traj, "times": t, "cpu": np.array(cpu), "failed": int((codes == 2).sum()),
                     "fallback": int((codes == 1).sum()), "crashes": int(traj.crashed.sum()),
                     "off_lane": int(traj.off_lane.sum())}
        print(f"{name}: median {np.median(t) * 1e3:.2f} ms, p95 {np.percentile(t, 95) * 1e3:.2f} ms, "
              f"{t.size} solves", file=sys.stderr)
    return out


def report(out: dict, args) -> str:
    base = out["plain Opti + IPOPT"]
    ref_states = base["traj"].states
    lines = [
        "# NMPC expert: fast path vs plain Opti + IPOPT",
        "",
        *markdown_lines(run_info(args.command, packages=("casadi", "numpy"))),
        "- solves: single-threaded, on CPU cores shared with other jobs",
        f"- problem: horizon 20, dt 0.1 s, 7 states, 2 controls + 1 slack per stage, 1 obstacle disk; "
        f"{args.episodes} seeded closed-loop episodes x {args.steps} steps, every solve warm-started from the "
        "shifted previous solution; both formulations built from the same `stage_functions`.",
        "",
        "| solver | solves | wall median (ms) | wall p95 (ms) | speed-up median | speed-up p95 | CPU median (ms) | "
        "CPU p95 (ms) | CPU speed-up median | CPU speed-up p95 | failed | fallback used | crashes | off lane | "
        "max closed-loop state difference vs Opti |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in out.items():
        t = r["times"]
        both = np.isfinite(r["traj"].states[..., 0]) & np.isfinite(ref_states[..., 0])
        diff = np.max(np.abs(r["traj"].states[both][:, :5] - ref_states[both][:, :5]), initial=0.0)
        c, cb = r["cpu"], base["cpu"]
        lines.append(
            f"| {name} | {t.size} | {np.median(t) * 1e3:.2f} | {np.percentile(t, 95) * 1e3:.2f} | "
            f"{np.median(base['times']) / np.median(t):.1f}x | "
            f"{np.percentile(base['times'], 95) / np.percentile(t, 95):.1f}x | "
            f"{np.median(c) * 1e3:.2f} | {np.percentile(c, 95) * 1e3:.2f} | {np.median(cb) / np.median(c):.1f}x | "
            f"{np.percentile(cb, 95) / np.percentile(c, 95):.1f}x | {r['failed']} | {r['fallback']} | "
            f"{r['crashes']} | {r['off_lane']} | {diff:.2e} |")
    note = (
        "Wall times are the solves' own reports (`SolveStatus.time_s`: the whole `NMPC.solve` call for the fast "
        "variants, argument checks and the constraint check included; only `opti.solve()` for the Opti baseline); "
        "CPU times are the thread CPU time of every whole `solve` call (set-up of the Opti parameters and initial "
        "values included), which a loaded machine inflates less (this one is shared with other jobs; load average "
        f"{os.getloadavg()[0]:.1f} at the end of the run). The state difference is the largest absolute difference "
        "of (s, d, mu, v, delta) over all steps both runs simulated; the solvers stop at tolerance 1e-8 (IPOPT) / "
        "fatrop's default, so small differences are solver tolerance, amplified by the closed loop."
    )
    lines += ["", note, ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the markdown results here")
    args = parser.parse_args(argv)
    args.command = command_line("python -m benchmarks.nmpc", sys.argv[1:] if argv is None else argv)
    text = report(run(args.episodes, args.steps, args.seed), args)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
