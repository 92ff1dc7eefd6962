"""Feasibility of the deployed obstacle HOCBF under the actuator bounds, with the general tools of :mod:`feasibility`.

The paper's layer model (states ``(s, d, mu, v, delta)``, controls ``(a, omega)``) with the off-centre obstacle
disk ``(s - s_c)^2 + (d - d_c)^2 - r^2 >= 0`` and ``|a| <= 7 m/s^2``, ``|omega| <= 1 rad/s``. Both entries of
``L_g L_f b`` change sign over the states a closed loop visits (ahead of / beside / past the obstacle), so the
corner form is refused and the smooth log-sum-exp under-approximation is used (see
:mod:`feasibility.constraint`). The functions take the rows as arguments (build them with
:mod:`examples.vehicle.model`).

Example
-------
>>> from examples.vehicle.model import lane_barriers, layer_model, obstacle_barrier   # doctest: +SKIP
>>> system = layer_model()                                                             # doctest: +SKIP
>>> result = vehicle_obstacle_feasibility(obstacle_barrier(system, 0), lane_barriers(system))   # doctest: +SKIP
>>> print(result.report.summary())                                                     # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca

from examples.vehicle.constants import DELTA_MAX, LANE_THRESHOLD, U_MAX, U_MIN, V_MAX
from feasibility import (
    ControlBox,
    Enlargement,
    Region,
    check_regularity,
    enlarge,
    feasibility_constraint,
    verify_region,
)
from feasibility.box import as_box
from feasibility.constraint import FeasibilityConstraint
from feasibility.regularity import RegularityReport
from feasibility.report import FeasibilityReport
from feasibility.signs import SignAnalysis, analyze_signs
from feasibility.verify import RegionVerification
from hocbf.barrier import HOCBF
from hocbf.classk import ClassK
from hocbf.errors import NameMismatchError

__all__ = ["VISITED_STATES", "vehicle_region", "VehicleFeasibility", "vehicle_obstacle_feasibility"]

#: States a closed loop visits: ``s - s_c`` (m), ``d`` (m), ``mu`` (rad), ``v`` (m/s), ``delta`` (rad)
VISITED_STATES = {"s_rel": (-20.0, 40.0), "d": (-LANE_THRESHOLD, LANE_THRESHOLD), "mu": (-0.5, 0.5),
                  "v": (0.0, V_MAX), "delta": (-DELTA_MAX, DELTA_MAX)}


def vehicle_region(row: HOCBF, *, s_rel=VISITED_STATES["s_rel"], d=VISITED_STATES["d"], mu=VISITED_STATES["mu"],
                   v=VISITED_STATES["v"], delta=VISITED_STATES["delta"], kappa=0.0, disk_d=(6.0, 6.5),
                   penalties=(0.2, 4.0), extra: dict | None = None) -> Region:
    """The region of states and parameters of an obstacle row (and any lane rows) of the layer model.

    Parameters
    ----------
    row : hocbf.HOCBF
        Obstacle row named ``obs{i}`` with parameters ``obs{i}_s``, ``obs{i}_d`` (as built by
        ``examples.vehicle.model.obstacle_barrier``) and, for a dCBF, symbolic penalties.
    s_rel, d, mu, v, delta : (float, float) or float
        Ranges of ``s - s_c`` (m; ``s_c`` is fixed at 0, the row is invariant to shifts along the road), ``d`` (m),
        ``mu`` (rad), ``v`` (m/s), ``delta`` (rad).
    kappa : float or (float, float)
        Road curvature (1/m).
    disk_d : float or (float, float)
        Lateral disk centre ``d_c`` (m): an obstacle at ``|d_obs|`` in [1, 1.5] m pushed 5 m outward gives
        [6, 6.5] (the mirror side is symmetric).
    penalties : float or (float, float)
        Range of every symbolic penalty of the row (the dCBF network outputs ``4 sigmoid`` in (0, 4)).
    extra : dict, optional
        Values or ranges of further parameters (e.g. of lane rows with symbolic penalties).
    """
    names = set(row.param_names)
    s_name, d_name = f"{row.name}_s", f"{row.name}_d"
    if s_name not in names or d_name not in names:
        raise NameMismatchError(f"row {row.name!r} must have parameters {s_name!r} and {d_name!r}; it has "
                                f"{list(row.param_names)}")
    params = {s_name: 0.0, d_name: disk_d}
    if "kappa" in names:
        params["kappa"] = kappa
    for p in row.penalties:
        if isinstance(p, ca.SX):
            params[p.name()] = penalties
    params.update(extra or {})
    states = {"s": s_rel, "d": d, "mu": mu, "v": v, "delta": delta}
    return Region(states, params)


@dataclass(frozen=True)
class VehicleFeasibility:
    """Everything :func:`vehicle_obstacle_feasibility` computed.

    Attributes
    ----------
    report : FeasibilityReport
        Readable summary of all of the below.
    signs : SignAnalysis
        Signs of ``L_g L_f b`` of the obstacle row over the region.
    constraint : FeasibilityConstraint
        The (smooth) feasibility constraint of the obstacle row.
    regularity : RegularityReport
    verification : RegionVerification
        Obstacle row alone with the bounds.
    joint : RegionVerification or None
        Obstacle and lane rows together.
    enlargement : Enlargement
        Obstacle row (and lanes) plus the obstacle's feasibility CBF: ``enlargement.constraints`` is the
        ConstraintSet for the case study's SafetyFilter.
    enlarged : RegionVerification
        Obstacle row and its feasibility CBF over the region.
    joint_enlarged : RegionVerification or None
        The whole enlarged QP (with the lane rows).
    region : Region
    box : ControlBox
    """

    report: FeasibilityReport
    signs: SignAnalysis
    constraint: FeasibilityConstraint
    regularity: RegularityReport
    verification: RegionVerification
    joint: RegionVerification | None
    enlargement: Enlargement
    enlarged: RegionVerification
    joint_enlarged: RegionVerification | None
    region: Region
    box: ControlBox


def vehicle_obstacle_feasibility(obstacle: HOCBF, lane_rows: Sequence[HOCBF] = (), box=None, region=None, *,
                                 class_k: ClassK | None = None, penalties=1.0, lse_tolerance: float = 1.0,
                                 n_samples: int = 20000, certify: bool = True, max_cells: int = 20000,
                                 rng: int | None = 0) -> VehicleFeasibility:
    """Feasibility report of the obstacle HOCBF under the actuator bounds, and its feasibility CBF.

    Parameters
    ----------
    obstacle : hocbf.HOCBF
        The obstacle row (``examples.vehicle.model.obstacle_barrier``).
    lane_rows : sequence of HOCBF
        Lane-keeping rows checked jointly (not protected by a feasibility CBF).
    box : ControlBox or (u_min, u_max), optional
        Default ``|a| <= 7 m/s^2``, ``|omega| <= 1 rad/s``.
    region : Region, optional
        Default :func:`vehicle_region` of the obstacle row (lane rows must not add parameters then).
    class_k, penalties
        Class-K function and penalty of the feasibility CBF (relative degree 1).
    lse_tolerance : float
        Largest under-approximation per sign-changing entry of the smooth feasibility constraint
        (m^2/s^2, the units of the obstacle row).
    n_samples : int
    certify : bool
        Also prove feasibility of the obstacle row alone cell by cell (:func:`feasibility.certify`: branch and
        bound on outward-rounded interval enclosures).
    max_cells : int
    rng : int, optional

    Returns
    -------
    VehicleFeasibility
    """
    box = as_box(box if box is not None else (U_MIN, U_MAX), names=obstacle.system.control_names,
                 n_controls=obstacle.system.n_controls)
    region = region if region is not None else vehicle_region(obstacle)
    rows = [obstacle, *lane_rows]
    signs = analyze_signs(obstacle, region)
    fc = feasibility_constraint(obstacle, box, region=region, method="lse", lse_tolerance=lse_tolerance, signs=signs)
    reg = check_regularity(obstacle, region, n_samples=4096, rng=rng)
    ver = verify_region(obstacle, box, region, n_samples=n_samples, rng=rng, certify=certify, max_cells=max_cells)
    joint = verify_region(rows, box, region, n_samples=n_samples, rng=rng) if lane_rows else None
    enl = enlarge(rows, box, rows=[obstacle.name], class_k=class_k, penalties=penalties, max_depth=1, region=region,
                  method="lse", lse_tolerance=lse_tolerance, stop_when_conflict_free=False, n_samples=n_samples,
                  rng=rng, name="vehicle_enlarged")
    fcbf = enl.new_rows[0]
    enlarged = verify_region([obstacle, fcbf], box, region, n_samples=n_samples, rng=rng)
    joint_enlarged = verify_region(enl.constraints, box, region, n_samples=n_samples, rng=rng) if lane_rows else None
    rep = FeasibilityReport(f"vehicle obstacle HOCBF {obstacle.name!r} under {box!r}")
    rep.add("region", repr(region))
    rep.add("sign analysis", signs)
    rep.add("feasibility constraint", fc)
    rep.add("regularity", reg)
    rep.add("obstacle row alone", ver)
    if joint is not None:
        rep.add("obstacle and lane rows", joint)
    rep.add("feasibility CBF", enl)
    rep.add("obstacle row and its feasibility CBF", enlarged)
    if joint_enlarged is not None:
        rep.add("enlarged QP with the lane rows", joint_enlarged)
    return VehicleFeasibility(rep, signs, fc, reg, ver, joint, enl, enlarged, joint_enlarged, region, box)
