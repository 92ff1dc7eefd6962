"""Metrics on hand-made polygons and a hand-made trajectory record; files and plots."""

import json

import numpy as np
import pytest

from examples.vehicle.sim import road as rd
from examples.vehicle.sim.geometry import overlap_and_clearance
from examples.vehicle.sim.metrics import (
    Results,
    format_table,
    lane_barrier_values,
    obstacle_barriers,
    save_json,
)
from examples.vehicle.sim.plots import plot_clearance_curve, plot_trajectories
from examples.vehicle.sim.scenarios import ScenarioBatch
from examples.vehicle.sim.simulate import Trajectories


def _box(cx, cy, length, width, angle=0.0):
    c, s = np.cos(angle), np.sin(angle)
    lx, ly = 0.5 * length * np.array([-1, 1, 1, -1]), 0.5 * width * np.array([-1, -1, 1, 1])
    return np.stack([cx + c * lx - s * ly, cy + s * lx + c * ly], axis=-1)


def test_overlap_and_clearance_of_hand_made_boxes():
    ego = np.stack([_box(0, 0, 4, 2)] * 4)
    other = np.stack([
        _box(3, 0, 4, 2),                        # overlaps 1 x 2 of the ego's 8 m^2
        _box(0, 3.5, 4, 2),                      # 1.5 m above: clearance 1.5
        _box(0, 0, 4, 2),                        # identical
        _box(6, 0, 2 * np.sqrt(2), 2 * np.sqrt(2), np.pi / 4),   # diamond whose left vertex is at x = 4
    ])
    frac, dist = overlap_and_clearance(ego, other)
    np.testing.assert_allclose(frac, [0.25, 0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(dist, [0.0, 1.5, 0.0, 2.0], atol=1e-12)


@pytest.mark.parametrize("ego, other, message", [
    (np.zeros((2, 3, 2)), np.zeros((2, 3, 2)), "ego must have shape"),
    (np.zeros((2, 4, 2)), np.zeros((1, 4, 2)), "other must have the shape"),
    (np.full((1, 4, 2), np.nan), np.zeros((1, 4, 2)), "finite"),
    (np.zeros((1, 4, 2)), np.zeros((1, 4, 2)), "positive area"),
])
def test_geometry_errors(ego, other, message):
    with pytest.raises(ValueError, match=message):
        overlap_and_clearance(ego, other)


def _hand_made():
    """Two episodes, 4 steps: episode 0 crashes at step 2, episode 1 completes with |d| > 1 at two states."""
    road = rd.straight(100.0)
    sc = ScenarioBatch((road, road), np.zeros((2, 5)), np.array([[[20.0, 1.0]], [[20.0, -1.5]]]),
                       np.ones((2, 1), bool), 1, 0, np.arange(2))
    states = np.full((2, 5, 5), np.nan)
    states[0, :3] = [[0, 0, 0, 6, 0], [10, 0.5, 0, 6, 0], [19, 0.8, 0, 6, 0]]
    states[1] = [[0, 0, 0, 6, 0], [10, 1.2, 0, 6, 0], [20, 1.4, 0, 6, 0], [30, 0.5, 0, 6, 0], [40, 0, 0, 6, 0]]
    clearance = np.full((2, 5, 1), np.nan)
    clearance[0, 2, 0], clearance[1, 2, 0] = 0.0, 0.9
    status = np.array([[0, 0, -1, -1], [0, 1, 0, 0]])
    times = np.where(status >= 0, 1e-3, np.nan)
    return Trajectories("hand", sc, 0.1, states, np.zeros((2, 4, 2)), status, {0: "optimal", 1: "relaxed"}, times,
                        np.full((2, 5, 1), np.nan), clearance, np.array([2, 4]), np.array([1, 0]), {}, 1.5)


def test_results_of_a_hand_made_record():
    traj = _hand_made()
    res = Results.from_trajectories(traj, meta={"note": "x"})
    s = res.summary()
    assert s["episodes"] == 2 and s["crash_rate"] == 0.5 and s["collisions"] == 1 and s["off_lane"] == 0
    assert s["completed"] == 1
    assert s["min_clearance_mean_m"] == pytest.approx(0.45) and s["min_clearance_worst_m"] == 0.0
    assert s["p_lane_deviation"] == pytest.approx(2 / 8)               # 8 valid states, two with |d| > 1
    assert s["min_lane_barrier_m"] == pytest.approx(0.6)
    b = obstacle_barriers(traj)
    # episode 1 at step 2: (20 - 20)^2 + (1.4 - (-6.5))^2 - 7.9^2 = 0
    assert b[1, 2, 0] == pytest.approx(0.0, abs=1e-12)
    assert s["min_obstacle_barrier_m2"] == pytest.approx(np.nanmin(b))
    assert s["status_counts"] == {"optimal": 5, "relaxed": 1}
    assert s["mean_progress_m"] == pytest.approx((19 + 40) / 2)
    np.testing.assert_allclose(lane_barrier_values(traj)[1, 2], [0.6, 3.4])
    lam, p = res.clearance_curve([0.0, 0.5, 1.0])
    np.testing.assert_allclose(p, [0.5, 0.5, 0.0])


def test_files_and_plots(tmp_path):
    res = Results.from_trajectories(_hand_made())
    csv = res.to_csv(tmp_path / "hand.csv").read_text().splitlines()
    assert csv[0].startswith("episode,n_obstacles,end_step,crashed") and len(csv) == 3
    data = json.loads(save_json([res], tmp_path / "m.json", extra={"command": "x"}).read_text())
    assert set(data) == {"run", "hand"} and data["hand"]["crash_rate"] == 0.5
    table = format_table([res])
    assert "hand" in table and "crash" in table
    assert plot_trajectories(_hand_made(), tmp_path / "t.png").stat().st_size > 1000
    assert plot_clearance_curve([res], tmp_path / "c.png").stat().st_size > 1000
