"""The NMPC expert: one solve's status and constraint satisfaction, warm start, solver agreement, failure reporting."""

import numpy as np
import pytest

from examples.vehicle.constants import DELTA_MAX, HARD_RADIUS, LANE_BOUND, V_MAX
from examples.vehicle.expert.nmpc import NMPC, VIOLATION_TOL, NMPCConfig, stage_functions

X0 = np.array([0.0, 0.5, 0.0, 6.0, 0.0, 0.0, 0.0])
DISK = np.array([[18.0, 6.2, 0.0]])       # obstacle at d = 1.2 m, disk centre pushed to 6.2 m


@pytest.fixture(scope="module")
def mpc():
    return NMPC(NMPCConfig(n_disks=1))


def test_one_solve_succeeds_and_satisfies_every_constraint(mpc):
    sol = mpc.solve(X0, DISK, kappa=0.01)
    st = sol.status
    assert st.success and st.solver == "fatrop" and not st.fallback
    assert st.violation <= VIOLATION_TOL and st.time_s > 0 and st.iterations > 0
    X, U = sol.X, sol.U
    assert X.shape == (21, 7) and U.shape == (20, 2)
    np.testing.assert_allclose(X[0], X0, atol=1e-12)
    step = mpc.stage["step"]
    for k in range(20):                                                    # the shooting gaps are closed
        np.testing.assert_allclose(X[k + 1], np.asarray(step(X[k], U[k], 0.01)).ravel(), atol=1e-6)
    tol = 1e-6
    assert np.all(np.abs(X[1:, 1]) <= LANE_BOUND + tol)
    dist = np.hypot(X[1:, 0] - DISK[0, 0], X[1:, 1] - DISK[0, 1])
    assert np.all(dist >= HARD_RADIUS - tol)
    assert np.all((X[:, 3] >= -tol) & (X[:, 3] <= V_MAX + tol)) and np.all(np.abs(X[:, 4]) <= DELTA_MAX + tol)
    np.testing.assert_allclose(sol.u, U[0])


def test_warm_start_from_shifted_solution(mpc):
    first = mpc.solve(X0, DISK)
    guess = mpc.shift(first)
    assert guess.shape == mpc.initial_guess(X0).shape
    np.testing.assert_allclose(mpc.predicted_s(guess), first.X[1:21, 0])
    second = mpc.solve(first.X[1], DISK, guess=guess)
    cold = mpc.solve(first.X[1], DISK)
    assert second.status.success and cold.status.success
    assert second.status.iterations <= cold.status.iterations
    np.testing.assert_allclose(second.X, cold.X, atol=1e-4)


def test_fast_path_and_ipopt_agree():
    fast = NMPC(NMPCConfig(n_disks=1), solver="fatrop", fallback=None).solve(X0, DISK, kappa=-0.01)
    robust = NMPC(NMPCConfig(n_disks=1), solver="ipopt", fallback=None).solve(X0, DISK, kappa=-0.01)
    assert fast.status.success and robust.status.success and robust.status.solver == "ipopt"
    np.testing.assert_allclose(fast.X, robust.X, atol=1e-4)
    np.testing.assert_allclose(fast.U, robust.U, atol=1e-3)


def test_parked_disk_moves_with_the_ego_and_acts_as_a_lane_bound(mpc):
    parked = np.array([[0.0, -(2.0 + 0.5 + 7.9), 1.0]])               # right-hand side, follows s
    sol = mpc.solve(np.array([0.0, -1.0, -0.05, 6.0, 0.0, 0.0, 0.0]), parked)
    assert sol.status.success
    assert np.all(sol.X[:, 1] > -2.5)


def test_an_infeasible_problem_is_reported_not_hidden():
    mpc = NMPC(NMPCConfig(n_disks=1))
    inside = np.array([[3.0, 0.5, 0.0]])          # the ego starts inside the hard disk and cannot leave it in 0.1 s
    sol = mpc.solve(X0, inside)
    assert not sol.status.success
    assert sol.status.fallback and sol.status.solver == "ipopt"
    assert sol.status.violation > VIOLATION_TOL


def test_stage_functions_are_named_and_shared():
    st = stage_functions(NMPCConfig(n_disks=2))
    assert st["cost"].name() == "cost" and st["path"].name_in() == ["x", "u", "stage_p"]
    lo, hi = st["path_bounds"]
    assert len(lo) == st["path"].numel_out() == 1 + 2 + 2                 # lane, 2 hard disks, 2 soft disks
    assert len(st["terminal_path_bounds"][0]) == st["terminal_path"].numel_out() == 3


@pytest.mark.parametrize("call, message", [
    (lambda m: m.solve(np.zeros(5), DISK), "x0 must be 7"),
    (lambda m: m.solve(X0, np.zeros((2, 3))), "disks must have shape"),
    (lambda m: m.solve(X0, DISK, kappa=np.zeros(3)), "broadcast"),
    (lambda m: m.solve(X0, DISK, v_ref=-1.0), "v_ref"),
    (lambda m: m.solve(X0, DISK, guess=np.zeros(3)), "guess must have shape"),
])
def test_input_errors_name_the_argument(mpc, call, message):
    with pytest.raises(ValueError, match=message):
        call(mpc)


@pytest.mark.parametrize("kwargs, message", [
    ({"horizon": 0}, "horizon"), ({"dt": 0.0}, "dt"), ({"hard_radius": 9.0}, "hard_radius"),
    ({"n_disks": -1}, "n_disks"),
])
def test_config_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NMPCConfig(**kwargs)


def test_unknown_solver_is_rejected():
    with pytest.raises(ValueError, match="solver must be one of"):
        NMPC(solver="snopt")
    with pytest.raises(ValueError, match="fallback"):
        NMPC(fallback="fatrop")
