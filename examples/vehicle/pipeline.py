"""The vision-policy pipeline on the command line: ``train``, ``evaluate``, ``demo`` and ``reproduce``.

- ``train``: policies from an expert dataset (``generate``) -> ``DIR/policy_<key>.pt`` (keys ``none``, ``dcbf``).
- ``evaluate``: closed-loop variants (:data:`examples.vehicle.evaluate.VARIANT_SPECS`) -> ``results.json``, the
  table next to the paper's Table 1, figures and a ``.rrd`` recording.
- ``demo``: ``evaluate`` on the small checkpoints shipped in ``examples/vehicle/assets`` with a short run.
- ``reproduce``: ``generate`` -> ``train`` -> ``evaluate`` at a chosen size.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from examples.vehicle.cli import command, existing_dir, existing_file, integer, output_dir, output_file, real

__all__ = ["ASSETS", "MESSAGES", "evaluate_all", "format_paper_table"]

ASSETS = Path(__file__).with_name("assets")
TRAIN_KEYS = ("none", "dcbf")
_PACKAGES = ("torch", "casadi", "numpy", "cv2")   #: versions recorded with the results
DART_NOISE = (1.0, 0.8)   #: expert-action noise of the second dataset (jerk m/s^3, steering acceleration rad/s^2)
MESSAGES = {   # usage errors checked over several arguments
    "init": "argument --init: {init} lacks {missing}; give a directory with a policy_<key>.pt for every --keys",
    "checkpoints": "argument --checkpoints: the --variants need {missing}; train them with "
                   "`python -m examples.vehicle train`",
}


# ---------------------------------------------------------------------- train
def _train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=existing_dir, required=True, nargs="+",
                   help="dataset directories written by `generate` (several are concatenated)")
    p.add_argument("--out", type=output_dir, required=True, help="directory for policy_<key>.pt and training.json")
    p.add_argument("--keys", nargs="+", default=list(TRAIN_KEYS), choices=TRAIN_KEYS,
                   help="policies to train: 'none' (no dCBF layer) and/or 'dcbf'")
    p.add_argument("--full", action="store_true", help="the reference setting (batch 64 x sequence 32, long)")
    p.add_argument("--epochs", type=integer(1), help="override the number of epochs")
    p.add_argument("--steps-per-epoch", type=integer(1), help="override the optimiser steps per epoch")
    p.add_argument("--seed", type=integer(0), default=0)
    p.add_argument("--init", type=existing_dir,
                   help="warm start from the policy_<key>.pt files in this directory (fresh optimiser)")
    p.add_argument("--perception", type=existing_file,
                   help="estimator.pt (from train-estimator) initialising the conv encoder; the "
                   "policy then reads full-resolution frames and the encoder stays fixed")
    p.add_argument("--finetune-perception", action="store_true", help="train the --perception encoder too")
    p.add_argument("--dropout", type=real(0.0, 1.0),
                   help="dropout of the policy in [0, 1) (default 0.3, the reference)")
    p.add_argument("--threads", type=integer(0), default=0, help="torch threads (0: torch's default)")


def _train_check(args) -> str | None:
    if args.init is not None:
        missing = [str(args.init / f"policy_{k}.pt") for k in args.keys if not (args.init / f"policy_{k}.pt").is_file()]
        if missing:
            return MESSAGES["init"].format(init=args.init, missing=missing)
    return None


def _run_train(args) -> int:
    import torch

    from examples.vehicle.dataset import load_datasets
    from examples.vehicle.train import TrainConfig, train_policy
    from hocbf._provenance import run_info

    if args.threads:
        torch.set_num_threads(args.threads)
    data = load_datasets(args.data)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"run": run_info(getattr(args, "_command", None), packages=_PACKAGES),
               "data": [str(d) for d in args.data]}
    for key in args.keys:
        overrides = {k: v for k, v in (("epochs", args.epochs), ("steps_per_epoch", args.steps_per_epoch),
                                       ("dropout", args.dropout)) if v is not None}
        if args.perception:
            overrides |= {"perception": str(args.perception), "input_scale": 1.0,
                          "freeze_perception": not args.finetune_perception}
        base = TrainConfig.full if args.full else TrainConfig
        config = base(variant=key, seed=args.seed, **overrides)
        t0 = time.perf_counter()
        init = Path(args.init) / f"policy_{key}.pt" if args.init else None
        info = train_policy(data, config, out / f"policy_{key}.pt", init=init)
        summary[key] = {"wall_time_s": time.perf_counter() - t0, "final": info["history"][-1],
                        "val_episodes": len(info["val_episodes"])}
    (out / "training.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "run"}, indent=2))
    return 0


# ---------------------------------------------------------------------- evaluate
def _evaluate_arguments(p: argparse.ArgumentParser) -> None:
    from examples.vehicle.evaluate import VARIANT_SPECS

    p.add_argument("--checkpoints", type=existing_dir, default=ASSETS,
                   help="directory with policy_none.pt and policy_dcbf.pt")
    p.add_argument("--variants", nargs="+", default=list(VARIANT_SPECS), choices=list(VARIANT_SPECS))
    p.add_argument("--episodes", type=integer(1), default=1000)
    p.add_argument("--steps", type=integer(1), default=200)
    p.add_argument("--seed", type=integer(0), default=1000, help="evaluation scenario seed (training used others)")
    p.add_argument("--workers", type=integer(1), default=2)
    p.add_argument("--out", type=output_dir, required=True)
    _lane_margin_argument(p)


def _evaluate_check(args) -> str | None:
    from examples.vehicle.evaluate import VARIANT_SPECS

    keys = dict.fromkeys(VARIANT_SPECS[v][0] for v in args.variants)
    missing = [str(args.checkpoints / f"policy_{k}.pt") for k in keys
               if not (args.checkpoints / f"policy_{k}.pt").is_file()]
    return MESSAGES["checkpoints"].format(missing=missing) if missing else None


def format_paper_table(summaries: dict) -> str:
    """Markdown table of our crash rate, clearance and lane deviation next to the paper's Table 1."""
    from examples.vehicle.evaluate import PAPER_TABLE_1

    lines = ["| variant | episodes | crash rate | paper crash rate | min clearance mean (m) | paper clearance (m) | "
             "P(\\|d\\| > 1 m) | collisions | off lane |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in summaries.items():
        paper = PAPER_TABLE_1.get(name, (None, None))
        lines.append(f"| {name} | {s['episodes']} | {_fmt(s['crash_rate'])} | {_fmt(paper[0], '{:.2f}')} | "
                     f"{_fmt(s['min_clearance_mean_m'])} | {_fmt(paper[1], '{:.2f}')} | "
                     f"{_fmt(s['p_lane_deviation'])} | {s['collisions']} | {s['off_lane']} |")
    return "\n".join(lines)


def _fmt(v, f="{:.3f}") -> str:
    return "-" if v is None else f.format(v)


def evaluate_all(checkpoints, variants, episodes: int, steps: int, seed: int, workers: int, out,
                 command: str | None = None, lane_margin: float = 0.0) -> dict:
    """Evaluate ``variants``, then write results.json, RESULTS.md, figures and a recording into ``out``.

    ``command`` is the command line recorded in the results (default this process's).
    """
    from examples.vehicle import figures
    from examples.vehicle.evaluate import VARIANT_SPECS, evaluate_variant
    from examples.vehicle.metrics import format_table, plot_clearance_curve
    from examples.vehicle.train import load_policy
    from hocbf._provenance import markdown_lines, run_info

    checkpoints = Path(checkpoints)
    for name in variants:                           # every checkpoint is usable before any work starts
        key, variant, lane = VARIANT_SPECS[name]
        ckpt = checkpoints / f"policy_{key}.pt"
        if not ckpt.exists():
            raise FileNotFoundError(f"variant {name!r} needs {ckpt}; train it with `python -m examples.vehicle train`")
        load_policy(ckpt, variant, lane)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results, diags = {}, {}
    for name in variants:
        ckpt = checkpoints / f"policy_{VARIANT_SPECS[name][0]}.pt"
        results[name], diags[name] = evaluate_variant(name, ckpt, episodes, steps, seed, workers,
                                                      lane_margin=lane_margin)
    summaries = {n: r.summary() for n, r in results.items()}
    print(format_table(list(results.values())))
    table = format_paper_table(summaries)
    print(table)
    payload = {"run": run_info(command, packages=_PACKAGES), "checkpoints": str(checkpoints),
               "lane_margin_m": lane_margin, "variants": summaries}
    paths = [plot_clearance_curve(list(results.values()), out / "clearance.png"),
             figures.plot_lane_deviation(results, out / "lane_deviation.png"),
             figures.plot_crash_vs_error(results, diags, out / "crash_vs_error.png")]
    paths += _episode_figures(checkpoints, variants, steps, seed, out, lane_margin)
    payload["run"]["wall_time_s"] = time.perf_counter() - started      # evaluation + figures + recording
    (out / "results.json").write_text(json.dumps(payload, indent=2) + "\n")
    notes = ["# Vision policy: closed-loop results", "", *markdown_lines(payload["run"]),
             f"- wall time: {payload['run']['wall_time_s']:.0f} s (all variants, figures and recording)",
             f"- lane margin on estimated states: {lane_margin} m", "",
             table, "", "The simulator differs from the paper's (VISTA): compare orderings, not the digits.", "",
             *[f"- `{p.name}`" for p in paths]]
    (out / "RESULTS.md").write_text("\n".join(notes) + "\n")
    return payload


def _episode_figures(checkpoints, variants, steps, seed, out, lane_margin: float = 0.0) -> list[Path]:
    """Trajectories from 10 initial states per variant, penalties near the obstacle, a camera overlay, a .rrd."""
    from examples.vehicle import figures
    from examples.vehicle.evaluate import VARIANT_SPECS
    from examples.vehicle.model import DISK_RADIUS, disk_centre
    from examples.vehicle.recording import record_episodes
    from examples.vehicle.scenarios import sample_scenarios
    from examples.vehicle.simulate import simulate
    from examples.vehicle.train import load_policy
    from examples.vehicle.vision import VisionController

    shown = [v for v in ("no_dcbf", "dcbf", "dcbf_gt") if v in variants] or list(variants)[:1]
    trajs = {}
    for name in shown:
        key, variant, lane = VARIANT_SPECS[name]
        controller = VisionController(load_policy(Path(checkpoints) / f"policy_{key}.pt", variant, lane),
                                      lane_margin=lane_margin, name=name)
        trajs[name] = simulate(sample_scenarios(10, seed + 1), controller, steps=steps)
    paths = [figures.plot_trajectory_pairs(trajs, out / "trajectories.png")]
    main = trajs.get("dcbf", next(iter(trajs.values())))
    paths.append(figures.plot_penalties(main, out / "penalties.png"))
    paths.append(record_episodes(main, out / "vision_policy.rrd", episodes=range(min(3, main.n_episodes))))
    # camera view with the estimated and true disks, at the step closest to 12 m before the obstacle
    truth, est = main.extras["truth"], main.extras["estimates"]
    e = 0
    t = int(np.nanargmin(np.abs(truth[e, :, 2] - 12.0)))
    from examples.vehicle.camera import Camera, Scene

    sc = main.scenarios
    x = main.states[e, t]
    scene = Scene(sc.roads[e], (x[0], x[1], x[2]), sc.obstacles[e][sc.present[e]],
                  seed=int(sc.episode_ids[e]) + 7919 * sc.seed, frame=t)
    paths.append(figures.camera_overlay(Camera(), scene, (est[e, t, 2], float(disk_centre(est[e, t, 3]))),
                                        (truth[e, t, 2], float(disk_centre(truth[e, t, 3]))), DISK_RADIUS,
                                        out / "camera_overlay.png"))
    return paths


def _run_evaluate(args) -> int:
    evaluate_all(args.checkpoints, args.variants, args.episodes, args.steps, args.seed, args.workers, args.out,
                 getattr(args, "_command", None), args.lane_margin)
    return 0


# ---------------------------------------------------------------------- demo / reproduce
def _demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_dir, default=Path("out/demo"))
    p.add_argument("--episodes", type=integer(1), default=20)
    p.add_argument("--steps", type=integer(1), default=100)
    p.add_argument("--workers", type=integer(1), default=2)
    _lane_margin_argument(p)


