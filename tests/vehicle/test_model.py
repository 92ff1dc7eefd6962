"""The simulated vehicle model against independent references.

- the simulator's RK4 (symbolic model, curvature looked up at every stage) against fine explicit-Euler
  integrations (Richardson-extrapolated) of paper eq. 12 written out by hand in NumPy;
- the curvilinear model against the road geometry: finite differences of the world position of a simulated
  trajectory give speed ``v`` and direction ``heading(s) + mu + beta``;
- the 7-state expert model is the dynamic extension of the 5-state layer model;
- the layer model and its rows are :mod:`hocbf.models`' bicycle at the case study's constants.
"""

import numpy as np

from examples.vehicle.constants import DISK_RADIUS, L_F, L_R, LANE_THRESHOLD
from examples.vehicle.model import expert_model, lane_barriers, layer_model, obstacle_barrier
from examples.vehicle.sim import road as rd
from examples.vehicle.sim.scenarios import ScenarioBatch
from examples.vehicle.sim.simulate import _Integrator
from hocbf import ConstraintSet, models


def _eq12(x, u, kappa):
    """Paper eq. 12, by hand: x = (s, d, mu, v, delta), u = (a, omega)."""
    s, d, mu, v, delta = x
    beta = np.arctan(L_R / (L_R + L_F) * np.tan(delta))
    D = 1.0 - d * kappa
    return np.array([v * np.cos(mu + beta) / D, v * np.sin(mu + beta),
                     v / L_R * np.sin(beta) - kappa * v * np.cos(mu + beta) / D, u[0], u[1]])


def _batch(road, x0):
    x0 = np.atleast_2d(x0)
    return ScenarioBatch((road,) * len(x0), x0, np.full((len(x0), 1, 2), np.nan), np.zeros((len(x0), 1), bool), 1,
                         0, np.arange(len(x0)))


def test_rk4_matches_fine_euler_of_hand_written_eq12():
    road = rd.random_road(7, length=200.0, kappa_max=0.04)
    x0 = np.array([10.0, 0.4, 0.05, 7.0, 0.1])
    batch = _batch(road, x0)
    integrate = _Integrator(layer_model(), 0.1, substeps=1)
    u = np.array([[0.8, -0.3]])
    x = x0[None].copy()
    for _ in range(20):                                   # 2 s
        x = integrate(x, u, batch.kappa)
    def euler(h):
        z = x0.copy()
        for _ in range(round(2.0 / h)):
            z = z + h * _eq12(z, u[0], float(road.kappa(z[0])))
        return z

    reference = 2 * euler(5e-5) - euler(1e-4)             # Richardson: first-order error removed
    np.testing.assert_allclose(x[0], reference, atol=1e-5)


def test_curvilinear_motion_matches_road_geometry_by_finite_differences():
    road = rd.s_bend(kappa=0.04)
    x0 = np.array([[15.0, -0.8, 0.1, 6.0, 0.2]])
    batch = _batch(road, x0)
    integrate = _Integrator(layer_model(), 0.01, substeps=2)
    x, traj = x0.copy(), [x0[0]]
    for _ in range(300):
        x = integrate(x, np.array([[0.3, -0.2]]), batch.kappa)
        traj.append(x[0])
    traj = np.array(traj)
    X, Y, heading = road.to_world(traj[:, 0], traj[:, 1], traj[:, 2])
    dt = 0.01
    vx, vy = np.gradient(X, dt), np.gradient(Y, dt)
    beta = np.arctan(0.5 * np.tan(traj[:, 4]))
    inner = slice(2, -2)
    np.testing.assert_allclose(np.hypot(vx, vy)[inner], traj[inner, 3], rtol=1e-3)
    direction = np.angle(np.exp(1j * (np.arctan2(vy, vx) - heading - beta)))
    np.testing.assert_allclose(direction[inner], 0.0, atol=1e-3)


def test_expert_model_is_the_dynamic_extension():
    layer, expert = layer_model(), expert_model()
    assert expert.state_names == ("s", "d", "mu", "v", "delta", "a", "omega")
    assert expert.control_names == ("jerk", "steer_acc")
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.concatenate([rng.uniform(-1, 1, 3), [rng.uniform(0, 15)], rng.uniform(-0.7, 0.7, 1)])
        ua, v = rng.uniform(-1, 1, 2), rng.uniform(-5, 5, 2)
        kappa = {"kappa": rng.uniform(-0.05, 0.05)}
        full = expert.evaluate(np.concatenate([x, ua]), v, kappa)
        np.testing.assert_allclose(full[:5], layer.evaluate(x, ua, kappa), atol=1e-12)
        np.testing.assert_allclose(full[5:], v, atol=1e-15)


def test_the_layer_model_and_its_rows_are_the_library_bicycle_at_the_case_study_constants():
    """One definition: the case study's model and rows equal :mod:`hocbf.models`' built with L_R, L_F, the lane
    threshold and the disk radius, at random states, controls and parameters."""
    car, ref = layer_model(), models.bicycle_system(L_R, L_F)
    ours = ConstraintSet([obstacle_barrier(car, 0), *lane_barriers(car)])
    theirs = ConstraintSet([models.obstacle_barrier(ref, 0, DISK_RADIUS), *models.lane_barriers(ref, LANE_THRESHOLD)])
    assert ours.param_names == theirs.param_names == ("kappa", "obs0_s", "obs0_d", "obs0_p1", "obs0_p2")
    rng = np.random.default_rng(8)
    for _ in range(10):
        x = np.r_[rng.uniform(0, 50), rng.uniform(-2, 2), rng.uniform(-0.5, 0.5), rng.uniform(0, 15),
                  rng.uniform(-0.7, 0.7)]
        u = rng.uniform(-3, 3, 2)
        theta = np.r_[rng.uniform(-0.05, 0.05), rng.uniform(0, 50), rng.uniform(-7, 7), rng.uniform(0.1, 4, 2)]
        kappa = {"kappa": theta[0]}
        np.testing.assert_array_equal(car.evaluate(x, u, kappa), ref.evaluate(x, u, kappa))
        np.testing.assert_allclose(car.evaluate(x, u, kappa), _eq12(x, u, theta[0]), rtol=1e-12, atol=1e-12)
        got, want = ours.evaluate(x, theta), theirs.evaluate(x, theta)
        for key in ("A", "c", "b"):
            np.testing.assert_array_equal(got[key], want[key])
