"""Command line of the vehicle case study: ``python -m examples.vehicle <command> ...``.

:data:`COMMANDS` is the one table of commands: a name, a help line, a function that adds the arguments, an
optional ``check(args)`` of the arguments together and a function that runs them; each stage's commands live in
its ``commands`` module (:mod:`examples.vehicle.sim.commands`, :mod:`examples.vehicle.data.commands`,
:mod:`examples.vehicle.learn.commands`, :mod:`examples.vehicle.evaluation.commands`), and ``reproduce``, which
runs the others in turn, lives here.

Every argument is checked by its ``type=`` function (:mod:`examples.vehicle.arguments`), and a command may add a
``check(args)`` of its arguments together: a bad command line ends in one ``usage`` line and an ``error:`` line
naming the argument, exit code 2. A dataset or checkpoint that cannot be used
(:class:`~examples.vehicle.data.schema.DatasetError`, :class:`~examples.vehicle.learn.checkpoint.CheckpointError`,
:class:`~examples.vehicle.evaluation.lane_calibration.LaneCalibrationError`) ends in one ``error:`` line naming
the file, exit code 1. Each command that writes results records the command
line, machine, date and versions with them (:mod:`hocbf._provenance`).

``python -m examples.vehicle COMMAND --help`` lists every option of a command with its default.

Examples
--------
``python -m examples.vehicle simulate --controller nominal filtered --episodes 1000 --steps 200 --seed 0 --out out``
``python -m examples.vehicle report out/metrics.json --out RESULTS.md --title "LQR with and without the filter"``
(one markdown table of the ``metrics.json`` files that ``simulate`` wrote, with their commands, dates and machines)
``python -m examples.vehicle demo --out out/demo``
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from examples.vehicle.arguments import HELP, integer, output_dir, real
from examples.vehicle.data import commands as data_commands
from examples.vehicle.data.schema import DatasetError
from examples.vehicle.evaluation import commands as evaluation_commands
from examples.vehicle.evaluation.lane_calibration import ALPHA, LaneCalibrationError, min_episodes
from examples.vehicle.learn import commands as learn_commands
from examples.vehicle.learn.checkpoint import CheckpointError
from examples.vehicle.learn.estimator import ESTIMATOR_CHOICES
from examples.vehicle.sim import commands as sim_commands
from hocbf._provenance import command_line
from perception.errors import CalibrationError

__all__ = ["PROG", "DART_NOISE", "POSE_JITTER", "Command", "COMMANDS", "HelpFormatter", "build_parser", "main"]

PROG = "python -m examples.vehicle"
DART_NOISE = (1.0, 0.8)   #: expert-action noise of the second dataset (jerk m/s^3, steering acceleration rad/s^2)
#: pose jitter of the estimator's third dataset (half-widths: lateral offset m, heading rad)
POSE_JITTER = (1.2, 0.08)


class Command(NamedTuple):
    """A CLI subcommand: ``add_arguments(parser)``, then ``check(args) -> message or None`` (a message is a usage
    error), then ``run(args) -> exit code``."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    check: Callable[[argparse.Namespace], str | None] | None = None


def _add_reproduce_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_dir, default=Path("out/reproduce"),
                   help="output directory of every stage (data, estimator, checkpoints, evaluation)")
    p.add_argument("--episodes", type=integer(3), default=200,
                   help="expert episodes to generate (>= 3: the estimator splits them into train, val and test)")
    p.add_argument("--steps", type=integer(1), default=100, help="steps per expert episode")
    p.add_argument("--eval-episodes", type=integer(1), default=1000, help=HELP["--eval-episodes"])
    p.add_argument("--calibration-episodes", type=integer(min_episodes(ALPHA)), default=200,
                   help="tuning-seed episodes per round of the lane margins' calibration")
    p.add_argument("--workers", type=integer(1), default=2, help=HELP["--workers"])
    p.add_argument("--full", action="store_true", help="the reference training schedule instead of the shipped one")
    p.add_argument("--lane-margin", type=real(0.0), default=None,
                   help="skip the lane calibration and deploy this margin (m) on estimated states (a smoke run: "
                        "estimators trained on a few episodes may leave no lane to calibrate)")


