"""Crash and clearance accounting of the closed loop on hand-built runs: a crash at an odd step counts, the 5 %
overlap threshold, the 5 x 2 m boxes, and what each rate and aggregate is made of."""

import numpy as np
import pytest

from examples.vehicle.model import layer_model
from examples.vehicle.sim.metrics import Results, format_table, passed_obstacles
from examples.vehicle.sim.simulate import ControlStep, simulate
from tests.vehicle._batches import straight_batch


class _Hold:
    """Zero control: the ego keeps its speed and heading (test helper)."""

    name, status_names = "hold", {0: "optimal"}

    def __init__(self):
        self.system = layer_model()

    def reset(self, scenarios):
        pass

    def __call__(self, x, ctx, active):
        n = len(active)
        return ControlStep(np.zeros((n, 2)), np.zeros(n, dtype=int), np.zeros(n), {})


@pytest.fixture(scope="module")
def run():
    """Four episodes of 12 steps at 0.1 s, obstacles 5 x 2 m like the ego:

    0. from s = -1 at 10 m/s straight at an obstacle at (10, 0): the boxes overlap by s - 5 m of 5, i.e. 20 % at
       s = 6, step 7 (an odd step), after touching at step 6;
    1. the same from s = 0: 20 % at step 6;
    2. at rest beside an obstacle at (10, 1.92): 0.08 m of the 2 m width, 4 % of the ego's area: contact, no crash;
    3. at rest beside one at (10, 1.88): 6 %, a crash at step 0.
    """
    sc = straight_batch([[-1, 0, 0, 10, 0], [0, 0, 0, 10, 0], [10, 0, 0, 0, 0], [10, 0, 0, 0, 0]],
                [(10.0, 0.0), (10.0, 0.0), (10.0, 1.92), (10.0, 1.88)])
    traj = simulate(sc, _Hold(), steps=12)
    return traj, Results.from_trajectories(traj)


def test_episodes_end_at_the_first_sample_above_5_percent_overlap(run):
    traj, res = run
    np.testing.assert_array_equal(traj.end_step, [7, 6, 12, 0])
    np.testing.assert_array_equal(res.crashed, [True, True, False, True])
    np.testing.assert_allclose(traj.overlap[0, 7, 0], 0.2, rtol=1e-12)
    np.testing.assert_allclose(traj.overlap[2, :, 0], 0.04, rtol=1e-9)
    np.testing.assert_allclose(traj.overlap[3, 0, 0], 0.06, rtol=1e-9)
    assert np.all(np.isnan(traj.states[0, 8:])) and np.all(np.isfinite(traj.states[0, :8]))


def test_a_crash_at_an_odd_step_counts_towards_the_crash_rate(run):
    _, res = run
    s = res.summary()
    assert s["collisions"] == 3 and s["crash_rate"] == 0.75 and s["collision_rate"] == 0.75
    assert s["off_lane"] == 0 and s["completed"] == 1 and s["contacts"] == 4 and s["successes"] == 0
    np.testing.assert_array_equal(res.failed, [True, True, False, True])


