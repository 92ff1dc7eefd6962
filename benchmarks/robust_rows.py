"""Closed-loop evidence for the measurement-robust and sampled-data rows (``hocbf.robust``, ``hocbf.sampled``).

Two systems, each integrated with RK4 at 1 ms while the control is held for the 0.1 s control period
(zero-order hold), the true barrier checked at every millisecond:

* **unicycle** ``(px, py, theta, v)``, controls ``(omega, a)``, two disk obstacles between the start and the goal
  (HOCBFs of relative degree 2), a nominal controller that heads for the goal or the tangent of a disk in the way;
* **ACC** ``(p, v, z)``, control ``u`` (N), the HOCBF ``z - 10 >= 0`` behind a slower lead car (Xiao and Belta).

The controller sees a :class:`perception.NoisyEstimator` (Gaussian noise of the given standard deviation) and
filters the nominal control with one of:

* ``plain``: the nominal rows at the estimate;
* ``zoh``: the nominal rows plus the sampled-data margin (ground truth only);
* ``box``: the per-state box form (``form="tight"``) with ``eps = 4 sigma`` plus the sampled-data margin over the
  error box;
* ``conformal``: the same with ``eps = q sigma``, ``q`` calibrated per episode (``alpha = 0.01``) on held-out
  episodes of the plain controller; its coverage is audited on the closed-loop residuals;
* ``lipschitz``: the Lipschitz form with ``eps = 4 sigma`` plus the sampled-data margin;
* ``gaussian``: the linearised chance constraint at confidence 0.999 per step plus the sampled-data margin over
  ``x_hat +- 3.09 sigma``.

Run ``python -m benchmarks.robust_rows [--episodes 1000]``; results go to
``docs/results/benchmarks/ROBUST_ROWS_RESULTS.md`` (:data:`benchmarks.RESULTS_DIR`).
The system definitions here are also what the tests of these modules use.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from statistics import NormalDist

import casadi as ca
import numpy as np

from benchmarks import RESULTS_DIR
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.robust import RobustRows
from hocbf.sampled import SampledDataMargin
from hocbf.uncertainty import BoxError, GaussianError, estimate_states
from perception import NoisyEstimator, Observation
from perception.conformal import audit_episodes, calibrate_episodes, wilson_interval

RESULTS = RESULTS_DIR / "ROBUST_ROWS_RESULTS.md"

DT = 0.1           #: control period (s), the zero-order hold
DT_SIM = 1e-3      #: integration step of the true system (s)
BOX_SIGMAS = 4.0   #: half-width of the box forms in standard deviations
ALPHA = 0.01       #: conformal miscoverage per episode
CONFIDENCE = 0.999  #: Gaussian chance-constraint level per step and row

# --- unicycle with two disks ---------------------------------------------------------------------------
UNI_GOAL = np.array([8.0, 0.0])                            #: goal position (m)
UNI_DISKS = ((3.0, 0.35, 0.8), (5.6, -0.55, 0.7))          #: (x, y, radius) of each disk (m)
UNI_PENALTIES = (1.5, 1.5)                                 #: p1, p2 of the disk HOCBFs (1/s)
UNI_U_MIN = np.array([-1.5, -1.5])                         #: (omega rad/s, a m/s^2)
UNI_U_MAX = np.array([1.5, 1.5])
UNI_SPEED = 1.2                                            #: cruise speed of the nominal controller (m/s)
UNI_GOAL_TOL = 0.3                                         #: "reached" radius (m)
UNI_H = np.array([0.05, 5.0])                              #: QP weight of (omega, a): turn rather than brake
UNI_CLEARANCE = 0.0                                        #: the nominal aims this far outside a disk (m)

# --- adaptive cruise control ---------------------------------------------------------------------------
ACC_MASS = 1650.0                      #: kg
ACC_GRAVITY = 9.81                     #: m/s^2
ACC_LEAD = 13.89                       #: lead car speed (m/s)
ACC_DESIRED = 24.0                     #: desired speed (m/s)
ACC_GAP = 10.0                         #: minimum gap (m): b = z - 10
ACC_PENALTIES = (0.5, 0.5)             #: p1, p2 (1/s)
ACC_U_MIN = np.array([-0.4 * ACC_MASS * ACC_GRAVITY])   #: braking bound (N)
ACC_U_MAX = np.array([0.4 * ACC_MASS * ACC_GRAVITY])    #: traction bound (N)


def unicycle() -> ControlAffineSystem:
    """``px' = v cos(theta)``, ``py' = v sin(theta)``, ``theta' = omega``, ``v' = a``."""
    px, py, th, v = (ca.SX.sym(n) for n in ("px", "py", "theta", "v"))
    omega, a = ca.SX.sym("omega"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([px, py, th, v], [omega, a],
                                             [v * ca.cos(th), v * ca.sin(th), omega, a], name="unicycle")


def unicycle_rows(system: ControlAffineSystem, penalties=UNI_PENALTIES) -> ConstraintSet:
    """One disk HOCBF ``(px - x_i)^2 + (py - y_i)^2 - r_i^2 >= 0`` per entry of :data:`UNI_DISKS`."""
    px, py = system.state("px"), system.state("py")
    rows = [HOCBF(system, (px - x) ** 2 + (py - y) ** 2 - r**2, penalties=list(penalties), name=f"disk{i}")
            for i, (x, y, r) in enumerate(UNI_DISKS)]
    return ConstraintSet(rows, name="disks")


def unicycle_nominal(x: np.ndarray) -> np.ndarray:
    """Head for the goal, or for the tangent of the nearest disk that blocks the way; track the cruise speed.

    ``x`` (B, 4) -> ``u`` (B, 2), clipped to the control box.
    """
    p, heading = x[:, :2], x[:, 2]
    to_goal = UNI_GOAL - p
    dist_goal = np.hypot(*to_goal.T)
    target = np.arctan2(to_goal[:, 1], to_goal[:, 0])
    best = np.full(x.shape[0], np.inf)
    for cx, cy, r in UNI_DISKS:
        to_c = np.array([cx, cy]) - p
        dist = np.hypot(*to_c.T)
        along = np.sum(to_c * to_goal, 1) / np.maximum(dist_goal, 1e-9)
        miss = np.abs(to_c[:, 0] * to_goal[:, 1] - to_c[:, 1] * to_goal[:, 0]) / np.maximum(dist_goal, 1e-9)
        clear = r + UNI_CLEARANCE
        blocks = (along > 0) & (along < dist_goal) & (miss < clear) & (dist > clear) & (dist < best)
        side = np.where(to_c[:, 0] * to_goal[:, 1] - to_c[:, 1] * to_goal[:, 0] >= 0, 1.0, -1.0)
        tangent = np.arctan2(to_c[:, 1], to_c[:, 0]) + side * np.arcsin(np.clip(clear / dist, 0, 1))
        target = np.where(blocks, tangent, target)
        best = np.where(blocks, dist, best)
    err = (target - heading + np.pi) % (2 * np.pi) - np.pi
    speed = np.minimum(UNI_SPEED, 0.8 * dist_goal)
    return np.clip(np.c_[2.0 * err, 1.5 * (speed - x[:, 3])], UNI_U_MIN, UNI_U_MAX)


def unicycle_starts(rng: np.random.Generator, episodes: int) -> np.ndarray:
    """Starts at rest near the origin, heading roughly at the goal: (B, 4)."""
    return np.c_[rng.uniform(-0.3, 0.3, episodes), rng.uniform(-0.8, 0.8, episodes),
                 rng.uniform(-0.3, 0.3, episodes), np.zeros(episodes)]


def acc() -> ControlAffineSystem:
    """``p' = v``, ``v' = (u - F_r(v)) / M``, ``z' = v_lead - v`` with ``F_r = 0.1 + 5 v + 0.25 v^2`` (N)."""
    p, v, z, u = (ca.SX.sym(n) for n in ("p", "v", "z", "u"))
    drag = 0.1 + 5.0 * v + 0.25 * v**2
    return ControlAffineSystem.from_dynamics([p, v, z], [u], [v, (u - drag) / ACC_MASS, ACC_LEAD - v], name="acc")


