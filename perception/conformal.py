"""Conformal calibration of an estimator's uncertainty: a box of standard deviations that holds w.p. >= 1 - alpha.

An estimator reports estimates ``x_hat`` with standard deviations ``sigma``; the residual is ``e = x_hat - x``.
The score of a residual is ``r = max_i |e_i| / sigma_i``. Given ``n`` calibration scores (held-out data), let
``q`` be the ``ceil((n + 1)(1 - alpha))``-th smallest. **Guarantee** (split conformal prediction): if the
calibration scores and a new score are exchangeable (e.g. i.i.d. episodes from the same distribution), then

``P(|e_i| <= q sigma_i for every i) >= 1 - alpha``,

and ``< 1 - alpha + 1 / (n + 1)`` when the scores have no ties. The probability is over the calibration data
and the new residual together (marginal coverage). Steps of one episode are not exchangeable (they are
correlated), so :func:`calibrate_episodes` scores each episode by its worst step: the box then holds at
**every** step of a new episode with probability ``>= 1 - alpha``, which is what a closed-loop safety
statement needs. ``hocbf.uncertainty.BoxError.from_estimate(estimate, names, scale=bound.quantile,
coverage=bound.guarantee)`` turns the bound into the error box of the measurement-robust rows.

A controller changes the states it visits, so closed-loop residuals may not be exchangeable with the
calibration data (distribution shift): :func:`audit` measures the coverage on new data (with a Wilson interval)
and its p-value under exchangeability. Given the calibration set, the coverage of ``q`` is
``Beta(rank, n + 1 - rank)``-distributed, so the number of covered new scores is beta-binomial; a shift is
flagged when so few covered scores would be that unlikely.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

from perception.base import _names
from perception.errors import CalibrationError

__all__ = ["ConformalBound", "CoverageAudit", "CalibrationError", "calibrate", "calibrate_episodes", "audit",
           "audit_episodes", "scores", "wilson_interval", "MESSAGES"]

MESSAGES = {
    "alpha": "alpha must be a number strictly between 0 and 1 (the miscoverage), got {got!r}",
    "confidence": "confidence must be a number strictly between 0 and 1, got {got!r}",
    "shape": "{name} must have shape (N, {k}) (one column per name {names}), got shape {shape}",
    "match": "residuals and std must have the same shape, got {a} and {b}",
    "nan": "{name} contains NaN or inf at rows {where}",
    "std": "std must be >= 0 (a standard deviation), got {value} at row {row}",
    "groups": "groups must have shape (N,) = ({n},) (an episode id per row), got shape {shape}",
    "few": (
        "alpha = {alpha} needs at least {need} calibration scores (ceil((n + 1)(1 - alpha)) <= n), got {n}; "
        "collect more held-out episodes or raise alpha"
    ),
    "infinite": (
        "the calibrated quantile is infinite: more than alpha of the scores have a nonzero residual where the "
        "reported std is 0; the estimator's std must not be 0 where it errs"
    ),
    "episodes": "estimates must be a non-empty sequence (one Estimate per step), got {got}",
    "truth": "truth must have shape (T, B, k) = ({T}, {B}, {k}) (steps, episodes, names), got shape {shape}",
    "estimate_names": "estimate at step {t} has names {got}, expected {expected}",
    "estimate_std": "estimate at step {t} has no std; conformal calibration scales the reported std",
    "bound_names": "the estimate names {got}, the bound was calibrated for {expected}",
    "n": "n must be an int >= 0 and successes an int in [0, n], got successes={s!r}, n={n!r}",
}


def _level(value, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
            or not math.isfinite(value) or not 0.0 < value < 1.0:
        raise CalibrationError(MESSAGES[key].format(got=value))
    return float(value)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / n``.

    Parameters
    ----------
    successes, n : int
        Counts, ``0 <= successes <= n``; ``n = 0`` gives ``(0, 1)``.
    confidence : float
        Two-sided level in (0, 1).

    Returns
    -------
    (float, float)

    Examples
    --------
    >>> lo, hi = wilson_interval(0, 1000)
    >>> round(lo, 6), round(hi, 5)
    (0.0, 0.00383)
    """
    conf = _level(confidence, "confidence")
    if not (isinstance(n, (int, np.integer)) and isinstance(successes, (int, np.integer)) and 0 <= successes <= n):
        raise CalibrationError(MESSAGES["n"].format(s=successes, n=n))
    if n == 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + conf / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _arrays(residuals, std, k: int | None, names: tuple[str, ...] | None):
    e = np.asarray(residuals, dtype=float)
    s = np.asarray(std, dtype=float)
    k = e.shape[-1] if k is None and e.ndim == 2 else k
    label = list(names) if names else f"<{k} columns>"
    for name, a in (("residuals", e), ("std", s)):
        if a.ndim != 2 or a.shape[1] != k:
            raise CalibrationError(MESSAGES["shape"].format(name=name, k=k, names=label, shape=a.shape))
    if e.shape != s.shape:
        raise CalibrationError(MESSAGES["match"].format(a=e.shape, b=s.shape))
    for name, a in (("residuals", e), ("std", s)):
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise CalibrationError(MESSAGES["nan"].format(name=name, where=np.nonzero(bad)[0][:10].tolist()))
    if (s < 0).any():
        row, col = np.argwhere(s < 0)[0]
        raise CalibrationError(MESSAGES["std"].format(value=float(s[row, col]), row=int(row)))
    return e, s


