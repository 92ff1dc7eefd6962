"""Closed-loop controller: camera images -> trained DrivingPolicy -> estimator -> deployment CBF-QP -> (a, omega).

At every step the camera frames go through the policy, whose control head gives the reference control and whose
penalty head gives the dCBF penalties. The states the barrier rows see come from a :class:`perception.Estimator`
fed one :class:`perception.Observation` per step that carries everything a state estimator may use
(``OBSERVED``): the privileged true quantities (for ground truth and noisy estimators), the policy's own
state head (``net_*``), the measured speed and steering, the control applied at the previous step, and the
frames. The variants of the evaluation are (estimator, policy) pairs.

The deployment QP has the footprint obstacle row (:func:`examples.vehicle.model.footprint_barrier`) beside a disk
that steers (the default), or the paper's disk alone, the lane rows, the actuator bounds ``U_MIN <= u <= U_MAX``
and, optionally, the obstacle row's feasibility constraint (:func:`feasibility.enlarge`). One
:class:`hocbf.SafetyFilter` per controller solves it exactly for all active episodes at once
(:meth:`~hocbf.SafetyFilter.filter_batch`); nothing is clipped after the QP. An infeasible instance gets the
filter's elastic relaxation (every row, ``relax_weight/2 s^2``, the bounds hard) and the status ``relaxed``.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from examples.vehicle.camera.renderer import Camera
from examples.vehicle.camera.scene import Scene
from examples.vehicle.constants import DISK_RADIUS, DISK_SHIFT, LANE_THRESHOLD, PARK_GAP, U_MAX, U_MIN
from examples.vehicle.data.labels import PRESENT_WINDOW, nearest_obstacle
from examples.vehicle.evaluation.estimators import OBSERVED, ROW_INPUTS, HeadEstimator
from examples.vehicle.learn.policy import PARKED_D, DrivingPolicy
from examples.vehicle.model import OBSTACLE_SHAPES, driving_constraints, layer_model
from examples.vehicle.sim.simulate import ControlStep, StepContext
from perception import Estimator, Observation

__all__ = ["PARKED_FOOTPRINT_D", "MESSAGES", "true_fields", "row_inputs",
           "VisionController"]

PARKED_FOOTPRINT_D = 50.0     #: lateral centre of an absent obstacle's footprint row (m): far off the road, inactive

MESSAGES = {
    "lane_margin": "lane_margin must lie in [0, {lane}) m, got {got}",
    "obstacle": "obstacle must be one of {shapes}, got {got!r}",
    "estimator": "estimator must be a perception.Estimator estimating {names}; got {got}",
}


def true_fields(scenarios, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth of the policy's estimates, as the dataset defines it: ``(d, mu, ds, d_obs, kappa)`` (A, 5)
    and presence (A,) bool (:func:`examples.vehicle.data.labels.nearest_obstacle`, ``PRESENT_WINDOW``); ``ds`` and
    ``d_obs`` are 0 without an obstacle."""
    ds, d_obs = (v[:, 0] for v in nearest_obstacle(x[:, :1], scenarios.obstacles, scenarios.present))
    present = (ds >= PRESENT_WINDOW[0]) & (ds <= PRESENT_WINDOW[1])          # NaN compares False
    kappa = scenarios.kappa(x[:, 0])
    return np.column_stack([x[:, 1], x[:, 2], np.nan_to_num(ds), np.nan_to_num(d_obs), kappa]), present


