"""The ``train-estimator`` and ``train`` commands of :mod:`examples.vehicle.cli`.

- ``train-estimator``: the CNN state estimator on a generated dataset -> ``DIR/estimator.pt``, ``metrics.json``
  (:func:`examples.vehicle.learn.estimator.train_estimator`).
- ``train``: policies from an expert dataset -> ``DIR/policy_<key>.pt`` (keys ``none``, ``dcbf``) and
  ``training.json`` (:func:`examples.vehicle.learn.train.train_policy`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from examples.vehicle.arguments import existing_dir, existing_file, integer, output_dir, output_file, real
from examples.vehicle.constants import RECORDED_PACKAGES, SPEED_TARGETS
from examples.vehicle.learn.estimator import (
    ESTIMATOR_CHOICES,
    ESTIMATOR_NAMES,
    NETWORK_DEPTH,
    results_markdown,
    train_estimator,
)

__all__ = ["TRAIN_KEYS", "MESSAGES", "add_estimator_arguments", "check_estimator_arguments", "run_estimator",
           "add_train_arguments", "check_train_arguments", "run_train"]

TRAIN_KEYS = ("none", "dcbf")

MESSAGES = {   # usage errors checked over several arguments
    "fractions": "--val-fraction + --test-fraction must be < 1 (some episodes must be left to train on), got {total:g}",
    "names": "argument --names: each name at most once, got {names}",
    "depth": "--channels, --kernels and --strides give one entry per conv layer and must have the same length "
             "(an omitted one has its default {default} entries), got lengths {given}",
    "grid": "argument --grid: two positive integers, or 0 0 for the global max-pool, got {grid}",
    "init": "argument --init: {init} lacks {missing}; give a directory with a policy_<key>.pt for every --keys",
    "jitter": "argument --data: {data} renders its frames off the driven pose (pose_jitter {jitter}), so its expert "
              "controls do not label its frames; it trains the state estimator (train-estimator) only",
}


def add_estimator_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``train-estimator`` command."""
    p.add_argument("--data", type=existing_dir, required=True, nargs="+",
                   help="dataset directories (from generate; several are concatenated)")
    p.add_argument("--out", type=output_dir, required=True, help="output directory for estimator.pt and metrics.json")
    p.add_argument("--names", nargs="+", default=list(ESTIMATOR_NAMES), choices=ESTIMATOR_CHOICES,
                   help="regressed fields (ds_mask: whether an obstacle is near, the dataset's 0/1 label)")
    p.add_argument("--epochs", type=integer(1), default=8)
    p.add_argument("--batch-size", type=integer(1), default=64)
    p.add_argument("--lr", type=real(0.0, open_low=True), default=1e-3)
    p.add_argument("--weight-decay", type=real(0.0), default=0.0)
    p.add_argument("--frame-stride", type=integer(1), default=1, help="train on every k-th step")
    p.add_argument("--val-fraction", type=real(0.0, 1.0, open_low=True), default=0.1)
    p.add_argument("--test-fraction", type=real(0.0, 1.0, open_low=True), default=0.1)
    p.add_argument("--recurrent", action="store_true", help="train the CNN+LSTM on sequences")
    p.add_argument("--seq-len", type=integer(1), default=16, help="training window of the recurrent model (steps)")
    p.add_argument("--strides", type=integer(1), nargs="+", default=None,
                   help="conv strides (default the reference 2 2 2 1 1; 4 2 2 1 1 is ~4x cheaper)")
    p.add_argument("--channels", type=integer(1), nargs="+", default=None,
                   help="conv channels (default 24 36 48 64 64)")
    p.add_argument("--kernels", type=integer(1), nargs="+", default=None,
                   help="conv kernel sizes (default 5 5 3 3 3)")
    p.add_argument("--grid", type=integer(0), nargs=2, default=None, metavar=("ROWS", "COLS"),
                   help="feature-map pooling grid (default 2 4); 0 0 is the reference's global max-pool")
    p.add_argument("--dropout", type=real(0.0, 1.0), default=None, help="dropout in [0, 1) (default 0.3)")
    p.add_argument("--seed", type=integer(0), default=0)
    p.add_argument("--init", type=existing_file, default=None,
                   help="continue training this estimator.pt (same split; its metrics.json history is carried on)")
    p.add_argument("--threads", type=integer(1), default=None, help="torch threads")
    p.add_argument("--results", type=output_file, default=None, help="also write a markdown results file here")
    p.add_argument("--no-progress", action="store_true")