def scores(residuals, std, groups=None) -> np.ndarray:
    """Scores ``max_i |e_i| / sigma_i`` per row (N,), or per group (the worst row of each, in sorted id order).

    A residual of 0 where ``sigma_i = 0`` scores 0; a nonzero one scores ``inf``.

    Parameters
    ----------
    residuals : array_like, shape (N, k)
        ``x_hat - x`` (units of each quantity).
    std : array_like, shape (N, k)
        The standard deviations reported for those estimates, ``>= 0``.
    groups : array_like, shape (N,), optional
        Episode id per row: each group is scored by its worst row.

    Returns
    -------
    numpy.ndarray, shape (N,) or (G,)
        One score per row, or per group in sorted id order (``G`` distinct ids); dimensionless.

    Raises
    ------
    CalibrationError
        Shapes that disagree, NaN or inf data, a negative std, ``groups`` not of shape (N,).
    """
    e, s = _arrays(residuals, std, None, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.abs(e) == 0, 0.0, np.abs(e) / s)
    per_row = ratio.max(axis=1)
    if groups is None:
        return per_row
    g = np.asarray(groups)
    if g.shape != (e.shape[0],):
        raise CalibrationError(MESSAGES["groups"].format(n=e.shape[0], shape=g.shape))
    ids, inverse = np.unique(g, return_inverse=True)
    out = np.full(ids.size, -np.inf)
    np.maximum.at(out, inverse, per_row)
    return out


