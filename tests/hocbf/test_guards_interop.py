"""python-control and Gymnasium interop on hand-solved systems: the LQR law away from the origin, the equilibrium
tolerance, and a gym wrapper whose filter takes its parameters from a callable or from ``info``."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.models import double_integrator_system

control = pytest.importorskip("control")
gymnasium = pytest.importorskip("gymnasium")

from hocbf.gym import SafetyFilterWrapper  # noqa: E402
from hocbf.interop import lqr_controller  # noqa: E402

DT = 0.1


def test_the_lqr_law_is_taken_about_the_equilibrium():
    """Double integrator, Q = I, R = 1: K = [1, sqrt 3]. About x_eq = (1, 0): u(x_eq) = 0 and
    u(1.5, 0.2) = -(0.5 + 0.2 sqrt 3)."""
    ctrl = lqr_controller(double_integrator_system(), [1.0, 0.0], [0.0], Q=[1.0, 1.0], R=[1.0])
    np.testing.assert_allclose(ctrl.K, [[1.0, np.sqrt(3.0)]], rtol=1e-10)
    np.testing.assert_allclose(ctrl([1.0, 0.0]), [0.0], atol=1e-15)
    np.testing.assert_allclose(ctrl([1.5, 0.2]), [-(0.5 + 0.2 * np.sqrt(3.0))], rtol=1e-10)


@pytest.mark.parametrize("v, accepted", [(5e-7, True), (2e-6, False)])
def test_the_default_equilibrium_tolerance_is_one_micro_unit(v, accepted):
    """x_dot(p, v, a = 0) = (v, 0): a drift of 5e-7 is within the default 1e-6, one of 2e-6 is not."""
    di = double_integrator_system()
    if accepted:
        lqr_controller(di, [0.0, v], [0.0], Q=[1.0, 1.0], R=[1.0])
    else:
        with pytest.raises(ValueError, match=rf"^\(x_eq, u_eq\) is not an equilibrium: x_dot = \[{v}, 0.0\]"):
            lqr_controller(di, [0.0, v], [0.0], Q=[1.0, 1.0], R=[1.0])


def _wall_rows():
    """x' = u with the wall x <= w (parameter w): row -u + w - x >= 0, i.e. u <= w - x."""
    x, u, w = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("w")
    system = ControlAffineSystem.from_dynamics([x], [u], [u], name="line")
    return ConstraintSet([HOCBF(system, w - x, penalties=1.0, name="wall", params=[w])])


class Line(gymnasium.Env):
    """``x' = u`` from x = 0; it reports its state (and the wall, when given one) in ``info``."""

    def __init__(self, wall=None):
        self.action_space = gymnasium.spaces.Box(-2.0, 2.0, (1,), np.float64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
        self.wall = wall

    def _info(self):
        return {"state": self.x.copy()} | ({} if self.wall is None else {"params": {"w": self.wall, "other": 7.0}})

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.zeros(1)
        return self.x.copy(), self._info()

    def step(self, action):
        self.x = self.x + DT * np.asarray(action, dtype=float)
        return self.x.copy(), 0.0, False, False, self._info()


@pytest.mark.parametrize("source", ["callable", "info"])
def test_the_wall_parameter_reaches_the_filter(source):
    """At x = 0 the wall w = 0.5 allows u <= 0.5: the agent's 2 is cut to 0.5 whether w comes from the callable
    or from info['params'] (its other keys ignored)."""
    if source == "callable":
        env = SafetyFilterWrapper(Line(), _wall_rows(), params=lambda e: {"w": 0.5})
    else:
        env = SafetyFilterWrapper(Line(wall=0.5), _wall_rows())
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.array([2.0]))
    assert info["safety"]["u"] == pytest.approx([0.5], abs=1e-12) and info["safety"]["status"] == "optimal"
    assert obs == pytest.approx([0.05], abs=1e-12)
