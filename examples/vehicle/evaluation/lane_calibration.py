"""Lane margins on estimated states, calibrated by split conformal prediction on closed-loop tuning episodes.

The lane rows of a variant that reads estimated states keep ``|d_hat| <= LANE_THRESHOLD - margin``. The margin
has two parts:

- the measurement part ``eps``: the conformal bound of the estimator's edge error
  (:func:`~examples.vehicle.evaluation.evaluate.edge_errors`: how far the estimate of ``d`` fell short of the
  true ``d`` towards the lane centre, at the worst step of an episode with the true ``|d| >= LANE_EDGE``).
  Calibrated on ``n`` closed-loop episodes of a tuning seed, it is the ``ceil((n + 1)(1 - alpha))``-th smallest
  episode score (:func:`perception.conformal.calibrate`, one score per episode), so on a new episode
  exchangeable with them ``P(edge error <= eps) >= 1 - alpha`` (Vovk, Gammerman and Shafer 2005; Angelopoulos
  and Bates 2023, Sec. 1). Where the rows keep ``|d_hat| <= LANE_THRESHOLD - margin`` at every sample, the
  true ``|d| < LANE_THRESHOLD`` then holds at every sample of the episode, with that probability;
- the sampled-data part :data:`~examples.vehicle.evaluation.evaluate.TRUE_LANE_MARGIN`, which the ground-truth
  rows keep for the held control between samples.

This makes the lane *barrier* ``LANE_THRESHOLD - |d|`` measurement-robust; the higher-order rows themselves are
not (:class:`hocbf.robust.RobustRows` would tighten each row by the whole state error box, ``mu`` and ``ds``
included, which for the policy head's closed-loop errors exceeds the rows' values).

Episodes under a new margin are not exchangeable with those that calibrated it (the controller changes the
states it visits), so :func:`calibrate_lanes` iterates (deploy, calibrate, deploy the new margin) and
``evaluate`` audits the coverage on its own episodes (:func:`audit_lane`, a Wilson interval and a p-value
for a distribution shift).

A calibration holds for one estimator and the policy that drove the episodes: the file keeps the sha256 of both
checkpoints, and :func:`lane_margins` refuses a calibration whose checkpoints differ. The file is JSON, read
as data and checked field by field (:func:`load_calibrations`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from examples.vehicle.constants import LANE_THRESHOLD
from perception.conformal import ConformalBound, CoverageAudit, audit, calibrate
from perception.errors import CalibrationError

__all__ = ["FORMAT", "FILENAME", "ALPHA", "LaneCalibration", "LaneCalibrationError", "calibrate_lane",
           "calibrate_lanes", "audit_lane", "sha256", "save_calibrations", "load_calibrations", "lane_margins"]

FORMAT = "examples.vehicle.LaneCalibration/1"   #: the ``format`` entry of a calibration file
FILENAME = "lane_calibration.json"              #: the calibration file, beside the policy checkpoints
ALPHA = 0.05    #: per-episode miscoverage of the shipped calibration (chosen on the tuning seed only)


class LaneCalibrationError(ValueError):
    """A lane calibration file that cannot be used (missing, malformed, or for other checkpoints)."""


@dataclass(frozen=True)
class LaneCalibration:
    """The calibrated lane margin of one estimator key.

    Attributes
    ----------
    estimator : str
        The estimator key (:func:`~examples.vehicle.evaluation.evaluate.make_estimator`).
    variant : str
        The variant whose closed-loop episodes calibrated it.
    eps : float
        The conformal bound of the edge error (m).
    edge : float
        The true ``|d|`` (m) from which edge errors were scored.
    sampled_margin : float
        The sampled-data part of the margin (m).
    alpha, n, rank : float, int, int
        Miscoverage per episode, calibration episodes, rank of ``eps`` among their scores.
    seed : int
        The tuning scenario seed of the calibration episodes.
    deployed_margin : float
        The lane margin deployed in the calibration episodes (m).
    policy_sha256, estimator_sha256 : str
        The checkpoints of the calibration episodes (``estimator_sha256`` empty when the policy's head estimates).
    """

    estimator: str
    variant: str
    eps: float
    edge: float
    sampled_margin: float
    alpha: float
    n: int
    rank: int
    seed: int
    deployed_margin: float
    policy_sha256: str
    estimator_sha256: str

    @property
    def margin(self) -> float:
        """The deployed lane margin ``eps + sampled_margin`` (m)."""
        return self.eps + self.sampled_margin

    def bound(self) -> ConformalBound:
        """The calibration as a :class:`perception.ConformalBound` on the edge error (std 1 m)."""
        return ConformalBound(("d",), self.eps, self.alpha, self.n, self.rank, True, float("nan"))


def _scores(edge_error) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge errors (n,) as conformal residuals (n, 1), their unit std and one group per episode."""
    e = np.asarray(edge_error, dtype=float).reshape(-1, 1)
    return e, np.ones_like(e), np.arange(e.shape[0])


def calibrate_lane(edge_error, alpha: float, edge: float) -> ConformalBound:
    """The conformal bound (m) of per-episode edge errors (n,) at miscoverage ``alpha``, scored from ``edge`` (m).

    Raises
    ------
    perception.CalibrationError
        Too few episodes for ``alpha``, NaN or inf (a NaN estimate near an edge), or ``edge > LANE_THRESHOLD``
        (the scored steps would miss those that leave the lane).
    """
    if not 0 <= edge <= LANE_THRESHOLD:
        raise CalibrationError(f"edge must lie in [0, {LANE_THRESHOLD}] m, got {edge}")
    residuals, std, groups = _scores(edge_error)
    return calibrate(residuals, std, alpha, ("d",), groups=groups)


def calibrate_lanes(checkpoints, variants, episodes: int, seed: int, alpha: float = ALPHA, iterations: int = 2,
                    start_margin: float | None = None, workers: int = 2, estimator=None, steps: int = 200,
                    progress: bool = True) -> tuple[dict[str, LaneCalibration], list[dict]]:
    """Calibrate the lane margin of each variant's estimator on ``episodes`` closed-loop episodes of ``seed``.

    Each iteration runs the variants with the current margins, then calibrates each estimator's bound on their
    edge errors; the next iteration deploys ``eps + TRUE_LANE_MARGIN``.

    Parameters
    ----------
    checkpoints : path
        Directory with ``policy_dcbf.pt``.
    variants : sequence of str
        Variants with lane rows on estimated states, one per estimator key (e.g. ``CALIBRATED_VARIANTS``).
    episodes, seed, steps : int
        Calibration episodes (scenario indices ``0 .. episodes - 1`` of the tuning ``seed``) and their length.
    alpha : float
        Per-episode miscoverage.
    iterations : int
        Calibrate-and-deploy rounds, >= 1.
    start_margin : float, optional
        The margin (m) of the first round (default ``TRUE_LANE_MARGIN``: no measurement part).
    workers : int
        Local worker processes.
    estimator : path, optional
        The CNN state estimator checkpoint (default the shipped one).

    Returns
    -------
    calibrations : dict of str -> LaneCalibration
        Estimator key -> the last round's calibration.
    rounds : list of dict
        Per round and variant: the deployed margin, ``eps`` and the round's crash, success and relaxed-QP rates.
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
    keys = {v: variant_spec(v)[3] for v in variants}
    for v, key in keys.items():
        if key not in ESTIMATED or not variant_spec(v)[2]:
            raise ValueError(f"variant {v!r} has no lane rows on estimated states; calibrate the variants of "
                             f"estimators {list(ESTIMATED)}")
    if len(set(keys.values())) != len(keys):
        raise ValueError(f"give one variant per estimator, got {keys}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    margins = dict.fromkeys(variants, TRUE_LANE_MARGIN if start_margin is None else float(start_margin))
    hashes = {"policy": sha256(policy), "estimator": sha256(estimator)}
    rounds, calibrations = [], {}
    for _ in range(iterations):
        evaluated = evaluate_variants(dict.fromkeys(variants, policy), episodes, steps, seed, workers,
                                      progress=progress, lane_margin=margins, estimator=estimator)
        for v, key in keys.items():
            results, diags, _ = evaluated[v]
            bound = calibrate_lane(diags.edge_error, alpha, LANE_EDGE)
            calibrations[key] = LaneCalibration(
                key, v, bound.quantile, LANE_EDGE, TRUE_LANE_MARGIN, alpha, bound.n, bound.rank, seed, margins[v],
                hashes["policy"], hashes["estimator"] if key in READS_CNN else "")
            s = results.summary()
            rounds.append({"variant": v, "deployed_margin_m": margins[v], "eps_m": bound.quantile,
                           **{k: s[k] for k in ("crash_rate", "success_rate", "relaxed_fraction")}})
        margins = {v: calibrations[key].margin for v, key in keys.items()}
    return calibrations, rounds


def audit_lane(calibration: LaneCalibration, edge_error, confidence: float = 0.95) -> CoverageAudit:
    """The share of new episodes whose edge error is ``<= eps``, with a Wilson interval and a shift p-value."""
    return audit(calibration.bound(), *_scores(edge_error), confidence=confidence)


def sha256(path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_calibrations(path, calibrations: dict[str, LaneCalibration], run: dict) -> Path:
    """Write ``{estimator key: calibration}`` and the run's provenance as JSON; returns the path."""
    payload = {"format": FORMAT, "run": run, "calibrations": {k: asdict(c) for k, c in calibrations.items()}}
    path = Path(path)
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path


_TYPES = {"estimator": str, "variant": str, "eps": float, "edge": float, "sampled_margin": float, "alpha": float,
          "n": int, "rank": int, "seed": int, "deployed_margin": float, "policy_sha256": str, "estimator_sha256": str}


def _entry(path, key: str, raw) -> LaneCalibration:
    if not isinstance(raw, dict) or set(raw) != set(_TYPES):
        raise LaneCalibrationError(f"{str(path)!r}: calibration {key!r} must have exactly the fields {sorted(_TYPES)}")
    for name, kind in _TYPES.items():
        value = raw[name]
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
              if kind is float else isinstance(value, kind) and not isinstance(value, bool))
        if not ok:
            raise LaneCalibrationError(f"{str(path)!r}: calibration {key!r} field {name!r} must be a finite "
                                       f"{kind.__name__}, got {value!r}")
    cal = LaneCalibration(**{k: kind(raw[k]) for k, kind in _TYPES.items()})
    if cal.estimator != key or not 0 < cal.alpha < 1 or not 0 <= cal.margin < LANE_THRESHOLD or cal.eps < 0:
        raise LaneCalibrationError(f"{str(path)!r}: calibration {key!r} is inconsistent (estimator "
                                   f"{cal.estimator!r}, alpha {cal.alpha}, eps {cal.eps}, margin {cal.margin})")
    return cal


