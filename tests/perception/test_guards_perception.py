"""What a user of perception relies on, pinned by independent references: names that are refused, the Wilson
interval as the roots of its quadratic, the conformal rank, the audit's beta-binomial p-value (scipy), and the
EKF's refusals (a changed batch, a prediction that is not finite)."""

import math
import re

import casadi as ca
import numpy as np
import pytest
from scipy.stats import betabinom, norm

from hocbf import ControlAffineSystem
from perception import Estimate, FilteredEstimator, Observation, ObservationError
from perception.conformal import MESSAGES, audit, calibrate, scores, wilson_interval
from perception.filtered import MESSAGES as FILTER_MESSAGES


@pytest.mark.parametrize("names, message", [
    ("sd", "names must be a sequence of str; got str"),
    ({"s", "d"}, "names must be a sequence of str; got set"),
    ((), "names must be a non-empty sequence of non-empty str; got ()"),
    (("s", ""), "names must be a non-empty sequence of non-empty str; got ('s', '')"),
])
def test_names_that_are_not_a_sequence_of_non_empty_str_are_refused(names, message):
    """A str would be split into one-letter names, a set has no column order, an empty name names nothing."""
    with pytest.raises(TypeError, match=re.escape(message)):
        Estimate(names, np.zeros((1, 2)))


def _wilson_by_quadratic(k, n, confidence):
    """The two p with ``(k / n - p)^2 = z^2 p (1 - p) / n``: the Wilson interval's definition."""
    z2 = norm.ppf(0.5 + confidence / 2) ** 2
    lo, hi = sorted(np.roots([1 + z2 / n, -(2 * k / n + z2 / n), (k / n) ** 2]).real)
    return lo, hi


@pytest.mark.parametrize("k, n, confidence", [(3, 10, 0.95), (17, 40, 0.9), (1, 2, 0.99)])
def test_wilson_interval_is_the_roots_of_its_quadratic(k, n, confidence):
    np.testing.assert_allclose(wilson_interval(k, n, confidence), _wilson_by_quadratic(k, n, confidence),
                               rtol=1e-12)


def test_no_trials_leave_the_whole_unit_interval():
    assert wilson_interval(0, 0, 0.9) == (0.0, 1.0)


def test_scores_of_a_zero_std():
    """``std = 0`` is a valid report: an exact estimate scores 0, a wrong one scores inf."""
    np.testing.assert_array_equal(scores([[0.0, 0.4]], [[0.0, 0.2]]), [2.0])
    np.testing.assert_array_equal(scores([[0.1, 0.4]], [[0.0, 0.2]]), [np.inf])


def test_the_quantile_is_the_rank_th_smallest_score():
    """Scores 1, ..., 19 (shuffled) at alpha = 0.1: rank ceil(20 * 0.9) = 18, so q = 18 and 18 of 19 are covered."""
    order = np.random.default_rng(3).permutation(19)
    bound = calibrate((order + 1.0)[:, None], np.ones((19, 1)), 0.1, ["s"])
    assert (bound.quantile, bound.rank, bound.n, bound.alpha) == (18.0, 18, 19, 0.1)
    assert bound.calibration_coverage == 18 / 19 and bound.guarantee == pytest.approx(0.9, abs=1e-15)
    np.testing.assert_array_equal(bound.bounds([[0.5]]), [[9.0]])


def test_audit_p_value_is_the_beta_binomial_cdf_and_its_interval_is_95_percent_by_default():
    """Calibrated on 19 scores (rank 18), audited on 30 rows of which 22 are covered: the p-value is
    ``BetaBinomial(30, 18, 2).cdf(22)`` (scipy) and the interval is the 95 % Wilson interval."""
    bound = calibrate(np.arange(1.0, 20.0)[:, None], np.ones((19, 1)), 0.1, ["s"])
    new = np.where(np.arange(30) < 22, 1.0, 30.0)[:, None]
    result = audit(bound, new, np.ones((30, 1)))
    assert (result.n, result.covered, result.rate) == (30, 22, 22 / 30)
    expected = betabinom.cdf(22, 30, 18, 2)
    assert result.p_value == pytest.approx(expected, rel=1e-10)
    assert result.shifted == (expected < 0.05)
    np.testing.assert_allclose(result.interval, _wilson_by_quadratic(22, 30, 0.95), rtol=1e-12)
    assert result.target == pytest.approx(0.9, abs=1e-15)


def _double_integrator(drift=None):
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([p, v], [a], [v, a if drift is None else drift(p) + a])


def _filter(system=None):
    return FilteredEstimator(system or _double_integrator(), 0.1, measured={"p": "z"}, controls=["a"],
                             process_std=[0.1, 0.1], measurement_std=[0.5], initial={"v": "v0"})


def _obs(z, a=0.0, v0=0.0):
    z = np.atleast_1d(np.asarray(z, dtype=float))
    return Observation(state=np.column_stack([z, np.full(z.size, a), np.full(z.size, v0)]),
                       state_names=("z", "a", "v0"))


@pytest.mark.parametrize("dt", [0.0, -0.1, math.inf, math.nan, "0.1"])
def test_a_period_that_is_not_finite_and_positive_is_refused(dt):
    with pytest.raises(ValueError, match=re.escape(FILTER_MESSAGES["dt"].format(got=dt))):
        FilteredEstimator(_double_integrator(), dt, measured={"p": "z"}, controls=["a"], process_std=[0.1, 0.1],
                          measurement_std=[0.5], initial={"v": "v0"})


def test_measured_must_be_a_non_empty_mapping():
    for bad in (["p"], {}):
        with pytest.raises(ValueError, match=re.escape(FILTER_MESSAGES["measured"].format(why=f"got {bad!r}"))):
            FilteredEstimator(_double_integrator(), 0.1, measured=bad, controls=["a"], process_std=[0.1, 0.1],
                              measurement_std=[0.5], initial={"v": "v0"})


def test_a_changed_batch_without_reset_is_refused():
    kf = _filter()
    kf(_obs([0.0, 1.0]))
    with pytest.raises(ObservationError, match=re.escape(FILTER_MESSAGES["batch"].format(old=2, new=3))):
        kf(_obs([0.0, 1.0, 2.0]))
    kf.reset()
    assert kf(_obs([0.0, 1.0, 2.0])).values.shape == (3, 2)


@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
def test_a_prediction_that_is_not_finite_fails_closed():
    """``v' = 1 / p + a`` from ``p = 0``: the RK4 step is inf/NaN, so the filter raises instead of returning it."""
    kf = _filter(_double_integrator(drift=lambda p: 1 / p))
    kf(_obs([0.0]))
    with pytest.raises(ObservationError, match="the model's prediction is not finite at the filtered state"):
        kf(_obs([0.0]))


def test_calibration_messages_name_the_level():
    with pytest.raises(ValueError, match=re.escape(MESSAGES["confidence"].format(got=1.5))):
        wilson_interval(1, 2, 1.5)
