"""Error models: the ends of the levels, batches of one, the first negative bound named, estimates read by name."""

from types import SimpleNamespace

import numpy as np
import pytest

from hocbf.errors import ShapeError, UncertaintyError
from hocbf.uncertainty import MESSAGES, BoxError, GaussianError, estimate_states

#: an estimate of the states (p, v) given in the order (v, p, extra), two samples
ESTIMATE = SimpleNamespace(names=("v", "p", "extra"), values=np.array([[1.0, 2.0, 9.0], [3.0, 4.0, 9.0]]),
                           std=np.array([[0.5, 0.25, 7.0], [0.1, 0.2, 7.0]]), cov=None)


@pytest.mark.parametrize("coverage", [0.0, -0.5, 1.5, True])
def test_a_coverage_outside_zero_one_is_refused(coverage):
    with pytest.raises(UncertaintyError) as err:
        BoxError([0.1], coverage=coverage)
    assert str(err.value) == MESSAGES["coverage"].format(got=coverage)


@pytest.mark.parametrize("confidence", [0.0, 1.0])
def test_a_confidence_of_zero_or_one_is_refused(confidence):
    with pytest.raises(UncertaintyError) as err:
        GaussianError(np.eye(2), confidence=confidence)
    assert str(err.value) == MESSAGES["confidence"].format(got=confidence)


def test_levels_inside_are_kept_as_floats():
    assert BoxError([0.1], coverage=1).coverage == 1.0 and type(BoxError([0.1], coverage=1).coverage) is float
    assert BoxError([0.1], coverage=np.float64(0.9)).coverage == 0.9
    g = GaussianError(np.eye(2), confidence=0.975)
    assert g.confidence == 0.975
    assert g.quantile == pytest.approx(1.959963984540054, rel=1e-12)      # z_{0.975}


def test_the_batch_of_a_box():
    box = BoxError(np.full((3, 2), 0.1))
    assert box.batch_size == 3 and box.n_states == 2 and BoxError([0.1, 0.2]).batch_size is None
    box.check(2, 3)
    with pytest.raises(ShapeError) as err:
        box.check(2, 4)
    assert str(err.value) == MESSAGES["batch"].format(got=3, expected=4)


def test_one_set_of_bounds_in_a_batch_of_one_fits_any_number_of_estimates():
    one = BoxError(np.full((1, 2), 0.1))
    assert one.batch_size == 1
    one.check(2, 4)                                   # (1, n) broadcasts over 4 estimates
    np.testing.assert_array_equal(one.resolve(4), np.full((4, 2), 0.1))
    GaussianError(np.eye(2)[None]).check(2, 5)


def test_the_first_negative_bound_is_named():
    with pytest.raises(UncertaintyError) as err:
        BoxError([0.0, -0.1, -0.2])                  # a bound of 0 is a state known exactly, not a negative one
    assert str(err.value) == MESSAGES["eps_negative"].format(value=-0.1, where=[1])
    with pytest.raises(UncertaintyError) as err:
        BoxError([[0.1, 0.0], [0.0, -3.0]])
    assert str(err.value) == MESSAGES["eps_negative"].format(value=-3.0, where=[1, 1])


def test_a_box_from_an_estimate_is_scale_times_std_in_state_order():
    box = BoxError.from_estimate(ESTIMATE, ("p", "v"), scale=2.0, coverage=0.9)
    np.testing.assert_array_equal(box.eps, [[0.5, 1.0], [0.4, 0.2]])     # 2 std, columns (p, v)
    assert box.coverage == 0.9 and box.batch_size == 2
    np.testing.assert_array_equal(BoxError.from_estimate(ESTIMATE, ("v",), scale=0).eps, [[0.0], [0.0]])


@pytest.mark.parametrize("scale", [-1.0, float("nan"), float("inf"), "2"])
def test_a_scale_that_is_not_a_finite_number_at_least_zero_is_refused(scale):
    with pytest.raises(UncertaintyError) as err:
        BoxError.from_estimate(ESTIMATE, ("p", "v"), scale=scale)
    assert str(err.value) == MESSAGES["scale"].format(got=scale)


def test_the_estimated_states_in_state_order():
    np.testing.assert_array_equal(estimate_states(ESTIMATE, ("p", "v")), [[2.0, 1.0], [4.0, 3.0]])


def test_an_estimate_without_std_has_no_box():
    blind = SimpleNamespace(names=("p", "v"), values=np.zeros((1, 2)), std=None, cov=None)
    with pytest.raises(UncertaintyError) as err:
        BoxError.from_estimate(blind, ("p", "v"))
    assert str(err.value) == MESSAGES["estimate_std"]


@pytest.mark.parametrize("cov", [np.eye(2), np.stack([np.eye(2), 2 * np.eye(2)])], ids=["(n, n)", "(B, n, n)"])
def test_a_square_covariance_is_accepted(cov):
    g = GaussianError(cov)
    np.testing.assert_allclose(g.root @ g.root, cov, atol=1e-15)
    assert g.n_states == 2


@pytest.mark.parametrize("cov", [np.zeros((0, 0)), np.eye(2)[0], np.ones((2, 3))], ids=["empty", "vector", "2 x 3"])
def test_a_covariance_that_is_not_square_is_refused(cov):
    with pytest.raises(ShapeError) as err:
        GaussianError(cov)
    assert str(err.value) == MESSAGES["cov_shape"].format(shape=cov.shape)
