"""Conformal calibration: finite-sample coverage on exchangeable data, per-episode boxes, audits, bad input."""

import math
import re

import numpy as np
import pytest

from hocbf.uncertainty import BoxError
from perception import Estimate, NoisyEstimator, Observation
from perception.conformal import (
    MESSAGES,
    CalibrationError,
    audit,
    audit_episodes,
    calibrate,
    calibrate_episodes,
    scores,
    wilson_interval,
)


def test_quantile_is_the_finite_sample_order_statistic():
    n, alpha = 19, 0.1
    r = np.arange(1.0, n + 1)                       # scores 1..19 in shuffled rows
    rng = np.random.default_rng(0)
    e = rng.permutation(r)[:, None] * np.array([[1.0, 0.5]])
    bound = calibrate(e, np.ones_like(e), alpha, ["a", "b"])
    rank = math.ceil((n + 1) * (1 - alpha))        # 18
    assert bound.rank == rank and bound.quantile == float(rank) and bound.n == n
    assert bound.calibration_coverage == rank / n
    assert bound.coverage_bounds == (0.9, 0.9 + 1 / 20)
    assert np.allclose(bound.bounds(np.array([[0.1, 0.2]])), [[1.8, 3.6]])


def test_coverage_on_exchangeable_data():
    """Many independent calibrations: the average coverage of a fresh point lies in [1 - alpha, 1 - alpha + 1/(n+1)]
    up to the binomial interval of the trials."""
    rng = np.random.default_rng(1)
    n, alpha, trials = 49, 0.1, 4000
    sigma = rng.uniform(0.5, 2.0, (trials, n + 1, 3))
    e = rng.standard_t(df=4, size=(trials, n + 1, 3)) * sigma       # heavy tails: no Gaussian assumption
    covered = 0
    for t in range(trials):
        bound = calibrate(e[t, :n], sigma[t, :n], alpha, ["x", "y", "z"])
        covered += bool(bound.covered(e[t, n:], sigma[t, n:])[0])
    lo, hi = wilson_interval(covered, trials, 0.999)
    assert hi >= 1 - alpha and lo <= 1 - alpha + 1 / (n + 1)


def test_per_episode_bound_covers_whole_episodes():
    names = ("d", "mu")
    truth = np.zeros((30, 400, 2))
    truth[..., 0] = np.linspace(0, 1, 30)[:, None]
    est = NoisyEstimator(names, std=[0.1, 0.02], seed=0)
    estimates = [est(Observation(state=truth[t], state_names=names)) for t in range(30)]
    bound = calibrate_episodes(estimates, truth, 0.05)
    assert bound.per_episode and bound.n == 400 and bound.names == names
    per_step = calibrate(np.concatenate([e.values - truth[t] for t, e in enumerate(estimates)]),
                         np.concatenate([e.std for e in estimates]), 0.05, names)
    assert bound.quantile > per_step.quantile                # a whole episode needs a wider box than one step
    fresh = NoisyEstimator(names, std=[0.1, 0.02], seed=1)
    new = [fresh(Observation(state=truth[t], state_names=names)) for t in range(30)]
    check = audit_episodes(bound, new, truth)
    assert check.n == 400 and not check.shifted
    lo, hi = check.interval
    assert hi >= 0.95 and check.p_value > 0.001
    box = BoxError.from_estimate(new[0], names, scale=bound.quantile, coverage=bound.guarantee)
    assert np.allclose(box.eps, bound.quantile * np.array([0.1, 0.02])) and box.coverage == 0.95


def test_audit_detects_a_shift_and_passes_exchangeable_data():
    rng = np.random.default_rng(2)
    e = rng.normal(size=(999, 2))
    bound = calibrate(e, np.ones_like(e), 0.1, ["a", "b"])
    same = audit(bound, rng.normal(size=(3000, 2)), np.ones((3000, 2)))
    shifted = audit(bound, 1.4 * rng.normal(size=(3000, 2)), np.ones((3000, 2)))     # std under-reported
    assert not same.shifted and same.target == 0.9
    assert shifted.shifted and shifted.p_value < 1e-6 and shifted.interval[1] < 0.9


def test_scores_by_hand():
    e = np.array([[0.2, -0.3], [0.0, 0.5], [0.1, 0.0]])
    s = np.array([[0.1, 0.3], [0.0, 1.0], [0.0, 0.1]])
    assert np.allclose(scores(e, s), [2.0, 0.5, np.inf])          # 0 / 0 scores 0, 0.1 / 0 scores inf
    assert np.allclose(scores(e, s, groups=[7, 3, 7]), [0.5, np.inf])


def test_wilson_interval_values():
    lo, hi = wilson_interval(50, 100)
    assert np.isclose(lo, 0.4038, atol=1e-4) and np.isclose(hi, 0.5962, atol=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(1000, 1000)
    assert hi == 1.0 and np.isclose(lo, 1 - 0.00383, atol=1e-5)


@pytest.mark.parametrize("call, message", [
    (lambda: calibrate(np.ones((5, 2)), np.ones((5, 2)), 0.0, ["a", "b"]), MESSAGES["alpha"].format(got=0.0)),
    (lambda: calibrate(np.ones((5, 2)), np.ones((5, 2)), 1.0, ["a", "b"]), MESSAGES["alpha"].format(got=1.0)),
    (lambda: calibrate(np.ones((5, 2)), np.ones((5, 2)), 0.1, ["a", "b"]),
     MESSAGES["few"].format(alpha=0.1, need=9, n=5)),
    (lambda: calibrate([[np.nan, 0.0]] * 20, np.ones((20, 2)), 0.1, ["a", "b"]),
     MESSAGES["nan"].format(name="residuals", where=list(range(10)))),
    (lambda: calibrate(np.ones((20, 2)), -np.ones((20, 2)), 0.1, ["a", "b"]),
     MESSAGES["std"].format(value=-1.0, row=0)),
    (lambda: calibrate(np.ones((20, 3)), np.ones((20, 3)), 0.1, ["a", "b"]),
     MESSAGES["shape"].format(name="residuals", k=2, names=["a", "b"], shape=(20, 3))),
    (lambda: calibrate(np.ones((20, 2)), np.zeros((20, 2)), 0.1, ["a", "b"]), MESSAGES["infinite"]),
    (lambda: calibrate(np.ones((20, 2)), np.ones((20, 2)), 0.1, ["a", "b"], groups=[0] * 19),
     MESSAGES["groups"].format(n=20, shape=(19,))),
    (lambda: wilson_interval(5, 3), MESSAGES["n"].format(s=5, n=3)),
    (lambda: calibrate_episodes([], np.zeros((0, 1, 1)), 0.1), MESSAGES["episodes"].format(got="list")),
    (lambda: calibrate_episodes([Estimate(("a",), [[0.0]])], np.zeros((1, 1, 1)), 0.1),
     MESSAGES["estimate_std"].format(t=0)),
])
def test_bad_input(call, message):
    with pytest.raises(CalibrationError, match=re.escape(message)):
        call()
    assert issubclass(CalibrationError, ValueError)
