"""The ``evaluate``, ``demo`` and ``bias`` commands of :mod:`examples.vehicle.cli`.

- ``evaluate``: closed-loop variants (:data:`examples.vehicle.evaluation.evaluate.VARIANT_SPECS`, by default
  ``TABLE_VARIANTS``) ->
  ``results.json``, the table next to the paper's Table 1, figures and a ``.rrd`` recording
  (:func:`examples.vehicle.evaluation.report.evaluate_all`).
- ``demo``: ``evaluate`` on the small checkpoints shipped in ``examples/vehicle/assets`` (:data:`ASSETS`) with a
  short run.
- ``calibrate``: the lane margin of each variant on estimated states, on closed-loop episodes of a tuning seed ->
  ``lane_calibration.json`` beside the checkpoints (:mod:`examples.vehicle.evaluation.lane_calibration`), which
  ``evaluate`` and ``demo`` deploy.
- ``bias``: the closed-loop estimate error of ``d`` by true ``d`` of one or more checkpoints.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from examples.vehicle.arguments import (
    add_executor_arguments,
    existing_dir,
    existing_file,
    integer,
    output_dir,
    output_file,
    real,
)
from examples.vehicle.constants import RECORDED_PACKAGES
from examples.vehicle.evaluation.evaluate import (
    CALIBRATED_VARIANTS,
    ESTIMATED,
    ESTIMATOR,
    EVALUATION_SEED,
    FRESH_SEED,
    TABLE_VARIANTS,
    TUNING_SEED,
    VARIANT_CHOICES,
    VARIANT_SPECS,
    variant_spec,
)
from examples.vehicle.evaluation.lane_calibration import ALPHA, FILENAME, ROUNDS, min_episodes

__all__ = ["ASSETS", "MESSAGES", "add_evaluate_arguments", "check_evaluate_arguments", "run_evaluate",
           "add_demo_arguments", "run_demo", "add_calibrate_arguments", "check_calibrate_arguments", "run_calibrate",
           "add_bias_arguments", "run_bias"]

ASSETS = Path(__file__).resolve().parents[1] / "assets"   #: the shipped policies, policy_none.pt and policy_dcbf.pt

MESSAGES = {   # usage errors checked over several arguments
    "checkpoints": "argument --checkpoints: the --variants need {missing}; train them with "
                   "`python -m examples.vehicle train`",
}


def add_evaluate_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``evaluate`` command."""
    p.add_argument("--checkpoints", type=existing_dir, default=ASSETS,
                   help="directory with policy_none.pt and policy_dcbf.pt")
    p.add_argument("--variants", nargs="+", default=list(TABLE_VARIANTS), choices=list(VARIANT_CHOICES),
                   help="(estimator, policy) pairs; dcbf_noisy_LEVEL: true states plus noise of LEVEL x NOISE_UNIT")
    p.add_argument("--episodes", type=integer(1), default=1000)
    p.add_argument("--steps", type=integer(1), default=200)
    p.add_argument("--seed", type=integer(0), default=1000, help="evaluation scenario seed (training used others)")
    p.add_argument("--workers", type=integer(1), default=2)
    add_executor_arguments(p)
    p.add_argument("--estimator", type=existing_file, default=ESTIMATOR,
                   help="CNN state estimator checkpoint of the learned variants (default the shipped one)")
    p.add_argument("--out", type=output_dir, required=True)
    _lane_margin_argument(p)


def check_evaluate_arguments(args) -> str | None:
    """The ``evaluate`` arguments together: a usage error message (a checkpoint the variants need is missing)."""
    keys = dict.fromkeys(variant_spec(v)[0] for v in args.variants)
    missing = [str(args.checkpoints / f"policy_{k}.pt") for k in keys
               if not (args.checkpoints / f"policy_{k}.pt").is_file()]
    return MESSAGES["checkpoints"].format(missing=missing) if missing else None


