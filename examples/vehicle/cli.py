"""Command line of the vehicle case study: ``python -m examples.vehicle <command> ...``.

Commands register themselves in :data:`COMMANDS` with :func:`command` (a name, a help line, a function that adds
the arguments and a function that runs them), so later modules can add ``generate``, ``train``, ``demo`` or
``reproduce`` without touching the existing ones: a module that registers commands is listed in :data:`PLUGINS`
and imported when the parser is built (a listed module that does not exist is skipped).

Every argument is checked by its ``type=`` function (:func:`integer`, :func:`real`, :func:`existing_file`,
:func:`existing_dir`, :func:`output_dir`, :func:`output_file`, :func:`obstacle_range`), and a command may add a
``check(args)`` of its arguments together: a bad command line ends in one ``usage`` line and an ``error:`` line
naming the argument, exit code 2. A dataset or checkpoint that cannot be used
(:class:`~examples.vehicle.dataset.DatasetError`, :class:`~examples.vehicle.checkpoint.CheckpointError`) ends
in one ``error:`` line naming the file, exit code 1.

``simulate`` runs controllers in lockstep on seeded scenarios and writes ``DIR/metrics.json`` (one entry per
controller, plus a ``run`` entry with the command, machine and date), ``DIR/<controller>.csv`` (per episode),
``DIR/trajectories_<controller>.png``, ``DIR/clearance.png``, ``DIR/RESULTS.md`` and optionally ``.rrd``
recordings. ``report`` turns one or more ``metrics.json`` files into a markdown results file.

Examples
--------
``python -m examples.vehicle simulate --controller nominal filtered --episodes 1000 --steps 200 --seed 0 --out out``
``python -m examples.vehicle report out/metrics.json --out examples/vehicle/RESULTS_SIM.md``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

__all__ = ["COMMANDS", "CONTROLLERS", "PLUGINS", "MESSAGES", "Command", "command", "build_parser", "main",
           "make_controller", "integer", "real", "existing_file", "existing_dir", "output_dir", "output_file",
           "obstacle_range"]

CONTROLLERS = ("nmpc", "nominal", "filtered")
PLUGINS = ("examples.vehicle.dataset", "examples.vehicle.pipeline")  #: modules that register more commands
PROG = "python -m examples.vehicle"

MESSAGES = {
    "integer": "must be an integer >= {low}, got {text!r}",
    "real": "must be a finite number in {interval}, got {text!r}",
    "file": "{text!r} is not an existing file",
    "dir": "{text!r} is not an existing directory",
    "output_dir": "{text!r} is an existing file; give a directory (it is created if needed)",
    "output_file": "{text!r} is an existing directory; give a file name",
    "output_parent": "{text!r} cannot be created: {parent!r} is a file, not a directory",
    "obstacles": "takes N or LOW-HIGH with {low} <= LOW <= HIGH, got {text!r}",
}


class Command(NamedTuple):
    """A CLI subcommand: ``add_arguments(parser)``, then ``check(args) -> message or None`` (a message is a usage
    error), then ``run(args) -> exit code``."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    check: Callable[[argparse.Namespace], str | None] | None = None


COMMANDS: dict[str, Command] = {}


def command(name: str, help: str, add_arguments: Callable, run: Callable, check: Callable | None = None) -> None:
    """Register subcommand ``name`` (raises ``ValueError`` if the name is taken); see :class:`Command`."""
    if name in COMMANDS:
        raise ValueError(f"command {name!r} is already registered")
    COMMANDS[name] = Command(help, add_arguments, run, check)


# ---------------------------------------------------------------------- argument types
def integer(low: int) -> Callable[[str], int]:
    """``type=`` of an integer argument ``>= low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(MESSAGES["integer"].format(low=low, text=text))
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def real(low: float, high: float = math.inf, *, open_low: bool = False, open_high: bool = True
         ) -> Callable[[str], float]:
    """``type=`` of a finite float in ``[low, high]`` (``open_low`` / ``open_high`` exclude the ends)."""
    interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        inside = (low < value if open_low else low <= value) and (value < high if open_high else value <= high)
        if not (math.isfinite(value) and inside):
            raise argparse.ArgumentTypeError(MESSAGES["real"].format(interval=interval, text=text))
        return value

    parse.__name__ = f"number in {interval}"
    return parse


def existing_file(text: str) -> Path:
    """``type=`` of a path that must be an existing regular file."""
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(MESSAGES["file"].format(text=text))
    return Path(text)


def existing_dir(text: str) -> Path:
    """``type=`` of a path that must be an existing directory."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(MESSAGES["dir"].format(text=text))
    return Path(text)


