"""The unicycle BarrierNet example: expert, layer gradients, short training, safe closed loop."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from examples import robot_barriernet as rb  # noqa: E402


@pytest.fixture(scope="module")
def setup():
    system = rb.unicycle()
    return system, rb.obstacle_constraints(system)


def test_expert_reaches_the_goal_safely(setup):
    system, cs = setup
    xs, us = rb.collect(system, cs, episodes=3)
    b = np.sum((xs[:, :2] - rb.OBSTACLE) ** 2, 1) - rb.RADIUS**2
    assert b.min() >= 0.0 and len(xs) < 3 * rb.MAX_STEPS            # every episode ended at the goal
    assert np.all(us >= rb.U_MIN - 1e-9) and np.all(us <= rb.U_MAX + 1e-9)


def test_policy_gradients_reach_both_heads(setup):
    _, cs = setup
    policy = rb.BarrierNetPolicy(cs, hidden=8)
    x = torch.tensor([[3.0, 2.0, 0.8, 1.2], [0.0, 0.0, 0.3, 0.5]], dtype=torch.float64)
    u, u_ref, p = policy(x)
    assert u.shape == (2, 2) and torch.all(p > 0)
    u.sum().backward()
    assert policy.u_head.weight.grad.abs().sum() > 0 and policy.p_head.weight.grad.abs().sum() > 0


def test_short_training_run_is_safe_in_closed_loop(setup):
    system, cs = setup
    run = rb.main(["--seconds", "2", "--episodes", "6", "--no-plot"])
    assert run["b_min"].min() >= 0.0
    assert run["losses"][-1] < run["losses"][0]


@pytest.mark.slow
def test_full_training_reaches_the_goal():
    run = rb.main(["--no-plot"])
    assert run["reached"].all() and run["b_min"].min() >= 0.0
