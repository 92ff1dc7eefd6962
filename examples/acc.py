"""Adaptive cruise control as a CLF-CBF-QP (Ames et al. 2014), 20 s, with the barrier checked along the way.

The ego car (``x = (p, v, z)``, force ``u``) wants to cruise at 24 m/s (relaxed CLF ``V = (v - 24)^2``) behind
a lead car at 13.89 m/s; the CBF ``h = z - 1.8 v >= 0`` (relative degree 1) keeps a 1.8 s time headway and
the force stays within ``|u| <= 0.3 m g``. Run ``python -m examples.acc [--out out/acc.png]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hocbf.filter import SafetyFilter
from hocbf.models import DESIRED_SPEED, LEAD_SPEED, ACCModel, ames_acc

__all__ = ["DURATION", "DT", "simulate", "print_terms", "plot", "main"]

DURATION = 20.0  #: simulated time (s)
DT = 0.02        #: control period, zero-order hold (s)


def print_terms(model: ACCModel) -> None:
    """Print the HOCBF constraint terms ``L_f^m b + L_g L_f^{m-1} b u + O(b) + p_m alpha_m(psi_{m-1}) >= 0``."""
    cbf = model.cbf
    terms = cbf.terms
    print(f"{cbf!r}")
    print(f"  relative degree m        = {cbf.degree}")
    print(f"  L_f^m b                  = {terms.lf_m_b}")
    print(f"  L_g L_f^(m-1) b          = {terms.lg_lf_b}")
    print(f"  O(b)                     = {terms.lower_order}")
    print(f"  p_m alpha_m(psi_(m-1))   = {terms.class_k}")
    print(f"{model.clf!r}: row A u + c + delta >= 0 with A = {model.clf.A}, c = {model.clf.c}")


def simulate(model: ACCModel, safety_filter: SafetyFilter, duration: float = DURATION, dt: float = DT) -> dict:
    """Closed loop with zero-order hold: returns time (s), states (N+1, 3), controls (N,), h (N+1,), statuses."""
    step = model.system.rk4_step(dt, substeps=2)
    steps = int(round(duration / dt))
    xs = np.zeros((steps + 1, 3))
    us, statuses, slacks = np.zeros(steps), [], np.zeros(steps)
    xs[0] = model.x0
    for k in range(steps):
        u, res = safety_filter.filter(xs[k], model.nominal(xs[k]))
        us[k], slacks[k] = u[0], res.clf_slack[0]
        statuses.append(res.status)
        xs[k + 1] = np.asarray(step(xs[k], u, [])).ravel()
    h = np.array([float(model.cbf.evaluate(x)[2][0]) for x in xs])
    return {"t": np.arange(steps + 1) * dt, "x": xs, "u": us, "h": h, "status": statuses, "clf_slack": slacks}


def plot(run: dict, model: ACCModel, path: str | Path) -> Path:
    """Save speed, gap, barrier and force over time to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, x = run["t"], run["x"]
    fig, ax = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    ax[0].plot(t, x[:, 1], label="ego speed v")
    ax[0].axhline(DESIRED_SPEED, ls="--", c="g", label="desired 24 m/s")
    ax[0].axhline(LEAD_SPEED, ls=":", c="k", label="lead 13.89 m/s")
    ax[0].set_ylabel("speed (m/s)")
    ax[1].plot(t, x[:, 2], label="gap z")
    ax[1].plot(t, 1.8 * x[:, 1], ls="--", label="1.8 v (h = 0)")
    ax[1].set_ylabel("gap (m)")
    ax[2].plot(t, run["h"], c="C3")
    ax[2].axhline(0.0, c="k", lw=0.8)
    ax[2].set_ylabel("h = z - 1.8 v (m)")
    ax[3].step(t[:-1], run["u"], where="post", c="C4", label="u")
    ax[3].axhline(model.u_max, ls=":", c="k", label="|u| <= 0.3 m g")
    ax[3].axhline(model.u_min, ls=":", c="k")
    ax[3].set_ylabel("force (N)")
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    fig.suptitle("ACC CLF-CBF-QP (Ames et al. 2014)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/acc.png", help="plot path (PNG)")
    parser.add_argument("--solver", default="exact", choices=("exact", "casadi", "cvxpy"))
    parser.add_argument("--duration", type=float, default=DURATION, help="simulated time (s)")
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args(argv)

    model = ames_acc()
    print_terms(model)
    sf = SafetyFilter(model.constraints, model.u_min, model.u_max, H=model.H, clf=model.clf, solver=args.solver)
    run = simulate(model, sf, args.duration)
    h_min = float(run["h"].min())
    print(f"min h = {h_min:.4g} m (must stay >= 0); final v = {run['x'][-1, 1]:.3f} m/s, "
          f"gap = {run['x'][-1, 2]:.2f} m; |u| max = {np.abs(run['u']).max():.2f} N (bound {model.u_max:.2f} N)")
    assert h_min >= 0.0, f"barrier violated: min h = {h_min}"
    assert all(s == "optimal" for s in run["status"])
    if not args.no_plot:
        print(f"plot saved to {plot(run, model, args.out)}")
    return run


if __name__ == "__main__":
    main()
