"""ControlAffineSystem: construction, affinity checks, evaluation, RK4, dynamic extension."""

import casadi as ca
import numpy as np
import pytest

from hocbf import ControlAffineSystem, NameMismatchError, NotAffineError, ShapeError


def unicycle():
    px, py, th = ca.SX.sym("px"), ca.SX.sym("py"), ca.SX.sym("th")
    v, w = ca.SX.sym("v"), ca.SX.sym("w")
    return ControlAffineSystem.from_dynamics([px, py, th], [v, w], [v * ca.cos(th), v * ca.sin(th), w])


def test_split_into_f_and_g_matches_hand_form():
    sys = unicycle()
    x = np.array([0.3, -1.2, 0.7])
    _, f, g = sys.dynamics_function(x, [0.0, 0.0], np.zeros(0))
    np.testing.assert_allclose(np.asarray(f).ravel(), 0.0)
    np.testing.assert_allclose(np.asarray(g), [[np.cos(0.7), 0], [np.sin(0.7), 0], [0, 1]], atol=1e-15)
    np.testing.assert_allclose(sys.evaluate(x, [2.0, 0.5]), [2 * np.cos(0.7), 2 * np.sin(0.7), 0.5])


def test_non_affine_dynamics_names_state_and_control():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    with pytest.raises(NotAffineError, match=r"x_dot\[0\].*control 'u'"):
        ControlAffineSystem.from_dynamics([x], [u], [ca.sin(u)])


def test_g_depending_on_controls_is_rejected():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    with pytest.raises(NotAffineError, match="depends on the controls"):
        ControlAffineSystem([x], [u], [x], [u])


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(f=[0.0, 0.0]), ShapeError, r"f must have shape \(1,\)"),
        (dict(g=[[1.0, 2.0]]), ShapeError, r"g must have shape \(1, 1\)"),
        (dict(f=[ca.SX.sym("w")]), NameMismatchError, r"unknown symbol\(s\) \['w'\]"),
    ],
)
def test_bad_construction(kwargs, error, message):
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    args = dict(f=[x], g=[[1.0]]) | kwargs
    with pytest.raises(error, match=message):
        ControlAffineSystem([x], [u], args["f"], args["g"])


def test_duplicate_and_non_symbol_names():
    x, u = ca.SX.sym("x"), ca.SX.sym("x")
    with pytest.raises(NameMismatchError, match="used twice"):
        ControlAffineSystem([x], [u], [0], [[1]])
    with pytest.raises(TypeError, match="not a pure symbol"):
        ControlAffineSystem([2 * x], [ca.SX.sym("u")], [0], [[1]])


def test_params_by_name_and_errors():
    x, u, k = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("k")
    sys = ControlAffineSystem.from_dynamics([x], [u], [-k * x + u], params=[k])
    assert sys.evaluate([2.0], [1.0], {"k": 3.0})[0] == pytest.approx(-5.0)
    with pytest.raises(NameMismatchError, match=r"missing names \['k'\]"):
        sys.evaluate([2.0], [1.0], {"kk": 3.0})
    with pytest.raises(ShapeError, match=r"x must have shape \(1,\) \(x\), got shape \(2,\)"):
        sys.evaluate([2.0, 1.0], [1.0], {"k": 3.0})


def test_one_state_evaluations_refuse_a_batch():
    """CasADi would evaluate a square (B, n) batch column-wise, silently: every one-state door refuses it."""
    from hocbf import HOCBF
    from hocbf.clf import CLF

    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    batch = np.array([[0.0, 1.0], [0.5, 2.0]])
    match = r"x must have shape \(2,\) \(p, v\), got shape \(2, 2\)"
    with pytest.raises(ShapeError, match=match):
        di.evaluate(batch, [1.0])
    with pytest.raises(ShapeError, match=r"x0 must have shape \(2,\)"):
        di.linearize(batch, [1.0])
    with pytest.raises(ShapeError, match=match):
        HOCBF(di, 1 - p, penalties=[1.0, 1.0]).evaluate(batch)
    with pytest.raises(ShapeError, match=match):
        CLF(di, (v - 1) ** 2).evaluate(batch)
    np.testing.assert_allclose(di.evaluate([0.5, 2.0], [1.0]), [2.0, 1.0])


def test_rk4_matches_exact_solution_of_linear_system():
    x, u, k = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("k")
    sys = ControlAffineSystem.from_dynamics([x], [u], [-k * x + u], params=[k])
    exact = 0.25 + (1.0 - 0.25) * np.exp(-0.2)
    err = [abs(float(sys.rk4_step(0.1, substeps=k)(1.0, 0.5, 2.0)) - exact) for k in (1, 2)]
    assert err[0] < 5e-6
    assert 12 < err[0] / err[1] < 20  # fourth order: twice the steps divide the global error by ~2^4
    with pytest.raises(ValueError, match="dt must be positive"):
        sys.rk4_step(0.0)


def test_dynamic_extension_matches_hand_model():
    sys = unicycle().dynamic_extension(["v"], ["acc"])
    assert sys.state_names == ("px", "py", "th", "v")
    assert sys.control_names == ("w", "acc")
    out = sys.evaluate([0.0, 0.0, 0.3, 2.0], [0.1, -1.0])
    np.testing.assert_allclose(out, [2 * np.cos(0.3), 2 * np.sin(0.3), 0.1, -1.0])
    with pytest.raises(NameMismatchError, match="unknown control 'q'"):
        unicycle().dynamic_extension(["q"], ["dq"])


def test_linearize_double_integrator():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    A, B = ControlAffineSystem.from_dynamics([p, v], [a], [v, a]).linearize([0, 0], [0])
    np.testing.assert_array_equal(A, [[0, 1], [0, 0]])
    np.testing.assert_array_equal(B, [[0], [1]])
