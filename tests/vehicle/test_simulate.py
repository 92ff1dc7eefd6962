"""The lockstep simulator: shapes, batch independence, episode ends, and short closed loops of every controller."""

import numpy as np
import pytest

from examples.vehicle.expert.filtered import SafetyFiltered
from examples.vehicle.expert.lqr import LaneLQR
from examples.vehicle.expert.nmpc_expert import NMPCExpert
from examples.vehicle.model import layer_model
from examples.vehicle.sim import road as rd
from examples.vehicle.sim.scenarios import ScenarioBatch, sample_scenarios
from examples.vehicle.sim.simulate import END_REASONS, ControlStep, simulate


class _Constant:
    """Applies one constant control to every episode (test helper)."""

    name, status_names = "constant", {0: "ok"}

    def __init__(self, u):
        self.system, self._u = layer_model(), np.asarray(u, dtype=float)

    def reset(self, scenarios):
        pass

    def __call__(self, x, ctx, active):
        n = len(active)
        return ControlStep(np.tile(self._u, (n, 1)), np.zeros(n, int), np.zeros(n), {"speed": x[:, 3]})


def _single(road, x0, obstacle=None):
    obs = np.full((1, 1, 2), np.nan) if obstacle is None else np.array([[obstacle]], dtype=float)
    return ScenarioBatch((road,), np.array([x0], dtype=float), obs, np.array([[obstacle is not None]]), 1, 0,
                         np.arange(1))


def test_shapes_and_recorded_extras():
    sc = sample_scenarios(4, seed=0)
    traj = simulate(sc, _Constant([0.0, 0.0]), steps=15)
    assert traj.states.shape == (4, 16, 5) and traj.controls.shape == (4, 15, 2)
    assert traj.status.shape == (4, 15) and traj.clearance.shape == (4, 16, 1)
    assert traj.extras["speed"].shape == (4, 15)
    np.testing.assert_allclose(traj.states[:, 0], sc.x0)


def test_lockstep_batch_equals_episodes_run_one_by_one():
    sc = sample_scenarios(3, seed=4)
    together = simulate(sc, LaneLQR(), steps=30)
    for i in range(3):
        alone = simulate(sc.subset([i]), LaneLQR(), steps=30)
        np.testing.assert_allclose(alone.states[0], together.states[i], atol=1e-12, equal_nan=True)


def test_leaving_the_lane_ends_and_freezes_the_episode():
    traj = simulate(_single(rd.straight(), [0.0, 0.0, 0.3, 6.0, 0.0]), _Constant([0.0, 0.0]), steps=40)
    assert traj.off_lane[0] and END_REASONS[traj.end_reason[0]] == "off_lane"
    t = traj.end_step[0]
    assert abs(traj.states[0, t, 1]) > 2.0 >= abs(traj.states[0, t - 1, 1])
    assert np.all(np.isnan(traj.states[0, t + 1:])) and np.all(traj.status[0, t:] == -1)


def test_driving_into_an_obstacle_is_a_crash():
    traj = simulate(_single(rd.straight(), [0.0, 0.0, 0.0, 6.0, 0.0], obstacle=(15.0, 1.0)), _Constant([0, 0]),
                    steps=40)
    assert traj.crashed[0]
    t = traj.end_step[0]
    assert traj.overlap[0, t, 0] > 0.05 and traj.clearance[0, t, 0] == 0.0
    assert np.nanmax(traj.overlap[0, :t, 0]) <= 0.05


def test_nominal_crashes_and_filter_avoids_on_the_same_scenarios():
    sc = sample_scenarios(40, seed=11)
    nominal = simulate(sc, LaneLQR(), steps=120)
    filtered = simulate(sc, SafetyFiltered(LaneLQR()), steps=120)
    assert nominal.crashed.mean() > 0.5
    assert not filtered.crashed.any() and not filtered.off_lane.any()
    assert np.nanmin(filtered.extras["barrier"]) >= 0.0
    assert set(np.unique(filtered.status[filtered.status >= 0])) <= {0}          # every QP optimal


def test_nmpc_short_closed_loop():
    sc = sample_scenarios(2, seed=0)
    traj = simulate(sc, NMPCExpert(), steps=20)
    assert traj.states.shape == (2, 21, 7)
    assert np.all(traj.status == 0)
    assert np.all(np.isfinite(traj.solve_time)) and np.all(traj.solve_time > 0)


def test_bad_controller_output_is_an_error():
    class Broken(_Constant):
        def __call__(self, x, ctx, active):
            out = super().__call__(x, ctx, active)
            return out._replace(u=out.u[:, :1])

    with pytest.raises(ValueError, match="returned controls of shape"):
        simulate(sample_scenarios(2), Broken([0.0, 0.0]), steps=2)
    with pytest.raises(ValueError, match="steps"):
        simulate(sample_scenarios(2), _Constant([0, 0]), steps=0)
    with pytest.raises(TypeError, match="ScenarioBatch"):
        simulate([1, 2], _Constant([0, 0]), steps=2)


def test_batched_filter_equals_the_deployed_safety_filter():
    sc = sample_scenarios(6, seed=3)
    batched = simulate(sc, SafetyFiltered(LaneLQR()), steps=60)
    one_by_one = simulate(sc, SafetyFiltered(LaneLQR(), engine="filter"), steps=60)
    np.testing.assert_allclose(one_by_one.controls, batched.controls, atol=1e-7, equal_nan=True)
    np.testing.assert_array_equal(one_by_one.status, batched.status)
