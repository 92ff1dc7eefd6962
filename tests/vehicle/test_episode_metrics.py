"""Closed-loop metrics on hand-built runs with known answers: when episodes end, the footprint sizes, contact
between samples, both lane rules, success, and the Wilson intervals of the rates."""

import numpy as np
import pytest

from examples.vehicle.model import layer_model
from examples.vehicle.sim.metrics import Results
from examples.vehicle.sim.simulate import ControlStep, simulate
from perception import wilson_interval
from tests.vehicle._batches import straight_batch


class _Hold:
    """Zero control: the ego keeps its speed and heading (test helper)."""

    name, status_names = "hold", {0: "optimal", 1: "relaxed"}

    def __init__(self, relaxed_every: int = 0):
        self.system, self._every = layer_model(), relaxed_every

    def reset(self, scenarios):
        pass

    def __call__(self, x, ctx, active):
        n = len(active)
        relaxed = self._every and ctx.step % self._every == 0
        return ControlStep(np.zeros((n, 2)), np.full(n, int(bool(relaxed))), np.zeros(n), {})


def test_lane_rules_end_episodes_at_the_sample_where_abs_d_reaches_2():
    sc = straight_batch([[0, 2.0, 0, 6, 0], [0, -2.0, 0, 6, 0], [0, 1.99, 0, 6, 0], [0, 1.5, 0.2, 6, 0]], [None] * 4)
    traj = simulate(sc, _Hold(), steps=10)
    res = Results.from_trajectories(traj)
    # |d| = 2 at the start ends at step 0; 1.99 m with heading 0 never leaves; heading 0.2 rad at 6 m/s moves
    # d by 6 sin(0.2) 0.1 = 0.119 m per step: 1.5 + 5 x 0.119 = 2.096 >= 2 at step 5 (4 steps: 1.977)
    np.testing.assert_array_equal(traj.end_step, [0, 0, 10, 5])
    np.testing.assert_array_equal(res.off_lane, [True, True, False, True])
    np.testing.assert_array_equal(res.off_lane_left, [True, False, False, True])
    s = res.summary()
    assert s["crash_rate"] == 0.75 and s["crash_rate_one_sided"] == 0.5
    assert s["crash_rate_ci"] == list(wilson_interval(3, 4)) and s["crash_rate_one_sided_ci"] == list(
        wilson_interval(2, 4))
    assert s["min_lane_barrier_ct_m"] == pytest.approx(2.0 - (1.5 + 5 * 6 * np.sin(0.2) * 0.1), abs=1e-9)


def test_clearance_uses_5_by_2_m_boxes():
    """Ego at rest beside (3 m to the right: 1 m gap) and behind (7 m back: 2 m gap) an obstacle at (20, 0)."""
    sc = straight_batch([[20, -3.0, 0, 0, 0], [13, 0.0, 0, 0, 0]], [(20.0, 0.0), (20.0, 0.0)])
    traj = simulate(sc, _Hold(), steps=2)
    np.testing.assert_allclose(traj.clearance[:, 0, 0], [1.0, 2.0], atol=1e-12)
    res = Results.from_trajectories(traj)
    assert not res.contact.any() and not res.crashed.any()
    # the footprint barrier is positive at both poses (it needs 2.61 m and 5.68 m there)
    assert np.all(res.min_footprint_barrier > 0)


def test_contact_between_samples_counts_but_is_not_a_crash():
    """120 m/s at d = -1.95 past an obstacle at (18, 0): the samples s = 12, 24 are 6 m from it (no overlap),
    but between them the boxes overlap by 0.05 m laterally for 10 m of travel."""
    sc = straight_batch([[0, -1.95, 0, 120, 0]], [(18.0, 0.0)])
    traj = simulate(sc, _Hold(), steps=3)
    assert np.nanmax(traj.overlap) == 0.0                                  # no overlap at any sample
    assert np.nanmax(traj.overlap_between) == pytest.approx(0.05 * 5 / 10, rel=1e-3)   # Δs = 0 at 1 ms sub-step
    res = Results.from_trajectories(traj)
    assert res.contact[0] and not res.crashed[0] and not res.failed[0] and traj.end_step[0] == 3
    assert not res.success[0]
    assert res.min_footprint_barrier[0] < 0
    untested = simulate(sc, _Hold(), steps=3, check_dt=None)                # samples only: the contact is missed
    assert not Results.from_trajectories(untested).contact[0]


def test_success_needs_passing_every_obstacle_and_no_contact():
    """6 m/s from s = 0 at d = -1.5 past an obstacle at (30, 1.5) (3 m lateral gap): passed after s > 35 m."""
    sc = straight_batch([[0, -1.5, 0, 6, 0], [0, -1.5, 0, 6, 0], [0, 0.0, 0, 6, 0]], [(30.0, 1.5), (80.0, 1.5), None])
    res = Results.from_trajectories(simulate(sc, _Hold(), steps=100))       # 60 m travelled
    np.testing.assert_array_equal(res.success, [True, False, True])        # the second obstacle is 80 m ahead
    s = res.summary()
    assert s["success_rate"] == pytest.approx(2 / 3) and s["success_rate_ci"] == list(wilson_interval(2, 3))
    assert s["contact_rate"] == 0.0 and s["mean_progress_m"] == pytest.approx(60.0)


def test_relaxed_fraction_counts_controller_steps():
    sc = straight_batch([[0, 0.0, 0, 6, 0]] * 2, [None] * 2)
    s = Results.from_trajectories(simulate(sc, _Hold(relaxed_every=4), steps=20)).summary()
    assert s["relaxed_fraction"] == pytest.approx(10 / 40)                  # steps 0, 4, .., 16 of 2 episodes
    assert s["relaxed_fraction_ci"] == list(wilson_interval(10, 40))


def test_between_samples_checks_only_record():
    """The checks integrate the held control again on the side: states, ends and sample metrics are unchanged."""
    sc = straight_batch([[0, -1.95, 0, 120, 0], [0, 1.5, 0.2, 6, 0]], [(18.0, 0.0), None])
    checked, plain = simulate(sc, _Hold(), steps=6), simulate(sc, _Hold(), steps=6, check_dt=None)
    np.testing.assert_array_equal(checked.states, plain.states)
    np.testing.assert_array_equal(checked.end_step, plain.end_step)
    np.testing.assert_array_equal(checked.overlap, plain.overlap)
    assert plain.overlap_between is None and checked.lane_between.shape == (2, 6)
    with pytest.raises(ValueError, match="check_dt must be None or in"):
        simulate(sc, _Hold(), steps=2, check_dt=0.1)
