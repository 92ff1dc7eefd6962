"""Lane margins on estimated states, calibrated by split conformal prediction on closed-loop tuning episodes.

The lane rows of a variant that reads estimated states keep ``|d_hat| <= LANE_THRESHOLD - margin``. The
calibration bounds the estimator's *edge error* (:func:`~examples.vehicle.evaluation.evaluate.edge_errors`: how
far the estimate of ``d`` fell short of the true ``d`` towards the lane centre, at the worst controlled sample of
an episode with the true ``|d| >= LANE_EDGE``). On ``n`` closed-loop episodes run *with the margin it
certifies*, its bound ``eps`` is the ``ceil((n + 1)(1 - alpha))``-th smallest episode score
(:func:`perception.conformal.calibrate`, one score per episode), so a new episode exchangeable with them (the
same variant, margin and horizon, a scenario drawn the same way) has ``P(edge error <= eps) >= 1 - alpha``
(Vovk, Gammerman and Shafer 2005; Angelopoulos and Bates 2023, Sec. 1). That probability is marginal: over
the calibration episodes and the new one together; for one fixed calibration the coverage is
``Beta(rank, n + 1 - rank)``-distributed and below ``1 - alpha`` about half the time at ``n = 200``. The
margin is accepted only if ``margin >= eps + TRUE_LANE_MARGIN``: then, at every controlled sample where
``|d_hat| <= LANE_THRESHOLD - margin``, the true ``|d| <= LANE_THRESHOLD - TRUE_LANE_MARGIN`` (1.97 m, the
expert's bound, which the ground-truth rows keep), with that probability per episode.

What this does not cover: the motion between samples (the sample that ends an episode off the lane is never a
controlled one, so it is never scored: the audit reports lane exits beside the coverage), and samples where the
rows did not keep the estimate inside (a relaxed QP, or an estimate that jumped: the audit reports how many
episodes kept it). It bounds the lane *barrier*'s error in ``d``; the higher-order rows are not made robust
(:class:`hocbf.robust.RobustRows` would tighten each row by the whole state error box, ``mu`` and ``ds`` included,
which for the policy head's closed-loop errors exceeds the rows' values).

:func:`examples.vehicle.evaluation.evaluate.calibrate_lanes` looks for such a margin by rounds on fresh
scenario indices of the tuning seed: run at margin ``m`` (first ``TRUE_LANE_MARGIN``), calibrate ``eps``,
accept ``m`` if ``m >= eps + TRUE_LANE_MARGIN``, otherwise run the next round at
``max(m, eps + TRUE_LANE_MARGIN)``. The margin only grows, so when ``eps`` is stochastically non-increasing in
the margin, round ``r >= 1`` is accepted with probability ``>= r / (r + 1)``.
Accepting the first round that passes is a selection the statement above does not account for (a margin
whose coverage is a little below ``1 - alpha`` can pass one round by chance); the audit on new episodes is the
check. A calibration holds for one variant, its policy and estimator checkpoints (their sha256 are kept) and
episodes no longer than it ran, which :func:`resolve_margins` checks; a change of the deployment rows, the
presence rule or the scenario distribution is not detected: calibrate again after one. The file is JSON, read
as data and checked field by field (:func:`load_calibrations`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from examples.vehicle.constants import LANE_THRESHOLD, TRUE_LANE_MARGIN
from perception.conformal import ConformalBound, CoverageAudit, audit, calibrate

__all__ = ["FORMAT", "FILENAME", "ALPHA", "ROUNDS", "LANE_EDGE", "LaneCalibration", "LaneMargin",
           "LaneCalibrationError", "min_episodes", "calibrate_lane", "audit_lane", "sha256", "save_calibrations",
           "load_calibrations", "merge_calibrations", "resolve_margins"]

FORMAT = "examples.vehicle.LaneCalibration/2"   #: the ``format`` entry of a calibration file
FILENAME = "lane_calibration.json"              #: the calibration file, beside the policy checkpoints
ALPHA = 0.05    #: per-episode miscoverage of the shipped calibration
ROUNDS = 6      #: calibration rounds before ``calibrate_lanes`` gives up
#: |d| (m) from which the lane rows' estimation error is calibrated
#: (:func:`~examples.vehicle.evaluation.evaluate.edge_errors`): the samples nearer the centre are inside the
#: expert's bound without one
LANE_EDGE = 1.4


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


def _rank(n: int, alpha: float) -> int:
    """The rank of the conformal bound among ``n`` scores, ``ceil((n + 1)(1 - alpha))``."""
    return math.ceil((n + 1) * (1 - alpha))


def min_episodes(alpha: float) -> int:
    """The fewest calibration episodes a bound at miscoverage ``alpha`` needs (``rank <= n``, about
    ``(1 - alpha) / alpha``), by the rank :func:`perception.conformal.calibrate` uses."""
    n = max(1, math.floor((1 - alpha) / alpha) - 1)
    while _rank(n, alpha) > n:
        n += 1
    return n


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
    alpha_ok = 0 < cal.alpha < 1
    problems = [what for what, bad in (
        ("its variant is not the key", cal.variant != key),
        ("alpha outside (0, 1)", not alpha_ok),
        ("too few episodes or a wrong rank", alpha_ok and not cal.rank == _rank(cal.n, cal.alpha) <= cal.n),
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


def _matches(cal: LaneCalibration, policy_hash: str, estimator_hash: str, reads_cnn) -> bool:
    """Made with these checkpoints (the CNN's only when ``cal.estimator`` is in ``reads_cnn``)."""
    return cal.policy_sha256 == policy_hash and cal.estimator_sha256 == (
        estimator_hash if cal.estimator in reads_cnn else "")


def merge_calibrations(path, new: dict[str, LaneCalibration], policy, estimator,
                       reads_cnn) -> tuple[dict, list[str]]:
    """``new`` and the entries of an existing file ``path`` for other variants that were made with the same
    checkpoints (``reads_cnn``: the estimator keys that read the CNN checkpoint ``estimator``); returns them and
    the variants of the file that were dropped (other checkpoints)."""
    if not Path(path).exists():
        return dict(new), []
    old = load_calibrations(path)
    hashes = sha256(policy), sha256(estimator)
    kept = {v: c for v, c in old.items() if v not in new and _matches(c, *hashes, reads_cnn)}
    return {**kept, **new}, sorted(set(old) - set(new) - set(kept))


def resolve_margins(path, variants: dict, policy, estimator, steps: int, reads_cnn) -> dict[str, LaneCalibration]:
    """The calibration of each variant in ``path``, checked against its estimator, the checkpoints and the horizon.

    Parameters
    ----------
    path : path
        The calibration file.
    variants : dict of str -> str
        The variants that need a calibrated margin and their estimator keys.
    policy, estimator : path
        The dCBF policy checkpoint and the CNN estimator checkpoint of the evaluation.
    steps : int
        The evaluation's steps per episode (at most the calibration's: an episode's edge error is a maximum
        over its steps).
    reads_cnn : collection of str
        The estimator keys that read the CNN checkpoint ``estimator``.

    Raises
    ------
    LaneCalibrationError
        The file is unusable, lacks a variant, was made for another estimator, with other checkpoints or for
        shorter episodes.
    """
    if not variants:
        return {}
    calibrations = load_calibrations(path)
    hint = "run `python -m examples.vehicle calibrate` on a tuning seed, or pass --lane-margin"
    hashes = sha256(policy), sha256(estimator)
    out = {}
    for variant, key in variants.items():
        cal = calibrations.get(variant)
        if cal is None:
            raise LaneCalibrationError(f"{str(path)!r} has no lane calibration for {variant!r}; {hint}")
        if cal.estimator != key:
            raise LaneCalibrationError(f"the lane calibration of {variant!r} in {str(path)!r} is for the estimator "
                                       f"{cal.estimator!r}, the variant reads {key!r}; {hint}")
        if not _matches(cal, *hashes, reads_cnn):
            raise LaneCalibrationError(f"the lane calibration of {variant!r} in {str(path)!r} was made with other "
                                       f"checkpoints than {str(policy)!r} and {str(estimator)!r}; {hint}")
        if steps > cal.steps:
            raise LaneCalibrationError(f"the lane calibration of {variant!r} in {str(path)!r} holds for episodes "
                                       f"of at most {cal.steps} steps, not {steps}; {hint}")
        out[variant] = cal
    return out
