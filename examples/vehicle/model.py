"""The paper's vehicle: curvilinear kinematic bicycle (eq. 12), defined once in :mod:`hocbf.models`.

Layer model (5 states ``(s, d, mu, v, delta)``, controls ``(a, omega)``: :func:`hocbf.models.bicycle_system` with
the case study's ``l_r``, ``l_f``) and, by dynamic extension, the expert model (7 states
``(s, d, mu, v, delta, a, omega)``, controls ``(jerk, steer_acc)``). The road curvature ``kappa`` is a parameter
(piecewise constant over a QP step).

Barriers (paper Sec. V-B): lane keeping ``d_lane - d >= 0``, ``d_lane + d >= 0`` with fixed linear class-K
gains (``psi_2 = b'' + 2 b' + b``), and off-centre obstacle disks
``(s - s_c)^2 + (d - d_c)^2 - r^2 >= 0`` whose centre ``(s_c, d_c)`` and penalties are parameters.

The paper's disk does not contain every pose at which the two 5 x 2 m car boxes overlap (beside the obstacle's
corners it lets 2-6 % overlap through); :func:`footprint_barrier` is a heading-dependent superellipse centred on
the obstacle whose zero set contains the Minkowski sum of the two boxes for the scenarios' headings and curvatures.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from examples.vehicle.constants import (
    CAR_LENGTH,
    CAR_WIDTH,
    DISK_RADIUS,
    DISK_SHIFT,
    L_F,
    L_R,
    LANE_THRESHOLD,
    U_MAX,
    U_MIN,
)
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, models

__all__ = [
    "layer_model", "expert_model", "lane_barriers", "obstacle_barrier", "disk_centre", "driving_constraints",
    "FOOTPRINT_POWER", "FOOTPRINT_HEADING_SLACK", "FOOTPRINT_MARGIN", "OBSTACLE_SHAPES", "footprint_barrier",
    "footprint_values", "footprint_expression",
    # the sizes and bounds of these rows, re-exported from examples.vehicle.constants
    "L_R", "L_F", "DISK_RADIUS", "DISK_SHIFT", "LANE_THRESHOLD", "U_MIN", "U_MAX",
]


def layer_model(l_r: float = L_R, l_f: float = L_F) -> ControlAffineSystem:
    """Curvilinear bicycle with states ``(s, d, mu, v, delta)``, controls ``(a, omega)``, parameter ``kappa``."""
    return models.bicycle_system(l_r, l_f)


def expert_model(l_r: float = L_R, l_f: float = L_F) -> ControlAffineSystem:
    """The 7-state NMPC model: ``(a, omega)`` become states driven by ``(jerk, steer_acc)``."""
    return layer_model(l_r, l_f).dynamic_extension(["a", "omega"], ["jerk", "steer_acc"], name="vehicle_expert")


def lane_barriers(system: ControlAffineSystem, threshold: float = LANE_THRESHOLD,
                  penalties=(1.0, 1.0)) -> tuple[HOCBF, HOCBF]:
    """Left and right lane-keeping HOCBFs ``threshold -/+ d >= 0`` (:func:`hocbf.models.lane_barriers`)."""
    return models.lane_barriers(system, threshold, penalties)


def obstacle_barrier(system: ControlAffineSystem, index: int = 0, radius: float = DISK_RADIUS,
                     penalties=None) -> HOCBF:
    """Disk HOCBF ``(s - s_c)^2 + (d - d_c)^2 - r^2 >= 0`` with parameters ``obs{i}_s``, ``obs{i}_d``
    (:func:`hocbf.models.obstacle_barrier`).

    ``penalties=None`` makes them the dCBF parameters ``obs{i}_p1``, ``obs{i}_p2``.
    """
    return models.obstacle_barrier(system, index, radius, penalties)


FOOTPRINT_POWER = 16           #: exponent p of the superellipse (even); it reaches 2^(1/p) = 1.044 x the box extents
FOOTPRINT_HEADING_SLACK = 0.12  #: epsilon of |sin mu| ~ sqrt(sin^2 mu + eps^2): covers the road's turn of up to
#:                                 0.02 1/m x 6 m between the ego and the obstacle (rad)
FOOTPRINT_MARGIN = 0.05         #: added to both half-extents (m): the curvilinear frame's distortion on curved roads
OBSTACLE_SHAPES = ("disk", "footprint", "both")   #: obstacle rows of :func:`driving_constraints`


def footprint_barrier(system: ControlAffineSystem, index: int = 0, penalties=None, length: float = CAR_LENGTH,
                      width: float = CAR_WIDTH, prefix: str = "obs", offset: float = 0.0) -> HOCBF:
    """Footprint HOCBF ``||(ds / A(mu), dd / B(mu))||_p - 1 >= 0`` around obstacle ``index`` (relative degree 2).

    ``ds = s - s_o``, ``dd = d - d_o`` with the obstacle's centre ``(s_o, d_o)`` as parameters ``obs{i}_s``,
    ``obs{i}_d`` (m; ``prefix`` replaces ``obs``), ``p`` = :data:`FOOTPRINT_POWER`. The half-extents are those
    of the bounding box of the Minkowski sum of the obstacle box (aligned with the road) and the ego box turned
    by ``mu`` (:func:`footprint_expression`),

    ``A = c (L/2 + L/2 cos mu + W/2 sigma) + m``, ``B = c (W/2 + L/2 sigma + W/2 cos mu) + m``,

    with ``sigma = sqrt(sin^2 mu + eps^2) >= |sin mu|`` (eps :data:`FOOTPRINT_HEADING_SLACK`), ``c = 2^(1/p)`` so
    the superellipse contains the box's corners, and ``m`` = :data:`FOOTPRINT_MARGIN`. So ``b >= 0`` implies that
    the two boxes do not overlap for ``|mu| <= pi/2`` on straight roads, and (tested by sampling) on the scenarios'
    curved ones. ``b`` is dimensionless (about distance / extent), so the class-K penalties keep their units
    (1/s). ``penalties=None`` makes them the dCBF parameters ``obs{i}_p1``, ``obs{i}_p2``. ``offset`` > 0 keeps
    the row ``b - offset >= 0``: a margin for what the barrier can lose between samples of a held control.
    """
    s_o, d_o = ca.SX.sym(f"{prefix}{index}_s"), ca.SX.sym(f"{prefix}{index}_d")
    s, d, mu = system.state("s"), system.state("d"), system.state("mu")
    b = footprint_expression(s - s_o, d - d_o, mu, length, width) - offset
    return HOCBF(system, b, penalties=penalties, params=[s_o, d_o], name=f"{prefix}{index}")


def footprint_expression(ds, dd, mu, length: float = CAR_LENGTH, width: float = CAR_WIDTH):
    """The footprint barrier of :func:`footprint_barrier` as a CasADi expression of the ego's offset from the
    obstacle ``(ds, dd)`` (m) and heading ``mu`` (rad)."""
    p = FOOTPRINT_POWER
    c = 2.0 ** (1.0 / p)
    sigma = ca.sqrt(ca.sin(mu) ** 2 + FOOTPRINT_HEADING_SLACK**2)
    half_s = c * (length / 2 + length / 2 * ca.cos(mu) + width / 2 * sigma) + FOOTPRINT_MARGIN
    half_d = c * (width / 2 + length / 2 * sigma + width / 2 * ca.cos(mu)) + FOOTPRINT_MARGIN
    return ((ds / half_s) ** p + (dd / half_d) ** p) ** (1.0 / p) - 1.0


@functools.lru_cache(maxsize=1)
def _footprint_evaluator():
    from hocbf.backends import evaluator

    system = layer_model()
    row = footprint_barrier(system, 0, penalties=[1.0, 1.0])
    s, d, mu, s_o, d_o = (ca.SX.sym(n) for n in ("s", "d", "mu", "s_o", "d_o"))
    x = ca.vertcat(s, d, mu, 0.0, 0.0)
    b = ca.substitute(row.value, ca.vertcat(system.x, row.theta), ca.vertcat(x, 0.0, s_o, d_o))
    return evaluator(ca.Function("footprint", [s, d, mu, s_o, d_o], [b], ["s", "d", "mu", "s_o", "d_o"], ["b"]))


def footprint_values(s, d, mu, s_obs, d_obs) -> np.ndarray:
    """:func:`footprint_barrier` at ego poses ``(s, d, mu)`` and obstacle centres ``(s_obs, d_obs)`` (m, rad).

    All five broadcast together; returns the barrier (dimensionless) in their broadcast shape, NaN where an
    input is NaN (an ended step or an absent obstacle).
    """
    args = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (s, d, mu, s_obs, d_obs)))
    shape = args[0].shape
    flat = [a.reshape(-1) for a in args]
    ok = np.all([np.isfinite(a) for a in flat], axis=0)
    out = np.full(ok.shape, np.nan)
    if ok.any():
        out[ok] = np.asarray(_footprint_evaluator()(*(a[ok][:, None] for a in flat))["b"]).reshape(-1)
    return out.reshape(shape)


def disk_centre(d_obs, shift: float = DISK_SHIFT):
    """Lateral disk centre ``d_obs + sign(d_obs) shift``: pushed away from the lane centre (m)."""
    d_obs = np.asarray(d_obs, dtype=float)
    return d_obs + np.where(d_obs >= 0, 1.0, -1.0) * shift


def driving_constraints(system: ControlAffineSystem | None = None, n_obstacles: int = 1,
                        lane_keeping: bool = True, radius: float = DISK_RADIUS,
                        lane_threshold: float = LANE_THRESHOLD, obstacle: str = "disk",
                        footprint_offset: float = 0.0) -> ConstraintSet:
    """Obstacle rows (dCBF penalties) followed by the two lane rows ``|d| <= lane_threshold``, as one set.

    ``obstacle`` picks the obstacle rows: ``"disk"`` (the paper's off-centre disk of ``radius``, centre parameter
    ``obs{i}_d`` = :func:`disk_centre`), ``"footprint"`` (:func:`footprint_barrier`, centre parameter = the
    obstacle's own ``d``), or ``"both"``: each disk row followed by a footprint row ``fp{i}`` (parameters
    ``fp{i}_s``, ``fp{i}_d``, own penalties ``fp{i}_p1``, ``fp{i}_p2``). The disk's off-centre gradient steers the
    ego around the obstacle (the paper's reason for the shift); the footprint row guarantees no overlap.
    ``footprint_offset`` is the footprint rows' sampled-data margin (:func:`footprint_barrier`).
    """
    system = system or layer_model()
    if obstacle not in OBSTACLE_SHAPES:
        raise ValueError(f"obstacle must be one of {OBSTACLE_SHAPES}, got {obstacle!r}")
    rows = []
    for i in range(n_obstacles):
        if obstacle in ("disk", "both"):
            rows.append(obstacle_barrier(system, i, radius))
        if obstacle in ("footprint", "both"):
            rows.append(footprint_barrier(system, i, prefix="fp" if obstacle == "both" else "obs",
                                          offset=footprint_offset))
    if lane_keeping:
        rows += list(lane_barriers(system, lane_threshold))
    return ConstraintSet(rows, name="driving")
