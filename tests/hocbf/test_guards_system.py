"""System set-up: a single control's input matrix g given as a row is its column; RK4 steps and their refusals,
the refusals of a bad drift and of a control extended twice."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import ControlAffineSystem
from hocbf.errors import NameMismatchError, ShapeError


def test_a_single_controls_g_given_as_a_row_is_its_column():
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    sys = ControlAffineSystem([p, v], [u], [v, 0], [[0, 1]])
    assert sys.g.shape == (2, 1)
    np.testing.assert_array_equal(np.asarray(ca.DM(sys.g)), [[0.0], [1.0]])
    np.testing.assert_allclose(sys.evaluate([0.0, 2.0], [3.0]), [2.0, 3.0])


def test_rk4_step_by_default_is_one_exact_step_of_the_double_integrator():
    # RK4 is exact on p' = v, v' = u with u held: p + v dt + u dt^2 / 2, v + u dt
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    sys = ControlAffineSystem.from_dynamics([p, v], [u], [v, u])
    step = sys.rk4_step(0.5)
    np.testing.assert_allclose(np.asarray(step([1.0, 2.0], [4.0], [])).ravel(), [1.0 + 1.0 + 0.5, 2.0 + 2.0],
                               rtol=1e-15)
    np.testing.assert_allclose(np.asarray(sys.rk4_step(0.5, substeps=3)([1.0, 2.0], [4.0], [])).ravel(), [2.5, 4.0],
                               rtol=1e-14)


def _double_integrator(name="di"):
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    return ControlAffineSystem.from_dynamics([p, v], [u], [v, u], name=name)


def test_a_drift_of_the_wrong_length_is_refused():
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    with pytest.raises(ShapeError, match=re.escape("f must have shape (2,) to match the 2 states, got (3, 1)")):
        ControlAffineSystem([p, v], [u], [v, 0, 1], [[0], [1]])


def test_the_name_names_the_generated_functions():
    sys = _double_integrator("cart")
    assert sys.name == "cart" and sys.rk4_step(0.1).name() == "cart_rk4"


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan")])
def test_a_step_that_is_not_positive_is_refused(dt):
    with pytest.raises(ValueError, match=re.escape(f"dt must be positive, got {dt}")):
        _double_integrator().rk4_step(dt)


def test_zero_substeps_are_refused():
    with pytest.raises(ValueError, match=re.escape("substeps must be >= 1, got 0")):
        _double_integrator().rk4_step(0.1, substeps=0)


def test_a_control_extended_twice_is_refused():
    sys = ControlAffineSystem.from_dynamics(*_two_controls())
    with pytest.raises(NameMismatchError, match=re.escape("controls to extend must be distinct, got ['a', 'a']")):
        sys.dynamic_extension(["a", "a"], ["j1", "j2"])


def _two_controls():
    p, v, a, w = (ca.SX.sym(n) for n in ("p", "v", "a", "w"))
    return [p, v], [a, w], [v + w, a]
