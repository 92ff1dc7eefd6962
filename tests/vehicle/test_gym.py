"""Gymnasium: the vehicle environment and the generic safety-filter wrapper."""

import warnings

import casadi as ca
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
pytest.importorskip("shapely")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from examples.vehicle.expert.lqr import LaneLQR  # noqa: E402
from examples.vehicle.gym_env import MESSAGES as ENV_MESSAGES  # noqa: E402
from examples.vehicle.gym_env import VehicleEnv  # noqa: E402
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter  # noqa: E402
from hocbf.errors import NameMismatchError, NonFiniteInputError, ShapeError  # noqa: E402
from hocbf.gym import MESSAGES, SafetyFilterWrapper  # noqa: E402

DT = 0.1


def _double_integrator():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    system = ControlAffineSystem.from_dynamics([p, v], [a], [v, a], name="cart")
    wall = HOCBF(system, 1 - p, penalties=[1.0, 1.0], name="wall")     # p <= 1: -a - 2 v + 1 - p >= 0
    return system, ConstraintSet([wall])


class Cart(gymnasium.Env):
    """A double integrator that keeps its state to itself (no ``info["state"]``); it records the applied action."""

    def __init__(self):
        self.system, _ = _double_integrator()
        self.action_space = gymnasium.spaces.Box(-2.0, 2.0, (1,), np.float64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.array([0.0, float(self.np_random.uniform(0.5, 1.0))])
        return self.x.copy(), {}

    def step(self, action):
        self.applied = np.array(action)
        self.x = self.system.step(self.x, action, DT)
        return self.x.copy(), 0.0, bool(self.x[0] > 1.0), False, {}


def _quiet_check(env):
    with warnings.catch_warnings():      # gymnasium's advice on unbounded and unnormalised boxes; failures raise
        warnings.simplefilter("ignore", UserWarning)
        check_env(env, skip_render_check=True)


# ------------------------------------------------------------------ env_checker
@pytest.mark.parametrize("observation", ["state", "both"])
def test_vehicle_env_passes_check_env(observation):
    if observation != "state":
        pytest.importorskip("cv2")
    _quiet_check(VehicleEnv(observation=observation, image_size=(40, 100), max_steps=20))


def test_wrapped_envs_pass_check_env():
    env = VehicleEnv(max_steps=20)
    _quiet_check(SafetyFilterWrapper(env, env.constraints))
    cart = Cart()
    _quiet_check(SafetyFilterWrapper(cart, _double_integrator()[1], state=lambda e: e.x))


# ------------------------------------------------------------------ the filtered action is SafetyFilter.filter's
def test_cart_gets_the_hand_derived_control():
    """At ``x = (0, 1)`` the wall row reads ``a <= 1 - p - 2 v = -1``: ``u_ref = 1`` becomes ``-1``."""
    cart = Cart()
    env = SafetyFilterWrapper(cart, _double_integrator()[1], state=lambda e: e.x)
    env.reset(seed=0)
    cart.x = np.array([0.0, 1.0])
    _, _, _, _, info = env.step(np.array([1.0]))
    assert cart.applied.tolist() == [-1.0]
    safety = info["safety"]
    assert safety["status"] == "optimal" and safety["modified"] and safety["rows"] == ("wall",)
    assert safety["u_ref"].tolist() == [1.0] and safety["u"].tolist() == [-1.0]
    assert safety["barrier"].tolist() == [1.0]                 # b = 1 - p
    assert abs(safety["margin"][0]) < 1e-12                     # the row is active


def test_cart_actions_equal_the_filter_on_the_same_states():
    cart = Cart()
    rows = _double_integrator()[1]
    reference = SafetyFilter(rows, u_min=-2.0, u_max=2.0, infeasible="relax")
    env = SafetyFilterWrapper(cart, rows, state=lambda e: e.x)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        x, u_ref = cart.x.copy(), rng.uniform(-2.0, 2.0, 1)
        env.step(u_ref)
        assert cart.applied.tolist() == reference.filter(x, u_ref)[0].tolist()


def test_vehicle_trajectory_equals_stepping_with_the_filter():
    """The wrapped run and an unwrapped run driven by ``SafetyFilter.filter`` on ``info`` are the same, bit for bit."""
    wrapped_env, plain = VehicleEnv(max_steps=40), VehicleEnv(max_steps=40)
    wrapped = SafetyFilterWrapper(wrapped_env, wrapped_env.constraints)
    reference = SafetyFilter(plain.constraints, u_min=plain.action_space.low, u_max=plain.action_space.high,
                             infeasible="relax")
    names = reference.param_names
    obs_w, _ = wrapped.reset(seed=0, options={"episode": 5})
    obs_p, info_p = plain.reset(seed=0, options={"episode": 5})
    rng = np.random.default_rng(1)
    done = False
    while not done:
        action = rng.uniform(plain.action_space.low, plain.action_space.high)
        u = reference.filter(info_p["state"], action, [info_p["params"][n] for n in names])[0]
        obs_w, r_w, term_w, trunc_w, info_w = wrapped.step(action)
        obs_p, r_p, term_p, trunc_p, info_p = plain.step(u)
        assert obs_w.tolist() == obs_p.tolist() and (r_w, term_w, trunc_w) == (r_p, term_p, trunc_p)
        assert info_w["safety"]["u"].tolist() == u.tolist()
        np.testing.assert_allclose(info_w["safety"]["margin"], info_w["margin"], rtol=0, atol=1e-9)
        done = term_w or trunc_w
    assert info_w["metrics"]["end"] == "steps"


# ------------------------------------------------------------------ crash rates
def _crashes(filtered: bool, episodes: int = 20, steps: int = 50) -> tuple[int, int]:
    env = VehicleEnv(max_steps=steps)
    if filtered:
        env = SafetyFilterWrapper(env, env.unwrapped.constraints)
    lqr = LaneLQR()
    collisions = off_lane = 0
    for k in range(episodes):
        obs, info = env.reset(seed=0, options={"episode": k})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(lqr.control(obs[None, :5], obs[None, 5])[0])
            done = terminated or truncated
        collisions += info["metrics"]["end"] == "crash"
        off_lane += info["metrics"]["end"] == "off_lane"
    return collisions, off_lane


def test_the_wrapper_prevents_the_lqr_crashes():
    """The nominal LQR ignores obstacles and hits every one; through the wrapper it hits none (seeded episodes)."""
    assert _crashes(filtered=False) == (20, 0)
    assert _crashes(filtered=True) == (0, 0)


# ------------------------------------------------------------------ errors
def test_a_missing_state_is_named():
    env = SafetyFilterWrapper(Cart(), _double_integrator()[1])
    env.reset(seed=0)
    with pytest.raises(NameMismatchError) as info:
        env.step(np.array([0.0]))
    assert str(info.value) == MESSAGES["state"]


class _DropsParam(gymnasium.Wrapper):
    """Its ``info["params"]`` lacks ``obs0_d``."""

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        del info["params"]["obs0_d"]
        return obs, info


def test_missing_params_are_named():
    env = VehicleEnv(max_steps=5)
    wrapped = SafetyFilterWrapper(_DropsParam(env), env.constraints)
    wrapped.reset(seed=0)
    with pytest.raises(NameMismatchError) as info:
        wrapped.step(np.zeros(2))
    assert str(info.value) == MESSAGES["params_missing"].format(missing=["obs0_d"], got=["kappa", "obs0_s"])
    by_function = SafetyFilterWrapper(env, env.constraints, params=lambda e: {"kappa": 0.0})
    by_function.reset(seed=0)
    with pytest.raises(NameMismatchError, match=r"missing names \['obs0_s', 'obs0_d'\]"):
        by_function.step(np.zeros(2))


@pytest.mark.parametrize(
    ("action", "error", "message"),
    [
        (np.zeros(2), ShapeError, MESSAGES["action_shape"].format(q=1, controls=["a"], shape=(2,))),
        (np.array([np.nan]), NonFiniteInputError, MESSAGES["action_finite"].format(where=[0], controls=["a"])),
    ],
)
def test_bad_actions_are_named(action, error, message):
    env = SafetyFilterWrapper(Cart(), _double_integrator()[1], state=lambda e: e.x)
    env.reset(seed=0)
    with pytest.raises(error) as info:
        env.step(action)
    assert str(info.value) == message


def test_construction_errors():
    rows = _double_integrator()[1]
    vehicle = VehicleEnv(max_steps=5)
    with pytest.raises(ShapeError) as info:
        SafetyFilterWrapper(vehicle, rows)
    assert str(info.value) == MESSAGES["action_space"].format(q=1, controls=["a"], space=vehicle.action_space)
    with pytest.raises(TypeError) as info:
        SafetyFilterWrapper(Cart(), [rows])
    assert str(info.value) == MESSAGES["filter"].format(got="list")
    with pytest.raises(TypeError) as info:
        SafetyFilterWrapper(Cart(), SafetyFilter(rows, -2.0, 2.0), solver="cvxpy")
    assert str(info.value) == MESSAGES["options"].format(names=["solver"])
    with pytest.raises(ValueError) as info:
        VehicleEnv(observation="lidar")
    assert str(info.value) == ENV_MESSAGES["observation"].format(choices=("state", "image", "both"), got="lidar")


def test_gym_safety_example_prints_the_crash_rates(capsys):
    from examples import gym_safety

    gym_safety.main(["--episodes", "3", "--steps", "50"])
    rows = {tuple(line.split()[:2]): line.split()[2:6] for line in capsys.readouterr().out.splitlines()[1:5]}
    assert rows[("lqr", "no")] == ["1.000", "[0.439,", "1.000]", "3"]     # Wilson 95 % for 3 of 3
    assert rows[("lqr", "yes")] == ["0.000", "[0.000,", "0.561]", "0"]
    assert rows[("random", "yes")][0] == "0.000"
