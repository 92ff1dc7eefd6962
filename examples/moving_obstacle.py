"""A time-varying HOCBF: a 2-D double integrator avoids a disk that moves at constant velocity.

Barrier ``b(x, t) = |p - c(t)|^2 - R^2`` with ``c(t) = c0 + v_o t`` (relative degree 2). With ``d = p - c(t)`` and
``w = v - v_o`` the psi chain, by hand:

* ``psi_0 = b``
* ``psi_1 = db/dt + p1 b = 2 d.w + p1 b``
* ``psi_2 = 2 |w|^2 + 2 d.a + p1 2 d.w + p2 psi_1 >= 0``, i.e. the row ``A = 2 d^T``, ``c = 2 |w|^2 + 2 p1 d.w +
  p2 psi_1``.

The terms ``-2 d.v_o`` (in ``psi_1``) and the ``v_o`` in ``w`` are the partial time derivatives; a filter that
treats the obstacle as standing still where it is now (the same disk, ``v_o`` left out) lets the disk run into
the vehicle. Run ``python -m examples.moving_obstacle``: it prints the smallest barrier value of both closed loops.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.filter import SafetyFilter

__all__ = ["RADIUS", "CENTRE0", "OBSTACLE_VELOCITY", "GOAL", "U_MAX", "PENALTIES", "DT", "DURATION", "system",
           "moving_row", "static_row", "centre", "barrier_value", "ClosedLoop", "simulate", "main"]

RADIUS = 1.0                          #: obstacle radius R (m)
CENTRE0 = (4.0, 0.3)                  #: obstacle centre at t = 0 (m)
OBSTACLE_VELOCITY = (-1.0, 0.0)       #: obstacle velocity v_o (m/s): it drives towards the vehicle
GOAL = (8.0, 0.0)                     #: where the nominal controller steers (m)
GAINS = (1.0, 2.0)                    #: nominal PD gains on position (1/s^2) and velocity (1/s)
U_MAX = 4.0                           #: |a_x|, |a_y| <= U_MAX (m/s^2)
PENALTIES = (2.0, 2.0)                #: p1, p2 of the HOCBF (1/s)
DT = 1e-3                             #: control period (s), zero-order hold, RK4 in between
DURATION = 6.0                        #: simulated time (s)


def system() -> tuple[ControlAffineSystem, ca.SX]:
    """The double integrator ``p'' = a`` (states ``px, py, vx, vy``; controls ``ax, ay``) and the clock ``t``."""
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    return ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay], name="di2"), ca.SX.sym("t")


def centre(t: float) -> np.ndarray:
    """The obstacle centre ``c(t) = c0 + v_o t`` (m), shape (2,)."""
    return np.asarray(CENTRE0) + np.asarray(OBSTACLE_VELOCITY) * t


def barrier_value(x, t: float) -> float:
    """``b(x, t) = |p - c(t)|^2 - R^2`` (m^2) at one state ``x`` (4,)."""
    d = np.asarray(x)[:2] - centre(t)
    return float(d @ d - RADIUS**2)


def moving_row(di: ControlAffineSystem, t: ca.SX) -> HOCBF:
    """The time-varying HOCBF of the moving disk (parameter ``t``)."""
    p = ca.vertcat(di.state("px"), di.state("py"))
    c = ca.DM(CENTRE0) + ca.DM(OBSTACLE_VELOCITY) * t
    return HOCBF(di, ca.sumsqr(p - c) - RADIUS**2, penalties=list(PENALTIES), name="disk", time=t)


def static_row(di: ControlAffineSystem) -> HOCBF:
    """The same disk as if it stood still at its current centre (parameters ``cx, cy``): no time derivative."""
    cx, cy = ca.SX.sym("cx"), ca.SX.sym("cy")
    p = ca.vertcat(di.state("px"), di.state("py"))
    return HOCBF(di, ca.sumsqr(p - ca.vertcat(cx, cy)) - RADIUS**2, penalties=list(PENALTIES), params=[cx, cy],
                 name="disk")


class ClosedLoop(NamedTuple):
    """A simulated closed loop.

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
        Times (s).
    x : ndarray, shape (N + 1, 4)
        States.
    b : ndarray, shape (N + 1,)
        ``b(x(t), t)`` (m^2).
    statuses : tuple of str
        The filter's status at each step (``"optimal"`` unless the QP needed its relaxation).
    """

    t: np.ndarray
    x: np.ndarray
    b: np.ndarray
    statuses: tuple[str, ...]


def simulate(moving: bool = True, duration: float = DURATION, dt: float = DT) -> ClosedLoop:
    """Filter a PD controller towards :data:`GOAL` with the moving (or the static) row; RK4 under a zero-order hold.

    Parameters
    ----------
    moving : bool
        Use the time-varying row (True) or the row that treats the disk as standing still (False).
    duration : float
        Simulated time (s).
    dt : float
        Control period (s).
    """
    di, t_sym = system()
    row = moving_row(di, t_sym) if moving else static_row(di)
    safe = SafetyFilter(ConstraintSet([row]), u_min=[-U_MAX] * 2, u_max=[U_MAX] * 2, infeasible="relax")
    steps = int(round(duration / dt))
    times = dt * np.arange(steps + 1)
    xs = np.zeros((steps + 1, 4))
    statuses = []
    for k in range(steps):
        x, t = xs[k], times[k]
        u_ref = GAINS[0] * (np.asarray(GOAL) - x[:2]) - GAINS[1] * x[2:]
        params = {"t": t} if moving else dict(zip(("cx", "cy"), centre(t)))
        u, info = safe.filter(x, np.clip(u_ref, -U_MAX, U_MAX), params)
        statuses.append(str(info.status))
        xs[k + 1] = di.step(x, u, dt)
    return ClosedLoop(times, xs, np.array([barrier_value(x, t) for x, t in zip(xs, times)]), tuple(statuses))


def main() -> dict:
    """Run both closed loops and print the smallest ``b`` of each (m^2)."""
    out = {}
    for moving in (True, False):
        run = simulate(moving)
        label = "time-varying row" if moving else "static row (obstacle motion ignored)"
        out[label] = float(run.b.min())
        print(f"{label}: min b = {run.b.min():+.4f} m^2 at t = {run.t[run.b.argmin()]:.2f} s")
    return out


if __name__ == "__main__":
    main()
