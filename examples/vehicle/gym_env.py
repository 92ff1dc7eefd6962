"""The vehicle scenarios as a Gymnasium environment, one episode at a time, on the case study's simulator.

Each episode is one seeded scenario of :func:`examples.vehicle.sim.scenarios.sample_scenarios` (a road, the ego
start, static obstacle cars); the ego is the 5-state layer model ``(s, d, mu, v, delta)`` driven by
``(a, omega)``, integrated and checked exactly as :func:`examples.vehicle.sim.simulate.simulate` does it (RK4 with
the road curvature looked up at every stage; crash = ego/obstacle overlap above 5 % of the ego's area, off lane
= ``|d| > 2 m``). It exposes its true state and the CBF rows' parameters in ``info``, so
:class:`hocbf.gym.SafetyFilterWrapper` filters any agent's actions with :attr:`VehicleEnv.constraints`.

Examples
--------
>>> from hocbf.gym import SafetyFilterWrapper
>>> env = VehicleEnv(max_steps=60)
>>> safe = SafetyFilterWrapper(env, env.constraints)
>>> obs, info = safe.reset(seed=0)
>>> obs, reward, terminated, truncated, info = safe.step(safe.action_space.sample())
>>> info["safety"]["status"]
'optimal'
"""

from __future__ import annotations

import numpy as np

from examples.vehicle.constants import CRASH_OVERLAP, DT, U_MAX, U_MIN
from examples.vehicle.expert.filtered import SafetyFiltered
from examples.vehicle.model import layer_model
from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios
from examples.vehicle.sim.simulate import END_REASONS, _check_ends, _Integrator
from hocbf._extras import require

gymnasium = require("gymnasium", feature="examples.vehicle.gym_env")

__all__ = ["OBSERVATIONS", "CRASH_PENALTY", "MESSAGES", "VehicleEnv"]

OBSERVATIONS = ("state", "image", "both")   #: observation kinds of :class:`VehicleEnv`
CRASH_PENALTY = 10.0    #: reward of a step that ends in a collision or off the lane, on top of its progress (m)
_EPISODES = 2**31 - 1   # scenario episode numbers drawn by reset(seed=...)

MESSAGES = {
    "observation": "observation must be one of {choices}, got {got!r}",
    "max_steps": "max_steps must be an integer >= 1, got {got!r}",
    "config": "config must be an examples.vehicle.sim.scenarios.ScenarioConfig, got {got}",
    "episode": "options['episode'] must be an integer >= 0 (a scenario number), got {got!r}",
    "action": "action must be {shape} finite numbers (a m/s^2, omega rad/s), got {got!r}",
    "render_mode": "render_mode must be None or one of {choices}, got {got!r}",
    "reset": "call reset() before step()",
}