def row_inputs(estimate: np.ndarray, v: np.ndarray, delta: np.ndarray, penalties: np.ndarray,
               obstacle: str = "both", disk_shift: float = DISK_SHIFT,
               parked_disk: float = PARKED_D) -> tuple[np.ndarray, np.ndarray]:
    """The deployment rows' inputs ``x = (0, d, mu, v, delta)`` (A, 5) and their parameters ``theta``.

    ``estimate`` (A, 6) holds ``ROW_INPUTS`` (``present`` > 0.5 means an obstacle is in view), ``v``,
    ``delta`` (A,) the measured speed and steering, ``penalties`` (A, 2) the policy's (shared by the obstacle
    rows). ``theta`` is ``(kappa, s_o, d_c, p1, p2)`` for one obstacle row and ``(kappa, s_o, d_c, p1, p2, s_o,
    d_o, p1, p2)`` for ``"both"`` (disk, then footprint): the footprint row is centred on the estimated
    obstacle, the disk on its off-centre point (``disk_shift`` m outwards). An absent obstacle's rows are parked
    far beside the road (footprint) or beside the ego (disk at ``parked_disk`` m, where it acts as lane keeping).
    """
    d, mu, ds, d_obs, kappa, present = estimate.T
    present = present > 0.5
    x = np.column_stack([np.zeros_like(d), d, mu, v, delta])
    s_o = np.where(present, ds, 0.0)
    disk = np.where(present, d_obs + np.where(d_obs >= 0, 1.0, -1.0) * disk_shift, parked_disk)
    foot = np.where(present, d_obs, PARKED_FOOTPRINT_D)
    p1, p2 = penalties[:, 0], penalties[:, 1]
    blocks = {"disk": [s_o, disk, p1, p2], "footprint": [s_o, foot, p1, p2],
              "both": [s_o, disk, p1, p2, s_o, foot, p1, p2]}
    return x, np.column_stack([kappa, *blocks[obstacle]])


