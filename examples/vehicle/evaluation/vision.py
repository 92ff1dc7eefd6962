"""Closed-loop controller: camera images -> trained DrivingPolicy -> deployment CBF-QP -> (a, omega).

At deployment the policy's reference control, penalties and (estimated or true) states feed the same HOCBF rows
as in training, now *with* the actuator bounds ``U_MIN <= u <= U_MAX`` and the feasibility constraint of the
obstacle row (:mod:`feasibility`), solved exactly for all active episodes at once; nothing is clipped after the
QP. An infeasible instance gets the documented elastic relaxation and the status ``relaxed``.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from examples.vehicle.camera.renderer import Camera
from examples.vehicle.camera.scene import Scene
from examples.vehicle.constants import LANE_THRESHOLD, U_MAX, U_MIN
from examples.vehicle.data.labels import PRESENT_WINDOW, nearest_obstacle
from examples.vehicle.learn.policy import DrivingPolicy, layer_inputs
from examples.vehicle.model import driving_constraints, layer_model
from examples.vehicle.sim.simulate import ControlStep, StepContext

__all__ = ["true_fields", "VisionController"]

def true_fields(scenarios, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth of the policy's estimates, as the dataset defines it: ``(d, mu, ds, d_obs, kappa)`` (A, 5)
    and presence (A,) bool (:func:`examples.vehicle.data.labels.nearest_obstacle`, ``PRESENT_WINDOW``); ``ds`` and
    ``d_obs`` are 0 without an obstacle."""
    ds, d_obs = (v[:, 0] for v in nearest_obstacle(x[:, :1], scenarios.obstacles, scenarios.present))
    present = (ds >= PRESENT_WINDOW[0]) & (ds <= PRESENT_WINDOW[1])          # NaN compares False
    kappa = scenarios.kappa(x[:, 0])
    return np.column_stack([x[:, 1], x[:, 2], np.nan_to_num(ds), np.nan_to_num(d_obs), kappa]), present


class VisionController:
    """A :class:`~examples.vehicle.sim.simulate.Controller` that sees the road only through the camera.

    Parameters
    ----------
    policy : DrivingPolicy
        Trained, any variant (``none`` drives on the reference control; ``dcbf`` / ``dcbf_gt`` through the QP).
    camera : Camera, optional
        Renderer (default: the dataset camera with domain randomisation).
    feasibility : bool
        Add the obstacle row's feasibility CBF (from :mod:`feasibility`) to the deployment QP.
    lane_margin : float
        Tighten the lane rows to ``|d| <= LANE_THRESHOLD - lane_margin`` (m) when they act on *estimated*
        states (variant ``dcbf``): a margin for the estimation error of ``d`` (a measurement-robust CBF);
        ground-truth states (``dcbf_gt``) keep the exact threshold.
    name : str
    """

    def __init__(self, policy: DrivingPolicy, camera: Camera | None = None, feasibility: bool = True,
                 lane_margin: float = 0.0, name: str | None = None):
        from hocbf.qp import Status

        self.policy = policy.eval()
        self.camera = camera or Camera()
        self.system = layer_model()
        self.name = name or policy.variant
        self.status_names = {int(s): s.name.lower() for s in Status}
        if not 0.0 <= lane_margin < LANE_THRESHOLD:
            raise ValueError(f"lane_margin must lie in [0, {LANE_THRESHOLD}) m, got {lane_margin}")
        self.lane_margin = float(lane_margin) if policy.variant == "dcbf" and policy.lane_cbf else 0.0
        rows = policy.constraints if self.lane_margin == 0.0 else driving_constraints(
            n_obstacles=1, lane_keeping=True, lane_threshold=LANE_THRESHOLD - self.lane_margin)
        self.constraints = _with_feasibility(rows) if feasibility else rows
        self._state = None
        self._rows = self.constraints.evaluator("numpy")

    def reset(self, scenarios) -> None:
        hidden = self.policy.trunk.lstm.hidden_size
        zeros = torch.zeros(1, len(scenarios), hidden)
        self._state = (zeros, zeros.clone())

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        start = time.perf_counter()
        sc = ctx.scenarios
        scenes = [
            Scene(sc.roads[i], (x[i, 0], x[i, 1], x[i, 2]), sc.obstacles[i][sc.present[i]],
                  seed=int(sc.episode_ids[i]) + 7919 * sc.seed, frame=ctx.step)
            for i in range(len(x))
        ]
        images = torch.from_numpy(self.camera.render(scenes)).permute(0, 3, 1, 2).float().div_(255.0)[:, None]
        measured = torch.from_numpy(x[:, 3:5]).float()[:, None]
        truth_np, present_np = true_fields(sc, x)
        h, c = (s[:, active] for s in self._state)
        with torch.no_grad():
            out = self.policy.heads(images, measured, state=(h, c))
        self._state[0][:, active], self._state[1][:, active] = out.state
        estimates = out.estimates[:, 0].double().numpy()
        u_ref = out.u_ref[:, 0].double().numpy()
        penalties = out.penalties[:, 0].double().numpy()
        extras = {"u_ref": u_ref, "penalties": penalties, "estimates": estimates, "truth": truth_np,
                  "present_true": present_np.astype(float)}
        if self.policy.variant == "none":
            u, status = u_ref, np.zeros(len(x), dtype=np.int64)
        else:
            if self.policy.variant == "dcbf_gt":
                states, present = truth_np, present_np
            else:
                states, present = estimates, out.presence[:, 0].numpy() > 0
            u, status, margin = self._deploy(x, states, present, u_ref, penalties)
            extras["margin"] = margin
        elapsed = np.full(len(x), (time.perf_counter() - start) / len(x))
        return ControlStep(u, status, elapsed, extras)

    def _deploy(self, x, states, present, u_ref, penalties):
        from hocbf.qp import solve_qp_numpy

        layer_x, theta = (t.numpy() for t in layer_inputs(
            torch.from_numpy(states), torch.from_numpy(present), torch.from_numpy(x[:, 3]),
            torch.from_numpy(x[:, 4]), torch.from_numpy(penalties)))
        rows = self._rows(layer_x, theta)
        A, c = rows["A"], rows["c"]
        res = solve_qp_numpy(None, -u_ref, -A, c, lo=U_MIN, hi=U_MAX, infeasible="relax")
        margin = np.einsum("bij,bj->bi", A, res.u) + c
        return res.u, res.status.astype(np.int64), margin


def _with_feasibility(constraints):
    """The rows plus the obstacle row's feasibility CBF under the actuator bounds (smooth log-sum-exp form: the
    signs of ``L_g L_f b`` change over the road, see :mod:`examples.vehicle.feasibility_rows`)."""
    from feasibility import enlarge

    return enlarge(constraints, (U_MIN, U_MAX), rows=["obs0"], max_depth=1, method="lse", lse_tolerance=1.0).constraints
