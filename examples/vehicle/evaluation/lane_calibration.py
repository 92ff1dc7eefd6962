"""Lane margins on estimated states, calibrated by split conformal prediction on closed-loop tuning episodes.

The lane rows of a variant that reads estimated states keep ``|d_hat| <= LANE_THRESHOLD - margin``. The
calibration bounds the estimator's *edge error* (:func:`~examples.vehicle.evaluation.evaluate.edge_errors`: how
far the estimate of ``d`` fell short of the true ``d`` towards the lane centre, at the worst controlled sample of
an episode with the true ``|d| >= LANE_EDGE``). On ``n`` closed-loop episodes run *with the margin it
certifies*, its bound ``eps`` is the ``ceil((n + 1)(1 - alpha))``-th smallest episode score
(:func:`perception.conformal.calibrate`, one score per episode), so a new episode exchangeable with them (the
same variant, margin and horizon, a scenario drawn the same way) has ``P(edge error <= eps) >= 1 - alpha``
(Vovk, Gammerman and Shafer 2005; Angelopoulos and Bates 2023, Sec. 1). The margin is accepted only if
``margin >= eps + TRUE_LANE_MARGIN``: then, at every controlled sample where the rows kept
``|d_hat| <= LANE_THRESHOLD - margin``, the true ``|d| <= LANE_THRESHOLD - TRUE_LANE_MARGIN`` (1.97 m, the
expert's bound, which the ground-truth rows keep), with that probability per episode.

What this does not cover: the motion between samples (the sample that ends an episode off the lane is never a
controlled one, so it is never scored: the audit reports lane exits beside the coverage), and samples where the
rows did not keep the estimate inside (a relaxed QP, or an estimate that jumped: the audit reports how many
episodes kept it). It makes the lane *barrier* robust to the error in ``d``; the higher-order rows are not
(:class:`hocbf.robust.RobustRows` would tighten each row by the whole state error box, ``mu`` and ``ds`` included,
which for the policy head's closed-loop errors exceeds the rows' values).

:func:`calibrate_lanes` looks for such a margin by rounds on fresh scenario indices of the tuning seed: run at
margin ``m`` (first ``TRUE_LANE_MARGIN``), calibrate ``eps``, accept ``m`` if ``m >= eps + TRUE_LANE_MARGIN``,
otherwise run the next round at ``max(m, eps + TRUE_LANE_MARGIN)``. The margin only grows, so when ``eps`` does
not grow with it a round after the first is accepted with probability ``>= r / (r + 1)`` (its ``eps`` is
exchangeable with the ``r`` before, whose largest set ``m``). A calibration holds for one variant, its policy
and estimator checkpoints (their sha256 are kept) and episodes no longer than it ran; :func:`resolve_margins`
refuses any other use. The file is JSON, read as data and checked field by field (:func:`load_calibrations`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from examples.vehicle.constants import LANE_THRESHOLD
from perception.conformal import ConformalBound, CoverageAudit, audit, calibrate

__all__ = ["FORMAT", "FILENAME", "ALPHA", "ROUNDS", "LaneCalibration", "LaneMargin", "LaneCalibrationError",
           "min_episodes", "calibrate_lane", "calibrate_lanes", "audit_lane", "sha256", "save_calibrations",
           "load_calibrations", "merge_calibrations", "resolve_margins"]

FORMAT = "examples.vehicle.LaneCalibration/2"   #: the ``format`` entry of a calibration file
FILENAME = "lane_calibration.json"              #: the calibration file, beside the policy checkpoints
ALPHA = 0.05    #: per-episode miscoverage of the shipped calibration
ROUNDS = 6      #: calibration rounds before :func:`calibrate_lanes` gives up


class LaneCalibrationError(ValueError):
    """A lane calibration that cannot be made or used (missing, malformed, for other checkpoints, unsettled)."""


@dataclass(frozen=True)
class LaneCalibration:
    """The calibrated lane margin of one variant.

    Attributes
    ----------
    variant, estimator : str
        The variant and its estimator key (:func:`~examples.vehicle.evaluation.evaluate.make_estimator`).
    margin : float
        The lane margin (m) the calibration episodes ran with, the one to deploy.
    eps : float
        The conformal bound of their edge errors (m); ``margin >= eps + sampled_margin``.
    edge, sampled_margin : float
        ``LANE_EDGE`` and ``TRUE_LANE_MARGIN`` (m) of the calibration.
    alpha : float
        Per-episode miscoverage.
    n, rank : int
        Calibration episodes and the rank of ``eps`` among their scores, ``ceil((n + 1)(1 - alpha))``.
    seed, start, steps : int
        The tuning scenario seed, the first scenario index of the calibration episodes and their steps.
    policy_sha256, estimator_sha256 : str
        The checkpoints of the calibration episodes (``estimator_sha256`` empty when the estimator is not the CNN).
    """

    variant: str
    estimator: str
    margin: float
    eps: float
    edge: float
    sampled_margin: float
    alpha: float
    n: int
    rank: int
    seed: int
    start: int
    steps: int
    policy_sha256: str
    estimator_sha256: str

    def bound(self) -> ConformalBound:
        """The calibration as a :class:`perception.ConformalBound` on the edge error (std 1 m)."""
        return ConformalBound(("d",), self.eps, self.alpha, self.n, self.rank, True, float("nan"))


@dataclass(frozen=True)
class LaneMargin:
    """The lane margin a variant deploys: ``value`` (m), where it came from (``"calibrated"``, ``"argument"``,
    ``"truth"`` for true and noisy-true states, ``"no lane rows"``) and its calibration, if any."""

    value: float
    source: str
    calibration: LaneCalibration | None = None


def min_episodes(alpha: float) -> int:
    """The fewest calibration episodes a bound at miscoverage ``alpha`` needs, ``ceil((1 - alpha) / alpha)``."""
    return math.ceil((1 - alpha) / alpha - 1e-12)


def _scores(edge_error) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge errors (n,) as conformal residuals (n, 1), their unit std and one group per episode."""
    e = np.asarray(edge_error, dtype=float).reshape(-1, 1)
    return e, np.ones_like(e), np.arange(e.shape[0])


