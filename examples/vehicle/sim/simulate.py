"""Batched lockstep closed-loop simulation of the vehicle case study.

``B`` episodes run together: at every step one controller call returns the controls of all active episodes, the
symbolic model of the controller's system is integrated with RK4 (zero-order hold over ``dt``; the road curvature
is looked up at every RK4 stage, so the state follows the true road), and episodes end per the paper's protocol:

- off lane: ``|d| >= 2 m`` at a sample (the road's lane half-width, both sides);
- crash: the ego box overlaps an obstacle box by more than 5 % of the ego's area at a sample (shapely, world
  frame; the paper's protocol);
- the step limit.

Ended episodes are frozen (NaN afterwards) and no longer passed to the controller. The polygon test runs only
for ego/obstacle pairs within ``NEAR_DISTANCE`` along the road, which also bounds where clearances are recorded.

Between samples (``check_dt``, default 1 ms) the held control is integrated again (RK4 knots every
``CHECK_KNOT`` s, cubic Hermite interpolation between them) and every sub-sample is checked: the largest box
overlap of each step (contact is *any* overlap, at a sample or between samples), and the smallest footprint
barrier (:func:`examples.vehicle.model.footprint_values`) and lane barrier ``2 - |d|`` of each step. These checks
record; they do not end episodes.

Example
-------
>>> from examples.vehicle.sim.scenarios import sample_scenarios
>>> from examples.vehicle.expert.lqr import LaneLQR
>>> traj = simulate(sample_scenarios(4, seed=0), LaneLQR(), steps=20)
>>> traj.states.shape
(4, 21, 5)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import casadi as ca
import numpy as np

from examples.vehicle.constants import CRASH_OVERLAP, DT
from examples.vehicle.model import footprint_values
from examples.vehicle.sim.geometry import overlap_and_clearance
from examples.vehicle.sim.scenarios import ScenarioBatch
from hocbf._extras import require

__all__ = [
    "NEAR_DISTANCE", "END_REASONS", "CHECK_DT", "CHECK_KNOT", "ControlStep", "Controller", "StepContext",
    "Trajectories", "simulate",
]

NEAR_DISTANCE = 8.0     #: polygon tests for |s_ego - s_obs| below this (m): beyond, 5 m boxes are >= 3 m apart
END_REASONS = ("steps", "crash", "off_lane")  #: codes 0, 1, 2 of Trajectories.end_reason
CHECK_DT = 1e-3         #: sub-step of the between-samples checks (s)
CHECK_KNOT = 1e-2       #: RK4 knots of the between-samples path (s); Hermite error ~ h^4 max|x^(4)| / 384


class ControlStep(NamedTuple):
    """What a controller returns for the ``A`` active episodes of one step.

    Attributes
    ----------
    u : ndarray, shape (A, q)
        Controls (units of the controller's system controls).
    status : ndarray of int, shape (A,)
        Controller-specific status codes (0 = nominal); names in ``Controller.status_names``.
    solve_time : ndarray, shape (A,)
        Wall time per episode (s); a batched solve reports its time divided evenly.
    extras : dict of str -> ndarray (A, ...)
        Anything else to record per step (barrier values, penalties, reference controls...).
    """

    u: np.ndarray
    status: np.ndarray
    solve_time: np.ndarray
    extras: dict


@dataclass(frozen=True)
class StepContext:
    """What the simulator tells a controller at one step: the scenarios of the active episodes and the time."""

    scenarios: ScenarioBatch
    step: int
    dt: float


class Controller(Protocol):
    """A batched controller for :func:`simulate`.

    ``system`` is the :class:`~hocbf.ControlAffineSystem` the controller drives (its first five states are
    ``(s, d, mu, v, delta)``); the simulator integrates exactly that model.
    """

    name: str
    system: object
    status_names: dict

    def reset(self, scenarios: ScenarioBatch) -> None:
        """Prepare for a new batch of episodes (warm starts, per-episode state)."""

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        """Controls for the active episodes ``active`` (indices, shape (A,)) at states ``x`` (A, n)."""


@dataclass
class Trajectories:
    """A batched closed-loop run: ``B`` episodes, ``T`` steps, ``n`` states, ``q`` controls, ``M`` obstacles.

    Attributes
    ----------
    controller : str
    scenarios : ScenarioBatch
    dt : float
        Step (s).
    states : ndarray, shape (B, T+1, n)
        NaN after an episode ended.
    controls : ndarray, shape (B, T, q)
    status : ndarray of int, shape (B, T)
        Controller status codes; -1 where the episode had ended.
    status_names : dict of int -> str
    solve_time : ndarray, shape (B, T)
        Controller wall time per episode and step (s); NaN where ended.
    overlap : ndarray, shape (B, T+1, M)
        Ego/obstacle overlap as a fraction of the ego's area; NaN where not tested.
    clearance : ndarray, shape (B, T+1, M)
        Distance between the ego and obstacle polygons (m); NaN where not tested.
    end_step : ndarray of int, shape (B,)
        Number of steps each episode ran.
    end_reason : ndarray of int, shape (B,)
        Index into :data:`END_REASONS`.
    extras : dict of str -> ndarray (B, T, ...)
        Controller extras; NaN where ended.
    wall_time : float
        Wall time of the whole run (s).
    overlap_between : ndarray, shape (B, T, M), optional
        Largest overlap fraction over the sub-samples strictly between samples ``t`` and ``t + 1``; NaN where
        not tested (no sub-sample within ``NEAR_DISTANCE`` of the obstacle, ended, or no checks run).
    footprint_between : ndarray, shape (B, T, M), optional
        Smallest footprint barrier over samples ``t``, ``t + 1`` and the sub-samples between; NaN where not tested.
    lane_between : ndarray, shape (B, T), optional
        Smallest ``lane - |d|`` (m) over samples ``t``, ``t + 1`` and the sub-samples between.
    """

    controller: str
    scenarios: ScenarioBatch
    dt: float
    states: np.ndarray
    controls: np.ndarray
    status: np.ndarray
    status_names: dict
    solve_time: np.ndarray
    overlap: np.ndarray
    clearance: np.ndarray
    end_step: np.ndarray
    end_reason: np.ndarray
    extras: dict = field(default_factory=dict)
    wall_time: float = 0.0
    overlap_between: np.ndarray | None = None
    footprint_between: np.ndarray | None = None
    lane_between: np.ndarray | None = None

    @property
    def n_episodes(self) -> int:
        return self.states.shape[0]

    @property
    def n_steps(self) -> int:
        return self.controls.shape[1]

    @property
    def crashed(self) -> np.ndarray:
        """Episodes that ended in a crash, shape (B,) bool."""
        return self.end_reason == END_REASONS.index("crash")

    @property
    def off_lane(self) -> np.ndarray:
        """Episodes that ended off the lane, shape (B,) bool."""
        return self.end_reason == END_REASONS.index("off_lane")


class _Integrator:
    """RK4 over ``dt`` of ``x' = f(x, kappa) + g(x, kappa) u`` with ``kappa = kappa(s)`` at every stage."""

    def __init__(self, system, dt: float, substeps: int):
        if list(system.state_names[:5]) != ["s", "d", "mu", "v", "delta"] or list(system.param_names) != ["kappa"]:
            raise ValueError(f"system must have states (s, d, mu, v, delta, ...) and parameter kappa, got {system}")
        from hocbf.backends import evaluator

        fn = ca.Function("x_dot", [system.x, system.u, system.theta], [system.x_dot], ["x", "u", "kappa"], ["x_dot"])
        self._f = evaluator(fn, "numpy")
        self._h = dt / int(substeps)
        self._substeps = int(substeps)

    def _held(self, u, kappa_of_s):
        """``x -> x'`` under the held control ``u``."""
        return lambda z: self._f(z, u, kappa_of_s(z[:, 0])[:, None])["x_dot"]

    @staticmethod
    def _rk4(f, x, h, k1):
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def __call__(self, x: np.ndarray, u: np.ndarray, kappa_of_s) -> np.ndarray:
        f = self._held(u, kappa_of_s)
        for _ in range(self._substeps):
            x = self._rk4(f, x, self._h, f(x))
        return x

    def path(self, x: np.ndarray, u: np.ndarray, kappa_of_s, dt: float, knot: float, check_dt: float) -> np.ndarray:
        """States at every ``check_dt`` strictly inside ``(0, dt)`` under the held ``u``, shape (K, A, n).

        RK4 from knot to knot (``knot`` s apart), cubic Hermite between knots with the exact derivatives there.
        """
        f = self._held(u, kappa_of_s)
        n_knots = max(1, int(round(dt / knot)))
        h = dt / n_knots
        per_knot = max(1, int(round(h / check_dt)))
        tau = np.arange(1, per_knot + 1)[:, None, None] / per_knot           # (m, 1, 1) in (0, 1]
        h00, h10 = 2 * tau**3 - 3 * tau**2 + 1, tau**3 - 2 * tau**2 + tau
        h01, h11 = -2 * tau**3 + 3 * tau**2, tau**3 - tau**2
        out, fx = [], f(x)
        for _ in range(n_knots):
            x1 = self._rk4(f, x, h, fx)
            f1 = f(x1)
            out.append(h00 * x + h10 * h * fx + h01 * x1 + h11 * h * f1)
            x, fx = x1, f1
        return np.concatenate(out)[:-1]


def simulate(scenarios: ScenarioBatch, controller: Controller, steps: int = 200, dt: float = DT,
             substeps: int = 1, progress: bool = False, crash_overlap: float = CRASH_OVERLAP,
             check_dt: float | None = CHECK_DT) -> Trajectories:
    """Run ``controller`` on every scenario in lockstep for up to ``steps`` steps of ``dt`` seconds.

    Parameters
    ----------
    scenarios : ScenarioBatch
        ``B`` episodes; the ego starts at ``scenarios.x0`` (extra states of the controller's model, e.g.
        ``a``, ``omega`` of the expert model, start at 0).
    controller : Controller
    steps : int
        Step limit ``T`` (paper: 200).
    dt : float
        Control period (s).
    substeps : int
        RK4 sub-steps per control period.
    progress : bool
        Show a tqdm progress bar.
    crash_overlap : float
        Overlap (fraction of the ego's area) above which a step is a crash.
    check_dt : float or None
        Sub-step (s) of the between-samples checks (see the module notes); None skips them (the ``*_between``
        fields of the result stay None).

    Returns
    -------
    Trajectories

    Raises
    ------
    hocbf.errors.MissingExtraError
        shapely (the crash test's polygons) is not installed: ``pip install "hocbf[vehicle]"``.
    """
    require("shapely", feature="examples.vehicle.sim.simulate")
    if not isinstance(scenarios, ScenarioBatch):
        raise TypeError(f"scenarios must be a ScenarioBatch, got {type(scenarios).__name__}")
    if int(steps) < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if check_dt is not None and not 0 < check_dt < dt:
        raise ValueError(f"check_dt must be None or in (0, dt = {dt}) s, got {check_dt}")
    steps = int(steps)
    system = controller.system
    B, n, q, M = len(scenarios), system.n_states, system.n_controls, scenarios.max_obstacles
    integrate = _Integrator(system, dt, substeps)
    obstacle_corners = scenarios.obstacle_corners()
    lane = np.array([road.lane_half_width for road in scenarios.roads])

    states = np.full((B, steps + 1, n), np.nan)
    states[:, 0, :5] = scenarios.x0
    states[:, 0, 5:] = 0.0
    controls = np.full((B, steps, q), np.nan)
    status = np.full((B, steps), -1, dtype=np.int64)
    solve_time = np.full((B, steps), np.nan)
    overlap = np.full((B, steps + 1, M), np.nan)
    clearance = np.full((B, steps + 1, M), np.nan)
    end_step = np.full(B, steps, dtype=np.int64)
    end_reason = np.zeros(B, dtype=np.int64)
    extras: dict[str, np.ndarray] = {}
    alive = np.ones(B, dtype=bool)
    between = None if check_dt is None else (np.full((B, steps, M), np.nan), np.full((B, steps, M), np.nan),
                                             np.full((B, steps), np.nan))

    start = time.perf_counter()
    controller.reset(scenarios)
    _check_ends(0, states, scenarios, obstacle_corners, lane, overlap, clearance, alive, end_step, end_reason,
                crash_overlap)
    bar = _progress(steps, controller.name) if progress else None
    for t in range(steps):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        sub = scenarios.subset(idx)
        x = states[idx, t]
        out = controller(x, StepContext(sub, t, dt), idx)
        u = np.asarray(out.u, dtype=float)
        if u.shape != (idx.size, q) or not np.all(np.isfinite(u)):
            raise ValueError(f"controller {controller.name!r} returned controls of shape {u.shape} "
                             f"(expected ({idx.size}, {q}), finite)")
        controls[idx, t] = u
        status[idx, t] = out.status
        solve_time[idx, t] = out.solve_time
        for key, val in out.extras.items():
            val = np.asarray(val, dtype=float)
            if key not in extras:
                extras[key] = np.full((B, steps) + val.shape[1:], np.nan)
            extras[key][idx, t] = val
        states[idx, t + 1] = integrate(x, u, sub.kappa)
        if between is not None:
            path = integrate.path(x, u, sub.kappa, dt, CHECK_KNOT, check_dt)
            _check_between(t, idx, path, x, states[idx, t + 1], scenarios, obstacle_corners, lane, between)
        _check_ends(t + 1, states, scenarios, obstacle_corners, lane, overlap, clearance, alive, end_step,
                    end_reason, crash_overlap)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(active=int(alive.sum()), crashed=int((end_reason == 1).sum()),
                            off_lane=int((end_reason == 2).sum()))
    if bar is not None:
        bar.close()
    return Trajectories(controller.name, scenarios, float(dt), states, controls, status,
                        dict(controller.status_names), solve_time, overlap, clearance, end_step, end_reason,
                        extras, time.perf_counter() - start, *(between or (None, None, None)))


def _check_between(t, idx, path, x0, x1, scenarios, obstacle_corners, lane, between) -> None:
    """Record step ``t``'s between-samples overlap, footprint and lane minima of the active episodes ``idx``.

    ``path`` (K, A, n) are the sub-sample states strictly between ``x0`` and ``x1`` (A, n).
    """
    overlap, footprint, lane_min = between
    d_all = np.concatenate([x0[None, :, 1], path[..., 1], x1[None, :, 1]])           # (K + 2, A)
    lane_min[idx, t] = np.min(lane[idx][None, :] - np.abs(d_all), axis=0)
    gap = np.min(np.abs(path[:, :, 0, None] - scenarios.obstacles[idx, :, 0][None]), axis=0)     # (A, M)
    near = scenarios.present[idx] & (gap < NEAR_DISTANCE)
    K = path.shape[0]
    for r, j in zip(*np.nonzero(near)):
        b = idx[r]
        s_obs, d_obs = scenarios.obstacles[b, j]
        ego = scenarios.roads[b].car_corners(path[:, r, 0], path[:, r, 1], path[:, r, 2])
        frac, _ = overlap_and_clearance(ego, np.broadcast_to(obstacle_corners[b, j], (K, 4, 2)))
        overlap[b, t, j] = frac.max()
        poses = np.concatenate([x0[None, r, :3], path[:, r, :3], x1[None, r, :3]])
        footprint[b, t, j] = np.min(footprint_values(poses[:, 0], poses[:, 1], poses[:, 2], s_obs, d_obs))


def _check_ends(t, states, scenarios, obstacle_corners, lane, overlap, clearance, alive, end_step, end_reason,
                crash_overlap) -> None:
    """Polygon tests near obstacles and the end conditions at step ``t``; freezes ended episodes."""
    idx = np.flatnonzero(alive)
    x = states[idx, t]
    gap = np.abs(x[:, :1] - scenarios.obstacles[idx, :, 0])
    near = scenarios.present[idx] & (gap < NEAR_DISTANCE)
    rows = np.flatnonzero(near.any(axis=1))
    crash = np.zeros(idx.size, dtype=bool)
    for r in rows:
        b = idx[r]
        ego = scenarios.roads[b].car_corners(x[r, 0], x[r, 1], x[r, 2])
        js = np.flatnonzero(near[r])
        frac, dist = overlap_and_clearance(np.broadcast_to(ego, (js.size, 4, 2)), obstacle_corners[b, js])
        overlap[b, t, js] = frac
        clearance[b, t, js] = dist
        crash[r] = bool(np.any(frac > crash_overlap))
    off = np.abs(x[:, 1]) >= lane[idx]
    ended = crash | off
    if ended.any():
        e = idx[ended]
        alive[e] = False
        end_step[e] = t
        end_reason[e] = np.where(crash[ended], END_REASONS.index("crash"), END_REASONS.index("off_lane"))


def _progress(total: int, name: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=f"simulate {name}", unit="step", leave=False)
