"""Closed-loop evaluation of the vision policies (paper Sec. V-C): crash rate, clearance, lane deviation, and
the stricter metrics of :mod:`examples.vehicle.sim.metrics` (contact, success, both lane rules, intervals).

A variant is an (estimator, policy) pair (:data:`VARIANT_SPECS`, :func:`make_estimator`), deployed with one of
the row sets of :data:`DEPLOYMENTS`.

Episodes run in lockstep batches (camera, network and QP batched) and in parallel, in chunks, over local processes
or Ray tasks (:func:`~examples.vehicle.sim.executors.run_tasks`); every episode depends only on
``(seed, episode index)``, so results do not depend on the number of workers or on where they run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from examples.vehicle.constants import LANE_THRESHOLD, TRUE_LANE_MARGIN
from examples.vehicle.data.labels import MASK_WINDOW
from examples.vehicle.evaluation import lane_calibration
from examples.vehicle.evaluation.lane_calibration import (
    ALPHA,
    FILENAME,
    LANE_EDGE,
    ROUNDS,
    LaneCalibration,
    LaneCalibrationError,
    LaneMargin,
    min_episodes,
    resolve_margins,
    sha256,
)
from examples.vehicle.sim.executors import run_tasks
from examples.vehicle.sim.metrics import Results
from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios

__all__ = ["VARIANT_SPECS", "READS_CNN", "ESTIMATED", "ESTIMATOR", "LEARNED_PRESENCE", "TABLE_VARIANTS",
           "VARIANT_CHOICES", "TRUE_LANE_MARGIN", "CALIBRATED_VARIANTS", "DEPLOYMENTS", "EVALUATION_SEED",
           "TUNING_SEED", "FRESH_SEED", "NOISE_LEVELS", "PAPER_TABLE_1", "LANE_EDGE", "EpisodeDiagnostics",
           "edge_errors", "calibrate_lanes", "evaluate_variant", "evaluate_variants", "make_estimator",
           "make_controller", "lane_margins_of", "noisy_variant", "variant_spec", "merge_results", "estimation_errors"]

#: name -> (checkpoint key, policy variant, lane CBF at deployment, estimator key of :func:`make_estimator`,
#: deployment key of :data:`DEPLOYMENTS`)
VARIANT_SPECS = {
    "no_dcbf": ("none", "none", False, "head", "paper"),
    "dcbf": ("dcbf", "dcbf", True, "head", "paper"),
    "dcbf_filtered": ("dcbf", "dcbf", True, "filtered", "paper"),
    "dcbf_gt": ("dcbf", "dcbf_gt", True, "truth", "footprint"),
    "dcbf_no_lane": ("dcbf", "dcbf", False, "head", "paper"),
    "dcbf_footprint": ("dcbf", "dcbf", True, "head", "footprint"),
    "dcbf_gt_paper": ("dcbf", "dcbf_gt", True, "truth", "paper"),
    "dcbf_learned": ("dcbf", "dcbf", True, "learned", "estimated"),
    "dcbf_learned_filtered": ("dcbf", "dcbf", True, "learned_filtered", "estimated"),
}
#: estimator keys that read the CNN state estimator checkpoint (``estimator`` of :func:`make_estimator`)
READS_CNN = ("learned", "learned_filtered")
#: estimator keys whose rows see estimated states: the lane margin of a variant with lane rows on them is
#: calibrated (:mod:`examples.vehicle.evaluation.lane_calibration`)
ESTIMATED = ("head", "filtered", *READS_CNN)
#: the variants whose lane margins ``calibrate`` calibrates by default and the shipped file holds (one per
#: estimator key of :data:`ESTIMATED`); ``dcbf_footprint`` can be calibrated too
CALIBRATED_VARIANTS = ("dcbf", "dcbf_filtered", "dcbf_learned", "dcbf_learned_filtered")
#: the shipped CNN state estimator, the default checkpoint of the ``learned`` estimator keys
#: (``perception.LearnedEstimator.load``), with its held-out metrics in ``metrics.json`` beside it
ESTIMATOR = Path(__file__).resolve().parents[1] / "assets" / "estimator" / "estimator.pt"
#: who says an obstacle is near for the ``learned`` estimators when the CNN estimates ``ds_mask``
#: (:class:`~examples.vehicle.evaluation.estimators.LearnedRows`). On 100 episodes of the tuning seed the CNN
#: alone and "either" had the same outcomes (crash 0.03, success 0.94); "either" is kept because an obstacle
#: is then missed only when both the CNN and the policy's head miss it.
LEARNED_PRESENCE = "either"
#: the variants of Table 1 v2 (``evaluate`` and ``demo`` default)
TABLE_VARIANTS = ("no_dcbf", "dcbf", "dcbf_learned", "dcbf_gt")
EVALUATION_SEED = 1000  #: the scenario seed of Table 1
TUNING_SEED = 2000      #: scenario seed on which every deployment setting was chosen
FRESH_SEED = 3000       #: a scenario seed never used to choose a setting (reported on only)
NOISE_LEVELS = (0.0, 0.5, 1.0, 2.0, 4.0)   #: the noisy-estimator sweep, x estimators.NOISE_UNIT
#: Deployment rows (:class:`~examples.vehicle.evaluation.vision.VisionController` arguments), chosen on the tuning
#: seed. ``footprint``: the footprint row, which guarantees no box overlap, beside a disk that steers. The policy
#: was trained with the paper's 7.9 m disk shifted 5 m; beside the footprint row that disk steers too late (the
#: ego stops behind the obstacle's corner), so it is widened to radius 33 m shifted 30 m (the same 3 m gap
#: beside the obstacle, flatter ends): on 6 episodes x 120 steps ground truth passed 1 / 3 / 3 of 6 with
#: (7.9, 5) / (23.1, 20) / (33, 30). The footprint row keeps 0.02 (barrier units) for the time between samples:
#: without it the continuous-time minimum was -0.004 on 50 tuning episodes. ``paper``: the paper's disk alone.
#: On the policy's own estimates the footprint rows made things worse on 16 tuning episodes (crash 0.69 with the
#: head, 0.50 filtered, against 0.19 / 0.25 with the paper's disk and lane margin 0.45 m).
#: ``estimated``: the paper's disk shifted 5.4 m instead of 5, for the CNN estimator's states. At the obstacle's
#: arc length the paper's disk leaves the ego's centre 2.9 m beside the obstacle's (the two cars touch at 2 m),
#: which with a lane margin of 0.45 m is out of the lane for obstacles at |d| < 1.35 m: the QP relaxed and the ego
#: stopped. The 2.5 m gap was chosen on 50 episodes of the tuning seed with the cruise-speed policies
#: (``dcbf_learned``, lane margin 0.45: crash 0.04 -> 0.08, success 0.36 -> 0.90, relaxed QPs 12 % -> 0.9 %;
#: the footprint deployment on these states: success 0.08), on the previous CNN estimator, and kept for the
#: shipped one (100 tuning episodes: crash 0.03, success 0.94). All of it at the constant 0.45 m lane margin
#: the rows had then, not re-tuned for the calibrated margins.
DEPLOYMENTS = {"footprint": {"obstacle": "both", "disk": (33.0, 30.0), "footprint_offset": 0.02},
               "paper": {"obstacle": "disk", "disk": (7.9, 5.0), "footprint_offset": 0.0},
               "estimated": {"obstacle": "disk", "disk": (7.9, 5.4), "footprint_offset": 0.0}}

#: The paper's Table 1 (VISTA, 1000 episodes): crash rate and minimum clearance (m).
PAPER_TABLE_1 = {"no_dcbf": (0.53, 0.43), "dcbf": (0.28, 0.55), "dcbf_gt": (0.03, 0.61)}
ERROR_NAMES = ("d", "mu", "ds", "d_obs")


@dataclass
class EpisodeDiagnostics:
    """Per-episode estimation errors (mean |estimate - truth|, shape (B, 4) for d, mu, ds, d_obs; ds and d_obs
    only while the obstacle is in view), the penalties along the episode ``(B, T, 2)``, the true ``ds`` ``(B, T)``,
    the worst pull of the ``d`` estimate towards the lane centre near the edges (:func:`edge_errors`, (B,), m)
    and the largest ``|d_hat|`` the rows saw (B,) (m; inf for a NaN estimate)."""

    errors: np.ndarray
    penalties: np.ndarray
    ds: np.ndarray
    edge_error: np.ndarray
    max_abs_d_hat: np.ndarray

    @staticmethod
    def concat(parts) -> EpisodeDiagnostics:
        fields = ("errors", "penalties", "ds", "edge_error", "max_abs_d_hat")
        return EpisodeDiagnostics(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def edge_errors(traj, edge: float = LANE_EDGE) -> np.ndarray:
    """Per episode, how far the estimate of ``d`` fell short of the true ``d`` towards the lane centre at its
    worst step with the true ``|d| >= edge``: ``max_t max(0, sign(d) (d - d_hat))`` (m), shape (B,).

    0 for an episode that never came that near an edge; a step whose estimate is NaN counts as an infinite
    error. Only controlled samples are scored (the sample that ends an episode has no estimate). In an episode
    whose edge error is ``<= eps``, at every sample where the rows kept ``|d_hat| <= LANE_THRESHOLD - m`` the
    true ``|d| <= max(edge, LANE_THRESHOLD - m + eps)``: at a sample with ``|d| >= edge``,
    ``|d| <= sign(d) d_hat + eps <= |d_hat| + eps``.
    """
    d_hat, d = traj.extras["estimates"][..., 0], traj.extras["truth"][..., 0]
    near = np.isfinite(d) & (np.abs(d) >= edge)
    with np.errstate(invalid="ignore"):
        short = np.where(np.isnan(d_hat), np.inf, np.maximum(0.0, np.sign(d) * (d - d_hat)))
    return np.where(near, short, 0.0).max(axis=1)


def estimation_errors(traj) -> EpisodeDiagnostics:
    """Per-episode diagnostics from the controller extras ``estimates`` and ``truth``: mean absolute estimation
    errors, penalties, true ``ds`` and :func:`edge_errors`."""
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
    d_hat = np.where(np.isfinite(truth[..., 0]), est[..., 0], 0.0)          # ended steps: NaN truth
    max_abs_d_hat = np.where(np.isnan(d_hat), np.inf, np.abs(d_hat)).max(axis=1)
    return EpisodeDiagnostics(out, traj.extras["penalties"], truth[..., 2], edge_errors(traj), max_abs_d_hat)


def noisy_variant(level: float) -> str:
    """Name of the noisy-estimator variant at ``level`` x NOISE_UNIT (:func:`make_estimator` key ``noisy:level``)."""
    return f"dcbf_noisy_{level:g}"


#: every variant name the commands accept: :data:`VARIANT_SPECS` and the noisy sweep
VARIANT_CHOICES = (*VARIANT_SPECS, *(noisy_variant(level) for level in NOISE_LEVELS))


def make_estimator(key: str, estimator=ESTIMATOR):
    """The estimator of a variant: ``truth``, ``head``, ``filtered``, ``learned`` (the CNN state estimator
    checkpoint ``estimator``, by default the shipped :data:`ESTIMATOR`; obstacles near by
    :data:`LEARNED_PRESENCE` when it estimates ``ds_mask``, else by the policy's head), ``learned_filtered`` (it,
    fused with the controls by the EKF, its calibrated std the measurement std) or ``noisy:LEVEL``; see
    :mod:`examples.vehicle.evaluation.estimators`."""
    from examples.vehicle.evaluation import estimators
    from perception import GroundTruthEstimator, LearnedEstimator

    if key == "truth":
        return GroundTruthEstimator(estimators.ROW_INPUTS)
    if key == "head":
        return estimators.HeadEstimator()
    if key == "filtered":
        return estimators.FilteredHead()
    if key in READS_CNN:
        cnn = LearnedEstimator.load(estimator)
        rows = estimators.LearnedRows(cnn, LEARNED_PRESENCE if "ds_mask" in cnn.names else "head")
        if key == "learned":
            return rows
        return estimators.FilteredHead(head_std=rows.calibrated_std, source=rows)
    if key.startswith("noisy:"):
        return estimators.noisy(float(key.split(":", 1)[1]))
    raise ValueError(f"unknown estimator key {key!r}; choose truth, head, filtered, learned, learned_filtered or "
                     "noisy:LEVEL")


def variant_spec(name: str):
    """``(checkpoint key, policy variant, lane CBF, estimator key)`` of a variant name (noisy ones included)."""
    if name in VARIANT_SPECS:
        return VARIANT_SPECS[name]
    if name.startswith("dcbf_noisy_"):
        return ("dcbf", "dcbf", True, "noisy:" + name[len("dcbf_noisy_"):], "footprint")
    raise ValueError(f"unknown variant {name!r}; choose from {list(VARIANT_SPECS)} or dcbf_noisy_LEVEL")


def make_controller(name: str, checkpoint, lane_margin: float, estimator=ESTIMATOR):
    """The :class:`~examples.vehicle.evaluation.vision.VisionController` of variant ``name`` (ground truth and
    noisy truth tighten the lanes by :data:`TRUE_LANE_MARGIN`, the others by ``lane_margin`` m; ``estimator``:
    the CNN state estimator checkpoint of the ``learned`` estimators, :func:`make_estimator`)."""
    from examples.vehicle.evaluation.vision import VisionController
    from examples.vehicle.learn.train import load_policy

    _, variant, lane_cbf, key, deployment = variant_spec(name)
    return VisionController(load_policy(checkpoint, variant, lane_cbf), make_estimator(key, estimator),
                            lane_margin=lane_margin if key in ESTIMATED else TRUE_LANE_MARGIN, name=name,
                            **DEPLOYMENTS[deployment])


def lane_margins_of(checkpoints: dict, lane_margin=None, estimator=ESTIMATOR, steps: int = 200) -> dict:
    """The lane margin each variant deploys, a :class:`~examples.vehicle.evaluation.lane_calibration.LaneMargin`.

    True and noisy-true states get :data:`TRUE_LANE_MARGIN`, variants without lane rows none, and the variants
    with lane rows on estimated states ``lane_margin`` or, when it is None, their calibrated margin.

    Parameters
    ----------
    checkpoints : dict of str -> path
        Variant name -> policy checkpoint (as :func:`evaluate_variants`).
    lane_margin : float or None
        One margin (m) for the variants on estimated states, or None: each one's calibration
        (:func:`~examples.vehicle.evaluation.lane_calibration.resolve_margins`, from the ``lane_calibration.json``
        beside its policy checkpoint, made with that policy and ``estimator`` for episodes of ``>= steps``).
    estimator : path
        The CNN state estimator checkpoint of the ``learned`` estimators.
    steps : int
        Steps per episode of the evaluation.

    Raises
    ------
    examples.vehicle.evaluation.lane_calibration.LaneCalibrationError
        ``lane_margin`` is None and a variant on estimated states with lane rows has no usable calibration.
    """
    margins, calibrated = {}, {}
    for name, checkpoint in checkpoints.items():
        _, _, lane, key, _ = variant_spec(name)
        if not lane:
            margins[name] = LaneMargin(0.0, "no lane rows")
        elif key not in ESTIMATED:
            margins[name] = LaneMargin(TRUE_LANE_MARGIN, "truth")
        elif lane_margin is not None:
            margins[name] = LaneMargin(float(lane_margin), "argument")
        else:
            calibrated.setdefault(Path(checkpoint), {})[name] = key
    for checkpoint, variants in calibrated.items():     # one file read and one hash per checkpoint
        for name, cal in resolve_margins(checkpoint.with_name(FILENAME), variants, checkpoint, estimator, steps,
                                         READS_CNN).items():
            margins[name] = LaneMargin(cal.margin, "calibrated", cal)
    return {name: margins[name] for name in checkpoints}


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


def _run_chunk(*task):
    """Simulate one chunk of episodes; ``(Results, EpisodeDiagnostics, Trajectories or None)``.

    The trajectories come back only for a chunk marked ``keep`` (it is simulated as one batch then).
    """
    import torch

    torch.set_num_threads(1)
    from examples.vehicle.sim.simulate import simulate

    name, checkpoint, start, n, steps, seed, batch, lane_margin, keep, estimator = task
    controller = make_controller(name, checkpoint, lane_margin, estimator)
    results, diags, traj = [], [], None
    for offset in range(0, n, n if keep else batch):
        scenarios = sample_scenarios(n if keep else min(batch, n - offset), seed, ScenarioConfig(),
                                     start=start + offset)
        traj = simulate(scenarios, controller, steps=steps, progress=False)
        results.append(Results.from_trajectories(traj))
        diags.append(estimation_errors(traj))
    return merge_results(results), EpisodeDiagnostics.concat(diags), traj if keep else None


def evaluate_variants(checkpoints: dict, episodes: int, steps: int = 200, seed: int = 1000, workers: int = 2,
                      batch: int = 50, progress: bool = True, lane_margin=None, keep: dict | None = None,
                      executor: str = "local", ray_address: str | None = None, estimator=ESTIMATOR, start: int = 0,
                      ) -> dict[str, tuple[Results, EpisodeDiagnostics, object]]:
    """Run ``episodes`` closed-loop episodes of each variant, every variant's chunks in one pool of workers.

    Parameters
    ----------
    checkpoints : dict of str -> path
        Variant name (:data:`VARIANT_SPECS` or :func:`noisy_variant`) -> policy checkpoint of its training key.
    episodes, steps : int
        Episodes per variant (scenario indices ``start .. start + episodes - 1`` of ``seed``) and steps per
        episode.
    seed : int
        Scenario seed (the evaluation set; training data used other seeds).
    workers : int
        Local processes, or the CPUs of a fresh local Ray instance (one pool for all variants, so it starts once);
        each simulates lockstep batches of ``batch`` episodes.
    progress : bool
        One progress bar over the episodes of all variants.
    lane_margin : float, None, or dict of str -> LaneMargin
        Lane-row tightening on estimated states (m, :class:`~examples.vehicle.evaluation.vision.VisionController`):
        one for all variants, None for each variant's calibrated margin (:func:`lane_margins_of`), or the
        margins themselves; true and noisy-true states get :data:`TRUE_LANE_MARGIN`.
    keep : dict of str -> int, optional
        Variant -> number of its first episodes whose trajectories are returned (for figures: they are the
        evaluated episodes themselves, counted like the table).
    executor : {"local", "ray"}
        Where the chunks run (:func:`~examples.vehicle.sim.executors.run_tasks`): the results are the same.
    ray_address : str, optional
        The Ray cluster to join (``executor="ray"``); None starts a fresh local instance.
    estimator : path
        The CNN state estimator checkpoint of the ``learned`` estimators (default the shipped :data:`ESTIMATOR`).
    start : int
        The first scenario index.

    Returns
    -------
    dict of str -> (Results, EpisodeDiagnostics, Trajectories or None)
        ``Results.wall_time`` is the simulation time summed over the variant's chunks (worker seconds).
    """
    from tqdm import tqdm

    keep = keep or {}
    margins = lane_margin if isinstance(lane_margin, dict) else lane_margins_of(checkpoints, lane_margin,
                                                                                  estimator, steps)
    chunk = int(np.ceil(episodes / max(1, workers * 2)))
    tasks = []
    for name, checkpoint in checkpoints.items():
        first = min(keep.get(name, 0), episodes)
        if first:
            tasks.append((name, str(checkpoint), start, first, steps, seed, batch, margins[name].value, True,
                          str(estimator)))
        tasks += [(name, str(checkpoint), start + s, min(chunk, episodes - s), steps, seed, batch,
                   margins[name].value, False, str(estimator)) for s in range(first, episodes, chunk)]
    outs = {}
    with tqdm(total=episodes * len(checkpoints), desc="evaluate", unit="episode", disable=not progress) as bar:
        for i, out in run_tasks(_run_chunk, tasks, workers=workers, executor=executor, address=ray_address):
            outs[tasks[i][:3]] = out
            bar.update(tasks[i][3])
    evaluated = {}
    for name in checkpoints:
        parts = [outs[t[:3]] for t in tasks if t[0] == name]
        _, variant, lane, key, deployment = variant_spec(name)
        margin = margins[name]
        meta = {"variant": variant, "lane_cbf": lane, "estimator": key, "workers": workers,
                "executor": executor, "seed": seed,
                **({"estimator_checkpoint": str(estimator)} if key in READS_CNN else {}),
                "lane_margin": margin.value, "lane_margin_source": margin.source,
                **({"lane_calibration": asdict(margin.calibration)} if margin.calibration else {}),
                "first_episode": start,
                "deployment": {"name": deployment, **DEPLOYMENTS[deployment]}}
        results = replace(merge_results([p[0] for p in parts]), meta=meta)
        kept = parts[0][2] if keep.get(name) else None
        evaluated[name] = (results, EpisodeDiagnostics.concat([p[1] for p in parts]), kept)
    return evaluated


def calibrate_lanes(checkpoints, variants, episodes: int, seed: int, alpha: float = ALPHA, rounds: int = ROUNDS,
                    workers: int = 2, estimator=None, steps: int = 200,
                    progress: bool = True) -> tuple[dict[str, LaneCalibration], list[dict]]:
    """Calibrate the lane margin of each variant on closed-loop episodes of the tuning ``seed``.

    Round ``r`` runs the unsettled variants on scenario indices ``r * episodes .. (r + 1) * episodes - 1`` at
    their margin ``m`` (round 0: ``TRUE_LANE_MARGIN``) and calibrates ``eps`` on their edge errors; ``m`` is
    accepted if ``m >= eps + TRUE_LANE_MARGIN``, else the next round runs at ``max(m, eps + TRUE_LANE_MARGIN)``.

    Parameters
    ----------
    checkpoints : path
        Directory with ``policy_dcbf.pt``.
    variants : sequence of str
        Variants with lane rows on estimated states (e.g. ``CALIBRATED_VARIANTS``).
    episodes, steps : int
        Episodes per round (``>= min_episodes(alpha)``) and their steps.
    seed : int
        The tuning scenario seed.
    alpha : float
        Per-episode miscoverage.
    rounds : int
        Rounds before giving up, >= 1.
    workers : int
        Local worker processes.
    estimator : path, optional
        The CNN state estimator checkpoint (default the shipped one).

    Returns
    -------
    calibrations : dict of str -> LaneCalibration
        Variant -> its accepted calibration.
    history : list of dict
        Per round and variant: the margin it ran at, ``eps``, whether it was accepted, and the round's crash,
        success and relaxed-QP rates.

    Raises
    ------
    LaneCalibrationError
        A variant without lane rows on estimated states, too few episodes, a bound that leaves no lane, or a
        variant not settled in ``rounds``.
    """
    estimator = ESTIMATOR if estimator is None else estimator
    policy = Path(checkpoints) / "policy_dcbf.pt"
    for v in variants:
        if variant_spec(v)[3] not in ESTIMATED or not variant_spec(v)[2]:
            raise LaneCalibrationError(f"variant {v!r} has no lane rows on estimated states")
    if episodes < min_episodes(alpha) or rounds < 1:
        raise LaneCalibrationError(f"alpha = {alpha} needs >= {min_episodes(alpha)} episodes per round and at least "
                                   f"one round, got {episodes} and {rounds}")
    hashes = {"policy": sha256(policy), "estimator": sha256(estimator)}
    margins = dict.fromkeys(variants, TRUE_LANE_MARGIN)
    history, calibrations = [], {}
    for r in range(rounds):
        todo = [v for v in variants if v not in calibrations]
        if not todo:
            break
        given = {v: LaneMargin(margins[v], "calibration round") for v in todo}
        evaluated = evaluate_variants(dict.fromkeys(todo, policy), episodes, steps, seed, workers, progress=progress,
                                      lane_margin=given, estimator=estimator, start=r * episodes)
        for v in todo:
            results, diags, _ = evaluated[v]
            bound = lane_calibration.calibrate_lane(diags.edge_error, alpha)
            eps = bound.quantile
            accepted = margins[v] >= eps + TRUE_LANE_MARGIN
            summary = results.summary()
            history.append({"round": r, "variant": v, "start": r * episodes, "margin_m": margins[v], "eps_m": eps,
                            "accepted": accepted,
                            **{k: summary[k] for k in ("crash_rate", "success_rate", "relaxed_fraction")}})
            key = variant_spec(v)[3]
            if accepted:
                calibrations[v] = LaneCalibration(
                    v, key, margins[v], eps, LANE_EDGE, TRUE_LANE_MARGIN, alpha, bound.n, bound.rank, seed,
                    r * episodes, steps, hashes["policy"], hashes["estimator"] if key in READS_CNN else "")
            elif eps + TRUE_LANE_MARGIN >= LANE_THRESHOLD:
                raise LaneCalibrationError(f"{v!r}: the edge error bound {eps:.3f} m of round {r} leaves no lane "
                                           f"(a margin >= {LANE_THRESHOLD} m): its estimates are too poor to "
                                           "deploy lane rows on")
            else:
                margins[v] = max(margins[v], eps + TRUE_LANE_MARGIN)
    unsettled = [v for v in variants if v not in calibrations]
    if unsettled:
        raise LaneCalibrationError(f"no lane margin settled in {rounds} rounds for {unsettled} (each round's margin "
                                   f"was below its eps + {TRUE_LANE_MARGIN:.2f} m): raise the rounds")
    return calibrations, history


def evaluate_variant(name: str, checkpoint, episodes: int, steps: int = 200, seed: int = 1000,
                     workers: int = 2, batch: int = 50, progress: bool = True,
                     lane_margin=None) -> tuple[Results, EpisodeDiagnostics]:
    """Run ``episodes`` closed-loop episodes of variant ``name``: :func:`evaluate_variants` for one variant.

    Parameters
    ----------
    name : str
        A variant of :data:`VARIANT_SPECS` or :func:`noisy_variant`.
    checkpoint : path
        Policy checkpoint for this variant's training key.
    episodes, steps, seed, workers, batch, progress, lane_margin
        As in :func:`evaluate_variants`.
    """
    results, diags, _ = evaluate_variants({name: checkpoint}, episodes, steps, seed, workers, batch, progress,
                                          lane_margin)[name]
    return results, diags