def calibrate_lane(edge_error, alpha: float) -> ConformalBound:
    """The conformal bound (m) of per-episode edge errors (n,) at miscoverage ``alpha``.

    Raises
    ------
    perception.CalibrationError
        Too few episodes for ``alpha``, or NaN or inf (a NaN estimate near an edge).
    """
    residuals, std, groups = _scores(edge_error)
    return calibrate(residuals, std, alpha, ("d",), groups=groups)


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
        A variant without lane rows on estimated states, too few episodes, or a variant not settled in ``rounds``.
    """
    from examples.vehicle.evaluation.evaluate import (
        ESTIMATED,
        ESTIMATOR,
        LANE_EDGE,
        READS_CNN,
        TRUE_LANE_MARGIN,
        evaluate_variants,
        variant_spec,
    )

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
            eps = calibrate_lane(diags.edge_error, alpha).quantile
            accepted = margins[v] >= eps + TRUE_LANE_MARGIN
            summary = results.summary()
            history.append({"round": r, "variant": v, "start": r * episodes, "margin_m": margins[v], "eps_m": eps,
                            "accepted": accepted,
                            **{k: summary[k] for k in ("crash_rate", "success_rate", "relaxed_fraction")}})
            key = variant_spec(v)[3]
            if accepted:
                calibrations[v] = LaneCalibration(
                    v, key, margins[v], eps, LANE_EDGE, TRUE_LANE_MARGIN, alpha, episodes,
                    math.ceil((episodes + 1) * (1 - alpha)), seed, r * episodes, steps, hashes["policy"],
                    hashes["estimator"] if key in READS_CNN else "")
            else:
                margins[v] = max(margins[v], eps + TRUE_LANE_MARGIN)
    unsettled = [v for v in variants if v not in calibrations]
    if unsettled:
        raise LaneCalibrationError(f"no lane margin settled in {rounds} rounds for {unsettled} (each round's margin "
                                   f"was below its eps + {TRUE_LANE_MARGIN:.2f} m): raise the rounds")
    return calibrations, history


def audit_lane(calibration: LaneCalibration, edge_error, confidence: float = 0.95) -> CoverageAudit:
    """The share of new episodes whose edge error is ``<= eps``, with a Wilson interval and a shift p-value (an
    infinite edge error, a NaN estimate near an edge, counts as outside)."""
    e = np.asarray(edge_error, dtype=float)
    e = np.where(np.isnan(e) | (e > np.finfo(float).max), np.finfo(float).max, e)
    return audit(calibration.bound(), *_scores(e), confidence=confidence)


def sha256(path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_calibrations(path, calibrations: dict[str, LaneCalibration], run: dict) -> Path:
    """Write ``{variant: calibration}`` and the run's provenance as JSON; returns the path."""
    payload = {"format": FORMAT, "run": run, "calibrations": {k: asdict(c) for k, c in calibrations.items()}}
    path = Path(path)
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path


_TYPES = {f.name: f.type for f in fields(LaneCalibration)}


