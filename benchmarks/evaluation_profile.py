"""Where the closed-loop evaluation of the vision policies spends its time, and what Table 1 costs at paper scale.

Each variant of Table 1 (:data:`examples.vehicle.evaluation.evaluate.TABLE_VARIANTS`) runs ``--episodes``
lockstep episodes of ``--steps`` steps on one process (one torch thread) under ``cProfile`` with the process CPU
clock as its timer (robust to other jobs on the shared cores), the shipped checkpoints and the deployment of
``evaluate``. Stages are the cumulative times of the functions that do them (the camera's ``render``, the policy
network, the estimator, the deployment QP, the simulator's integration, the between-samples and end checks, the
metrics); the remainder is the controller's and the loop's own work.

From the measured CPU seconds per episode it projects Table 1 (4 variants x 1000 episodes x 200 steps) on
``--cores`` processes, and it measures the network's floor: the multiply-adds of its convolutions per frame
(counted from the module) against the throughput of the same convolutions on a batch of frames.

Writes ``docs/results/vehicle/vision/PROFILE.md`` (``--out`` elsewhere). Reproduce::

    python -m benchmarks.evaluation_profile                 # ~4 min on one core
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import torch

from hocbf._provenance import command_line, markdown_lines, run_info

OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "vehicle" / "vision" / "PROFILE.md"

#: stage -> (file suffix, function name) whose cumulative time is the stage's
STAGES = {
    "camera rendering": ("camera/renderer.py", "render"),
    "policy network": ("learn/policy.py", "heads"),
    "estimator": ("evaluation/vision.py", "_estimate"),
    "deployment QP (filter_batch)": ("hocbf/filter.py", "filter_batch"),
    "integration (RK4)": ("sim/simulate.py", "__call__"),
    "between-samples checks (1 ms)": ("sim/simulate.py", "_check_between"),
    "end checks (overlap, clearance)": ("sim/simulate.py", "_check_ends"),
    "metrics": ("sim/metrics.py", "from_trajectories"),
}
TABLE_EPISODES, TABLE_STEPS = 1000, 200


def _cumulative(stats: pstats.Stats, suffix: str, name: str) -> float:
    """Cumulative seconds of the functions ``name`` defined in a file ending in ``suffix``."""
    return sum(row[3] for (path, _, fn), row in stats.stats.items() if fn == name and path.endswith(suffix))


def profile_variant(name: str, episodes: int, steps: int, seed: int) -> dict:
    """One variant's stages (CPU seconds) over ``episodes`` x ``steps``, and its CPU and wall time unprofiled."""
    from examples.vehicle.evaluation.commands import ASSETS
    from examples.vehicle.evaluation.evaluate import lane_margins_of, make_controller, variant_spec
    from examples.vehicle.sim.metrics import Results
    from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios
    from examples.vehicle.sim.simulate import simulate

    checkpoint = ASSETS / f"policy_{variant_spec(name)[0]}.pt"
    scenarios = sample_scenarios(episodes, seed, ScenarioConfig())
    c0 = time.process_time()
    margin = lane_margins_of({name: checkpoint}, steps=steps)[name].value   # the calibrated one, as evaluate deploys
    controller = make_controller(name, checkpoint, margin)           # once per chunk of episodes in evaluate
    setup = time.process_time() - c0

    def run():
        traj = simulate(scenarios, controller, steps=steps)
        Results.from_trajectories(traj)
        return int(traj.end_step.sum())                                  # frames rendered: until each episode ends

    c0, t0 = time.process_time(), time.perf_counter()
    rendered = run()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    profiler = cProfile.Profile(time.process_time)
    profiler.runcall(run)
    stats = pstats.Stats(profiler)
    total = sum(row[2] for row in stats.stats.values())          # own times add up to the profiled total
    stages = {stage: _cumulative(stats, *where) for stage, where in STAGES.items()}
    return {"name": name, "cpu": cpu, "wall": wall, "profiled": total, "stages": stages,
            "frames": episodes * steps, "rendered": rendered, "setup": setup}