def output_dir(text: str) -> Path:
    """``type=`` of an output directory: an existing directory, or a path that can be created as one."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(MESSAGES["output_dir"].format(text=text))
    _check_parents(path, text)
    return path


def output_file(text: str) -> Path:
    """``type=`` of an output file: not an existing directory, its parents directories or creatable."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(MESSAGES["output_file"].format(text=text))
    _check_parents(path, text)
    return path


def _check_parents(path: Path, text: str) -> None:
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(MESSAGES["output_parent"].format(text=text, parent=str(parent)))
            return


def obstacle_range(low: int) -> Callable[[str], int | tuple[int, int]]:
    """``type=`` of ``--obstacles``: ``"N"`` -> N, ``"LOW-HIGH"`` -> (LOW, HIGH), all ``>= low``."""
    def parse(text: str):
        try:
            lo, hi = (int(v) for v in text.split("-", 1)) if "-" in text else (int(text), int(text))
        except ValueError:
            lo = hi = None
        if lo is None or not low <= lo <= hi:
            raise argparse.ArgumentTypeError(MESSAGES["obstacles"].format(low=low, text=text))
        return (lo, hi) if "-" in text else lo

    parse.__name__ = "N or LOW-HIGH"
    return parse


def _load_plugins() -> None:
    import importlib

    for name in PLUGINS:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name != name:
                raise


def build_parser(names=None, prog: str = PROG) -> argparse.ArgumentParser:
    """The top-level parser with one subparser per registered command (plugins imported first).

    ``names`` restricts it to those commands (default all); ``prog`` is the program name in messages.
    """
    _load_plugins()
    parser = argparse.ArgumentParser(prog=prog, description="Vehicle case study of hocbf (paper Sec. V).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        if names is not None and name not in names:
            continue
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run, _check=cmd.check, _parser=p)
    return parser