def acc_rows(system: ControlAffineSystem, penalties=ACC_PENALTIES) -> ConstraintSet:
    """The gap HOCBF ``z - 10 >= 0`` (relative degree 2) with fixed penalties."""
    return ConstraintSet([HOCBF(system, system.state("z") - ACC_GAP, penalties=list(penalties), name="gap")],
                         name="acc")


def acc_nominal(x: np.ndarray) -> np.ndarray:
    """Track the desired speed: ``u = F_r(v) + M k (v_d - v)``, clipped; ``x`` (B, 3) -> ``u`` (B, 1)."""
    v = x[:, 1]
    drag = 0.1 + 5.0 * v + 0.25 * v**2
    return np.clip((drag + ACC_MASS * 0.5 * (ACC_DESIRED - v))[:, None], ACC_U_MIN, ACC_U_MAX)


def acc_starts(rng: np.random.Generator, episodes: int) -> np.ndarray:
    """Ego at 18-24 m/s, 55-90 m behind the lead car: (B, 3)."""
    return np.c_[np.zeros(episodes), rng.uniform(18.0, 24.0, episodes), rng.uniform(55.0, 90.0, episodes)]


# --- closed loop -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """A system, its rows, its nominal controller and its noise levels."""

    name: str
    system: ControlAffineSystem
    rows: ConstraintSet
    u_min: np.ndarray
    u_max: np.ndarray
    nominal: object
    starts: object
    steps: int
    noise: tuple
    H: np.ndarray

    @cached_property
    def robust(self) -> RobustRows:
        return RobustRows(self.rows, self.u_min, self.u_max, H=self.H)

    @cached_property
    def zoh(self) -> SampledDataMargin:
        return SampledDataMargin(self.rows, DT, self.u_min, self.u_max)

    @cached_property
    def hold(self) -> ca.Function:
        """``(x, low, u) -> (x after DT, low)``: RK4 at 1 ms under the held control ``u``.

        ``low`` (2 r) carries the minimum over the 1 ms grid of each barrier ``b_k`` and of each row
        ``psi_k(x(t), u) = A_k(x(t)) u + c_k(x(t))`` (the continuous-time HOCBF condition).
        """
        from hocbf.backends import compile_c

        system, rows = self.system, self.rows
        step = system.rk4_step(DT_SIM)
        x, u = system.x, system.u
        checks = ca.Function("checks", [x, u], [ca.vertcat(rows.b, ca.mtimes(rows.A, u) + rows.c)])
        nxt = step(x, u, system.theta)
        low = ca.SX.sym("low", 2 * rows.n_rows)
        one = ca.Function("one", [ca.vertcat(x, low), u], [ca.vertcat(nxt, ca.fmin(low, checks(nxt, u)))])
        z0, uu = ca.MX.sym("z0", system.n_states + 2 * rows.n_rows), ca.MX.sym("u", system.n_controls)
        z = z0
        for _ in range(round(DT / DT_SIM)):
            z = one(z, uu)
        return compile_c(ca.Function(f"{self.name}_hold", [z0, uu], [z]))