def network_floor(batch: int = 50, repeats: int = 5) -> dict:
    """Multiply-adds of the policy's convolutions per 80 x 200 frame and the seconds per frame of its encoder."""
    from examples.vehicle.evaluation.commands import ASSETS
    from examples.vehicle.learn.train import load_policy

    policy = load_policy(ASSETS / "policy_dcbf.pt", "dcbf", True).eval()
    encoder = policy.trunk.encoder
    frames = torch.rand(batch, 3, 80, 200)
    macs, x = 0, frames[:1]
    with torch.inference_mode():
        for layer in encoder:
            y = layer(x)
            if isinstance(layer, torch.nn.Conv2d):
                k = layer.kernel_size[0] * layer.kernel_size[1] * layer.in_channels // layer.groups
                macs += y[0].numel() * k
            x = y
        encoder(frames)
        times = []
        for _ in range(repeats):
            c0 = time.process_time()
            policy.trunk.features(frames)
            times.append(time.process_time() - c0)
    per_frame = sorted(times)[repeats // 2] / batch
    return {"macs": macs, "per_frame": per_frame, "gflops": 2 * macs / per_frame / 1e9, "batch": batch}


def report(rows: list[dict], floor: dict, args, command: str) -> str:
    nominal = TABLE_EPISODES * TABLE_STEPS                              # frames of one variant, episodes not ended
    table_cpu = sum(r["cpu"] / r["frames"] for r in rows) * nominal
    rendered = sum(r["rendered"] / r["frames"] for r in rows) * nominal  # the frames the episodes last
    lines = [
        "# Where the closed-loop evaluation spends its time",
        "",
        "Produced by `benchmarks/evaluation_profile.py`; do not edit by hand.",
        "",
        *markdown_lines(run_info(command, packages=("numpy", "torch", "cv2", "casadi", "shapely"))),
        f"- each variant: {args.episodes} lockstep episodes x {args.steps} steps of scenario seed {args.seed} on one "
        "process (torch 1 thread), the shipped checkpoints and `evaluate`'s deployment; stages from `cProfile` on "
        "the process CPU clock, CPU and wall times from a second, unprofiled run, both after the controller is "
        "built (its set-up, once per chunk of episodes in `evaluate`, is its own column); \"rest\" is the "
        "controller's and the loop's own work (scenes, true fields, tensors, bookkeeping)",
        "",
        "## Stages (share of the profiled CPU time)",
        "",
        "CPU and wall ms per frame of the episodes' nominal length (episodes that end early, in a crash or off the "
        "lane, render no more frames; the share of frames rendered is its own column).",
        "",
        "| variant | CPU ms / frame | wall ms / frame | frames rendered | controller set-up (CPU s) | "
        + " | ".join(STAGES) + " | rest |",
        "|---|---:|---:|---:|---:|" + "---:|" * (len(STAGES) + 1),
    ]
    for r in rows:
        shares = [r["stages"][s] / r["profiled"] for s in STAGES]
        rest = 1.0 - sum(shares)                        # the stages are disjoint calls
        lines.append(f"| {r['name']} | {r['cpu'] / r['frames'] * 1e3:.2f} | {r['wall'] / r['frames'] * 1e3:.2f} | "
                     f"{100 * r['rendered'] / r['frames']:.0f} % | {r['setup']:.1f} | "
                     + " | ".join(f"{100 * s:.0f} %" for s in shares) + f" | {100 * rest:.0f} % |")
    lines += [
        "",
        "## Table 1 at paper scale",
        "",
        f"- 4 variants x {TABLE_EPISODES} episodes x {TABLE_STEPS} steps = "
        f"{4 * TABLE_EPISODES * TABLE_STEPS:,} frames: **{table_cpu / 60:.0f} CPU minutes**, "
        f"{table_cpu / 60 / args.cores:.0f} min wall on {args.cores} processes (the CPU times above, scaled; "
        "the evaluation's chunks are independent, so it divides by the processes up to the number of cores)",
        f"- the policy network's floor, timed on its own (no profiler): the encoder's convolutions are "
        f"{floor['macs'] / 1e6:.1f} M multiply-adds per 80 x 200 frame and run at {floor['per_frame'] * 1e3:.2f} ms "
        f"per frame on a batch of {floor['batch']} ({floor['gflops']:.0f} GFLOP/s on one core of this machine), so "
        f"the {rendered:,.0f} frames Table 1 renders (the share above) need "
        f"{rendered * floor['per_frame'] / 60 / args.cores:.1f} min on {args.cores} cores for the encoder alone",
        "- the stage shares are of the profiled run: cProfile's per-call cost weighs on the stages made of many "
        "Python calls (the rendering) more than on those spent in compiled code (the convolutions), so the "
        "network's share of the unprofiled time is larger than its column says",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    from examples.vehicle.evaluation.evaluate import TABLE_VARIANTS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="lockstep episodes per variant")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=2000, help="scenario seed (default: the tuning seed)")
    parser.add_argument("--variants", default=",".join(TABLE_VARIANTS))
    parser.add_argument("--cores", type=int, default=2, help="processes of the Table 1 projection")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for name in args.variants.split(","):
        rows.append(profile_variant(name, args.episodes, args.steps, args.seed))
        print(f"{name}: {rows[-1]['cpu']:.1f} s CPU", file=sys.stderr, flush=True)
    text = report(rows, network_floor(), args, command_line("python -m benchmarks.evaluation_profile", argv))
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
