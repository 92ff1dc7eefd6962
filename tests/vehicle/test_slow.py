"""The issue's must-hold figures over the paper's 1000 episodes (``pytest -m slow``).

- NMPC expert: zero crashes and zero off-lane ends (compiled fast path; ~15-60 min on 2 shared cores, so
  ``HOCBF_NMPC_EPISODES`` may lower the count; the number run is part of the test id);
- LQR + CBF safety filter with ground-truth states and fixed penalties, 1000 episodes x 200 steps: zero crashes and
  ground-truth barriers >= 0 (about a minute); the same LQR without the filter crashes in most episodes.
"""

import os

import numpy as np
import pytest

from examples.vehicle.expert.filtered import SafetyFiltered
from examples.vehicle.expert.lqr import LaneLQR
from examples.vehicle.expert.nmpc_expert import NMPCExpert
from examples.vehicle.sim.metrics import Results
from examples.vehicle.sim.scenarios import sample_scenarios
from examples.vehicle.sim.simulate import simulate

EPISODES = 1000
STEPS = 200
NMPC_EPISODES = int(os.environ.get("HOCBF_NMPC_EPISODES", EPISODES))

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scenarios():
    return sample_scenarios(EPISODES, seed=0)


@pytest.mark.parametrize("episodes", [NMPC_EPISODES])
def test_nmpc_expert_zero_crashes_zero_off_lane(scenarios, episodes):
    traj = simulate(scenarios.subset(slice(0, episodes)), NMPCExpert(compiled=True), steps=STEPS)
    s = Results.from_trajectories(traj).summary()
    assert s["collisions"] == 0 and s["off_lane"] == 0
    assert s["status_counts"].get("failed", 0) == 0
    assert s["min_obstacle_barrier_m2"] > 0.0                                   # inside the CBF's 7.9 m disks


def test_filter_zero_crashes_and_nonnegative_barriers(scenarios):
    traj = simulate(scenarios, SafetyFiltered(LaneLQR()), steps=STEPS)
    s = Results.from_trajectories(traj).summary()
    assert s["collisions"] == 0 and s["off_lane"] == 0
    assert s["min_obstacle_barrier_m2"] >= 0.0 and s["min_lane_barrier_m"] >= 0.0
    assert s["status_counts"] == {"optimal": int(np.sum(traj.status >= 0))}
    assert s["wall_time_s"] < 600


def test_nominal_without_filter_crashes_often(scenarios):
    s = Results.from_trajectories(simulate(scenarios, LaneLQR(), steps=STEPS)).summary()
    assert s["collision_rate"] > 0.5


def test_reproduce_runs_the_whole_pipeline_on_a_tiny_budget(tmp_path):
    """generate (x3) -> train-estimator -> train --perception -> evaluate (about 4 minutes); a 12-episode
    estimator leaves no lane to calibrate (its edge errors reach 2 m), so the margin is given."""
    import json

    from examples.vehicle.cli import main

    out = tmp_path / "run"
    assert main(["reproduce", "--out", str(out), "--episodes", "12", "--steps", "40", "--eval-episodes", "4",
                 "--lane-margin", "0.45", "--workers", "1"]) == 0
    metrics = json.loads((out / "estimator" / "metrics.json").read_text())
    assert set(metrics["test"]["mae"]) >= {"d", "d_obs", "ds_mask"} and len(metrics["datasets"]) == 3
    assert metrics["datasets"][2]["config"]["pose_jitter"] == [1.2, 0.08]
    results = json.loads((out / "evaluation" / "results.json").read_text())
    assert results["variants"]["dcbf_gt"]["episodes"] == 4
    assert results["variants"]["dcbf_gt"]["collisions"] == 0
    assert results["variants"]["dcbf_learned"]["meta"]["lane_margin"] == 0.45
    assert results["variants"]["dcbf_learned"]["meta"]["lane_margin_source"] == "argument"
    assert not (out / "checkpoints" / "lane_calibration.json").exists()
