"""Scenarios: seeded determinism, the paper's placement protocol, sorted/parked disk slots, batched curvature."""

import numpy as np
import pytest

from examples.vehicle.constants import DISK_RADIUS, PARK_GAP
from examples.vehicle.model import disk_centre
from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios


def test_same_seed_same_scenarios_and_episode_independent_of_batch():
    a = sample_scenarios(12, seed=3)
    b = sample_scenarios(12, seed=3)
    np.testing.assert_array_equal(a.x0, b.x0)
    np.testing.assert_array_equal(a.obstacles, b.obstacles)
    part = sample_scenarios(4, seed=3, start=5)
    np.testing.assert_array_equal(part.x0, a.x0[5:9])
    np.testing.assert_array_equal(part.obstacles, a.obstacles[5:9])
    np.testing.assert_array_equal(part.episode_ids, np.arange(5, 9))
    other = sample_scenarios(12, seed=4)
    assert not np.allclose(other.x0, a.x0)


def test_paper_protocol_ranges():
    sc = sample_scenarios(300, seed=0)
    s0, d0, mu0, v0, delta0 = sc.x0.T
    assert np.all((v0 >= 5.5) & (v0 <= 6.5))
    assert np.all(np.abs(d0) <= 1.0) and np.all(np.abs(mu0) <= 0.1) and np.all(delta0 == 0)
    assert sc.present.all() and sc.max_obstacles == 1
    ahead = sc.obstacles[:, 0, 0] - s0
    assert np.all((ahead >= 15.0) & (ahead <= 25.0))
    lateral = np.abs(sc.obstacles[:, 0, 1])
    assert np.all((lateral >= 1.0) & (lateral <= 1.5))
    sides = np.sign(sc.obstacles[:, 0, 1])
    assert 0.35 < np.mean(sides > 0) < 0.65                      # both sides occur


def test_variable_number_of_obstacles_and_spacing():
    sc = sample_scenarios(200, seed=1, config=ScenarioConfig(n_obstacles=(0, 3), n_disks=2))
    counts = sc.n_obstacles
    assert set(np.unique(counts)) == {0, 1, 2, 3}
    assert sc.n_disks == 2 and sc.max_obstacles == 3
    for i in np.flatnonzero(counts >= 2):
        gaps = np.diff(sc.obstacles[i, : counts[i], 0])
        assert np.all((gaps >= 35.0) & (gaps <= 50.0))
    assert np.all(np.isnan(sc.obstacles[~sc.present]))


def test_disks_sorted_nearest_first_and_absent_ones_parked():
    sc = sample_scenarios(50, seed=2, config=ScenarioConfig(n_obstacles=(0, 3), n_disks=3))
    s_ego = sc.x0[:, 0] + 30.0
    disks = sc.disks(s_ego)
    for b in range(len(sc)):
        real = ~disks.moving[b]
        assert real.sum() == sc.n_obstacles[b]
        idx = disks.index[b, real]
        dist = np.abs(sc.obstacles[b, idx, 0] - s_ego[b])
        assert np.all(np.diff(dist) >= 0)                                # nearest first
        np.testing.assert_allclose(disks.s[b, real], sc.obstacles[b, idx, 0])
        np.testing.assert_allclose(disks.d[b, real], disk_centre(sc.obstacles[b, idx, 1]))
        parked = np.flatnonzero(~real)
        np.testing.assert_allclose(disks.s[b, parked], s_ego[b])          # moves with the ego
        park = 2.0 + PARK_GAP + DISK_RADIUS
        np.testing.assert_allclose(np.abs(disks.d[b, parked]), park)
        # a parked disk's edge lies outside the lane on its side
        assert np.all(np.abs(disks.d[b, parked]) - DISK_RADIUS > 2.0)


def test_fewer_slots_than_obstacles_keeps_the_nearest():
    sc = sample_scenarios(20, seed=5, config=ScenarioConfig(n_obstacles=3, n_disks=1))
    s_ego = sc.obstacles[:, 1, 0] - 1.0                     # just before the second obstacle
    disks = sc.disks(s_ego)
    assert disks.s.shape == (20, 1)
    np.testing.assert_array_equal(disks.index[:, 0], 1)


@pytest.mark.parametrize("road", ["random", "straight", "s_bend", "mixed"])
def test_batched_curvature_equals_each_road(road):
    sc = sample_scenarios(12, seed=0, config=ScenarioConfig(road=road))
    s = np.linspace(-5.0, 320.0, 97)[None, :] + np.zeros((12, 1))
    ref = np.stack([r.kappa(si) for r, si in zip(sc.roads, s)])
    np.testing.assert_allclose(sc.kappa(s), ref, atol=1e-15)
    sub = sc.subset([3, 1])
    np.testing.assert_allclose(sub.kappa(s[:2]), ref[[3, 1]], atol=1e-15)


def test_obstacle_corners_are_5_by_2_boxes_on_the_road():
    sc = sample_scenarios(5, seed=0)
    corners = sc.obstacle_corners()
    assert corners.shape == (5, 1, 4, 2)
    edges = np.linalg.norm(np.diff(corners[:, 0], axis=1, append=corners[:, 0, :1]), axis=-1)
    np.testing.assert_allclose(edges[:, [0, 2]], 5.0, atol=1e-9)
    np.testing.assert_allclose(edges[:, [1, 3]], 2.0, atol=1e-9)


@pytest.mark.parametrize("kwargs, message", [
    ({"n_obstacles": -1}, "n_obstacles"),
    ({"n_obstacles": (2, 1)}, "n_obstacles"),
    ({"n_disks": 0}, "n_disks"),
    ({"road": "highway"}, "road must be"),
    ({"ahead": (25.0, 15.0)}, "ahead"),
    ({"lateral": (-1.0, 1.0)}, "lateral"),
])
def test_config_errors_name_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ScenarioConfig(**kwargs)


def test_sampling_and_lookup_errors():
    with pytest.raises(ValueError, match="n must be"):
        sample_scenarios(0)
    with pytest.raises(ValueError, match="seed"):
        sample_scenarios(2, seed=-1)
    sc = sample_scenarios(2)
    with pytest.raises(ValueError, match="s_ego"):
        sc.disks(np.zeros(3))
    with pytest.raises(ValueError, match="leading batch"):
        sc.kappa(np.zeros(3))
