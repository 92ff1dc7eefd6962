"""The ``simulate`` and ``report`` commands of :mod:`examples.vehicle.cli`.

``simulate`` runs controllers in lockstep on seeded scenarios and writes ``DIR/metrics.json`` (one entry per
controller, plus a ``run`` entry with the command, machine, date and versions), ``DIR/<controller>.csv`` (per
episode), ``DIR/trajectories_<controller>.png``, ``DIR/clearance.png``, ``DIR/RESULTS.md`` and optionally ``.rrd``
recordings. ``report`` turns one or more ``metrics.json`` files into a markdown results file.

Examples
--------
``python -m examples.vehicle simulate --controller nominal filtered --episodes 1000 --steps 200 --seed 0 --out out``
``python -m examples.vehicle report out/metrics.json --out docs/results/vehicle/RESULTS_SIM.md``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from examples.vehicle.arguments import existing_file, integer, obstacle_range, output_dir, output_file, real
from examples.vehicle.constants import RECORDED_PACKAGES
from examples.vehicle.sim.report import results_markdown

__all__ = ["CONTROLLERS", "make_controller", "add_simulate_arguments", "run_simulate", "add_report_arguments",
           "run_report"]

CONTROLLERS = ("nmpc", "nominal", "filtered")


def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``simulate`` command."""
    p.add_argument("--controller", nargs="+", choices=CONTROLLERS, default=["filtered"],
                   help="controllers to run on the same scenarios (default: filtered)")
    p.add_argument("--episodes", type=integer(1), default=100, help="number of episodes (default 100)")
    p.add_argument("--steps", type=integer(1), default=200, help="step limit per episode, 0.1 s each (default 200)")
    p.add_argument("--seed", type=integer(0), default=0, help="scenario seed (default 0)")
    p.add_argument("--out", type=output_dir, required=True, help="output directory")
    p.add_argument("--obstacles", type=obstacle_range(0), default=1, help="obstacles per episode: N or LOW-HIGH")
    p.add_argument("--disks", type=integer(1), default=None, help="disk HOCBF slots (default: max obstacles)")
    p.add_argument("--road", choices=("random", "straight", "s_bend", "mixed"), default="random")
    p.add_argument("--penalties", type=real(0.0, open_low=True), nargs=2, default=None, metavar=("P1", "P2"),
                   help="fixed class-K penalties (> 0) of the filter's obstacle rows")
    p.add_argument("--radius-margin", type=real(0.0), default=0.0,
                   help="added to the filter's 7.9 m disk radius (m, >= 0) against sampling effects")
    p.add_argument("--nmpc-solver", choices=("fatrop", "ipopt"), default="fatrop")
    p.add_argument("--nmpc-compiled", action=argparse.BooleanOptionalAction, default=True,
                   help="run the NMPC as compiled C (--no-nmpc-compiled: CasADi's virtual machine, no compiler needed)")
    p.add_argument("--record", type=integer(0), default=0, help="write the first N episodes to DIR/<controller>.rrd")
    p.add_argument("--plot-episodes", type=integer(0), default=10, help="episodes drawn in the trajectory plot")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def make_controller(name: str, args: argparse.Namespace):
    """Build controller ``name`` from the simulate arguments."""
    from examples.vehicle.constants import DISK_RADIUS
    from examples.vehicle.expert.filtered import FILTER_PENALTIES, SafetyFiltered
    from examples.vehicle.expert.lqr import LaneLQR
    from examples.vehicle.expert.nmpc_expert import NMPCExpert

    if name == "nmpc":
        return NMPCExpert(solver=args.nmpc_solver, compiled=args.nmpc_compiled)
    if name == "nominal":
        return LaneLQR()
    if name == "filtered":
        penalties = tuple(args.penalties) if args.penalties else FILTER_PENALTIES
        return SafetyFiltered(LaneLQR(), penalties=penalties, radius=DISK_RADIUS + args.radius_margin)
    raise ValueError(f"unknown controller {name!r}; choose one of {CONTROLLERS}")


def run_simulate(args: argparse.Namespace) -> int:
    """Run the ``simulate`` command: every ``--controller`` on the same scenarios, then the files; returns 0."""
    from examples.vehicle.sim import metrics as mx
    from examples.vehicle.sim import plots
    from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios
    from examples.vehicle.sim.simulate import simulate
    from hocbf._provenance import run_info

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    info = run_info(getattr(args, "_command", None), packages=RECORDED_PACKAGES)
    config = ScenarioConfig(n_obstacles=args.obstacles, n_disks=args.disks, road=args.road)
    t0 = time.perf_counter()
    scenarios = sample_scenarios(args.episodes, args.seed, config)
    info.update(episodes=args.episodes, steps=args.steps, seed=args.seed, obstacles=str(args.obstacles),
                disks=scenarios.n_disks, road=args.road, scenario_time_s=round(time.perf_counter() - t0, 3))
    results = []
    for name in args.controller:
        ctrl = make_controller(name, args)
        traj = simulate(scenarios, ctrl, steps=args.steps, progress=not args.no_progress)
        meta = {}
        if name == "filtered":
            meta = {"penalties": list(ctrl._penalties), "radius_m": ctrl._radius}
        res = mx.Results.from_trajectories(traj, meta)
        results.append(res)
        res.to_csv(out / f"{name}.csv")
        plots.plot_trajectories(traj, out / f"trajectories_{name}.png", args.plot_episodes)
        if args.record:
            from examples.vehicle.sim.recording import record_episodes

            pen = tuple(meta["penalties"]) if "penalties" in meta else None
            record_episodes(traj, out / f"{name}.rrd", range(min(args.record, traj.n_episodes)), pen)
        print(f"{name}: {traj.n_episodes} episodes in {traj.wall_time:.1f} s", file=sys.stderr)
    plots.plot_clearance_curve(results, out / "clearance.png")
    mx.save_json(results, out / "metrics.json", extra=info)
    (out / "RESULTS.md").write_text(results_markdown([out / "metrics.json"]))
    print(mx.format_table(results))
    return 0


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``report`` command."""
    p.add_argument("metrics", nargs="+", type=existing_file, help="metrics.json files written by simulate")
    p.add_argument("--out", type=output_file, required=True, help="markdown file to write")
    p.add_argument("--title", default="Vehicle closed-loop results")
    p.add_argument("--note", action="append", default=[], help="a line of text appended to the file")


def run_report(args: argparse.Namespace) -> int:
    """Run the ``report`` command: the markdown of the ``metrics.json`` files (and notes); returns 0."""
    text = results_markdown(args.metrics, args.title)
    if args.note:
        text += "\n".join(args.note) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