def scenarios() -> dict[str, Scenario]:
    uni = unicycle()
    car = acc()
    return {
        "unicycle": Scenario("unicycle", uni, unicycle_rows(uni), UNI_U_MIN, UNI_U_MAX, unicycle_nominal,
                             unicycle_starts, 150,
                             (np.array([0.01, 0.01, 0.005, 0.01]), np.array([0.02, 0.02, 0.01, 0.02]),
                              np.array([0.05, 0.05, 0.025, 0.05])), UNI_H),
        "acc": Scenario("acc", car, acc_rows(car), ACC_U_MIN, ACC_U_MAX, acc_nominal, acc_starts, 150,
                        (np.array([0.1, 0.1, 0.3]), np.array([0.1, 0.2, 0.6]), np.array([0.1, 0.3, 1.0])), np.ones(1)),
    }


def robust_starts(sc: Scenario, rng: np.random.Generator, episodes: int) -> np.ndarray:
    """Initial states that meet Theorem 1 robustly: every ``psi_i >= 0`` over the box of the largest noise level.

    Candidates come from ``sc.starts``; those failing :meth:`hocbf.robust.RobustRows.initial_conditions` for
    ``BoxError(BOX_SIGMAS * noise[-1])`` are redrawn. Every variant of a scenario starts from the same states.
    """
    box = BoxError(BOX_SIGMAS * sc.noise[-1])
    kept = np.zeros((0, sc.system.n_states))
    while kept.shape[0] < episodes:
        draw = sc.starts(rng, episodes)
        kept = np.r_[kept, draw[sc.robust.initial_conditions(draw, box).all]]
    return kept[:episodes]


