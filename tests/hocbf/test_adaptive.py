"""Class-K gains as QP variables: the optimal-decay ACC row against the hand row, the filter against cvxpy over
(u, omega), point-wise feasibility where the fixed gain is infeasible, a pinned gain equals the plain HOCBF, the layer
takes the gain as a control, the errors for bad gains."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, InfeasibleQPError, NameMismatchError
from hocbf.adaptive import AdaptiveHOCBF, with_gains
from hocbf.filter import SafetyFilter
from hocbf.models import GRAVITY, LEAD_SPEED, MASS, acc_system, drag

L0, U_MIN, U_MAX = 10.0, -0.25 * MASS * GRAVITY, 0.4 * MASS * GRAVITY


def adaptive_acc():
    system = with_gains(acc_system(), ["omega"])
    return system, AdaptiveHOCBF(system, system.state("z") - L0, gain="omega", penalties=1.0, name="gap")


def hand_row(x):
    """psi_1 = (v0 - v) + (z - l0); the row -u/m + F_r/m + (v0 - v) + omega psi_1: A = [-1/m, psi_1]."""
    _, v, z = x
    psi1 = (LEAD_SPEED - v) + (z - L0)
    return np.array([-1 / MASS, psi1]), drag(v) / MASS + (LEAD_SPEED - v), psi1


def test_row_matches_the_hand_row():
    system, row = adaptive_acc()
    assert system.control_names == ("u", "omega") and row.param_names == () and row.penalties == (1.0,)
    assert row.gain.name() == "omega"
    rng = np.random.default_rng(9)
    for x in rng.uniform([0, 10, 5], [100, 30, 120], (10, 3)):
        A, c, psi = row.evaluate(x)
        A_h, c_h, psi1 = hand_row(x)
        np.testing.assert_allclose(A, A_h, rtol=1e-13)
        np.testing.assert_allclose([c, psi[1]], [c_h, psi1], rtol=1e-12, atol=1e-12)


def test_filter_over_u_and_omega_matches_cvxpy():
    cp = pytest.importorskip("cvxpy")
    _, row = adaptive_acc()
    H = np.array([2 / MASS**2, 1e-2])
    safe = SafetyFilter(ConstraintSet([row]), u_min=[U_MIN, 0.0], u_max=[U_MAX, 50.0], H=H, infeasible="flag")
    solved = 0
    for x in np.random.default_rng(9).uniform([0, 15, 20], [0, 28, 60], (12, 3)):
        u_ref = np.array([drag(x[1]) + 2000.0, 1.0])
        A, c, _ = hand_row(x)
        z = cp.Variable(2)
        problem = cp.Problem(cp.Minimize(0.5 * cp.sum(cp.multiply(H, cp.square(z - u_ref)))),
                             [A @ z + c >= 0, z >= [U_MIN, 0.0], z <= [U_MAX, 50.0]])
        problem.solve(solver="CLARABEL")
        got, info = safe.filter(x, u_ref)
        if problem.status != "optimal":                 # close behind the leader: no (u, omega) keeps the gap
            assert problem.status == "infeasible" and info.status == "infeasible"
            continue
        solved += 1
        assert info.status == "optimal"
        np.testing.assert_allclose(got, z.value, rtol=1e-5, atol=1e-3)
    assert solved >= 6


def test_gain_restores_pointwise_feasibility_where_the_fixed_gain_fails():
    """v = 24, z = 22: psi_1 = 1.89 > 0 but the fixed row needs u <= m (F_r/m + v0 - v + psi_1) < u_min."""
    x = np.array([0.0, 24.0, 22.0])
    A, c, psi1 = hand_row(x)
    assert psi1 > 0 and A[0] * U_MIN + c + 1.0 * psi1 < 0          # omega = 1 is infeasible
    _, row = adaptive_acc()
    pinned = SafetyFilter(ConstraintSet([row]), u_min=[U_MIN, 1.0], u_max=[U_MAX, 1.0], infeasible="raise")
    with pytest.raises(InfeasibleQPError):
        pinned.filter(x, [0.0, 1.0])
    free = SafetyFilter(ConstraintSet([row]), u_min=[U_MIN, 0.0], u_max=[U_MAX, 100.0], H=[2 / MASS**2, 1.0])
    u, info = free.filter(x, [0.0, 1.0])
    assert info.status == "optimal" and u[1] > 1.0
    assert A @ u + c >= -1e-9 * abs(c)


def test_pinned_gain_equals_the_plain_hocbf():
    _, row = adaptive_acc()
    plant = acc_system()
    plain = SafetyFilter(ConstraintSet([HOCBF(plant, plant.state("z") - L0, penalties=[1.0, 1.0], name="gap")]),
                         u_min=[U_MIN], u_max=[U_MAX], infeasible="flag")
    pinned = SafetyFilter(ConstraintSet([row]), u_min=[U_MIN, 1.0], u_max=[U_MAX, 1.0], infeasible="flag")
    rng = np.random.default_rng(9)
    for x in rng.uniform([0, 10, 15], [0, 28, 100], (10, 3)):
        u_ref = rng.uniform(U_MIN, U_MAX)
        u_plain, r_plain = plain.filter(x, [u_ref])
        u_pin, r_pin = pinned.filter(x, [u_ref, 1.0])
        assert r_plain.status == r_pin.status
        if r_plain.status == "optimal":
            np.testing.assert_allclose(u_pin, [u_plain[0], 1.0], rtol=1e-9, atol=1e-6)


def test_layer_solves_for_the_gain():
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    _, row = adaptive_acc()
    cs = ConstraintSet([row])
    layer = BarrierLayer.from_constraints(cs, H=[2 / MASS**2, 1.0], u_min=[U_MIN, 0.0], u_max=[U_MAX, 100.0])
    assert layer.penalty_names == ()
    x = np.array([[0.0, 24.0, 22.0], [0.0, 20.0, 60.0]])
    u_ref = np.array([[0.0, 1.0], [1000.0, 1.0]])
    got = layer(torch.as_tensor(x), torch.as_tensor(u_ref)).u.detach().numpy()
    safe = SafetyFilter(cs, u_min=[U_MIN, 0.0], u_max=[U_MAX, 100.0], H=[2 / MASS**2, 1.0])
    for xi, ui, gi in zip(x, u_ref, got):
        np.testing.assert_allclose(gi, safe.filter(xi, ui)[0], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("gains", [[], ["u"], ["v"], ["w", "w"]])
def test_bad_gain_names(gains):
    with pytest.raises(NameMismatchError, match="gains must be a non-empty sequence of new, distinct names"):
        with_gains(acc_system(), gains)


@pytest.mark.parametrize("gain", ["u", "nope"])
def test_gain_must_be_a_control_that_drives_nothing(gain):
    system = with_gains(acc_system(), ["omega"])
    with pytest.raises(NameMismatchError, match=f"gain '{gain}' of barrier 'gap' must be a control"):
        AdaptiveHOCBF(system, system.state("z") - L0, gain=gain, name="gap")


def test_relative_degree_one_takes_no_penalties():
    system = with_gains(acc_system(), ["omega"])
    v, z = system.state("v"), system.state("z")
    row = AdaptiveHOCBF(system, z - 1.8 * v, gain="omega", penalties=[], name="headway")
    A, c, _ = row.evaluate([0.0, 20.0, 50.0])
    h = 50.0 - 36.0
    np.testing.assert_allclose(A, [-1.8 / MASS, h], rtol=1e-13)
    np.testing.assert_allclose(c, (LEAD_SPEED - 20.0) + 1.8 * drag(20.0) / MASS, rtol=1e-12)
    assert ca.is_equal(row.gain, system.u[1])