def check_estimator_arguments(args: argparse.Namespace) -> str | None:
    """The ``train-estimator`` arguments together: a usage error message, or None."""
    if args.val_fraction + args.test_fraction >= 1:
        return MESSAGES["fractions"].format(total=args.val_fraction + args.test_fraction)
    if len(set(args.names)) != len(args.names):
        return MESSAGES["names"].format(names=args.names)
    given = {k: len(getattr(args, k)) for k in ("channels", "kernels", "strides") if getattr(args, k) is not None}
    depths = set(given.values()) | ({NETWORK_DEPTH} if len(given) < 3 else set())
    if len(depths) > 1:
        return MESSAGES["depth"].format(given=given, default=NETWORK_DEPTH)
    if args.grid is not None and 0 in args.grid and tuple(args.grid) != (0, 0):
        return MESSAGES["grid"].format(grid=" ".join(map(str, args.grid)))
    return None


def run_estimator(args: argparse.Namespace) -> int:
    """Run the ``train-estimator`` command; prints the test MAE table, returns 0."""
    keys = ("channels", "kernels", "strides", "dropout")
    network = {k: getattr(args, k) for k in keys if getattr(args, k) is not None}
    if args.grid is not None:
        network["grid"] = None if tuple(args.grid) == (0, 0) else list(args.grid)
    m = train_estimator(args.data, args.out, names=args.names, epochs=args.epochs, batch_size=args.batch_size,
                        lr=args.lr, weight_decay=args.weight_decay, frame_stride=args.frame_stride,
                        val_fraction=args.val_fraction, test_fraction=args.test_fraction, recurrent=args.recurrent,
                        seq_len=args.seq_len, seed=args.seed, network=network, init=args.init, threads=args.threads,
                        progress=not args.no_progress, command=getattr(args, "_command", None))
    if args.results is not None:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text(results_markdown(m))
    for n in m["names"]:
        print(f"{n}: test MAE {m['test']['mae'][n]:.4g} {m['units'][n]}, calibrated std "
              f"{m['calibrated_std'][n]:.4g}", file=sys.stderr)
    return 0


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``train`` command."""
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
    p.add_argument("--speed-target", choices=SPEED_TARGETS,
                   help="the control head's speed is an offset from the speed that returns to the expert's cruise "
                   "speed ('cruise', the default: the reference speeds up again after the dCBF has braked) or from "
                   "the measured speed ('hold')")
    p.add_argument("--threads", type=integer(0), default=0, help="torch threads (0: torch's default)")


def check_train_arguments(args) -> str | None:
    """The ``train`` arguments together: a usage error message (a dataset rendered off the driven pose, ``--init``
    lacks a checkpoint), or None."""
    from examples.vehicle.data.card import read_card
    from examples.vehicle.data.config import DatasetConfig
    from examples.vehicle.data.schema import DatasetError

    for data in args.data:
        try:
            config = DatasetConfig.from_dict(read_card(data)["config"])
        except DatasetError:            # no readable dataset: the loader says why
            continue
        if config.renders_off_path:
            return MESSAGES["jitter"].format(data=data, jitter=list(config.pose_jitter))
    if args.init is not None:
        missing = [str(args.init / f"policy_{k}.pt") for k in args.keys if not (args.init / f"policy_{k}.pt").is_file()]
        if missing:
            return MESSAGES["init"].format(init=args.init, missing=missing)
    return None


def run_train(args) -> int:
    """Run the ``train`` command: one policy per ``--keys``, then ``training.json``; returns 0."""
    import torch

    from examples.vehicle.data.loader import load_datasets
    from examples.vehicle.learn.train import TrainConfig, train_policy
    from hocbf._provenance import run_info

    if args.threads:
        torch.set_num_threads(args.threads)
    data = load_datasets(args.data)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"run": run_info(getattr(args, "_command", None), packages=RECORDED_PACKAGES),
               "data": [str(d) for d in args.data]}
    for key in args.keys:
        overrides = {k: v for k, v in (("epochs", args.epochs), ("steps_per_epoch", args.steps_per_epoch),
                                       ("dropout", args.dropout),
                                       ("speed_target", args.speed_target)) if v is not None}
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