class VehicleEnv(gymnasium.Env):
    """Lane keeping and obstacle avoidance on seeded roads, with ground-truth states.

    Parameters
    ----------
    observation : {"state", "image", "both"}
        ``"state"``: a float64 vector (see Notes); ``"image"``: the front camera's RGB frame, uint8
        ``(H, W, 3)`` (needs OpenCV, ``pip install "hocbf[vision]"``); ``"both"``: a dict of the two.
    config : ScenarioConfig, optional
        How scenarios are drawn (obstacles, disk slots ``N``, roads); default the paper's protocol.
    max_steps : int
        Step limit (0.1 s each); reaching it truncates the episode.
    scenario_seed : int
        Seed of the scenario family; ``reset(seed=...)`` picks an episode of it, ``reset(options={"episode": k})``
        episode ``k`` itself (the same scenario as ``sample_scenarios(k + 1, scenario_seed)[k]``).
    image_size : (int, int)
        Camera frame ``(H, W)`` in pixels.
    randomize : bool
        Domain-randomised camera appearance per episode (else nominal images).
    render_mode : {"rgb_array"}, optional
        ``render()`` returns the camera frame.

    Notes
    -----
    The state observation is ``(s, d, mu, v, delta, kappa, ds_1, d_1, present_1, ..., ds_N, d_N, present_N)``:
    the ego state (m, m, rad, m/s, rad), the road curvature at the ego (1/m), and for the ``N`` obstacle cars
    nearest along the road their offset ``s_obs - s`` (m), lateral position (m) and 1.0 (zeros for an empty
    slot). The action is ``(a, omega)`` (m/s^2, rad/s); outside the actuator bounds it is clipped to them (the
actuators saturate). The reward is the progress
    along the road in the step (m), minus :data:`CRASH_PENALTY` when the step ends in a collision or off the
    lane; both terminate the episode.

    ``info`` (from ``reset`` and ``step``) holds ``state`` (5,) the true ego state; ``params``, the values of
    :attr:`constraints`' parameters at that state (curvature ``kappa``, disk centres ``obs{i}_s``, ``obs{i}_d``);
    ``rows``, ``barrier`` (r,) the barrier values ``b(x)`` of those rows; ``metrics``: ``progress`` (m since
    the start), ``min_clearance`` (m, smallest ego/obstacle polygon distance so far, ``inf`` before any obstacle
    is near), ``overlap`` (largest overlap fraction this step), ``end`` (``None``, ``"crash"``, ``"off_lane"``
    or ``"steps"``). ``step`` adds ``margin`` (r,): ``A u + c`` of the rows at the state before the step and the
    applied action (``>= 0``: the action met every CBF condition).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}

    def __init__(self, observation: str = "state", config: ScenarioConfig | None = None, max_steps: int = 200,
                 scenario_seed: int = 0, image_size: tuple[int, int] = (80, 200), randomize: bool = True,
                 render_mode: str | None = None):
        if observation not in OBSERVATIONS:
            raise ValueError(MESSAGES["observation"].format(choices=OBSERVATIONS, got=observation))
        if not (isinstance(max_steps, (int, np.integer)) and max_steps >= 1):
            raise ValueError(MESSAGES["max_steps"].format(got=max_steps))
        config = ScenarioConfig() if config is None else config
        if not isinstance(config, ScenarioConfig):
            raise TypeError(MESSAGES["config"].format(got=type(config).__name__))
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(MESSAGES["render_mode"].format(choices=self.metadata["render_modes"], got=render_mode))
        self._kind, self._config, self._max_steps = observation, config, int(max_steps)
        self._scenario_seed, self.render_mode = int(scenario_seed), render_mode
        self._integrate = _Integrator(layer_model(), DT, 1)      # the simulator's RK4, kappa at every stage
        self._constraints = SafetyFiltered().constraints(config.slots)
        self._rows = self._constraints.evaluator("numpy")
        self._camera = None
        if observation != "state" or render_mode == "rgb_array":
            require("cv2", feature="VehicleEnv camera images")
            from examples.vehicle.camera.appearance import Randomization
            from examples.vehicle.camera.geometry import CameraConfig
            from examples.vehicle.camera.renderer import Camera

            self._camera = Camera(CameraConfig(image_size=tuple(image_size)),
                                  None if randomize else Randomization.none())
        state_space = gymnasium.spaces.Box(-np.inf, np.inf, (6 + 3 * config.slots,), np.float64)
        if observation == "state":
            self.observation_space = state_space
        else:
            image_space = gymnasium.spaces.Box(0, 255, (*self._camera.config.image_size, 3), np.uint8)
            self.observation_space = image_space if observation == "image" else gymnasium.spaces.Dict(
                {"state": state_space, "image": image_space})
        self.action_space = gymnasium.spaces.Box(U_MIN, U_MAX, (2,), np.float64)
        self._scenario = None

    @property
    def constraints(self):
        """The CBF rows of the ground-truth safety filter, a :class:`hocbf.ConstraintSet` on the layer model.

        Those of :class:`~examples.vehicle.expert.filtered.SafetyFiltered`: ``N`` obstacle disks with fixed
        penalties, then the two lane rows; their parameter values at the current state are ``info["params"]``.
        """
        return self._constraints

    @property
    def scenario(self):
        """The current episode's scenario, a :class:`~examples.vehicle.sim.scenarios.ScenarioBatch` of one."""
        return self._scenario

    # --- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: ``options={"episode": k}`` picks scenario ``k``, else one drawn from ``seed``."""
        super().reset(seed=seed)
        episode = (options or {}).get("episode")
        if episode is None:
            episode = int(self.np_random.integers(_EPISODES))
        elif not (isinstance(episode, (int, np.integer)) and episode >= 0):
            raise ValueError(MESSAGES["episode"].format(got=episode))
        sc = sample_scenarios(1, seed=self._scenario_seed, config=self._config, start=int(episode))
        self._scenario, self._t = sc, 0
        self._corners = sc.obstacle_corners()
        self._lane = np.array([sc.roads[0].lane_half_width])
        self._min_clearance = np.inf
        self._arrive(sc.x0[0].copy())
        return self._observation(), self._info(self._check())

    def step(self, action):
        """Hold ``action`` = ``(a, omega)`` for 0.1 s; returns ``(obs, reward, terminated, truncated, info)``."""
        if self._scenario is None:
            raise RuntimeError(MESSAGES["reset"])
        u = np.asarray(action, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(MESSAGES["action"].format(shape=2, got=action))
        u = np.clip(u, U_MIN, U_MAX)
        margin = self._rows_here["A"][0] @ u + self._rows_here["c"][0]     # the CBF conditions at the applied u
        s_before = self._x[0]
        self._arrive(self._integrate(self._x[None], u[None], self._scenario.kappa)[0])
        self._t += 1
        end = self._check()
        terminated = end in ("crash", "off_lane")
        truncated = not terminated and self._t >= self._max_steps
        reward = float(self._x[0] - s_before) - (CRASH_PENALTY if terminated else 0.0)
        info = self._info("steps" if truncated else end)
        info["margin"] = margin
        return self._observation(), reward, terminated, truncated, info

    def render(self):
        """The current camera frame, uint8 ``(H, W, 3)`` (``render_mode="rgb_array"``)."""
        if self.render_mode == "rgb_array":
            return self._image()
        return None

    # --- internals -------------------------------------------------------------------------------
    def _arrive(self, x: np.ndarray) -> None:
        """Make ``x`` the current state; evaluate what info and the observation need at it, once."""
        sc = self._scenario
        self._x = x
        self._disks = sc.disks(x[:1])
        self._params = {"kappa": float(sc.kappa(x[:1])[0])}
        for i in range(sc.n_disks):
            self._params[f"obs{i}_s"] = float(self._disks.s[0, i])
            self._params[f"obs{i}_d"] = float(self._disks.d[0, i])
        self._rows_here = self._rows(x[None], self._constraints.params_vector(self._params)[None])

    def _check(self) -> str | None:
        """The simulator's end test at the current state; records the clearance; the end reason or None."""
        M = self._scenario.max_obstacles
        overlap, clearance = np.full((1, 1, M), np.nan), np.full((1, 1, M), np.nan)
        alive, end_step, end_reason = np.ones(1, dtype=bool), np.zeros(1, dtype=np.int64), np.zeros(1, np.int64)
        _check_ends(0, self._x.reshape(1, 1, 5), self._scenario, self._corners, self._lane, overlap, clearance, alive,
                    end_step, end_reason, CRASH_OVERLAP)
        self._overlap = float(np.nanmax(overlap, initial=0.0))
        self._min_clearance = float(np.nanmin(clearance, initial=self._min_clearance))
        return None if alive[0] else END_REASONS[int(end_reason[0])]

    def _info(self, end: str | None) -> dict:
        return {
            "state": self._x.copy(), "params": dict(self._params), "rows": self._constraints.row_names,
            "barrier": self._rows_here["b"][0].copy(),
            "metrics": {"progress": float(self._x[0] - self._scenario.x0[0, 0]), "min_clearance": self._min_clearance,
                        "overlap": self._overlap, "end": end},
        }

    def _state_vector(self) -> np.ndarray:
        sc, x = self._scenario, self._x
        slots = np.zeros((sc.n_disks, 3))
        for j, k in enumerate(self._disks.index[0]):
            if k >= 0:
                slots[j] = (sc.obstacles[0, k, 0] - x[0], sc.obstacles[0, k, 1], 1.0)
        return np.concatenate([x, [self._params["kappa"]], slots.ravel()])

    def _image(self) -> np.ndarray:
        from examples.vehicle.camera.scene import Scene

        sc, x = self._scenario, self._x
        scene = Scene(sc.roads[0], (x[0], x[1], x[2]), sc.obstacles[0][sc.present[0]],
                      seed=int(sc.episode_ids[0]) + 7919 * sc.seed, frame=self._t)
        return self._camera.render([scene])[0]

    def _observation(self):
        if self._kind == "state":
            return self._state_vector()
        if self._kind == "image":
            return self._image()
        return {"state": self._state_vector(), "image": self._image()}