def _lane_margin_argument(p: argparse.ArgumentParser) -> None:
    from examples.vehicle.evaluate import LANE_MARGIN

    p.add_argument("--lane-margin", type=real(0.0), default=LANE_MARGIN,
                   help=f"lane rows tightened by this much (m) on estimated states (default {LANE_MARGIN}, chosen "
                        "for the shipped policies on scenario seed 2000, not the evaluation seed)")


def _run_demo(args) -> int:
    from examples.vehicle.evaluate import VARIANT_SPECS

    evaluate_all(ASSETS, list(VARIANT_SPECS), args.episodes, args.steps, 1000, args.workers, args.out,
                 getattr(args, "_command", None), args.lane_margin)
    print(f"wrote {args.out}/results.json, RESULTS.md, figures and vision_policy.rrd")
    return 0


def _reproduce_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_dir, default=Path("out/reproduce"))
    p.add_argument("--episodes", type=integer(3), default=200,
                   help="expert episodes to generate (>= 3: the estimator splits them into train, val and test)")
    p.add_argument("--steps", type=integer(1), default=100, help="steps per expert episode")
    p.add_argument("--eval-episodes", type=integer(1), default=1000)
    p.add_argument("--workers", type=integer(1), default=2)
    p.add_argument("--full", action="store_true", help="reference training setting")