class VisionController:
    """A :class:`~examples.vehicle.sim.simulate.Controller` that sees the road only through the camera.

    Parameters
    ----------
    policy : DrivingPolicy
        Trained; variant ``none`` drives on its reference control, ``dcbf`` / ``dcbf_gt`` through the QP.
    estimator : perception.Estimator, optional
        Supplies ``ROW_INPUTS`` for the rows from the step's Observation (columns ``OBSERVED``, images
        of every episode of the batch: ended episodes hold their last values). Default: the policy's own state
        head for ``dcbf`` (:class:`~examples.vehicle.evaluation.estimators.HeadEstimator`) and the true
        quantities for ``dcbf_gt`` (:class:`perception.GroundTruthEstimator`).
    camera : Camera, optional
        Renderer (default: the dataset camera with domain randomisation).
    feasibility : bool
        Add the obstacle row's feasibility CBF (from :mod:`feasibility`) to the deployment QP.
    lane_margin : float
        Tighten the lane rows to ``|d| <= LANE_THRESHOLD - lane_margin`` (m): a margin for the estimation error
        of ``d``. Applied whatever the estimator (the evaluation gives ground truth 0.03 m, the expert's bound).
    obstacle : {"both", "footprint", "disk"}
        The obstacle rows (:func:`examples.vehicle.model.driving_constraints`): by default the paper's disk,
        which steers, and the footprint row, which guarantees that the boxes never overlap.
    disk : (float, float)
        Radius and outward shift of the disk row (m); default the paper's 7.9 m and 5 m.
    footprint_offset : float
        Sampled-data margin of the footprint row (:func:`examples.vehicle.model.footprint_barrier`).
    name : str

    Attributes
    ----------
    constraints : hocbf.ConstraintSet
        The deployment rows; ``theta`` of :func:`row_inputs` is ordered like their ``param_names``.
    safety_filter : hocbf.SafetyFilter
        The deployment QP on ``constraints`` (bounds ``U_MIN``, ``U_MAX``; ``infeasible="relax"``).
    """

    def __init__(self, policy: DrivingPolicy, estimator: Estimator | None = None, camera: Camera | None = None,
                 feasibility: bool = True, lane_margin: float = 0.0, obstacle: str = "both",
                 disk: tuple[float, float] = (DISK_RADIUS, DISK_SHIFT), footprint_offset: float = 0.0,
                 name: str | None = None):
        from hocbf.filter import SafetyFilter
        from hocbf.qp import Status
        from perception import GroundTruthEstimator

        if not 0.0 <= lane_margin < LANE_THRESHOLD:
            raise ValueError(MESSAGES["lane_margin"].format(lane=LANE_THRESHOLD, got=lane_margin))
        if obstacle not in OBSTACLE_SHAPES:
            raise ValueError(MESSAGES["obstacle"].format(shapes=OBSTACLE_SHAPES, got=obstacle))
        if estimator is None:
            estimator = GroundTruthEstimator(ROW_INPUTS) if policy.variant == "dcbf_gt" else HeadEstimator()
        if not isinstance(estimator, Estimator) or tuple(estimator.names) != ROW_INPUTS:
            raise TypeError(MESSAGES["estimator"].format(names=ROW_INPUTS, got=estimator))
        self.policy = policy.eval()
        self.estimator = estimator
        self.camera = camera or Camera()
        self.system = layer_model()
        self.name = name or policy.variant
        self.status_names = {int(s): s.name.lower() for s in Status}
        self.lane_margin = float(lane_margin) if policy.lane_cbf else 0.0
        self.obstacle = obstacle
        self.disk = (float(disk[0]), float(disk[1]))
        rows = driving_constraints(n_obstacles=1, lane_keeping=policy.lane_cbf, obstacle=obstacle,
                                   radius=self.disk[0], lane_threshold=LANE_THRESHOLD - self.lane_margin,
                                   footprint_offset=footprint_offset)
        self.constraints = _with_feasibility(rows) if feasibility else rows
        self.safety_filter = SafetyFilter(self.constraints, U_MIN, U_MAX, infeasible="relax")
        self._state = None
        self._observed = None
        self._frames = None

    def reset(self, scenarios) -> None:
        hidden = self.policy.trunk.lstm.hidden_size
        zeros = torch.zeros(1, len(scenarios), hidden)
        self._state = (zeros, zeros.clone())
        self._observed = None
        self._frames = None
        self.estimator.reset()

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        start = time.perf_counter()
        sc = ctx.scenarios
        scenes = [
            Scene(sc.roads[i], (x[i, 0], x[i, 1], x[i, 2]), sc.obstacles[i][sc.present[i]],
                  seed=int(sc.episode_ids[i]) + 7919 * sc.seed, frame=ctx.step)
            for i in range(len(x))
        ]
        frames = self.camera.render(scenes)
        images = torch.from_numpy(frames).permute(0, 3, 1, 2).float().div_(255.0)[:, None]
        measured = torch.from_numpy(x[:, 3:5]).float()[:, None]
        truth_np, present_np = true_fields(sc, x)
        h, c = (s[:, active] for s in self._state)
        with torch.no_grad():
            out = self.policy.heads(images, measured, state=(h, c))
        self._state[0][:, active], self._state[1][:, active] = out.state
        head = np.column_stack([out.estimates[:, 0].double().numpy(), out.presence[:, 0].double().numpy() > 0])
        u_ref = out.u_ref[:, 0].double().numpy()
        penalties = out.penalties[:, 0].double().numpy()
        estimate = self._estimate(active, np.column_stack([truth_np, present_np]), head, x[:, 3:5], frames)
        extras = {"u_ref": u_ref, "penalties": penalties, "estimates": estimate[:, :5], "truth": truth_np,
                  "present_true": present_np.astype(float), "present_estimated": estimate[:, 5]}
        if self.policy.variant == "none":
            u, status = u_ref, np.zeros(len(x), dtype=np.int64)
        else:
            u, status, margin = self._deploy(x, estimate, u_ref, penalties)
            extras["margin"] = margin
        self._observed[active, -2:] = u                      # the control applied at this step, seen next step
        elapsed = np.full(len(x), (time.perf_counter() - start) / len(x))
        return ControlStep(u, status, elapsed, extras)

    def _estimate(self, active, truth, head, measured, frames) -> np.ndarray:
        """Update the full-batch Observation with the active episodes' signals; the estimate (A, 6)."""
        if self._observed is None:
            B = self._state[0].shape[1]
            self._observed = np.zeros((B, len(OBSERVED)))
            self._frames = np.zeros((B,) + frames.shape[1:], dtype=frames.dtype)
        self._observed[active, :-2] = np.column_stack([truth, head, measured])
        self._frames[active] = frames
        est = self.estimator(Observation(state=self._observed, state_names=OBSERVED, image=self._frames))
        return np.asarray(est.values)[active]

    def _deploy(self, x, estimate, u_ref, penalties):
        radius, shift = self.disk
        layer_x, theta = row_inputs(estimate, x[:, 3], x[:, 4], penalties, self.obstacle, shift,
                                    LANE_THRESHOLD + PARK_GAP + radius)
        u, res = self.safety_filter.filter_batch(layer_x, u_ref, theta)
        return u, res.status.astype(np.int64), res.margins


def _with_feasibility(constraints):
    """The rows plus the obstacle row's feasibility CBF under the actuator bounds (smooth log-sum-exp form: the
    signs of ``L_g L_f b`` change over the road, see :mod:`examples.vehicle.feasibility_rows`)."""
    from feasibility import enlarge

    return enlarge(constraints, (U_MIN, U_MAX), rows=["obs0"], max_depth=1, method="lse", lse_tolerance=1.0).constraints