def simulate(sc: Scenario, variant: str, std: np.ndarray, episodes: int, seed: int, scale: float = BOX_SIGMAS,
             coverage: float = 1.0) -> dict:
    """Run ``episodes`` closed loops of ``sc`` with ``variant``; returns per-episode metrics and the residuals.

    ``std`` (n,) is the estimator's noise; ``scale`` and ``coverage`` are the box's ``eps = scale * std`` and its
    stated coverage (the conformal quantile and ``1 - alpha`` for ``variant="conformal"``).
    """
    names = sc.system.state_names
    x = robust_starts(sc, np.random.default_rng(seed), episodes)
    noisy = bool(np.any(std > 0))
    est = NoisyEstimator(names, std=std, seed=seed + 1)
    integrate = sc.hold.map(episodes)
    low = np.full((episodes, 2 * sc.rows.n_rows), np.inf)
    not_optimal = 0
    estimates, truth, speeds = [], [], []
    reached = np.full(episodes, np.nan)
    for k in range(sc.steps):
        estimate = est(Observation(state=x, state_names=names))
        x_hat = estimate_states(estimate, names) if noisy else x
        estimates.append(estimate)
        truth.append(x.copy())
        u_ref = sc.nominal(x_hat)
        zero = BoxError(np.zeros(len(names)))
        if variant == "plain":
            error, hold, form = zero, None, "tight"
        elif variant == "zoh":
            error, hold, form = zero, sc.zoh.bounds(x_hat), "tight"
        elif variant == "gaussian":
            error, form = GaussianError(np.diag(std**2), CONFIDENCE), "tight"
            half = NormalDist().inv_cdf(CONFIDENCE) * std
            hold = sc.zoh.bounds(x_hat - half, x_hat + half)
        else:
            eps = scale * std
            error = BoxError(eps, coverage)
            form = "lipschitz" if variant == "lipschitz" else "tight"
            hold = sc.zoh.bounds(x_hat - eps, x_hat + eps)
        res = sc.robust.filter(x_hat, u_ref, error, form=form, hold=hold, infeasible="relax")
        not_optimal += int((res.status != 0).sum())
        out = np.asarray(integrate(np.c_[x, low].T, res.u.T)).T
        x, low = out[:, : sc.system.n_states], out[:, sc.system.n_states:]
        if sc.name == "unicycle":
            speeds.append(x[:, 3])
            near = np.hypot(*(x[:, :2] - UNI_GOAL).T) < UNI_GOAL_TOL
            reached = np.where(np.isnan(reached) & near, (k + 1) * DT, reached)
        else:
            speeds.append(x[:, 1])
    r = sc.rows.n_rows
    return {"bmin": low[:, :r].min(axis=1), "psimin": low[:, r:].min(axis=1), "not_optimal": not_optimal,
            "solves": episodes * sc.steps, "reached": reached, "speed": np.mean(speeds, axis=0),
            "estimates": estimates, "truth": np.array(truth)}


def _rate(count: int, n: int) -> str:
    lo, hi = wilson_interval(int(count), int(n))
    return f"{count / n:.3f} [{lo:.3f}, {hi:.3f}]"


def run(episodes: int, calibration: int, only: str | None = None) -> list[dict]:
    """Every scenario and variant; returns one row of the results table per run."""
    rows = []
    for name, sc in scenarios().items():
        if only and name != only:
            continue
        n = sc.system.n_states
        plans = [(np.zeros(n), "plain"), (np.zeros(n), "zoh")]
        plans += [(std, v) for std in sc.noise for v in ("plain", "box", "conformal", "lipschitz", "gaussian")]
        bounds = {}
        for i, (std, variant) in enumerate(plans):
            t0 = time.perf_counter()
            extra, scale, coverage = "", BOX_SIGMAS, (2 * NormalDist().cdf(BOX_SIGMAS) - 1) ** (n * sc.steps)
            if variant == "conformal":
                key = tuple(std)
                if key not in bounds:
                    held = simulate(sc, "plain", std, calibration, seed=10_000 + i)
                    bounds[key] = calibrate_episodes(held["estimates"], held["truth"], ALPHA)
                scale, coverage = bounds[key].quantile, bounds[key].guarantee
            out = simulate(sc, variant, std, episodes, seed=1000 + 17 * i, scale=scale, coverage=coverage)
            if variant == "conformal":
                check = audit_episodes(bounds[key], out["estimates"], out["truth"])
                extra = (f"q = {scale:.2f}; closed-loop coverage {check.rate:.3f} [{check.interval[0]:.3f}, "
                         f"{check.interval[1]:.3f}], p = {check.p_value:.2f}")
            elif variant in ("box", "lipschitz"):
                extra = f"eps = {BOX_SIGMAS:g} sigma (the box holds for a whole episode w.p. {coverage:.3f})"
            elif variant == "gaussian":
                extra = f"per step and row {CONFIDENCE}"
            violations = int((out["bmin"] < 0).sum())
            row = {"system": name, "std": std, "variant": variant, "episodes": episodes,
                   "violations": _rate(violations, episodes), "bmin": float(out["bmin"].min()),
                   "psimin": float(out["psimin"].min()),
                   "not_optimal": _rate(out["not_optimal"], out["solves"]), "speed": float(out["speed"].mean()),
                   "wall": time.perf_counter() - t0, "note": extra}
            if name == "unicycle":
                reached = ~np.isnan(out["reached"])
                row["reached"] = _rate(int(reached.sum()), episodes)
                row["time"] = float(np.nanmean(out["reached"])) if reached.any() else float("nan")
            rows.append(row)
            print(f"{name} {variant} std={std.tolist()}: violations {row['violations']}, min b {row['bmin']:.4g}, "
                  f"{row['wall']:.1f} s", flush=True)
    return rows