def run_evaluate(args) -> int:
    """Run the ``evaluate`` command (:func:`~examples.vehicle.evaluation.report.evaluate_all`); returns 0."""
    from examples.vehicle.evaluation.report import evaluate_all

    evaluate_all(args.checkpoints, args.variants, args.episodes, args.steps, args.seed, args.workers, args.out,
                 getattr(args, "_command", None), args.lane_margin, args.executor, args.ray_address, args.estimator)
    return 0


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``demo`` command."""
    p.add_argument("--out", type=output_dir, default=Path("out/demo"))
    p.add_argument("--episodes", type=integer(1), default=6)
    p.add_argument("--steps", type=integer(1), default=100)
    p.add_argument("--workers", type=integer(1), default=2)
    _lane_margin_argument(p)


def _lane_margin_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lane-margin", type=real(0.0), default=None,
                   help=f"lane rows tightened by this much (m) on estimated states (default: each variant's "
                        f"margin calibrated on a tuning seed, {FILENAME} beside the checkpoints; see `calibrate`)")


def run_demo(args) -> int:
    """Run the ``demo`` command: every variant of the shipped policies on evaluation seed 1000; returns 0."""
    from examples.vehicle.evaluation.report import evaluate_all

    evaluate_all(ASSETS, list(TABLE_VARIANTS), args.episodes, args.steps, 1000, args.workers, args.out,
                 getattr(args, "_command", None), args.lane_margin)
    print(f"wrote {args.out}/results.json, RESULTS.md, figures and vision_policy.rrd")
    return 0


def add_calibrate_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``calibrate`` command."""
    p.add_argument("--checkpoints", type=existing_dir, default=ASSETS, help="directory with policy_dcbf.pt")
    choices = [v for v, spec in VARIANT_SPECS.items() if spec[2] and spec[3] in ESTIMATED]
    p.add_argument("--variants", nargs="+", default=list(CALIBRATED_VARIANTS), choices=choices,
                   help="variants with lane rows on estimated states to calibrate")
    p.add_argument("--episodes", type=integer(1), default=200, help="episodes per round")
    p.add_argument("--steps", type=integer(1), default=200, help="steps per episode (the longest it will hold for)")
    p.add_argument("--seed", type=integer(0), default=TUNING_SEED,
                   help="tuning scenario seed (never the evaluation seed)")
    p.add_argument("--alpha", type=real(0.0, 1.0, open_low=True), default=ALPHA, help="per-episode miscoverage")
    p.add_argument("--rounds", type=integer(1), default=ROUNDS,
                   help="rounds (each on fresh scenarios) before giving up on a variant")
    p.add_argument("--workers", type=integer(1), default=2)
    p.add_argument("--estimator", type=existing_file, default=ESTIMATOR,
                   help="CNN state estimator checkpoint of the learned variants (default the shipped one)")
    p.add_argument("--out", type=output_file, default=None,
                   help=f"calibration file (default CHECKPOINTS/{FILENAME}); its entries for other variants are "
                        "kept when they were made with the same checkpoints")


def check_calibrate_arguments(args) -> str | None:
    """The policy checkpoint present, enough episodes for ``--alpha``, not a reporting seed: a usage error
    message, or None."""
    if args.seed in (EVALUATION_SEED, FRESH_SEED):
        return f"argument --seed: {args.seed} is a seed the results are reported on; calibrate on a tuning seed"
    if not (args.checkpoints / "policy_dcbf.pt").is_file():
        return MESSAGES["checkpoints"].format(missing=[str(args.checkpoints / "policy_dcbf.pt")])
    if args.episodes < min_episodes(args.alpha):
        return (f"argument --episodes: alpha = {args.alpha} needs at least {min_episodes(args.alpha)}, got "
                f"{args.episodes}")
    return None


