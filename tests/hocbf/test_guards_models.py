"""The ACC benchmarks with the published numbers (Ames et al. 2014; Xiao and Belta 2019) and the lane rows'
default chain, each against its equation written out by hand."""

import numpy as np
import pytest

from hocbf import models

M, G = 1650.0, 9.81


def _drag(v):
    """F_r = f0 + f1 v + f2 v^2 with the published f0 = 0.1 N, f1 = 5 N s/m, f2 = 0.25 N s^2/m^2."""
    return 0.1 + 5.0 * v + 0.25 * v**2


def test_drag_and_initial_state_are_the_published_ones():
    assert models.drag(0.0) == pytest.approx(0.1, abs=1e-15)
    assert models.drag(20.0) == pytest.approx(200.1, rel=1e-15)
    assert np.array_equal(models.X0, [0.0, 20.0, 100.0])


def test_acc_dynamics_by_hand():
    # p' = v, v' = (u - F_r(v)) / m, z' = v0 - v
    system = models.acc_system()
    x, u = np.array([5.0, 18.0, 60.0]), np.array([900.0])
    expected = [18.0, (900.0 - _drag(18.0)) / M, 13.89 - 18.0]
    np.testing.assert_allclose(system.evaluate(x, u), expected, rtol=1e-14)
    heavy = models.acc_system(lead_speed=10.0, mass=2000.0)
    np.testing.assert_allclose(heavy.evaluate(x, u), [18.0, (900.0 - _drag(18.0)) / 2000.0, -8.0], rtol=1e-14)


def test_ames_acc_by_hand():
    acc = models.ames_acc()
    # h = z - 1.8 v, h' + h >= 0: margin = -1.8 (u - F_r) / m + (v0 - v) + z - 1.8 v
    x, u = models.X0, 1200.0
    expected = -1.8 * (u - _drag(20.0)) / M + (13.89 - 20.0) + 100.0 - 1.8 * 20.0
    assert acc.cbf.margin(x, [u]) == pytest.approx(expected, rel=1e-13)
    assert acc.u_min == pytest.approx(-0.3 * M * G) and acc.u_max == pytest.approx(0.3 * M * G)
    np.testing.assert_allclose(acc.H, [[2.0 / M**2]], rtol=1e-15)
    assert acc.clf.slack_weight == pytest.approx(2e-2, rel=1e-15)


def test_hocbf_acc_row_and_bounds_by_hand():
    # the docstring's row: F_r/m - u/m + (p1 + p2)(v0 - v) + p1 p2 (z - l_0) >= 0, default p1 = p2 = 1, l_0 = 10
    acc = models.hocbf_acc()
    x, u = np.array([0.0, 20.0, 40.0]), 3000.0
    expected = _drag(20.0) / M - u / M + 2.0 * (13.89 - 20.0) + (40.0 - 10.0)
    assert acc.cbf.margin(x, [u]) == pytest.approx(expected, rel=1e-13)
    assert acc.u_min == pytest.approx(-0.3 * M * G, rel=1e-15) and acc.u_max == pytest.approx(0.4 * M * G, rel=1e-15)


def test_lane_rows_default_chain_by_hand():
    # bicycle at delta = 0, kappa = 0 (beta = 0, beta' = omega / 2 for l_r = l_f): b = 2 - d, b' = -v sin(mu),
    # b'' = -a sin(mu) - v cos(mu) omega / 2; default p1 = p2 = 1: b'' + 2 b' + b >= 0
    car = models.bicycle_system()
    left, right = models.lane_barriers(car)
    x, (a, omega) = np.array([0.0, 0.5, 0.1, 10.0, 0.0]), (0.7, 0.2)
    b2 = -a * np.sin(0.1) - 10.0 * np.cos(0.1) * omega / 2
    assert left.margin(x, [a, omega], {"kappa": 0.0}) == pytest.approx(b2 - 2 * 10.0 * np.sin(0.1) + 1.5, rel=1e-13)
    assert right.margin(x, [a, omega], {"kappa": 0.0}) == pytest.approx(-b2 + 2 * 10.0 * np.sin(0.1) + 2.5,
                                                                        rel=1e-13)
