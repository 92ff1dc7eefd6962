"""Closed-loop evaluation of the vision policies (paper Sec. V-C): crash rate, clearance, lane deviation.

Episodes run in lockstep batches (camera, network and QP batched) and in parallel over local processes
(:func:`~examples.vehicle.sim.pool.process_pool`: they end when the evaluating process dies); every episode depends
only on ``(seed, episode index)``, so results do not depend on the number of workers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from examples.vehicle.data.labels import MASK_WINDOW
from examples.vehicle.sim.metrics import Results
from examples.vehicle.sim.pool import process_pool
from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios

__all__ = ["VARIANT_SPECS", "LANE_MARGIN", "PAPER_TABLE_1", "EpisodeDiagnostics", "evaluate_variant",
           "merge_results", "estimation_errors"]

#: name -> (checkpoint key, policy variant, lane CBF at deployment)
VARIANT_SPECS = {
    "no_dcbf": ("none", "none", False),
    "dcbf": ("dcbf", "dcbf", True),
    "dcbf_gt": ("dcbf", "dcbf_gt", True),
    "dcbf_no_lane": ("dcbf", "dcbf", False),
}
#: Lane tightening (m) on estimated states used by ``evaluate`` and ``demo`` for the shipped policies
#: (:class:`~examples.vehicle.evaluation.vision.VisionController`). Chosen on 50 episodes of scenario seed 2000, not the
#: evaluation seed 1000: 0.25 / 0.35 / 0.45 / 0.55 m ended 24 / 16 / 12 / 14 episodes in a crash or off the lane
#: (reproduce one with ``evaluate --variants dcbf --seed 2000 --episodes 50 --lane-margin 0.45``). The closed-loop
#: estimate of d near the lane edge is biased towards the centre by 0.2-0.3 m
#: (``docs/results/vehicle/vision/ESTIMATE_BIAS.md``).
LANE_MARGIN = 0.45

#: The paper's Table 1 (VISTA, 1000 episodes): crash rate and minimum clearance (m).
PAPER_TABLE_1 = {"no_dcbf": (0.53, 0.43), "dcbf": (0.28, 0.55), "dcbf_gt": (0.03, 0.61)}
ERROR_NAMES = ("d", "mu", "ds", "d_obs")


@dataclass
class EpisodeDiagnostics:
    """Per-episode estimation errors (mean |estimate - truth|, shape (B, 4) for d, mu, ds, d_obs; ds and d_obs
    only while the obstacle is in view) and the penalties along the episode ``(B, T, 2)``."""

    errors: np.ndarray
    penalties: np.ndarray
    ds: np.ndarray

    @staticmethod
    def concat(parts) -> EpisodeDiagnostics:
        fields = ("errors", "penalties", "ds")
        return EpisodeDiagnostics(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def estimation_errors(traj) -> EpisodeDiagnostics:
    """Mean absolute estimation error per episode from the controller extras ``estimates`` and ``truth``."""
    est, truth = traj.extras["estimates"][..., :4], traj.extras["truth"][..., :4]
    present = traj.extras["present_true"] > 0.5
    window = present & (truth[..., 2] >= MASK_WINDOW[0]) & (truth[..., 2] <= MASK_WINDOW[1])
    err = np.abs(est - truth)
    out = np.full((traj.n_episodes, 4), np.nan)
    for j in range(4):
        mask = np.isfinite(err[..., j]) & (window if j >= 2 else True)
        with np.errstate(invalid="ignore"):
            total = np.nansum(np.where(mask, err[..., j], 0), 1)
            out[:, j] = np.where(mask.any(1), total / mask.sum(1).clip(1), np.nan)
    return EpisodeDiagnostics(out, traj.extras["penalties"], truth[..., 2])


def merge_results(parts: list[Results]) -> Results:
    """Concatenate per-episode arrays of several runs of the same controller (status counts add up)."""
    first = parts[0]
    per_episode = Results.PER_EPISODE
    counts: dict = {}
    for p in parts:
        for k, v in p.status_counts.items():
            counts[k] = counts.get(k, 0) + v
    return replace(first, **{k: np.concatenate([getattr(p, k) for p in parts]) for k in per_episode},
                   status_counts=counts, wall_time=sum(p.wall_time for p in parts),
                   deviation_steps=sum(p.deviation_steps for p in parts), total_steps=sum(p.total_steps for p in parts))


def _run_chunk(task):
    import torch

    torch.set_num_threads(1)
    from examples.vehicle.evaluation.vision import VisionController
    from examples.vehicle.learn.train import load_policy
    from examples.vehicle.sim.simulate import simulate

    name, checkpoint, variant, lane_cbf, start, n, steps, seed, batch, lane_margin = task
    controller = VisionController(load_policy(checkpoint, variant, lane_cbf), lane_margin=lane_margin, name=name)
    results, diags = [], []
    for offset in range(0, n, batch):
        scenarios = sample_scenarios(min(batch, n - offset), seed, ScenarioConfig(), start=start + offset)
        traj = simulate(scenarios, controller, steps=steps, progress=False)
        results.append(Results.from_trajectories(traj))
        diags.append(estimation_errors(traj))
    return merge_results(results), EpisodeDiagnostics.concat(diags)


def evaluate_variant(name: str, checkpoint, episodes: int, steps: int = 200, seed: int = 1000,
                     workers: int = 2, batch: int = 50, progress: bool = True,
                     lane_margin: float = 0.0) -> tuple[Results, EpisodeDiagnostics]:
    """Run ``episodes`` closed-loop episodes of variant ``name`` (see :data:`VARIANT_SPECS`).

    Parameters
    ----------
    checkpoint : path
        Policy checkpoint for this variant's training key.
    seed : int
        Scenario seed (the evaluation set; training data used other seeds).
    workers : int
        Local processes; each simulates lockstep batches of ``batch`` episodes.
    lane_margin : float
        Lane-row tightening on estimated states (m, :class:`~examples.vehicle.evaluation.vision.VisionController`).
    """
    from tqdm import tqdm

    if name not in VARIANT_SPECS:
        raise ValueError(f"unknown variant {name!r}; choose from {list(VARIANT_SPECS)}")
    _, variant, lane = VARIANT_SPECS[name]
    chunk = int(np.ceil(episodes / max(1, workers * 2)))
    tasks = [(name, str(checkpoint), variant, lane, s, min(chunk, episodes - s), steps, seed, batch, lane_margin)
             for s in range(0, episodes, chunk)]
    t0 = time.perf_counter()
    if workers <= 1:
        outs = [_run_chunk(t) for t in tqdm(tasks, desc=name, disable=not progress)]
    else:
        with process_pool(workers) as pool:
            outs = list(tqdm(pool.map(_run_chunk, tasks), total=len(tasks), desc=name, disable=not progress))
    results = merge_results([o[0] for o in outs])
    results = replace(results, wall_time=time.perf_counter() - t0, meta={"variant": variant, "lane_cbf": lane,
                                                                         "workers": workers, "seed": seed,
                                                                         "lane_margin": lane_margin})
    return results, EpisodeDiagnostics.concat([o[1] for o in outs])