def _machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return f"{os.cpu_count()}-core CPU ({model}), shared; load average {load}"


def report(rows: list[dict], command: str, wall: float, calibration: int) -> str:
    import torch

    lines = [
        "# Measurement-robust and sampled-data HOCBF rows in closed loop",
        "",
        f"- Command: `{command}`",
        f"- Machine: {_machine()}",
        f"- Date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}",
        f"- Versions: Python {platform.python_version()}, numpy {np.__version__}, casadi {ca.__version__}, "
        f"torch {torch.__version__}",
        f"- Wall time: {wall:.0f} s",
        f"- Protocol: control period {DT} s (zero-order hold), true system integrated with RK4 at "
        f"{DT_SIM * 1e3:g} ms, the true barrier checked at every millisecond (`min b`: the minimum over all "
        f"episodes and rows; a violation is an episode with `min b < 0`; `min psi`: the same minimum of the "
        f"last HOCBF row `psi_m(x(t), u_k)` under the held control, the condition the continuous-time "
        f"guarantee needs). Noise: `perception.NoisyEstimator`, "
        f"std per state as listed (ground truth: 0). Conformal: per-episode quantile (`alpha = {ALPHA}`) fitted "
        f"on {calibration} held-out episodes of the plain controller. Rates with Wilson 95 % intervals.",
        "- Systems and variants: see the module docstring of `benchmarks/robust_rows.py`. Unicycle: "
        f"goal {UNI_GOAL.tolist()}, disks {list(UNI_DISKS)}, penalties {UNI_PENALTIES}, |omega|, |a| <= 1.5; "
        f"ACC: lead {ACC_LEAD} m/s, desired {ACC_DESIRED} m/s, penalties {ACC_PENALTIES}, |u| <= 0.4 M g.",
        "",
        "| system | noise std | variant | violations (rate [95 % CI]) | min b | min psi | QPs not optimal "
        "| mean speed (m/s) | reached goal | mean time to goal (s) | wall (s) | notes |",
        "|---|---|---|---|---:|---:|---|---:|---|---:|---:|---|",
    ]
    for r in rows:
        std = "0 (ground truth)" if not np.any(r["std"]) else ", ".join(f"{s:g}" for s in r["std"])
        to_goal = f"{r['time']:.2f}" if "time" in r else "-"
        lines.append(f"| {r['system']} | {std} | {r['variant']} | {r['violations']} | {r['bmin']:.4g} "
                     f"| {r['psimin']:.4g} | {r['not_optimal']} | {r['speed']:.2f} | {r.get('reached', '-')} "
                     f"| {to_goal} | {r['wall']:.0f} | {r['note']} |")
    lines += [
        "",
        "`QPs not optimal` counts the control steps whose robust QP was infeasible (then the elastic relaxation "
        "was applied) or not verified; every guarantee assumes optimal steps. The box and Lipschitz guarantees hold "
        "while the error stays inside the box (a Gaussian's box of 4 sigma does not always: the probability that "
        "it holds for a whole episode is in the notes); the conformal box holds for a whole episode with "
        "probability >= 1 - alpha on exchangeable data; the Gaussian rows hold each step with the stated "
        "probability for the linearised row.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--calibration", type=int, default=300, help="held-out episodes for the conformal fit")
    parser.add_argument("--only", choices=("unicycle", "acc"), default=None)
    parser.add_argument("--no-write", action="store_true", help="print only, do not write the results file")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    rows = run(args.episodes, args.calibration, args.only)
    command = "python -m benchmarks.robust_rows " + " ".join(sys.argv[1:] if argv is None else argv)
    text = report(rows, command.strip(), time.perf_counter() - t0, args.calibration)
    print(text)
    if not args.no_write:
        RESULTS.write_text(text)
        print(f"written to {RESULTS}")


if __name__ == "__main__":
    main()
