"""``evaluate_variants``: every variant's chunks in one pool, and the figures' trajectories are evaluated episodes."""

import numpy as np
import pytest

pytest.importorskip("torch")

from examples.vehicle.evaluation.commands import ASSETS  # noqa: E402
from examples.vehicle.evaluation.evaluate import evaluate_variant, evaluate_variants  # noqa: E402

CHECKPOINTS = {"no_dcbf": ASSETS / "policy_none.pt", "dcbf_gt": ASSETS / "policy_dcbf.pt"}


def _evaluate(workers: int):
    return evaluate_variants(CHECKPOINTS, episodes=5, steps=30, workers=workers, batch=2, progress=False,
                             keep={"no_dcbf": 3})


@pytest.fixture(scope="module")
def one_process():
    return _evaluate(1)


def test_kept_trajectories_are_the_first_evaluated_episodes_counted_like_the_table(one_process):
    results, _, traj = one_process["no_dcbf"]
    assert traj.scenarios.episode_ids.tolist() == [0, 1, 2]
    np.testing.assert_array_equal(traj.crashed, results.crashed[:3])
    np.testing.assert_array_equal(traj.off_lane, results.off_lane[:3])
    np.testing.assert_array_equal(traj.end_step, results.end_step[:3])
    assert one_process["dcbf_gt"][2] is None                  # not asked for


@pytest.mark.slow
def test_one_pool_gives_the_same_episodes_as_one_process_and_as_one_variant(one_process):
    # the same chunks alone and next to another variant: identical; two workers split the episodes into other
    # lockstep batches, whose float32 network rounding moves clearances by ~1e-5 m, not the outcomes
    alone, _ = evaluate_variant("dcbf_gt", CHECKPOINTS["dcbf_gt"], episodes=5, steps=30, workers=1, batch=2,
                                progress=False)
    np.testing.assert_array_equal(alone.min_clearance, one_process["dcbf_gt"][0].min_clearance)
    two_workers = _evaluate(2)
    for name in CHECKPOINTS:
        one, two = one_process[name][0], two_workers[name][0]
        assert one.n_episodes == two.n_episodes == 5
        for field in ("crashed", "off_lane", "end_step"):
            np.testing.assert_array_equal(getattr(one, field), getattr(two, field), err_msg=f"{name}.{field}")
        np.testing.assert_allclose(one.min_clearance, two.min_clearance, atol=1e-3, err_msg=name)


def test_ray_executor_gives_the_same_episodes_as_local_processes(one_process):
    # one worker either way: the same chunks, so the same lockstep batches and bit-identical episodes
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'ray[default]')")
    on_ray = evaluate_variants(CHECKPOINTS, episodes=5, steps=30, workers=1, batch=2, progress=False,
                               keep={"no_dcbf": 3}, executor="ray")
    for name in CHECKPOINTS:
        local, ray = one_process[name][0], on_ray[name][0]
        for field in ("crashed", "off_lane", "end_step", "min_clearance"):
            np.testing.assert_array_equal(getattr(local, field), getattr(ray, field), err_msg=f"{name}.{field}")
        assert ray.meta["executor"] == "ray"
    np.testing.assert_array_equal(on_ray["no_dcbf"][2].end_step, one_process["no_dcbf"][2].end_step)
