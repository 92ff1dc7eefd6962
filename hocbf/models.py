"""Reference models: the benchmark systems of the CBF literature, ready to filter.

The classic adaptive cruise control benchmarks of Ames et al. (2014) and Xiao and Belta (2019), as the examples
and tests use them and as a user can start from (``from hocbf.models import hocbf_acc``), and the small systems the
other case studies are built on.

ACC state ``x = (p, v, z)``: ego position (m), ego speed (m/s), gap to the lead car (m). Control ``u``: wheel
force (N). Dynamics ``p' = v``, ``v' = (u - F_r(v)) / m``, ``z' = v0 - v`` with rolling/aerodynamic
resistance ``F_r = f0 + f1 v + f2 v^2`` and a lead car at constant speed ``v0``.

* :func:`ames_acc`: Ames et al. 2014, CLF-CBF-QP with ``h = z - 1.8 v`` (relative degree 1).
* :func:`hocbf_acc`: Xiao & Belta, HOCBF ``b = z - l_0`` (relative degree 2) with asymmetric bounds
  ``-c_d m g <= u <= c_a m g``.
* :func:`double_integrator_system`: ``p' = v``, ``v' = a``.
* :func:`unicycle_system`: ``(px, py, theta, v)`` driven by turn rate and acceleration.
* :func:`bicycle_system`: the curvilinear kinematic bicycle of *Differentiable Control Barrier Functions for
  Vision-based End-to-End Autonomous Driving* (Xiao, Wang et al., eq. 12), with its lane-keeping rows
  (:func:`lane_barriers`) and obstacle disks (:func:`obstacle_barrier`), Sec. V-B.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf.barrier import HOCBF
from hocbf.classk import linear, power
from hocbf.clf import CLF
from hocbf.constraints import ConstraintSet
from hocbf.system import ControlAffineSystem

__all__ = [
    "MASS", "GRAVITY", "F0", "F1", "F2", "LEAD_SPEED", "DESIRED_SPEED", "X0",
    "ACCModel", "acc_system", "drag", "ames_acc", "hocbf_acc",
    "double_integrator_system", "unicycle_system",
    "BICYCLE_L_R", "BICYCLE_L_F", "BICYCLE_U_MIN", "BICYCLE_U_MAX", "LANE_THRESHOLD", "OBSTACLE_RADIUS",
    "bicycle_system", "lane_barriers", "obstacle_barrier",
]

MASS = 1650.0         #: vehicle mass m (kg)
GRAVITY = 9.81        #: g (m/s^2)
F0 = 0.1              #: rolling resistance f0 (N)
F1 = 5.0              #: f1 (N s/m)
F2 = 0.25             #: aerodynamic drag f2 (N s^2/m^2)
LEAD_SPEED = 13.89    #: lead car speed v0 (m/s)
DESIRED_SPEED = 24.0  #: cruise speed v_d (m/s)
X0 = np.array([0.0, 20.0, 100.0])  #: initial (p m, v m/s, z m)

BICYCLE_L_R = 2.78    #: rear axle to centre of mass l_r (m)
BICYCLE_L_F = 2.78    #: front axle to centre of mass l_f (m)
BICYCLE_U_MIN = np.array([-7.0, -1.0])  #: lower bounds of the bicycle's controls (a m/s^2, omega rad/s)
BICYCLE_U_MAX = np.array([7.0, 1.0])    #: their upper bounds
LANE_THRESHOLD = 2.0  #: the lane-keeping rows keep the lateral offset |d| below this (m)
OBSTACLE_RADIUS = 7.9  #: radius of an obstacle disk (m)


class ACCModel(NamedTuple):
    """An ACC problem ready for :class:`hocbf.filter.SafetyFilter`.

    Attributes
    ----------
    system : ControlAffineSystem
        States ``(p, v, z)``, control ``u`` (N).
    cbf : HOCBF
        The safety constraint.
    clf : CLF
        Speed tracking ``V = (v - v_d)^2``, relaxed.
    constraints : ConstraintSet
        ``[cbf]``.
    u_min, u_max : float
        Force bounds (N).
    H : ndarray, shape (1, 1)
        QP weight of ``1/2 H (u - u_ref)^2`` (``2 / m^2``, as Ames et al.).
    x0 : ndarray, shape (3,)
        Initial state.
    """

    system: ControlAffineSystem
    cbf: HOCBF
    clf: CLF
    constraints: ConstraintSet
    u_min: float
    u_max: float
    H: np.ndarray
    x0: np.ndarray

    def nominal(self, x) -> np.ndarray:
        """Reference force ``F_r(v)`` (N), shape (1,): the force that holds the current speed.

        Parameters
        ----------
        x : array_like, shape (3,)
            State ``(p, v, z)`` (m, m/s, m); only the speed ``v`` is used.
        """
        return np.array([drag(np.asarray(x, dtype=float)[1])])


def drag(v):
    """``F_r(v) = f0 + f1 v + f2 v^2`` (N); works on floats, arrays and casadi.SX.

    Parameters
    ----------
    v : float, numpy.ndarray or casadi.SX
        Ego speed (m/s); an array is evaluated elementwise.
    """
    return F0 + F1 * v + F2 * v**2


def acc_system(lead_speed: float = LEAD_SPEED, mass: float = MASS) -> ControlAffineSystem:
    """The ACC dynamics with states ``(p, v, z)`` and force ``u``.

    Parameters
    ----------
    lead_speed : float
        Constant speed ``v0`` of the lead car (m/s), in ``z' = v0 - v``.
    mass : float
        Ego vehicle mass ``m`` (kg), in ``v' = (u - F_r(v)) / m``.
    """
    p, v, z, u = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("z"), ca.SX.sym("u")
    x_dot = [
        v,                          # p' (m/s)
        (u - drag(v)) / mass,       # v' (m/s^2)
        lead_speed - v,             # z' (m/s)
    ]
    return ControlAffineSystem.from_dynamics([p, v, z], [u], x_dot, name="acc")


def _speed_clf(system: ControlAffineSystem, desired: float, rate: float, slack_weight: float) -> CLF:
    v = system.state("v")
    return CLF(system, (v - desired) ** 2, rate=rate, slack_weight=slack_weight, name="speed")


def ames_acc(time_headway: float = 1.8, cbf_rate: float = 1.0, clf_rate: float = 5.0, slack_weight: float = 2e-2,
             c: float = 0.3, desired_speed: float = DESIRED_SPEED) -> ACCModel:
    """Ames et al. 2014: ``h = z - T_h v >= 0`` (relative degree 1), ``|u| <= c m g``.

    Parameters
    ----------
    time_headway : float
        ``T_h`` (s) of ``h = z - T_h v``.
    cbf_rate : float
        Linear class-K gain of the CBF (1/s): ``h' + cbf_rate h >= 0``.
    clf_rate : float
        CLF decay rate (1/s).
    slack_weight : float
        Weight of the CLF slack in the QP.
    c : float
        Force bound as a fraction of ``m g``.
    desired_speed : float
        Cruise speed (m/s).

    Notes
    -----
    ``h = z - 1.8 v`` ignores the braking distance: near ``h = 0`` the row needs
    ``v - v0 <= 1.8 (c g + F_r/m)`` (about 5.5 m/s), so a large ``cbf_rate`` lets the car close in too fast
    and the QP turns infeasible (``cbf_rate = 2`` at about 7 s from ``x0``); ``cbf_rate = 1`` stays feasible.
    """
    system = acc_system()
    v, z = system.state("v"), system.state("z")
    cbf = HOCBF(system, z - time_headway * v, penalties=cbf_rate, name="headway")
    clf = _speed_clf(system, desired_speed, clf_rate, slack_weight)
    bound = c * MASS * GRAVITY
    return ACCModel(system, cbf, clf, ConstraintSet([cbf], name="ames_acc"), -bound, bound,
                    np.array([[2.0 / MASS**2]]), X0.copy())


def hocbf_acc(c_a: float = 0.4, c_d: float = 0.3, penalties=(1.0, 1.0), class_k: str = "linear",
              min_gap: float = 10.0, clf_rate: float = 10.0, slack_weight: float = 1.0,
              desired_speed: float = DESIRED_SPEED) -> ACCModel:
    """Xiao & Belta: ``b = z - l_0 >= 0`` (relative degree 2) with ``-c_d m g <= u <= c_a m g``.

    Parameters
    ----------
    c_a, c_d : float
        Acceleration and braking bounds as fractions of ``m g``.
    penalties : (float, float) or (None, None)
        ``p1, p2`` of the psi chain; ``None`` makes them symbolic parameters ``gap_p1``, ``gap_p2``.
    class_k : {"linear", "quadratic"}
        ``psi_1 = b' + p1 b`` (linear) or ``psi_1 = b' + p1 b^2`` (quadratic, the paper's ``p1 = 0.103``);
        ``psi_2`` is linear in both cases.
    min_gap : float
        ``l_0`` (m).
    clf_rate, slack_weight, desired_speed : float
        Speed-tracking CLF.

    Notes
    -----
    The row is ``F_r/m - u/m + (p1 + p2)(v0 - v) + p1 p2 (z - l_0) >= 0`` for the linear choice
    (Xiao, Belta and Cassandras, Automatica 2022).
    """
    if class_k not in ("linear", "quadratic"):
        raise ValueError(f"class_k must be 'linear' or 'quadratic', got {class_k!r}")
    system = acc_system()
    alphas = [linear(), linear()] if class_k == "linear" else [power(2), linear()]
    cbf = HOCBF(system, system.state("z") - min_gap, class_k=alphas, penalties=list(penalties), name="gap")
    clf = _speed_clf(system, desired_speed, clf_rate, slack_weight)
    return ACCModel(system, cbf, clf, ConstraintSet([cbf], name="hocbf_acc"), -c_d * MASS * GRAVITY,
                    c_a * MASS * GRAVITY, np.array([[2.0 / MASS**2]]), X0.copy())


def double_integrator_system(name: str = "di") -> ControlAffineSystem:
    """The double integrator ``p' = v``, ``v' = a``: states ``(p, v)`` (m, m/s), control ``a`` (m/s^2).

    Parameters
    ----------
    name : str
        The system's name, as messages and generated functions show it.
    """
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([p, v], [a], [v, a], name=name)


def unicycle_system() -> ControlAffineSystem:
    """The unicycle with a speed state: ``px' = v cos(theta)``, ``py' = v sin(theta)``, ``theta' = omega``, ``v' = a``.

    States ``(px, py, theta, v)`` (m, m, rad, m/s), controls ``(omega, a)`` (rad/s, m/s^2). A disk barrier on
    ``(px, py)`` has relative degree 2 in both controls.
    """
    px, py, th, v = (ca.SX.sym(n) for n in ("px", "py", "theta", "v"))
    omega, a = ca.SX.sym("omega"), ca.SX.sym("a")
    x_dot = [
        v * ca.cos(th),             # px' (m/s)
        v * ca.sin(th),             # py' (m/s)
        omega,                      # theta' (rad/s)
        a,                          # v' (m/s^2)
    ]
    return ControlAffineSystem.from_dynamics([px, py, th, v], [omega, a], x_dot, name="unicycle")


def bicycle_system(l_r: float = BICYCLE_L_R, l_f: float = BICYCLE_L_F) -> ControlAffineSystem:
    """The curvilinear kinematic bicycle (Xiao, Wang et al., eq. 12) along a road of curvature ``kappa``.

    States ``(s, d, mu, v, delta)``: arc length along the centreline (m), lateral offset (m, ``d > 0`` left of the
    centreline), heading relative to the road (rad), speed (m/s), steering angle (rad). Controls ``(a, omega)``:
    acceleration (m/s^2) and steering rate (rad/s). Parameter ``kappa``: the road's curvature (1/m), held
    constant over a step. With the slip angle ``beta = atan(l_r / (l_r + l_f) tan(delta))``,

    ``s' = v cos(mu + beta) / (1 - d kappa)``, ``d' = v sin(mu + beta)``,
    ``mu' = v sin(beta) / l_r - kappa s'``, ``v' = a``, ``delta' = omega``.

    Parameters
    ----------
    l_r, l_f : float
        Distances from the centre of mass to the rear and the front axle (m).
    """
    s, d, mu, v, delta = (ca.SX.sym(n) for n in ("s", "d", "mu", "v", "delta"))
    a, omega, kappa = ca.SX.sym("a"), ca.SX.sym("omega"), ca.SX.sym("kappa")
    beta = ca.atan(l_r / (l_r + l_f) * ca.tan(delta))
    metric = 1 - d * kappa
    x_dot = [
        v * ca.cos(mu + beta) / metric,                                        # s' (m/s)
        v * ca.sin(mu + beta),                                                 # d' (m/s)
        v / l_r * ca.sin(beta) - kappa * v * ca.cos(mu + beta) / metric,       # mu' (rad/s)
        a,                                                                     # v' (m/s^2)
        omega,                                                                 # delta' (rad/s)
    ]
    return ControlAffineSystem.from_dynamics([s, d, mu, v, delta], [a, omega], x_dot, params=[kappa], name="vehicle")


def lane_barriers(system: ControlAffineSystem, threshold: float = LANE_THRESHOLD,
                  penalties=(1.0, 1.0)) -> tuple[HOCBF, HOCBF]:
    """Left and right lane-keeping HOCBFs ``threshold - d >= 0`` and ``threshold + d >= 0`` (relative degree 2).

    Parameters
    ----------
    system : ControlAffineSystem
        A system with a lateral-offset state ``d`` (m), e.g. :func:`bicycle_system`.
    threshold : float
        Largest allowed ``|d|`` (m).
    penalties : (float, float) or (None, None)
        ``p1, p2`` of both psi chains (1/s); ``None`` makes them symbolic parameters of each row.
    """
    d = system.state("d")
    return (
        HOCBF(system, threshold - d, penalties=penalties, name="lane_left"),
        HOCBF(system, threshold + d, penalties=penalties, name="lane_right"),
    )


def obstacle_barrier(system: ControlAffineSystem, index: int = 0, radius: float = OBSTACLE_RADIUS,
                     penalties=None) -> HOCBF:
    """Disk HOCBF ``(s - s_c)^2 + (d - d_c)^2 - r^2 >= 0`` named ``obs{index}`` (relative degree 2).

    Parameters
    ----------
    system : ControlAffineSystem
        A system with states ``s`` and ``d`` (m), e.g. :func:`bicycle_system`.
    index : int
        The obstacle's number: the centre ``(s_c, d_c)`` (m) becomes the parameters ``obs{index}_s``,
        ``obs{index}_d``.
    radius : float
        ``r`` (m).
    penalties : (float, float) or None
        ``p1, p2`` of the psi chain (1/s); ``None`` makes them the dCBF parameters ``obs{index}_p1``,
        ``obs{index}_p2``.
    """
    s_c, d_c = ca.SX.sym(f"obs{index}_s"), ca.SX.sym(f"obs{index}_d")
    s, d = system.state("s"), system.state("d")
    b = (s - s_c) ** 2 + (d - d_c) ** 2 - radius**2
    return HOCBF(system, b, penalties=penalties, params=[s_c, d_c], name=f"obs{index}")
