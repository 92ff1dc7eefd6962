"""HOCBF adaptive cruise control (Xiao & Belta): ``b = z - 10 >= 0`` has relative degree 2.

Prints the HOCBF constraint terms, then simulates the CLF-HOCBF-QP (dt = 0.1 s, zero-order hold, p1 = p2 = 1,
desired 24 m/s, ``-c_d m g <= u <= 0.4 m g``) for several braking limits ``c_d``. With too little braking
authority the HOCBF row and the force bounds become incompatible and the QP turns infeasible (about
t = 7.5-7.9 s for ``c_d`` in [0.20, 0.35]); the feasibility package's feasibility CBF removes that.
Run ``python -m examples.acc_hocbf [--cd 0.2 0.3 0.4]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from examples.acc import print_terms
from hocbf.filter import SafetyFilter
from hocbf.models import ACCModel, hocbf_acc

__all__ = ["DT", "DURATION", "simulate", "main"]

DT = 0.1         #: control period (s)
DURATION = 20.0  #: simulated time (s)


def simulate(model: ACCModel, duration: float = DURATION, dt: float = DT, solver: str = "exact") -> dict:
    """Closed loop with the QP in ``infeasible="flag"`` mode (the relaxed control is applied when infeasible).

    Returns time (s), states (N+1, 3), controls (N,), barrier values (N+1,), statuses (N,) and
    ``first_infeasible`` (s, or None).
    """
    sf = SafetyFilter(model.constraints, model.u_min, model.u_max, H=model.H, clf=model.clf, solver=solver,
                      infeasible="flag")
    step = model.system.rk4_step(dt, substeps=2)
    steps = int(round(duration / dt))
    xs, us, statuses = np.zeros((steps + 1, 3)), np.zeros(steps), []
    xs[0] = model.x0
    for k in range(steps):
        u, res = sf.filter(xs[k], model.nominal(xs[k]))
        us[k] = u[0]
        statuses.append(res.status)
        xs[k + 1] = np.asarray(step(xs[k], u, [])).ravel()
    b = xs[:, 2] - 10.0
    bad = [k for k, s in enumerate(statuses) if s != "optimal"]
    return {"t": np.arange(steps + 1) * dt, "x": xs, "u": us, "b": b, "status": statuses,
            "first_infeasible": bad[0] * dt if bad else None}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cd", type=float, nargs="+", default=[0.2, 0.25, 0.3, 0.35, 0.4],
                        help="braking limits c_d (fraction of m g)")
    parser.add_argument("--solver", default="exact", choices=("exact", "casadi", "cvxpy"))
    args = parser.parse_args(argv)

    print_terms(hocbf_acc())
    runs = {}
    print(f"{'c_d':>5} {'first infeasible (s)':>21} {'min b (m)':>10} {'final v (m/s)':>14}")
    for c_d in args.cd:
        run = simulate(hocbf_acc(c_d=c_d), solver=args.solver)
        runs[c_d] = run
        first = "never" if run["first_infeasible"] is None else f"{run['first_infeasible']:.1f}"
        print(f"{c_d:5.2f} {first:>21} {run['b'].min():10.3f} {run['x'][-1, 1]:14.3f}")
    return runs


if __name__ == "__main__":
    main()