def load_calibrations(path) -> dict[str, LaneCalibration]:
    """Read a file of :func:`save_calibrations`: ``{estimator key: LaneCalibration}``.

    Raises
    ------
    LaneCalibrationError
        A missing or unreadable file, another format, or an entry with missing, extra or ill-typed fields.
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


def lane_margins(path, estimators: dict[str, str], policy, estimator) -> dict[str, float]:
    """The calibrated margin (m) of each variant, ``estimators``: variant -> estimator key.

    Parameters
    ----------
    path : path
        The calibration file.
    estimators : dict of str -> str
        The variants that need a calibrated margin and their estimator keys.
    policy, estimator : path
        The dCBF policy checkpoint and the CNN estimator checkpoint of the evaluation.

    Raises
    ------
    LaneCalibrationError
        The file is unusable, lacks an estimator key, or was calibrated with other checkpoints.
    """
    from examples.vehicle.evaluation.evaluate import READS_CNN

    if not estimators:
        return {}
    calibrations = load_calibrations(path)
    hint = "run `python -m examples.vehicle calibrate` on a tuning seed, or pass --lane-margin"
    policy_hash, estimator_hash = sha256(policy), None
    margins = {}
    for variant, key in estimators.items():
        cal = calibrations.get(key)
        if cal is None:
            raise LaneCalibrationError(f"{str(path)!r} has no lane calibration for the estimator {key!r} of "
                                       f"{variant!r}; {hint}")
        if key in READS_CNN:
            estimator_hash = estimator_hash or sha256(estimator)
        if cal.policy_sha256 != policy_hash or cal.estimator_sha256 != (estimator_hash if key in READS_CNN else ""):
            raise LaneCalibrationError(f"the lane calibration of {key!r} in {str(path)!r} was made with other "
                                       f"checkpoints than {str(policy)!r}" +
                                       (f" and {str(estimator)!r}" if key in READS_CNN else "") + f"; {hint}")
        margins[variant] = cal.margin
    return margins
