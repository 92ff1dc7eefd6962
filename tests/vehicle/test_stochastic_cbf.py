"""``examples.stochastic_cbf``: the exit-probability bound of a stochastic CBF against a seeded Monte Carlo of the
filtered planar single integrator (fast here, a larger run marked slow)."""

import pytest

from examples import stochastic_cbf as ex


@pytest.mark.parametrize("x0", [(0.0, 0.0), (0.5, 0.0)])
def test_monte_carlo_exit_fraction_is_within_the_bound(x0):
    mc = ex.monte_carlo(paths=2000, dt=2e-3, x0=x0, seed=11)
    assert mc.statuses == {"optimal"}
    assert mc.exit_fraction + 3 * mc.stderr <= mc.bound
    assert mc.exit_fraction > 0.2          # the noise does carry paths out: the check is not vacuous


@pytest.mark.slow
def test_monte_carlo_large():
    mc = ex.monte_carlo(paths=20000, dt=5e-4, seed=12)
    assert mc.exit_fraction + 4 * mc.stderr <= mc.bound
