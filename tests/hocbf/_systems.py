"""Builders shared by the tests of ``hocbf`` (a helper module, not a test module).

* :func:`planar`: a planar single integrator with a disk of symbolic centre and a wall;
* :data:`ROBUST_SYSTEMS`, :func:`robust_system`: the unicycle, ACC and vehicle rows of the measurement-robust and
  sampled-data tests, with their control bounds and a sampler of ``(x_hat, theta, eps, u_ref)`` cases.
"""

import casadi as ca
import numpy as np

from benchmarks.robust_rows import ACC_U_MAX, ACC_U_MIN, UNI_U_MAX, UNI_U_MIN, acc, acc_rows, unicycle, unicycle_rows
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, models
from hocbf.robust import RobustRows
from tests._systems import driving_rows

__all__ = ["planar", "unicycle_case", "acc_case", "vehicle_case", "ROBUST_SYSTEMS", "robust_system"]


def planar():
    """Single integrator in the plane with a symbolic obstacle centre: ``x' = u``, ``u = (ux, uy)``."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    sys2 = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    cx, cy = ca.SX.sym("cx"), ca.SX.sym("cy")
    disk = HOCBF(sys2, (x - cx) ** 2 + (y - cy) ** 2 - 1.0, penalties=2.0, params=[cx, cy], name="disk")
    wall = HOCBF(sys2, 3.0 - x, penalties=1.0, name="wall")
    return sys2, ConstraintSet([disk, wall])


def unicycle_case(rng, B):
    x = np.c_[rng.uniform(1.0, 2.2, B), rng.uniform(-0.4, 0.8, B), rng.uniform(-0.4, 0.4, B), rng.uniform(0.3, 1.2, B)]
    return x, np.zeros((B, 0)), np.array([0.04, 0.04, 0.03, 0.05]), rng.uniform(UNI_U_MIN, UNI_U_MAX, (B, 2))


def acc_case(rng, B):
    x = np.c_[np.zeros(B), rng.uniform(16, 24, B), rng.uniform(20, 40, B)]
    return x, np.zeros((B, 0)), np.array([0.5, 0.3, 1.0]), rng.uniform(ACC_U_MIN, ACC_U_MAX, (B, 1))


def vehicle_case(rng, B):
    x = np.c_[rng.uniform(0, 6, B), rng.uniform(-1.2, 1.2, B), rng.uniform(-0.2, 0.2, B), rng.uniform(4, 10, B),
              rng.uniform(-0.2, 0.2, B)]
    theta = np.c_[rng.uniform(-0.01, 0.01, B), rng.uniform(18, 24, B), rng.uniform(-6.5, -5.5, B),
                  rng.uniform(0.5, 2, B), rng.uniform(0.5, 2, B)]       # kappa, obs0_s, obs0_d, obs0_p1, obs0_p2
    u_ref = rng.uniform(models.BICYCLE_U_MIN, models.BICYCLE_U_MAX, (B, 2))
    return x, theta, np.array([0.3, 0.1, 0.03, 0.2, 0.02]), u_ref


ROBUST_SYSTEMS = {
    "unicycle": (lambda: unicycle_rows(unicycle()), UNI_U_MIN, UNI_U_MAX, unicycle_case),
    "acc": (lambda: acc_rows(acc()), ACC_U_MIN, ACC_U_MAX, acc_case),
    "vehicle": (driving_rows, models.BICYCLE_U_MIN, models.BICYCLE_U_MAX, vehicle_case),
}
_BUILT = {}


def robust_system(name):
    """``(rows, RobustRows, u_min, u_max, case)`` of :data:`ROBUST_SYSTEMS` entry ``name``, built once."""
    if name not in _BUILT:
        make, lo, hi, case = ROBUST_SYSTEMS[name]
        cs = make()
        _BUILT[name] = (cs, RobustRows(cs, lo, hi), lo, hi, case)
    return _BUILT[name]