@dataclass(frozen=True)
class ConformalBound:
    """A calibrated box ``|e_i| <= quantile * sigma_i``, holding with probability ``>= guarantee``.

    Attributes
    ----------
    names : tuple of str
        The estimated quantities, in column order.
    quantile : float
        ``q``, in units of the reported standard deviation.
    alpha : float
        Miscoverage level.
    n : int
        Number of calibration scores (rows, or episodes when ``per_episode``).
    rank : int
        ``ceil((n + 1)(1 - alpha))``: ``q`` is the ``rank``-th smallest score.
    per_episode : bool
        Scores were the worst step of each episode: the box covers every step of a new episode.
    calibration_coverage : float
        Fraction of the calibration scores ``<= q`` (``>= 1 - alpha`` by construction).
    """

    names: tuple[str, ...]
    quantile: float
    alpha: float
    n: int
    rank: int
    per_episode: bool
    calibration_coverage: float

    @property
    def guarantee(self) -> float:
        """``1 - alpha``: the coverage probability of the box on exchangeable data."""
        return 1.0 - self.alpha

    @property
    def coverage_bounds(self) -> tuple[float, float]:
        """``(1 - alpha, 1 - alpha + 1 / (n + 1))``: the range of the expected coverage without ties."""
        return self.guarantee, min(1.0, self.guarantee + 1.0 / (self.n + 1))

    def bounds(self, std) -> np.ndarray:
        """``eps = quantile * std``, the half-widths of the box; an Estimate's ``std`` is used when given one.

        Parameters
        ----------
        std : array_like, shape (B, k), or Estimate
            Reported standard deviations (units of each quantity), or an estimate whose names are :attr:`names`.

        Returns
        -------
        numpy.ndarray, shape (B, k)
            Half-widths ``eps_i`` (units of each quantity), shaped like ``std``.

        Raises
        ------
        CalibrationError
            If an estimate's names differ from :attr:`names`.
        """
        if hasattr(std, "names"):
            if tuple(std.names) != self.names:
                raise CalibrationError(MESSAGES["bound_names"].format(got=list(std.names), expected=list(self.names)))
            std = std.std
        return self.quantile * np.asarray(std, dtype=float)

    def covered(self, residuals, std, groups=None) -> np.ndarray:
        """Whether each row (or group) lies in the box ``|e_i| <= quantile * sigma_i``.

        Parameters
        ----------
        residuals : array_like, shape (N, k)
            ``x_hat - x`` (units of each quantity), columns in the order of :attr:`names`.
        std : array_like, shape (N, k)
            The standard deviations reported for those estimates, ``>= 0``.
        groups : array_like, shape (N,), optional
            Episode id per row: a group is covered when every one of its rows is.

        Returns
        -------
        numpy.ndarray of bool, shape (N,) or (G,)
            Per row, or per group in sorted id order (``G`` distinct ids).
        """
        _arrays(residuals, std, len(self.names), self.names)
        return scores(residuals, std, groups) <= self.quantile


class CoverageAudit(NamedTuple):
    """The coverage of a :class:`ConformalBound` on new (e.g. closed-loop) data.

    Attributes
    ----------
    n : int
        Scores audited (rows, or episodes).
    covered : int
        Scores inside the box.
    rate : float
        ``covered / n``.
    interval : tuple of float
        Wilson interval of the coverage at the audit's confidence.
    target : float
        ``1 - alpha``.
    p_value : float
        Probability, were the new scores exchangeable with the calibration scores, of at most ``covered`` of
        them in the box (beta-binomial: the randomness of the calibrated quantile included).
    shifted : bool
        ``p_value < 1 - confidence``: the data are not exchangeable with the calibration data (distribution
        shift) and the guarantee does not carry over.
    """

    n: int
    covered: int
    rate: float
    interval: tuple[float, float]
    target: float
    p_value: float
    shifted: bool


def calibrate(residuals, std, alpha: float, names: Sequence[str], groups=None) -> ConformalBound:
    """Fit the conformal quantile on held-out residuals.

    Parameters
    ----------
    residuals : array_like, shape (N, k)
        ``x_hat - x`` on held-out data (units of each quantity).
    std : array_like, shape (N, k)
        The standard deviations the estimator reported for those estimates, ``>= 0``.
    alpha : float
        Miscoverage in (0, 1).
    names : sequence of str
        The ``k`` quantities.
    groups : array_like, shape (N,), optional
        Episode id per row: each episode is scored by its worst row (the box then covers whole episodes).

    Returns
    -------
    ConformalBound

    Raises
    ------
    CalibrationError
        NaN or inf data, a negative std, too few scores for ``alpha`` (``n < ceil(1/alpha) - 1``), an infinite
        quantile, ``alpha`` outside (0, 1).
    """
    alpha = _level(alpha, "alpha")
    names = _names("names", names)
    _arrays(residuals, std, len(names), names)
    r = np.sort(scores(residuals, std, groups))
    n = r.size
    rank = math.ceil((n + 1) * (1 - alpha))
    if rank > n:
        need = math.ceil((1 - alpha) / alpha)
        raise CalibrationError(MESSAGES["few"].format(alpha=alpha, need=need, n=n))
    q = float(r[rank - 1])
    if not math.isfinite(q):
        raise CalibrationError(MESSAGES["infinite"])
    return ConformalBound(names, q, alpha, n, rank, groups is not None, float(np.mean(r <= q)))


