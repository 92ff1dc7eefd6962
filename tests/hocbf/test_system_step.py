"""``ControlAffineSystem.step``: the RK4 step on NumPy arrays, against closed-form solutions."""

import math
import re

import casadi as ca
import numpy as np
import pytest

from hocbf import ControlAffineSystem
from hocbf._validation import MESSAGES
from hocbf.errors import NameMismatchError, NonFiniteInputError, ShapeError


@pytest.fixture
def double_integrator():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([p, v], [a], [v, a])


@pytest.fixture
def leaky():
    """``x' = -k x + u``: ``x(t) = x0 e^{-k t} + u / k (1 - e^{-k t})``."""
    x, u, k = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("k")
    return ControlAffineSystem.from_dynamics([x], [u], [-k * x + u], params=[k])


def test_numpy_in_numpy_out_without_params(double_integrator):
    out = double_integrator.step(np.array([0.5, 1.0]), np.array([2.0]), dt=0.5)
    assert type(out) is np.ndarray and out.dtype == np.float64 and out.shape == (2,)
    np.testing.assert_allclose(out, [0.5 + 1.0 * 0.5 + 2.0 * 0.25 / 2, 1.0 + 2.0 * 0.5], rtol=0, atol=1e-15)


def test_parameters_by_name_or_position_match_the_closed_form(leaky):
    """About the equilibrium ``u / k`` the system is ``y' = -k y``; each RK4 sub-step multiplies ``y`` by the
    degree-4 Taylor polynomial of ``exp(-k h)``."""
    k, x0, u, dt, n = 2.0, 1.5, 0.4, 0.3, 20
    z = -k * dt / n
    rk4 = u / k + (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) ** n * (x0 - u / k)
    exact = u / k + math.exp(-k * dt) * (x0 - u / k)
    by_name = leaky.step([x0], [u], dt, params={"k": k}, substeps=n)
    by_position = leaky.step(x0, u, dt, params=[k], substeps=n)
    assert by_name[0] == pytest.approx(rk4, rel=1e-14)
    assert abs(by_name[0] - exact) < 1e-8                # RK4's global error, O((k dt / n)^4)
    assert by_position[0] == by_name[0]
    assert by_name[0] == float(leaky.rk4_step(dt, substeps=20)(x0, u, k))


@pytest.mark.parametrize(
    ("args", "error", "message"),
    [
        (([np.nan, 0.0], [0.0]), NonFiniteInputError, "x"),
        (([0.0, 0.0], [np.inf]), NonFiniteInputError, "u"),
        (([[0.0, 0.0]] * 3, [0.0]), ShapeError, "x"),
        (([0.0, 0.0], [0.0, 1.0]), ShapeError, "u"),
    ],
)
def test_bad_inputs_name_the_argument(double_integrator, args, error, message):
    with pytest.raises(error) as info:
        double_integrator.step(*args, dt=0.1)
    assert str(info.value).startswith(message)


def test_missing_params_are_named(leaky):
    """The system packs its parameters like every front end (one message table)."""
    message = MESSAGES["params_missing"].format(arg="params", owner=f"system {leaky.name!r}", names=["k"])
    with pytest.raises(NameMismatchError, match=re.escape(message)):
        leaky.step([1.0], [0.0], 0.1)
    message = MESSAGES["params_names"].format(arg="params", owner=f"system {leaky.name!r}", unknown=["kk"],
                                              missing=["k"], names=["k"])
    with pytest.raises(NameMismatchError, match=re.escape(message)):
        leaky.step([1.0], [0.0], 0.1, params={"kk": 1.0})


def test_dt_must_be_positive(double_integrator):
    with pytest.raises(ValueError, match="dt must be positive"):
        double_integrator.step([0.0, 0.0], [0.0], dt=0.0)