def _run_reproduce(args) -> int:
    """``generate`` (clean, with DART noise, with pose jitter), ``train-estimator`` (on all three), ``train`` (on
    the first two, the estimator's encoder frozen), ``calibrate`` (the lane margins, on the tuning seed; skipped
    with ``--lane-margin``) and ``evaluate`` (on that estimator) under ``--out``."""
    out = Path(args.out)
    data, dart, jitter = out / "data", out / "data_dart", out / "data_jitter"
    perception, ckpt = out / "estimator", out / "checkpoints"
    size = ["--episodes", str(args.episodes), "--steps", str(args.steps), "--workers", str(args.workers)]
    main(["generate", "--out", str(data), *size])
    main(["generate", "--out", str(dart), *size, "--seed", "1", "--action-noise", *map(str, DART_NOISE)])
    main(["generate", "--out", str(jitter), *size, "--seed", "2", "--pose-jitter", *map(str, POSE_JITTER)])
    main(["train-estimator", "--data", str(data), str(dart), str(jitter), "--out", str(perception), "--names",
          *ESTIMATOR_CHOICES, "--dropout", "0.1", "--results", str(perception / "RESULTS_ESTIMATOR.md")])
    schedule = ["--full"] if args.full else ["--epochs", "30", "--steps-per-epoch", "200"]   # the shipped policies'
    main(["train", "--data", str(data), str(dart), "--out", str(ckpt), "--perception", str(perception / "estimator.pt"),
          *schedule])
    if args.lane_margin is None:
        main(["calibrate", "--checkpoints", str(ckpt), "--estimator", str(perception / "estimator.pt"), "--episodes",
              str(args.calibration_episodes), "--workers", str(args.workers)])
    margin = [] if args.lane_margin is None else ["--lane-margin", str(args.lane_margin)]
    main(["evaluate", "--checkpoints", str(ckpt), "--estimator", str(perception / "estimator.pt"), "--episodes",
          str(args.eval_episodes), "--workers", str(args.workers), "--out", str(out / "evaluation"), *margin])
    return 0


COMMANDS: dict[str, Command] = {
    "simulate": Command("Closed-loop simulation of controllers on seeded scenarios; writes metrics and plots.",
                        sim_commands.add_simulate_arguments, sim_commands.run_simulate),
    "report": Command("Write one markdown results file from the metrics.json files of simulate runs (a table per "
                      "run with its command, date and machine).", sim_commands.add_report_arguments,
                      sim_commands.run_report),
    "generate": Command("Generate the NMPC-expert camera dataset (sharded, resumable).",
                        data_commands.add_generate_arguments, data_commands.run_generate),
    "train-estimator": Command("Train the CNN state estimator on a generated dataset; writes estimator.pt and "
                               "metrics.json.", learn_commands.add_estimator_arguments, learn_commands.run_estimator,
                               learn_commands.check_estimator_arguments),
    "train": Command("Train the vision policies (with and without the dCBF layer) from an expert dataset.",
                     learn_commands.add_train_arguments, learn_commands.run_train,
                     learn_commands.check_train_arguments),
    "evaluate": Command("Closed-loop evaluation of the vision policy variants (paper Table 1 and figures).",
                        evaluation_commands.add_evaluate_arguments, evaluation_commands.run_evaluate,
                        evaluation_commands.check_evaluate_arguments),
    "demo": Command("Short closed-loop evaluation of the shipped policies: table, figures, .rrd, results.json.",
                    evaluation_commands.add_demo_arguments, evaluation_commands.run_demo),
    "calibrate": Command("Calibrate each variant's lane margin on closed-loop episodes of a tuning seed "
                         "(conformal); writes lane_calibration.json beside the checkpoints.",
                         evaluation_commands.add_calibrate_arguments, evaluation_commands.run_calibrate,
                         evaluation_commands.check_calibrate_arguments),
    "bias": Command("Closed-loop estimate error of d by true d (is the estimate pulled to the lane centre?).",
                    evaluation_commands.add_bias_arguments, evaluation_commands.run_bias),
    "reproduce": Command("The full pipeline: generate (clean, DART, pose jitter), train the estimator and the "
                         "policies, calibrate the lane margins, evaluate.", _add_reproduce_arguments, _run_reproduce),
}  #: every command, in the order of ``--help``


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default appended, unless its help text already states it.

    Required options and options whose default is ``None`` (not set) show no default.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.required or action.default is None or "default" in text:
            return text
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one subparser per entry of :data:`COMMANDS`.

    An option that its command adds without a help text gets the one of :data:`~examples.vehicle.arguments.HELP`.
    """
    parser = argparse.ArgumentParser(prog=PROG, description="Vehicle case study of hocbf (paper Sec. V).",
                                     formatter_class=HelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help, formatter_class=HelpFormatter)
        cmd.add_arguments(p)
        for action in p._actions:
            if not action.help and action.option_strings:
                action.help = HELP.get(action.option_strings[0])
        p.set_defaults(_run=cmd.run, _check=cmd.check, _parser=p)
    return parser


def main(argv=None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the chosen command; returns its exit code.

    Usage errors exit with code 2, an unusable dataset, checkpoint or lane calibration with code 1 (one ``error:``
    line naming the
    file).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args._command = command_line(PROG, argv)          # recorded by the commands that write results
    problem = args._check(args) if args._check is not None else None
    if problem:
        args._parser.error(problem)
    try:
        return int(args._run(args) or 0)
    except (CheckpointError, DatasetError, LaneCalibrationError, CalibrationError) as exc:
        args._parser.exit(1, f"{args._parser.prog}: error: {exc}\n")