def run_calibrate(args) -> int:
    """Run the ``calibrate`` command (:func:`~examples.vehicle.evaluation.evaluate.calibrate_lanes`)."""
    from examples.vehicle.evaluation.evaluate import READS_CNN, calibrate_lanes
    from examples.vehicle.evaluation.lane_calibration import load_calibrations, merge_calibrations, save_calibrations
    from hocbf._provenance import run_info

    info = run_info(getattr(args, "_command", None), packages=RECORDED_PACKAGES)
    path = args.out or args.checkpoints / FILENAME
    if path.exists():
        load_calibrations(path)                         # an unusable file stops the command before the rounds
    started = time.perf_counter()
    calibrations, history = calibrate_lanes(args.checkpoints, args.variants, args.episodes, args.seed, args.alpha,
                                            args.rounds, workers=args.workers, estimator=args.estimator,
                                            steps=args.steps)
    merged, dropped = merge_calibrations(path, calibrations, args.checkpoints / "policy_dcbf.pt", args.estimator,
                                         READS_CNN)
    save_calibrations(path, merged, {**info, "wall_time_s": time.perf_counter() - started, "rounds": history})
    for r in history:
        print(f"round {r['round']} {r['variant']}: margin {r['margin_m']:.3f} m -> eps {r['eps_m']:.3f} m "
              f"({'accepted' if r['accepted'] else 'next round'}; crash {r['crash_rate']:.3f}, success "
              f"{r['success_rate']:.3f}, relaxed {r['relaxed_fraction']:.4f})")
    for v, c in calibrations.items():
        print(f"{v}: lane margin {c.margin:.3f} m >= eps {c.eps:.3f} + {c.sampled_margin:.3f} (alpha {c.alpha}, "
              f"{c.n} episodes of seed {c.seed} from {c.start})")
    if dropped:
        print(f"dropped the entries for {dropped}: made with other checkpoints")
    print(f"wrote {path}")
    return 0


def add_bias_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``bias`` command."""
    p.add_argument("checkpoints", nargs="+", type=existing_file, help="policy_dcbf.pt files to compare")
    p.add_argument("--episodes", type=integer(1), default=40)
    p.add_argument("--seed", type=integer(0), default=1000)
    p.add_argument("--out", type=output_file, required=True, help="markdown report")
    p.add_argument("--lane-margin", type=real(0.0), default=0.0, help="lane rows tightened by this much (m)")


def run_bias(args) -> int:
    """Closed-loop estimate error of d by true d, for the dCBF variant and ground truth of each checkpoint."""
    from examples.vehicle.evaluation.bias import d_bias_by_bin
    from examples.vehicle.evaluation.report import format_number
    from examples.vehicle.evaluation.vision import VisionController
    from examples.vehicle.learn.train import load_policy
    from examples.vehicle.sim.scenarios import sample_scenarios
    from examples.vehicle.sim.simulate import simulate
    from hocbf._provenance import markdown_lines, run_info

    info = run_info(getattr(args, "_command", None), packages=RECORDED_PACKAGES)
    lines = ["# Closed-loop estimate of d by true d", "", *markdown_lines(info),
             "", "bias = mean(estimate - truth) (m); positive for d < 0 and negative for d > 0 is a pull towards the",
             "lane centre. dcbf_gt drives on ground truth and records the policy's estimates along the way.", ""]
    for ckpt in args.checkpoints:
        for variant in ("dcbf_gt", "dcbf"):
            controller = VisionController(load_policy(ckpt, variant, True), lane_margin=args.lane_margin)
            traj = simulate(sample_scenarios(args.episodes, args.seed), controller, progress=False)
            lines += [f"## `{ckpt}`, {variant} ({args.episodes} episodes, seed {args.seed})", "",
                      "| true d (m) | steps | bias (m) | MAE (m) |", "|---|---:|---:|---:|"]
            lines += [f"| [{b['lo']}, {b['hi']}) | {b['steps']} | {format_number(b['bias'], '{:+.3f}')} | "
                      f"{format_number(b['mae'])} |" for b in d_bias_by_bin(traj)] + [""]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0