def _run_reproduce(args) -> int:
    from examples.vehicle.cli import main

    out = Path(args.out)
    data, dart, perception, ckpt = out / "data", out / "data_dart", out / "estimator", out / "checkpoints"
    size = ["--episodes", str(args.episodes), "--steps", str(args.steps), "--workers", str(args.workers)]
    main(["generate", "--out", str(data), *size])
    main(["generate", "--out", str(dart), *size, "--seed", "1", "--action-noise", *map(str, DART_NOISE)])
    main(["train-estimator", "--data", str(data), "--out", str(perception), "--dropout", "0.1",
          "--results", str(perception / "RESULTS_ESTIMATOR.md")])
    schedule = ["--full"] if args.full else ["--epochs", "30", "--steps-per-epoch", "200"]   # the shipped policies'
    main(["train", "--data", str(data), str(dart), "--out", str(ckpt), "--perception", str(perception / "estimator.pt"),
          *schedule])
    main(["evaluate", "--checkpoints", str(ckpt), "--episodes", str(args.eval_episodes), "--workers",
          str(args.workers), "--out", str(out / "evaluation")])
    return 0


def _bias_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoints", nargs="+", type=existing_file, help="policy_dcbf.pt files to compare")
    p.add_argument("--episodes", type=integer(1), default=40)
    p.add_argument("--seed", type=integer(0), default=1000)
    p.add_argument("--out", type=output_file, required=True, help="markdown report")
    _lane_margin_argument(p)