def _episodes(estimates, truth, names: tuple[str, ...] | None):
    """Residuals (T*B, k), std (T*B, k) and episode ids (T*B,) of per-step estimates of B episodes."""
    if isinstance(estimates, (str, bytes)) or not isinstance(estimates, Sequence) or not estimates:
        raise CalibrationError(MESSAGES["episodes"].format(got=type(estimates).__name__))
    names = tuple(estimates[0].names) if names is None else names
    B, k = estimates[0].values.shape[0], len(names)
    truth = np.asarray(truth, dtype=float)
    if truth.shape != (len(estimates), B, k):
        raise CalibrationError(MESSAGES["truth"].format(T=len(estimates), B=B, k=k, shape=truth.shape))
    res, std = [], []
    for t, est in enumerate(estimates):
        if tuple(est.names) != names:
            raise CalibrationError(MESSAGES["estimate_names"].format(t=t, got=list(est.names), expected=list(names)))
        if est.std is None:
            raise CalibrationError(MESSAGES["estimate_std"].format(t=t))
        res.append(np.asarray(est.values) - truth[t])
        std.append(np.asarray(est.std))
    groups = np.tile(np.arange(B), len(estimates))
    return names, np.concatenate(res), np.concatenate(std), groups


def calibrate_episodes(estimates, truth, alpha: float) -> ConformalBound:
    """Fit on held-out episodes: ``estimates[t]`` (a :class:`perception.Estimate` of B episodes at step t).

    Parameters
    ----------
    estimates : sequence of Estimate
        One per step, each with ``values`` and ``std`` of shape (B, k) and the same names.
    truth : array_like, shape (T, B, k)
        The true values.
    alpha : float
        Miscoverage; the box covers every step of a new episode with probability ``>= 1 - alpha``.

    Returns
    -------
    ConformalBound
        ``per_episode`` is True; ``n = B``.
    """
    names, res, std, groups = _episodes(estimates, truth, None)
    return calibrate(res, std, alpha, names, groups)


def audit(bound: ConformalBound, residuals, std, groups=None, confidence: float = 0.95) -> CoverageAudit:
    """The coverage of ``bound`` on new data, with a Wilson interval; ``shifted`` flags a distribution shift.

    Parameters
    ----------
    bound : ConformalBound
    residuals, std : array_like, shape (N, k)
        New residuals and the reported standard deviations.
    groups : array_like, shape (N,), optional
        Episode ids (audit whole episodes, as a per-episode bound should be).
    confidence : float
        Level of the Wilson interval.

    Returns
    -------
    CoverageAudit
    """
    inside = bound.covered(residuals, std, groups)
    n, k = int(inside.size), int(inside.sum())
    lo, hi = wilson_interval(k, n, confidence)
    p = _beta_binomial_cdf(k, n, bound.rank, bound.n + 1 - bound.rank)
    return CoverageAudit(n, k, k / n if n else float("nan"), (lo, hi), bound.guarantee, p, p < 1 - confidence)


def _beta_binomial_cdf(k: int, m: int, a: float, b: float) -> float:
    """``P(K <= k)`` for ``K ~ BetaBinomial(m, a, b)``."""
    lgamma = np.vectorize(math.lgamma, otypes=[float])
    j = np.arange(k + 1, dtype=float)
    log_pmf = (lgamma(m + 1.0) - lgamma(j + 1) - lgamma(m - j + 1) + lgamma(j + a) + lgamma(m - j + b)
               - lgamma(m + a + b) + math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b))
    return float(min(1.0, np.exp(log_pmf).sum()))


def audit_episodes(bound: ConformalBound, estimates, truth, confidence: float = 0.95) -> CoverageAudit:
    """:func:`audit` on per-step estimates of B episodes (each episode audited as a whole).

    Parameters
    ----------
    bound : ConformalBound
        The calibrated box (its names must be those of the estimates).
    estimates : sequence of Estimate
        One per step ``t``, each with ``values`` and ``std`` of shape (B, k) and the names of ``bound``.
    truth : array_like, shape (T, B, k)
        The true values (units of each quantity).
    confidence : float
        Level of the Wilson interval, in (0, 1).

    Returns
    -------
    CoverageAudit
        ``n = B`` episodes.
    """
    _, res, std, groups = _episodes(estimates, truth, bound.names)
    return audit(bound, res, std, groups, confidence)