def main(argv=None, names=None, prog: str = PROG) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the chosen command; returns its exit code.

    ``names`` and ``prog`` as in :func:`build_parser`. Usage errors exit with code 2, an unusable dataset or
    checkpoint with code 1 (one ``error:`` line naming the file).
    """
    from examples.vehicle.checkpoint import CheckpointError
    from examples.vehicle.dataset import DatasetError
    from hocbf._provenance import command_line

    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(names, prog).parse_args(argv)
    args._command = command_line(prog, argv)          # recorded by the commands that write results
    problem = args._check(args) if args._check is not None else None
    if problem:
        args._parser.error(problem)
    try:
        return int(args._run(args) or 0)
    except (CheckpointError, DatasetError) as exc:
        args._parser.exit(1, f"{args._parser.prog}: error: {exc}\n")


# ---------------------------------------------------------------------- simulate
def _simulate_arguments(p: argparse.ArgumentParser) -> None:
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
    p.add_argument("--nmpc-uncompiled", action="store_true",
                   help="run the NMPC in CasADi's virtual machine instead of compiled C (no compiler needed)")
    p.add_argument("--record", type=integer(0), default=0, help="write the first N episodes to DIR/<controller>.rrd")
    p.add_argument("--plot-episodes", type=integer(0), default=10, help="episodes drawn in the trajectory plot")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def make_controller(name: str, args: argparse.Namespace):
    """Build controller ``name`` from the simulate arguments."""
    from examples.vehicle import controllers as ctl
    from examples.vehicle.model import DISK_RADIUS

    if name == "nmpc":
        return ctl.NMPCExpert(solver=args.nmpc_solver, compiled=not args.nmpc_uncompiled)
    if name == "nominal":
        return ctl.LaneLQR()
    if name == "filtered":
        penalties = tuple(args.penalties) if args.penalties else ctl.FILTER_PENALTIES
        return ctl.SafetyFiltered(ctl.LaneLQR(), penalties=penalties, radius=DISK_RADIUS + args.radius_margin)
    raise ValueError(f"unknown controller {name!r}; choose one of {CONTROLLERS}")


def _run_simulate(args: argparse.Namespace) -> int:
    from examples.vehicle import metrics as mx
    from examples.vehicle.scenarios import ScenarioConfig, sample_scenarios
    from examples.vehicle.simulate import simulate
    from hocbf._provenance import run_info

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    info = run_info(getattr(args, "_command", None), packages=("casadi", "numpy"))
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
        mx.plot_trajectories(traj, out / f"trajectories_{name}.png", args.plot_episodes)
        if args.record:
            from examples.vehicle.recording import record_episodes

            pen = tuple(meta["penalties"]) if "penalties" in meta else None
            record_episodes(traj, out / f"{name}.rrd", range(min(args.record, traj.n_episodes)), pen)
        print(f"{name}: {traj.n_episodes} episodes in {traj.wall_time:.1f} s", file=sys.stderr)
    mx.plot_clearance_curve(results, out / "clearance.png")
    mx.save_json(results, out / "metrics.json", extra=info)
    (out / "RESULTS.md").write_text(results_markdown([out / "metrics.json"]))
    print(mx.format_table(results))
    return 0


# ---------------------------------------------------------------------- report
def results_markdown(paths, title: str = "Vehicle closed-loop results") -> str:
    """Markdown with one table per ``metrics.json`` and the command that produced it."""
    lines = [f"# {title}", "", "Generated by `python -m examples.vehicle report` from the metrics files below; "
             "do not edit by hand.", ""]
    cols = [("controller", "controller"), ("episodes", "episodes"), ("steps", "steps"),
            ("crash rate", "crash_rate"), ("collisions", "collisions"), ("off lane", "off_lane"),
            ("min clearance mean (m)", "min_clearance_mean_m"), ("min clearance worst (m)", "min_clearance_worst_m"),
            ("P(abs(d) > 1 m)", "p_lane_deviation"), ("min obstacle barrier (m^2)", "min_obstacle_barrier_m2"),
            ("min lane barrier (m)", "min_lane_barrier_m"), ("solve median (ms)", "solve_time_median_ms"),
            ("solve p95 (ms)", "solve_time_p95_ms"), ("status counts", "status_counts"), ("wall (s)", "wall_time_s")]
    for path in paths:
        data = json.loads(Path(path).read_text())
        run = data.get("run", {})
        lines += [f"## {Path(path).parent.name or path}", "", f"- command: `{run.get('command', '?')}`",
                  f"- date: {run.get('date', '?')}; machine: {run.get('machine', '?')}; git {run.get('git', '?')}; "
                  + ", ".join(f"{k} {v}" for k, v in run.get("versions", {}).items()),
                  f"- scenarios: seed {run.get('seed', '?')}, obstacles {run.get('obstacles', '?')}, "
                  f"disk slots {run.get('disks', '?')}, road {run.get('road', '?')}", ""]
        lines.append("| " + " | ".join(h for h, _ in cols) + " |")
        lines.append("|" + "---|" * len(cols))
        for key, summary in data.items():
            if key == "run":
                continue
            cells = []
            for _, k in cols:
                v = summary.get(k)
                if isinstance(v, float):
                    cells.append(f"{v:.4g}")
                elif isinstance(v, dict):
                    cells.append(", ".join(f"{a}: {b}" for a, b in v.items()))
                else:
                    cells.append("-" if v is None else str(v))
            lines.append("| " + " | ".join(cells) + " |")
            if summary.get("meta"):
                lines.append("")
                lines.append(f"{key} settings: `{json.dumps(summary['meta'])}`")
                lines.append("")
        lines.append("")
    return "\n".join(lines) + "\n"


def _report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("metrics", nargs="+", type=existing_file, help="metrics.json files written by simulate")
    p.add_argument("--out", type=output_file, required=True, help="markdown file to write")
    p.add_argument("--title", default="Vehicle closed-loop results")
    p.add_argument("--note", action="append", default=[], help="a line of text appended to the file")


def _run_report(args: argparse.Namespace) -> int:
    text = results_markdown(args.metrics, args.title)
    if args.note:
        text += "\n".join(args.note) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


command("simulate", "Closed-loop simulation of controllers on seeded scenarios; writes metrics and plots.",
        _simulate_arguments, _run_simulate)
command("report", "Write a markdown results file from metrics.json files.", _report_arguments, _run_report)
