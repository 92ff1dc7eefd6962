"""The paper's vehicle: curvilinear kinematic bicycle (eq. 12), defined once with hocbf.

Layer model (5 states ``(s, d, mu, v, delta)``, controls ``(a, omega)``) and, by dynamic extension, the
expert model (7 states ``(s, d, mu, v, delta, a, omega)``, controls ``(jerk, steer_acc)``). Both share the
same ``l_r``, ``l_f``; the road curvature ``kappa`` is a parameter (piecewise constant over a QP step).

Barriers (paper Sec. V-B): lane keeping ``d_lane - d >= 0``, ``d_lane + d >= 0`` with fixed linear class-K
gains (``psi_2 = b'' + 2 b' + b``), and off-centre obstacle disks
``(s - s_c)^2 + (d - d_c)^2 - r^2 >= 0`` whose centre ``(s_c, d_c)`` and penalties are parameters.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from examples.vehicle.constants import DISK_RADIUS, DISK_SHIFT, L_F, L_R, LANE_THRESHOLD, U_MAX, U_MIN
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem

__all__ = [
    "layer_model", "expert_model", "lane_barriers", "obstacle_barrier", "disk_centre", "driving_constraints",
    # the sizes and bounds of these rows, re-exported from examples.vehicle.constants
    "L_R", "L_F", "DISK_RADIUS", "DISK_SHIFT", "LANE_THRESHOLD", "U_MIN", "U_MAX",
]


def layer_model(l_r: float = L_R, l_f: float = L_F) -> ControlAffineSystem:
    """Curvilinear bicycle with states ``(s, d, mu, v, delta)``, controls ``(a, omega)``, parameter ``kappa``."""
    s, d, mu, v, delta = (ca.SX.sym(n) for n in ("s", "d", "mu", "v", "delta"))
    a, omega, kappa = ca.SX.sym("a"), ca.SX.sym("omega"), ca.SX.sym("kappa")
    beta = ca.atan(l_r / (l_r + l_f) * ca.tan(delta))
    metric = 1 - d * kappa
    x_dot = [
        v * ca.cos(mu + beta) / metric,                                        # s'
        v * ca.sin(mu + beta),                                                 # d'
        v / l_r * ca.sin(beta) - kappa * v * ca.cos(mu + beta) / metric,       # mu'
        a,                                                                     # v'
        omega,                                                                 # delta'
    ]
    return ControlAffineSystem.from_dynamics([s, d, mu, v, delta], [a, omega], x_dot, params=[kappa], name="vehicle")


def expert_model(l_r: float = L_R, l_f: float = L_F) -> ControlAffineSystem:
    """The 7-state NMPC model: ``(a, omega)`` become states driven by ``(jerk, steer_acc)``."""
    return layer_model(l_r, l_f).dynamic_extension(["a", "omega"], ["jerk", "steer_acc"], name="vehicle_expert")


def lane_barriers(system: ControlAffineSystem, threshold: float = LANE_THRESHOLD,
                  penalties=(1.0, 1.0)) -> tuple[HOCBF, HOCBF]:
    """Left and right lane-keeping HOCBFs ``threshold -/+ d >= 0`` (relative degree 2)."""
    d = system.state("d")
    return (
        HOCBF(system, threshold - d, penalties=penalties, name="lane_left"),
        HOCBF(system, threshold + d, penalties=penalties, name="lane_right"),
    )


def obstacle_barrier(system: ControlAffineSystem, index: int = 0, radius: float = DISK_RADIUS,
                     penalties=None) -> HOCBF:
    """Disk HOCBF ``(s - s_c)^2 + (d - d_c)^2 - r^2 >= 0`` with parameters ``obs{i}_s``, ``obs{i}_d``.

    ``penalties=None`` makes them the dCBF parameters ``obs{i}_p1``, ``obs{i}_p2``.
    """
    s_c, d_c = ca.SX.sym(f"obs{index}_s"), ca.SX.sym(f"obs{index}_d")
    s, d = system.state("s"), system.state("d")
    b = (s - s_c) ** 2 + (d - d_c) ** 2 - radius**2
    return HOCBF(system, b, penalties=penalties, params=[s_c, d_c], name=f"obs{index}")


def disk_centre(d_obs, shift: float = DISK_SHIFT):
    """Lateral disk centre ``d_obs + sign(d_obs) shift``: pushed away from the lane centre (m)."""
    d_obs = np.asarray(d_obs, dtype=float)
    return d_obs + np.where(d_obs >= 0, 1.0, -1.0) * shift


def driving_constraints(system: ControlAffineSystem | None = None, n_obstacles: int = 1,
                        lane_keeping: bool = True, radius: float = DISK_RADIUS,
                        lane_threshold: float = LANE_THRESHOLD) -> ConstraintSet:
    """Obstacle rows (dCBF penalties) followed by the two lane rows ``|d| <= lane_threshold``, as one set."""
    system = system or layer_model()
    rows = [obstacle_barrier(system, i, radius) for i in range(n_obstacles)]
    if lane_keeping:
        rows += list(lane_barriers(system, lane_threshold))
    return ConstraintSet(rows, name="driving")
