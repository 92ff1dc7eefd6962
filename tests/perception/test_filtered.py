"""perception.FilteredEstimator: the EKF equals a hand-derived linear Kalman filter on a linear model, handles
missing and reacquired measurements, and fails closed on bad inputs."""

import casadi as ca
import numpy as np
import pytest

from hocbf import ControlAffineSystem
from perception import FilteredEstimator, Observation, ObservationError

DT = 0.1
COLS = ("p_meas", "a", "v0", "ok")


def _double_integrator():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([p, v], [a], [v, a])


def _filter(**kw):
    args = dict(measured={"p": "p_meas"}, controls=["a"], process_std=[0.02, 0.1], measurement_std=[0.3],
                initial={"v": "v0"}, initial_std=[0.3, 1.0])
    args.update(kw)
    return FilteredEstimator(_double_integrator(), DT, **args)


def _obs(z, a, v0=0.0, ok=1.0):
    B = len(z)
    return Observation(state=np.column_stack([z, a, np.full(B, v0), np.broadcast_to(ok, (B,))]), state_names=COLS)


def test_equals_a_hand_derived_linear_kalman_filter():
    """x+ = F x + G a with F = [[1, dt], [0, 1]], G = [dt^2/2, dt] (RK4 is exact for the double integrator);
    z = p + noise; the textbook predict / update."""
    rng = np.random.default_rng(0)
    B, T = 3, 25
    F, G, H = np.array([[1.0, DT], [0.0, 1.0]]), np.array([DT**2 / 2, DT]), np.array([[1.0, 0.0]])
    Q, R = np.diag([0.02**2, 0.1**2]), 0.3**2
    kf = _filter()
    z = rng.normal(size=(T, B))
    a = rng.normal(size=(T, B))
    x = np.column_stack([z[0], np.zeros(B)])
    P = np.repeat(np.diag([0.3**2, 1.0])[None], B, 0)
    for t in range(T):
        if t:
            x = x @ F.T + a[t][:, None] * G
            P = F @ P @ F.T + Q
        S = (H @ P @ H.T)[:, 0, 0] + R
        K = (P @ H.T)[..., 0] / S[:, None]
        x = x + K * (z[t] - x[:, 0])[:, None]
        P = P - K[:, :, None] * (H @ P)
        est = kf(_obs(z[t], a[t]))
        np.testing.assert_allclose(est.values, x, atol=1e-12)
        np.testing.assert_allclose(est.cov, P, atol=1e-12)
    assert est.names == ("p", "v") and np.all(est.std > 0)


def test_missing_measurements_predict_only_and_a_reacquired_one_restarts_its_state():
    kf = _filter(available={"p": "ok"})
    kf(_obs([0.0], [0.0], v0=1.0))
    gone = [kf(_obs([9.0], [0.0], ok=0.0)) for _ in range(3)]             # the 9 m readings are not used
    np.testing.assert_allclose(gone[-1].values[0], [3 * DT, 1.0], atol=1e-12)
    assert gone[-1].std[0, 0] > gone[0].std[0, 0]                         # uncertainty grows without updates
    back = kf(_obs([5.0], [0.0], ok=1.0))
    assert back.values[0, 0] == pytest.approx(5.0)                        # restarted at the measurement
    assert back.std[0, 0] <= 0.3 + 1e-12


@pytest.mark.parametrize("kw, message", [
    ({"measurement_std": [0.0]}, "measurement_std must have 1 finite entries > 0"),
    ({"process_std": [0.1]}, "process_std must have 2 finite entries > 0"),
    ({"initial": {}}, "initial must give a column for every state that is not measured; missing \\['v'\\]"),
    ({"measured": {"x": "p_meas"}}, "measured must map state names"),
    ({"controls": ["a", "b"]}, "controls must list 1 Observation columns"),
])
def test_construction_errors(kw, message):
    with pytest.raises(ValueError, match=message):
        _filter(**kw)


def test_bad_observations_fail_closed():
    kf = _filter()
    with pytest.raises(ObservationError, match="NaN"):
        kf(_obs([np.nan], [0.0]))
    kf(_obs([0.0, 1.0], [0.0, 0.0]))
    with pytest.raises(ObservationError, match="batch size changed from 2 to 1"):
        kf(_obs([0.0], [0.0]))
    kf.reset()
    assert kf(_obs([0.0], [0.0])).values.shape == (1, 2)