def _entry(path, key: str, raw) -> LaneCalibration:
    from examples.vehicle.evaluation.evaluate import LANE_EDGE, TRUE_LANE_MARGIN, VARIANT_SPECS

    kinds = {"str": str, "float": float, "int": int}
    if not isinstance(raw, dict) or set(raw) != set(_TYPES):
        raise LaneCalibrationError(f"{str(path)!r}: calibration {key!r} must have exactly the fields {sorted(_TYPES)}")
    for name, kind in _TYPES.items():
        value = raw[name]
        ok = (isinstance(value, (int, float)) and math.isfinite(value) if kind == "float" else
              isinstance(value, kinds[kind])) and not isinstance(value, bool)
        if not ok:
            raise LaneCalibrationError(f"{str(path)!r}: calibration {key!r} field {name!r} must be a finite "
                                       f"{kind}, got {value!r}")
    cal = LaneCalibration(**{k: kinds[kind](raw[k]) for k, kind in _TYPES.items()})
    problems = [what for what, bad in (
        ("its variant is not the key", cal.variant != key),
        ("the variant's estimator differs", VARIANT_SPECS.get(key, (None,) * 4)[3] != cal.estimator),
        ("alpha outside (0, 1)", not 0 < cal.alpha < 1),
        ("too few episodes", cal.n < min_episodes(cal.alpha) if 0 < cal.alpha < 1 else True),
        ("a wrong rank", 0 < cal.alpha < 1 and cal.rank != math.ceil((cal.n + 1) * (1 - cal.alpha))),
        ("edge is not LANE_EDGE", cal.edge != LANE_EDGE),
        ("sampled_margin is not TRUE_LANE_MARGIN", cal.sampled_margin != TRUE_LANE_MARGIN),
        ("eps < 0", cal.eps < 0),
        ("margin < eps + sampled_margin", cal.margin < cal.eps + cal.sampled_margin),
        (f"margin >= {LANE_THRESHOLD}", cal.margin >= LANE_THRESHOLD),
        ("steps < 1 or start < 0", cal.steps < 1 or cal.start < 0)) if bad]
    if problems:
        raise LaneCalibrationError(f"{str(path)!r}: calibration {key!r} is inconsistent: {'; '.join(problems)}")
    return cal


def load_calibrations(path) -> dict[str, LaneCalibration]:
    """Read a file of :func:`save_calibrations`: ``{variant: LaneCalibration}``.

    Raises
    ------
    LaneCalibrationError
        A missing or unreadable file, another format, or an entry with missing, extra, ill-typed or inconsistent
        fields (one that does not certify its margin, or was made with other constants than this code's).
    """
    try:
        payload = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LaneCalibrationError(f"{str(path)!r} is not a readable lane calibration file ({exc}); run "
                                   "`python -m examples.vehicle calibrate`") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or not isinstance(
            payload.get("calibrations"), dict):
        raise LaneCalibrationError(f"{str(path)!r} is not a {FORMAT} file")
    return {key: _entry(path, key, raw) for key, raw in payload["calibrations"].items()}


def _matches(cal: LaneCalibration, policy_hash: str, estimator_hash: str) -> bool:
    from examples.vehicle.evaluation.evaluate import READS_CNN

    return cal.policy_sha256 == policy_hash and cal.estimator_sha256 == (
        estimator_hash if cal.estimator in READS_CNN else "")


def merge_calibrations(path, new: dict[str, LaneCalibration], policy, estimator) -> tuple[dict, list[str]]:
    """``new`` and the entries of an existing file ``path`` for other variants that were made with the same
    checkpoints; returns them and the variants of the file that were dropped (other checkpoints)."""
    if not Path(path).exists():
        return dict(new), []
    old = load_calibrations(path)
    hashes = sha256(policy), sha256(estimator)
    kept = {v: c for v, c in old.items() if v not in new and _matches(c, *hashes)}
    return {**kept, **new}, sorted(set(old) - set(new) - set(kept))


def resolve_margins(path, variants, policy, estimator, steps: int) -> dict[str, LaneCalibration]:
    """The calibration of each variant in ``path``, checked against the checkpoints and the horizon.

    Parameters
    ----------
    path : path
        The calibration file.
    variants : sequence of str
        The variants that need a calibrated margin.
    policy, estimator : path
        The dCBF policy checkpoint and the CNN estimator checkpoint of the evaluation.
    steps : int
        The evaluation's steps per episode (at most the calibration's: an episode's edge error is a maximum
        over its steps).

    Raises
    ------
    LaneCalibrationError
        The file is unusable, lacks a variant, was made with other checkpoints or for shorter episodes.
    """
    if not variants:
        return {}
    calibrations = load_calibrations(path)
    hint = "run `python -m examples.vehicle calibrate` on a tuning seed, or pass --lane-margin"
    hashes = sha256(policy), sha256(estimator)
    out = {}
    for variant in variants:
        cal = calibrations.get(variant)
        if cal is None:
            raise LaneCalibrationError(f"{str(path)!r} has no lane calibration for {variant!r}; {hint}")
        if not _matches(cal, *hashes):
            raise LaneCalibrationError(f"the lane calibration of {variant!r} in {str(path)!r} was made with other "
                                       f"checkpoints than {str(policy)!r} and {str(estimator)!r}; {hint}")
        if steps > cal.steps:
            raise LaneCalibrationError(f"the lane calibration of {variant!r} in {str(path)!r} holds for episodes "
                                       f"of at most {cal.steps} steps, not {steps}; {hint}")
        out[variant] = cal
    return out
