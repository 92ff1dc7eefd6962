"""hocbf.models' small systems and the bicycle's rows against their equations written out by hand in NumPy."""

import numpy as np
import pytest

from hocbf import ConstraintSet, models


def _bicycle_by_hand(x, u, kappa, l_r, l_f):
    """Eq. 12 of the driving study: x = (s, d, mu, v, delta), u = (a, omega)."""
    s, d, mu, v, delta = x
    beta = np.arctan(l_r / (l_r + l_f) * np.tan(delta))
    s_dot = v * np.cos(mu + beta) / (1.0 - d * kappa)
    return np.array([s_dot, v * np.sin(mu + beta), v / l_r * np.sin(beta) - kappa * s_dot, u[0], u[1]])


@pytest.mark.parametrize("l_r, l_f", [(models.BICYCLE_L_R, models.BICYCLE_L_F), (1.2, 3.1)])
def test_bicycle_matches_the_equations_by_hand(l_r, l_f):
    car = models.bicycle_system(l_r, l_f)
    assert car.state_names == ("s", "d", "mu", "v", "delta") and car.control_names == ("a", "omega")
    assert car.param_names == ("kappa",) and car.name == "vehicle"
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = np.r_[rng.uniform(0, 50), rng.uniform(-2, 2), rng.uniform(-0.5, 0.5), rng.uniform(0, 15),
                  rng.uniform(-0.7, 0.7)]
        u, kappa = rng.uniform(-3, 3, 2), rng.uniform(-0.05, 0.05)
        np.testing.assert_allclose(car.evaluate(x, u, {"kappa": kappa}), _bicycle_by_hand(x, u, kappa, l_r, l_f),
                                   rtol=1e-13, atol=1e-13)


def test_unicycle_and_double_integrator_match_the_equations_by_hand():
    uni = models.unicycle_system()
    assert uni.state_names == ("px", "py", "theta", "v") and uni.control_names == ("omega", "a")
    np.testing.assert_allclose(uni.evaluate([1.0, -2.0, 0.7, 3.0], [0.4, -1.5]),
                               [3.0 * np.cos(0.7), 3.0 * np.sin(0.7), 0.4, -1.5], rtol=1e-15)
    di = models.double_integrator_system()
    assert di.name == "di" and models.double_integrator_system("wall").name == "wall"
    assert di.state_names == ("p", "v") and di.control_names == ("a",)
    np.testing.assert_allclose(di.evaluate([0.3, -1.2], [2.5]), [-1.2, 2.5], rtol=0)


def test_lane_rows_hold_the_offset_with_the_given_penalties():
    """``psi_2 = b'' + (p1 + p2) b' + p1 p2 b`` of ``b = 2 - d``; at mu = delta = 0 and d' = 0, ``b'' = -v omega / 2``
    (``d'' = v cos(mu + beta) beta'``, ``beta' = omega / 2`` at delta = 0 for l_r = l_f)."""
    car = models.bicycle_system()
    left, right = models.lane_barriers(car, threshold=1.5, penalties=(2.0, 3.0))
    assert (left.name, right.name) == ("lane_left", "lane_right")
    x, v = np.array([0.0, 0.5, 0.0, 6.0, 0.0]), 6.0
    out = ConstraintSet([left, right]).evaluate(x, {"kappa": 0.0})
    b = np.array([1.5 - 0.5, 1.5 + 0.5])
    np.testing.assert_allclose(out["b"], b, rtol=1e-15)
    np.testing.assert_allclose(out["A"], [[0.0, -v / 2], [0.0, v / 2]], atol=1e-14)
    np.testing.assert_allclose(out["c"], 6.0 * b, rtol=1e-14)


def test_obstacle_disk_names_its_centre_and_dcbf_penalties():
    car = models.bicycle_system()
    disk = models.obstacle_barrier(car, index=3, radius=2.0)
    assert disk.name == "obs3" and disk.param_names == ("kappa", "obs3_s", "obs3_d", "obs3_p1", "obs3_p2")
    params = {"kappa": 0.0, "obs3_s": 10.0, "obs3_d": 1.0, "obs3_p1": 1.0, "obs3_p2": 1.0}
    b = ConstraintSet([disk]).evaluate([7.0, -3.0, 0.0, 0.0, 0.0], params)["b"]
    np.testing.assert_allclose(b[0], 3.0**2 + 4.0**2 - 2.0**2, rtol=1e-15)
    fixed = models.obstacle_barrier(car, penalties=(1.0, 1.0))
    assert fixed.param_names == ("kappa", "obs0_s", "obs0_d")
