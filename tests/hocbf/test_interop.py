"""python-control interop: LQR from the symbolic linearisation, the filtered closed loop as an I/O system."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ControlAffineSystem, NameMismatchError, ShapeError, models
from hocbf.filter import SafetyFilter
from hocbf.interop import LQRController, closed_loop_iosystem, lqr_controller
from hocbf.models import double_integrator_system

control = pytest.importorskip("control")


def wall_filter(di, **kw):
    wall = HOCBF(di, 1 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    return SafetyFilter(wall, u_min=-2.0, u_max=2.0, **kw)


def test_lqr_matches_control_lqr_on_the_hand_linearisation():
    th, om, tau = ca.SX.sym("th"), ca.SX.sym("om"), ca.SX.sym("tau")
    g_over_l = ca.SX.sym("g_over_l")
    pend = ControlAffineSystem.from_dynamics([th, om], [tau], [om, g_over_l * ca.sin(th) + tau], params=[g_over_l])
    Q, R = np.diag([10.0, 1.0]), np.array([[0.5]])
    ctrl = lqr_controller(pend, [0.0, 0.0], [0.0], Q, R, params={"g_over_l": 9.81})
    K, S, E = control.lqr(np.array([[0.0, 1.0], [9.81, 0.0]]), np.array([[0.0], [1.0]]), Q, R)
    assert isinstance(ctrl, LQRController)
    np.testing.assert_allclose(ctrl.K, K, rtol=1e-10)
    np.testing.assert_allclose(ctrl.S, S, rtol=1e-10)
    np.testing.assert_allclose(np.sort_complex(ctrl.E), np.sort_complex(E), rtol=1e-10)
    np.testing.assert_allclose(ctrl([0.1, 0.0]), -K @ [0.1, 0.0])


def test_lqr_errors():
    di = double_integrator_system()
    with pytest.raises(ValueError, match=r"not an equilibrium: x_dot = \[1.0, 0.0\]"):
        lqr_controller(di, [0.0, 1.0], [0.0], np.eye(2), [1.0])
    lqr_controller(di, [0.0, 1.0], [0.0], np.eye(2), [1.0], equilibrium_tol=None)   # allowed when asked
    with pytest.raises(ShapeError, match=r"Q must have shape \(2, 2\) or \(2,\)"):
        lqr_controller(di, [0.0, 0.0], [0.0], np.eye(3), [1.0])
    with pytest.raises(ShapeError, match=r"R must have shape \(1, 1\)"):
        lqr_controller(di, [0.0, 0.0], [0.0], np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="Q contains NaN or inf"):
        lqr_controller(di, [0.0, 0.0], [0.0], [np.nan, 1.0], [1.0])
    with pytest.raises(ShapeError, match=r"x_eq must have 2 entries \(p, v\)"):
        lqr_controller(di, [0.0], [0.0], np.eye(2), [1.0])
    with pytest.raises(TypeError, match="system must be a ControlAffineSystem"):
        lqr_controller("di", [0.0, 0.0], [0.0], np.eye(2), [1.0])


def test_filtered_lqr_closed_loop_stops_at_the_wall():
    """LQR drives to p = 2 beyond the wall p <= 1; the filtered loop approaches the wall and never crosses."""
    di = double_integrator_system()
    sf = wall_filter(di)
    ctrl = lqr_controller(di, [2.0, 0.0], [0.0], Q=[1.0, 1.0], R=[1.0])
    cl = closed_loop_iosystem(di, ctrl, sf)
    assert isinstance(cl, control.NonlinearIOSystem)
    assert cl.ninputs == 0 and cl.state_labels == ["p", "v"] and cl.output_labels == ["p", "v", "a"]
    T = np.linspace(0.0, 15.0, 301)
    resp = control.input_output_response(cl, T, 0, X0=[0.0, 0.0])
    p, a = resp.outputs[0], resp.outputs[2]
    assert p.max() <= 1.0 + 1e-6
    assert p[-1] == pytest.approx(1.0, abs=1e-3)
    assert np.all(np.abs(a) <= 2.0 + 1e-9)
    # the unfiltered LQR would overshoot the wall
    free = control.input_output_response(closed_loop_iosystem(di, ctrl, wall_filter_far(di)), T, 0, X0=[0.0, 0.0])
    assert free.outputs[0].max() > 1.5


def wall_filter_far(di):
    far = HOCBF(di, 100 - di.state("p"), penalties=[1.0, 1.0], name="far")
    return SafetyFilter(far)


def test_filtered_plant_with_reference_inputs():
    di = double_integrator_system()
    plant = closed_loop_iosystem(di, None, wall_filter(di))
    assert plant.input_labels == ["a_ref"]
    T = np.linspace(0.0, 10.0, 201)
    resp = control.input_output_response(plant, T, np.ones_like(T), X0=[0.0, 0.0])   # push towards the wall
    assert resp.outputs[0].max() <= 1.0 + 1e-6


def test_system_parameters_are_taken_from_the_filter_parameters():
    """Vehicle (parameter kappa) with lane rows: a steering reference towards the left lane edge is stopped."""
    car = models.bicycle_system()
    sf = SafetyFilter(list(models.lane_barriers(car)), models.BICYCLE_U_MIN, models.BICYCLE_U_MAX)
    assert sf.param_names == ("kappa",)
    cl = closed_loop_iosystem(car, lambda x: np.array([0.0, 1.0]), sf, params={"kappa": 0.01})
    T = np.linspace(0.0, 4.0, 81)
    resp = control.input_output_response(cl, T, 0, X0=[0.0, 0.0, 0.0, 8.0, 0.0])
    d = resp.outputs[1]
    assert d.max() > 0.5 and d.max() <= 2.0 + 1e-6


def test_closed_loop_errors():
    di = double_integrator_system()
    sf = wall_filter(di)
    with pytest.raises(TypeError, match="safety_filter must be a SafetyFilter"):
        closed_loop_iosystem(di, None, "filter")
    with pytest.raises(ValueError, match="safety_filter's rows belong to system"):
        closed_loop_iosystem(double_integrator_system(), None, sf)
    with pytest.raises(TypeError, match="controller must be callable"):
        closed_loop_iosystem(di, 3.0, sf)
    with pytest.raises(TypeError, match="system must be a ControlAffineSystem"):
        closed_loop_iosystem("di", None, sf)
    m, v, a = ca.SX.sym("m"), ca.SX.sym("v"), ca.SX.sym("a")
    heavy = ControlAffineSystem(ca.vertcat(v), ca.vertcat(a), ca.vertcat(-0.1 * v / m), ca.SX(1.0 / m), params=[m])
    row = HOCBF(heavy, 1 - v, penalties=1.0, name="vmax")
    with pytest.raises(NameMismatchError, match=r"params: unknown names \[\], missing names \['m'\]"):
        closed_loop_iosystem(heavy, None, SafetyFilter(row), params={})
