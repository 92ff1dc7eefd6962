"""The ``generate`` command of :mod:`examples.vehicle.cli`:
``python -m examples.vehicle generate --out DIR --episodes N --steps T --seed S --workers W [--executor ray]``."""

from __future__ import annotations

import argparse
import sys

from examples.vehicle.arguments import add_executor_arguments, integer, obstacle_range, output_dir, real
from examples.vehicle.data.config import SIZES, DatasetConfig
from examples.vehicle.sim.scenarios import EGO_SPEED

__all__ = ["add_generate_arguments", "run_generate"]


def add_generate_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``generate`` command."""
    p.add_argument("--out", type=output_dir, required=True, help="dataset directory (resumes if it exists)")
    p.add_argument("--size", choices=sorted(SIZES), default="small",
                   help="preset episodes x steps: " + ", ".join(f"{k} {e}x{t}" for k, (e, t) in SIZES.items()))
    p.add_argument("--episodes", type=integer(1), default=None, help="number of episodes (overrides --size)")
    p.add_argument("--steps", type=integer(1), default=None, help="steps per episode, 0.1 s each (overrides --size)")
    p.add_argument("--seed", type=integer(0), default=0, help="base seed (default 0)")
    p.add_argument("--workers", type=integer(1), default=1, help="parallel shard generators (default 1)")
    add_executor_arguments(p)
    p.add_argument("--shard-episodes", type=integer(1), default=16, help="episodes per shard (default 16)")
    p.add_argument("--obstacle-fraction", type=real(0.0, 1.0, open_high=False), default=0.75,
                   help="fraction of episodes with obstacles; the rest are lane following only (default 0.75)")
    p.add_argument("--obstacles", type=obstacle_range(1), default=1, help="cars per obstacle episode: N or LOW-HIGH")
    p.add_argument("--road", choices=("random", "straight", "s_bend", "mixed"), default="mixed")
    p.add_argument("--image-size", type=integer(4), nargs=2, default=(80, 200), metavar=("H", "W"))
    p.add_argument("--no-randomization", action="store_true", help="nominal images (no domain randomisation)")
    p.add_argument("--nmpc-solver", choices=("fatrop", "ipopt"), default="fatrop")
    p.add_argument("--nmpc-compiled", action=argparse.BooleanOptionalAction, default=False,
                   help="run the NMPC as compiled C (needs a C compiler; --no-nmpc-compiled: CasADi's virtual machine)")
    p.add_argument("--no-compress", action="store_true", help="store shards uncompressed")
    p.add_argument("--action-noise", type=real(0.0), nargs=2, default=(0.0, 0.0), metavar=("JERK", "STEER_ACC"),
                   help="std of AR(1) noise on the expert's applied controls (DART; labels stay the expert's)")
    p.add_argument("--ego-speed", type=real(0.0), nargs=2, default=EGO_SPEED, metavar=("LOW", "HIGH"),
                   help="range of the ego's initial speed, m/s (default %(default)s: about the expert's reference)")
    p.add_argument("--pose-jitter", type=real(0.0), nargs=2, default=(0.0, 0.0), metavar=("D", "MU"),
                   help="render each frame off the driven pose by uniform offsets within +-D m, +-MU rad (labels "
                        "d, mu follow the rendered pose): a dataset for the state estimator only")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_generate(args: argparse.Namespace) -> int:
    """Run the ``generate`` command; prints a summary line, returns 0."""
    from examples.vehicle.data.generate import generate  # the renderer and the NMPC: not for --help

    episodes, steps = SIZES[args.size]
    cfg = DatasetConfig(
        episodes=args.episodes if args.episodes is not None else episodes,
        steps=args.steps if args.steps is not None else steps, seed=args.seed,
        shard_episodes=args.shard_episodes, obstacle_fraction=args.obstacle_fraction,
        n_obstacles=args.obstacles, road=args.road, image_size=tuple(args.image_size),
        randomize=not args.no_randomization, nmpc_solver=args.nmpc_solver, nmpc_compiled=args.nmpc_compiled,
        compress=not args.no_compress, action_noise=tuple(args.action_noise),
        ego_speed=tuple(args.ego_speed), pose_jitter=tuple(args.pose_jitter))
    report = generate(args.out, cfg, workers=args.workers, executor=args.executor, ray_address=args.ray_address,
                      progress=not args.no_progress, command=getattr(args, "_command", None))
    c = report.card["counts"]
    run = report.card["runs"][-1]
    print(f"{args.out}: {c['shards_complete']}/{c['shards_total']} shards, {c['episodes']} episodes, "
          f"{c['images']} images; this run wrote {len(report.generated)} shards ({run['images_generated']} images, "
          f"{run['images_per_s']} images/s) and skipped {len(report.skipped)}", file=sys.stderr)
    return 0