def _run_bias(args) -> int:
    """Closed-loop estimate error of d by true d, for the dCBF variant and ground truth of each checkpoint."""
    from examples.vehicle.evaluate import d_bias_by_bin
    from examples.vehicle.scenarios import sample_scenarios
    from examples.vehicle.simulate import simulate
    from examples.vehicle.train import load_policy
    from examples.vehicle.vision import VisionController
    from hocbf._provenance import markdown_lines, run_info

    info = run_info(getattr(args, "_command", None), packages=_PACKAGES)
    lines = ["# Closed-loop estimate of d by true d", "", *markdown_lines(info),
             "", "bias = mean(estimate - truth) (m); positive for d < 0 and negative for d > 0 is a pull towards the",
             "lane centre. dcbf_gt drives on ground truth and records the policy's estimates along the way.", ""]
    for ckpt in args.checkpoints:
        for variant in ("dcbf_gt", "dcbf"):
            controller = VisionController(load_policy(ckpt, variant, True), lane_margin=args.lane_margin)
            traj = simulate(sample_scenarios(args.episodes, args.seed), controller, progress=False)
            lines += [f"## `{ckpt}`, {variant} ({args.episodes} episodes, seed {args.seed})", "",
                      "| true d (m) | steps | bias (m) | MAE (m) |", "|---|---:|---:|---:|"]
            lines += [f"| [{b['lo']}, {b['hi']}) | {b['steps']} | {_fmt(b['bias'], '{:+.3f}')} | {_fmt(b['mae'])} |"
                      for b in d_bias_by_bin(traj)] + [""]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


command("train", "train the vision policies (with / without dCBF) from an expert dataset", _train_arguments,
        _run_train, _train_check)
command("evaluate", "closed-loop evaluation of the vision policy variants (paper Table 1 and figures)",
        _evaluate_arguments, _run_evaluate, _evaluate_check)
command("demo", "short closed-loop evaluation of the shipped policies: table, figures, .rrd, results.json",
        _demo_arguments, _run_demo)
command("bias", "closed-loop estimate error of d by true d (is the estimate pulled to the lane centre?)",
        _bias_arguments, _run_bias)
command("reproduce", "the full pipeline: generate (clean + DART), train the estimator and the policies, evaluate",
        _reproduce_arguments, _run_reproduce)