def test_clearance_between_the_5_by_2_m_boxes(run):
    traj, res = run
    # episode 1: s = 3, 4 at steps 3, 4: the gap between the bumpers is 10 - 5 - s = 2, 1 m; 0 once touching
    np.testing.assert_allclose(traj.clearance[1, 3:7, 0], [2.0, 1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(res.min_clearance, [0.0, 0.0, 0.0, 0.0])
    # the clearance curve counts a crash as 0 m; the contact of episode 2 is 0 m too
    lam, p = res.clearance_curve([0.0, 1.0])
    np.testing.assert_array_equal(p, [0.0, 0.0])


def test_progress_and_end_states(run):
    _, res = run
    np.testing.assert_allclose(res.progress, [7.0, 6.0, 0.0, 0.0], atol=1e-9)
    assert res.summary()["mean_progress_m"] == pytest.approx(13.0 / 4)


def test_clearance_curve_and_aggregates_without_crashes():
    """At rest on the centre line 3 m beside (1 m gap) and 4 m beside (2 m gap) an obstacle; a third episode at
    d = 1.5 m without one."""
    sc = straight_batch([[10, 0.0, 0, 0, 0], [10, 0.0, 0, 0, 0], [0, 1.5, 0, 0, 0]], [(10.0, 3.0), (10.0, -4.0), None])
    res = Results.from_trajectories(simulate(sc, _Hold(), steps=3))
    np.testing.assert_allclose(res.min_clearance[:2], [1.0, 2.0], atol=1e-12)
    assert np.isnan(res.min_clearance[2])
    lam, p = res.clearance_curve([0.0, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(p, [1.0, 0.5, 0.5, 0.0])
    s = res.summary()
    assert s["episodes_with_clearance"] == 2
    assert s["min_clearance_mean_m"] == pytest.approx(1.5) and s["min_clearance_worst_m"] == pytest.approx(1.0)
    # |d| = 1.5 > 1 m in episode 2 (4 states) of 12 states
    assert s["p_lane_deviation"] == pytest.approx(4 / 12)
    np.testing.assert_allclose(res.deviation_fraction, [0.0, 0.0, 1.0])
    assert s["min_lane_barrier_m"] == pytest.approx(2.0 - 1.5)
    assert s["crash_rate"] == 0.0 and s["completed"] == 3
    # the footprint barrier per episode: positive beside the obstacles (no contact), NaN without one
    assert res.min_footprint_barrier.shape == (3,)
    assert np.all(res.min_footprint_barrier[:2] > 0) and np.isnan(res.min_footprint_barrier[2])


def test_an_episode_ended_at_step_0_counts_its_one_state():
    # |d| = 2 at the start: off the lane at step 0, its only state has |d| > 1
    sc = straight_batch([[0, 2.0, 0, 6, 0], [0, 0.0, 0, 6, 0]], [None, None])
    res = Results.from_trajectories(simulate(sc, _Hold(), steps=4))
    np.testing.assert_array_equal(res.end_step, [0, 4])
    np.testing.assert_allclose(res.deviation_fraction, [1.0, 0.0])
    assert res.summary()["p_lane_deviation"] == pytest.approx(1 / 6)


def test_passing_an_obstacle_needs_its_front_bumper_behind_the_rear_bumper():
    # at rest at s = 3 on the centre line, obstacles 4.4 m to the side and 5.5, 5 and 4.5 m behind (centre to centre)
    sc = straight_batch([[3, 0.0, 0, 0, 0]] * 4, [(-2.5, 4.4), (-2.0, 4.4), (-1.5, 4.4), None])
    traj = simulate(sc, _Hold(), steps=2)
    # 5.5 m > 5 m: passed; exactly a car length (the bumpers touch) or less: not passed; no obstacle: passed
    np.testing.assert_array_equal(passed_obstacles(traj), [True, False, False, True])


class _RelaxEvery(_Hold):
    """Zero control, status "relaxed" at every other step."""

    name, status_names = "relax", {0: "optimal", 1: "relaxed"}

    def __call__(self, x, ctx, active):
        out = super().__call__(x, ctx, active)
        return ControlStep(out.u, np.full(len(active), ctx.step % 2), out.solve_time, {})


def test_a_run_without_obstacles_has_no_clearance_and_says_so():
    # one episode, 3 steps, no obstacle: the relaxed steps are 1 of 3 (steps 0, 1, 2: step 1)
    res = Results.from_trajectories(simulate(straight_batch([[0, 0.0, 0, 6, 0]], [None]), _RelaxEvery(), steps=3))
    lam, p = res.clearance_curve([0.0, 1.0])
    np.testing.assert_array_equal(lam, [0.0, 1.0])
    assert np.all(np.isnan(p))
    s = res.summary()
    assert s["relaxed_fraction"] == pytest.approx(1 / 3) and s["status_counts"] == {"optimal": 2, "relaxed": 1}
    assert s["min_clearance_mean_m"] is None and s["episodes_with_clearance"] == 0
    table = format_table([res]).splitlines()
    header, row = table[0].split(), table[2].split()
    assert header[:3] == ["controller", "episodes", "crash"] and row[:3] == ["relax", "1", "0.000"]
    assert row[5:7] == ["-", "-"]          # the clearance columns: no obstacle
    assert table[3] == "relax: status {'optimal': 2, 'relaxed': 1}"
