"""custom() class-K validation at its edges: the probe grid, flat and saturating tails, offsets and round-off."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from hocbf import custom, linear, power
from hocbf.classk import MESSAGES, PROBE


def test_the_probe_grid_is_zero_and_four_points_per_decade_from_1e_minus_6_to_1e6():
    assert PROBE.size == 99 and PROBE[49] == 0.0
    np.testing.assert_allclose(PROBE[50:], 10.0 ** (np.arange(49) / 4 - 6), rtol=1e-12)
    np.testing.assert_array_equal(PROBE[:49], -PROBE[50:][::-1])


def _message(fn):
    with pytest.raises(ValueError) as err:
        custom(fn, "alpha")
    return str(err.value)


def test_a_function_saturating_at_2e5_is_flat_between_the_probes_either_side():
    # min(s, 2e5): the probes above 2e5 are 10^5.5 and 10^5.75, both mapped to 2e5
    assert _message(lambda s: ca.fmin(s, 2e5)) == MESSAGES["increasing"].format(
        name="alpha", s0=10**5.5, v0=2e5, s1=10**5.75, v1=2e5)


def test_a_function_flat_below_a_small_negative_level_is_refused_at_the_first_probe():
    assert _message(lambda s: ca.fmax(s, -3e-4)) == MESSAGES["increasing"].format(
        name="alpha", s0=-1e6, v0=-3e-4, s1=-10**5.75, v1=-3e-4)


def test_a_function_flat_only_near_zero_is_refused():
    # a dead zone |s| < 1e-5: 0 on the probes -10^-5.25 .. 10^-5.25, the first flat pair is the first two of them
    fn = lambda s: ca.if_else(ca.fabs(s) < 1e-5, 0, s)  # noqa: E731
    assert _message(fn) == MESSAGES["increasing"].format(name="alpha", s0=-10**-5.25, v0=0.0, s1=-10**-5.5, v1=0.0)


@pytest.mark.parametrize("offset", [1e-11, -1e-11, 0.5])
def test_an_offset_beyond_round_off_is_refused(offset):
    assert _message(lambda s: s + offset) == MESSAGES["offset"].format(name="alpha", value=offset)


@pytest.mark.parametrize("fn", [lambda s: s + 0.1 + 0.2 - 0.3,   # 5.6e-17 in float64: s up to rounding
                                lambda s: s + 1e-12])            # the largest |alpha(0)| taken as round-off
def test_round_off_at_zero_is_not_an_offset(fn):
    assert custom(fn, "alpha").name == "alpha"


def test_a_wrong_sign_is_reported_at_the_first_probe_that_shows_it():
    # s (1 - 2 |s|) turns negative for s > 1/2 and positive for s < -1/2: the first probe, -1e6, shows it
    assert _message(lambda s: s * (1 - 2 * ca.fabs(s))) == MESSAGES["sign"].format(
        name="alpha", s=-1e6, value=-1e6 * (1 - 2e6))


def test_a_function_overflowing_on_the_positive_side_is_refused_there():
    fn = lambda s: ca.if_else(s > 0, ca.exp(s) - 1, s)  # noqa: E731
    assert _message(fn) == MESSAGES["nonfinite"].format(name="alpha", s=10**3, value=np.inf)


def test_not_callable():
    with pytest.raises(TypeError) as err:
        custom(3.0)
    assert str(err.value) == MESSAGES["callable"].format(got="float")


def test_class_k_functions_are_immutable():
    alpha = custom(lambda s: 2 * s, "twice")
    with pytest.raises(dataclasses.FrozenInstanceError):
        alpha.name = "other"
    s = ca.SX.sym("s")
    f = ca.Function("a", [s], [alpha(s), linear()(s), power(3)(s), power(2)(s)])
    assert [float(v) for v in f(-2.0)] == [-4.0, -2.0, -8.0, -4.0]
    assert (linear().name, power(3).name, power(2).name, power(0.5).name) == ("psi", "psi^3", "sign(psi)|psi|^2",
                                                                             "sign(psi)|psi|^0.5")


def test_a_drop_between_two_probes_is_reported_at_those_two():
    # s below 1, s - 1/2 from 1 on: increasing except from the probe 10^-0.25 to the probe 1 (0.56 -> 0.5)
    fn = lambda s: ca.if_else(s < 1, s, s - 0.5)  # noqa: E731
    assert _message(fn) == MESSAGES["increasing"].format(name="alpha", s0=10**-0.25, v0=10**-0.25, s1=1.0, v1=0.5)
