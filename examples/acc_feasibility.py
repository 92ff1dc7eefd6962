"""Feasibility CBFs on the classic ACC benchmarks and on the vehicle obstacle row.

Feasibility constraints after Xiao, Belta and Cassandras (Automatica 2022); the ACC of Ames et al. (2014).

(a) HOCBF ACC (Xiao & Belta): ``b = z - 10`` (relative degree 2, p1 = p2 = 1), ``-c_d m g <= u <= 0.4 m g``,
    desired 24 m/s, dt = 0.1 s zero-order hold. The plain CLF-HOCBF-QP turns infeasible near t = 7.5-8 s when
    braking is tight; the feasibility CBF ``b_F = F_r/m + c_d g + (p1 + p2)(v_p - v) + p1 p2 (z - l_0) >= 0``
    (enforced with ``b_F' + k_F b_F >= 0``) keeps it feasible, down to the ``c_d`` where its own row conflicts with
    the braking bound; the verification report (diagnosis, region check of each level) says why, and one more
    level of the iterated construction goes further.
(b) Optimal-decay ACC setting (Zeng et al. 2021): ``h = z - 1.8 v``, alpha 0.5, desired 30 m/s, lead 16 m/s,
    ``|u| <= 0.25 m g``, dt = 0.01 s, 12 s, v(0) in {26, 28, 30, 32}.
(c) Vehicle obstacle HOCBF under ``|a| <= 7``, ``|omega| <= 1`` over the states a closed loop visits, and its
    (smooth) feasibility CBF.

Prints a table, writes plots and ``docs/results/feasibility/RESULTS.md``. Run
``python -m examples.acc_feasibility [--out out/feasibility] [--results docs/results/feasibility/RESULTS.md]``.

The HOCBF ACC model is ``hocbf.models.hocbf_acc``; the optimal-decay setting is built here (lead speed
16 m/s) from ``hocbf.models.acc_system``. The initial gap of (b), 100 m, follows the classic ACC setup.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import feasibility as fz
from hocbf import HOCBF, ConstraintSet
from hocbf._provenance import command_line, markdown_lines, run_info
from hocbf.clf import CLF
from hocbf.filter import SafetyFilter
from hocbf.models import GRAVITY, MASS, ACCModel, acc_system, drag, hocbf_acc

__all__ = [
    "CD_VALUES", "FCBF_PENALTY", "V0_VALUES", "Run", "simulate", "hocbf_acc_run", "threshold_cd",
    "explain_failure", "optimal_decay_model", "optimal_decay_run", "vehicle_rows", "main",
]

# --- (a) HOCBF ACC -------------------------------------------------------------------------------
CD_VALUES = (0.15, 0.20, 0.25, 0.30, 0.35, 0.40)  #: braking limits c_d (fraction of m g)
C_A = 0.4                 #: acceleration limit c_a (fraction of m g)
DT_A = 0.1                #: control period (s), zero-order hold
DURATION_A = 20.0         #: simulated time (s)
MIN_GAP = 10.0            #: l_0 (m)
FCBF_PENALTY = 1.0        #: k_F of the feasibility CBF b_F' + k_F b_F >= 0 (1/s)
ACC_REGION = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 150.0)})   #: for sign analysis of iterates

# --- (b) optimal-decay ACC -----------------------------------------------------------------------
V0_VALUES = (26.0, 28.0, 30.0, 32.0)  #: initial speeds (m/s)
LEAD_B = 16.0             #: lead speed (m/s)
DESIRED_B = 30.0          #: cruise speed (m/s)
HEADWAY = 1.8             #: time headway T_h (s) of h = z - T_h v
ALPHA_B = 0.5             #: linear class-K gain of the CBF (1/s)
C_B = 0.25                #: c_a = c_d (fraction of m g)
DT_B = 0.01               #: control period (s)
DURATION_B = 12.0         #: simulated time (s)
GAP0_B = 100.0            #: initial gap (m)
CLF_RATE_B = 5.0          #: CLF decay rate (1/s)
CLF_SLACK_B = 2e-2        #: CLF slack weight
B_REGION = fz.Region({"p": 0.0, "v": (10.0, 40.0), "z": (0.0, 150.0)})

# --- (c) vehicle ---------------------------------------------------------------------------------
LSE_TOLERANCE = 1.0       #: under-approximation per sign-changing entry of the smooth b_F (m^2/s^2)


class Run:
    """One closed loop: its monitor and headline numbers."""

    def __init__(self, label: str, monitor: fz.SimulationMonitor, gap_index: int, barrier=None):
        self.label, self.monitor = label, monitor
        a = monitor.arrays()
        self.first_infeasible = monitor.first_infeasible_time
        self.first_infeasible_state = None if monitor.first_infeasible_index is None else \
            a["x"][monitor.first_infeasible_index]
        self.min_gap = float(a["x"][:, gap_index].min())
        self.min_barrier = float(a["b"][:, 0].min())
        self.final_speed = float(a["x"][-1, 1])

    @property
    def feasible(self) -> bool:
        return self.first_infeasible is None


def simulate(constraints: ConstraintSet, clf: CLF, box: fz.ControlBox, x0, dt: float, duration: float,
             H: np.ndarray, label: str, compile="auto") -> Run:
    """Closed loop with ``SafetyFilter(..., infeasible="flag")`` (the relaxed control is applied when infeasible).

    The nominal force is ``F_r(v)`` (hold the speed; the CLF pulls to the cruise speed), RK4 with 2 substeps.
    """
    sf = SafetyFilter(constraints, box.u_min, box.u_max, H=H, clf=clf, infeasible="flag", compile=compile)
    mon = fz.SimulationMonitor(constraints, box, name=label)
    step = constraints.system.rk4_step(dt, substeps=2)
    x = np.asarray(x0, dtype=float)
    for k in range(int(round(duration / dt))):
        u, res = sf.filter(x, [drag(x[1])])
        mon.record(k * dt, x, u, res)
        x = np.asarray(step(x, u, [])).ravel()
    return Run(label, mon, gap_index=2)


def _box(model: ACCModel) -> fz.ControlBox:
    return fz.ControlBox([model.u_min], [model.u_max], names=model.system.control_names)


def hocbf_acc_run(c_d: float, depth: int = 0, penalty: float = FCBF_PENALTY, compile="auto"):
    """(a): the CLF-HOCBF-QP, plain (``depth = 0``) or with ``depth`` levels of feasibility CBFs.

    Returns ``(Run, Enlargement or None, model)``.
    """
    model = hocbf_acc(c_a=C_A, c_d=c_d, min_gap=MIN_GAP)
    box = _box(model)
    enl = None
    rows = model.constraints
    if depth:
        enl = fz.enlarge(model.constraints, box, penalties=penalty, max_depth=depth,
                         region=ACC_REGION if depth > 1 else None, stop_when_conflict_free=False, n_samples=4000)
        rows = enl.constraints
    label = f"c_d={c_d:.3g} " + ("plain HOCBF-QP" if not depth else f"feasibility CBF depth {depth}, k_F={penalty:g}")
    return simulate(rows, model.clf, box, model.x0, DT_A, DURATION_A, model.H, label, compile), enl, model


def threshold_cd(lo: float = 0.15, hi: float = 0.25, step: float = 0.005, depth: int = 1,
                 penalty: float = FCBF_PENALTY, compile="auto") -> tuple[float, float]:
    """Smallest ``c_d`` on a grid of ``step`` in [lo, hi] with a feasible depth-``depth`` run, and the largest failing.

    Returns ``(largest infeasible c_d, smallest feasible c_d)`` (NaN where none).
    """
    grid = np.round(np.arange(lo, hi + step / 2, step), 6)
    ok = [hocbf_acc_run(float(cd), depth, penalty, compile)[0].feasible for cd in grid]
    bad = [cd for cd, f in zip(grid, ok) if not f]
    good = [cd for cd, f in zip(grid, ok) if f]
    return (float(max(bad)) if bad else float("nan")), (float(min(c for c in good if c > max(bad, default=-1)))
                                                      if good else float("nan"))


def explain_failure(run: Run, enl: fz.Enlargement, box: fz.ControlBox, region: fz.Region) -> dict:
    """Why a run with feasibility CBFs failed: diagnosis at the first infeasible state, next-level b_F, region check."""
    x_bad = run.first_infeasible_state
    diag = fz.diagnose(enl.constraints, box, x_bad)
    last = enl.links[-1].hocbf
    nxt = fz.feasibility_constraint(last, box, region=ACC_REGION)
    ver = fz.verify_region(enl.constraints, box, region, n_samples=20000)
    deeper = fz.enlarge(enl.base, box, penalties=enl.links[-1].hocbf.penalties[0], max_depth=enl.depth + 1,
                        region=ACC_REGION, stop_when_conflict_free=False, n_samples=4000)
    ver_deeper = fz.verify_region(deeper.constraints, box, region, n_samples=20000)
    return {"state": x_bad, "diagnosis": diag, "next_bF": nxt.evaluate(x_bad)[0],
            "bF": [lk.constraint.evaluate(x_bad)[0] for lk in enl.links], "verification": ver,
            "verification_deeper": ver_deeper, "next_constraint": nxt}


def _visited_region(runs) -> fz.Region:
    """The box of states the runs visit up to (and including) their first infeasible step."""
    parts = []
    for r in runs:
        k = r.monitor.first_infeasible_index
        parts.append(r.monitor.arrays()["x"][: None if k is None else k + 1])
    xs = np.vstack(parts)
    return fz.Region({"p": 0.0, "v": (float(xs[:, 1].min()), float(xs[:, 1].max())),
                      "z": (float(xs[:, 2].min()), float(xs[:, 2].max()))})


# --- (b) -----------------------------------------------------------------------------------------
def optimal_decay_model():
    """(b): system with lead 16 m/s, CBF ``z - 1.8 v`` (alpha 0.5), speed CLF to 30 m/s, box ``|u| <= 0.25 m g``."""
    system = acc_system(lead_speed=LEAD_B)
    v, z = system.state("v"), system.state("z")
    cbf = HOCBF(system, z - HEADWAY * v, penalties=ALPHA_B, name="headway")
    clf = CLF(system, (v - DESIRED_B) ** 2, rate=CLF_RATE_B, slack_weight=CLF_SLACK_B, name="speed")
    bound = C_B * MASS * GRAVITY
    box = fz.ControlBox([-bound], [bound], names=system.control_names)
    return system, cbf, clf, box


def optimal_decay_run(v0: float, fcbf: bool, penalty: float = FCBF_PENALTY, compile="auto"):
    """(b): one run from ``x0 = (0, v0, 100)``; returns ``(Run, ConstraintSet)``."""
    system, cbf, clf, box = optimal_decay_model()
    rows = ConstraintSet([cbf], name="headway")
    if fcbf:
        rows = fz.enlarge(cbf, box, penalties=penalty).constraints
    label = f"v0={v0:g} " + ("plain CLF-CBF-QP" if not fcbf else f"feasibility CBF k_F={penalty:g}")
    H = np.array([[2.0 / MASS**2]])
    run = simulate(rows, clf, box, [0.0, v0, GAP0_B], DT_B, DURATION_B, H, label, compile)
    a = run.monitor.arrays()
    run.min_barrier = float((a["x"][:, 2] - HEADWAY * a["x"][:, 1]).min())
    return run, rows


# --- (c) -----------------------------------------------------------------------------------------
def vehicle_rows():
    """The layer model's obstacle row (dCBF penalties) and lane rows, from ``examples.vehicle.model``."""
    from examples.vehicle.model import lane_barriers, layer_model, obstacle_barrier

    system = layer_model()
    return obstacle_barrier(system, 0), lane_barriers(system)


# --- the example ---------------------------------------------------------------------------------
def _fmt_t(t):
    return "never" if t is None else f"{t:.2f}"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/feasibility", help="folder for the plots")
    parser.add_argument("--results", default="docs/results/feasibility/RESULTS.md", help="results file (Markdown)")
    parser.add_argument("--no-vehicle", action="store_true", help="skip (c)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    md: list[str] = []
    figures: list[tuple[str, str]] = []
    results: dict = {}

    # ----- (a) -----
    print("(a) HOCBF ACC: first infeasible time (s) / min gap (m)")
    header = f"| c_d | plain HOCBF-QP | + feasibility CBF (k_F={FCBF_PENALTY:g}) | + 2 levels | + k_F=0.5 |"
    rows_a = [header, "|---|---|---|---|---|"]
    runs_a = {}
    for c_d in CD_VALUES:
        plain = hocbf_acc_run(c_d, 0)[0]
        one = hocbf_acc_run(c_d, 1)[0]
        two = hocbf_acc_run(c_d, 2)[0]
        half = hocbf_acc_run(c_d, 1, penalty=0.5)[0]
        runs_a[c_d] = (plain, one, two, half)
        cells = [f"{_fmt_t(r.first_infeasible)} / {r.min_gap:.2f}" for r in (plain, one, two, half)]
        rows_a.append(f"| {c_d:.2f} | " + " | ".join(cells) + " |")
        print(f"  c_d={c_d:.2f}: " + "   ".join(f"{r.label.split(' ', 1)[1]}: {c}" for r, c in
                                                zip((plain, one, two, half), cells)))
    results["a"] = runs_a
    bad_cd, good_cd = threshold_cd()
    results["a_threshold"] = (bad_cd, good_cd)
    print(f"  feasibility CBF (depth 1, k_F={FCBF_PENALTY:g}) stops helping between c_d = {bad_cd:.3f} (infeasible) "
          f"and {good_cd:.3f} (feasible)")
    fail_run, fail_enl, fail_model = hocbf_acc_run(bad_cd, 1)
    box_fail = _box(fail_model)
    visited = _visited_region([r for rs in runs_a.values() for r in rs[1:3]])
    why = explain_failure(fail_run, fail_enl, box_fail, visited)
    results["a_why"] = why
    d = why["diagnosis"]
    x_bad = why["state"]
    why_text = (
        f"At c_d = {bad_cd:.3f} the depth-1 run becomes infeasible at t = {fail_run.first_infeasible:.2f} s, "
        f"state (v, z) = ({x_bad[1]:.3f} m/s, {x_bad[2]:.3f} m). Diagnosis there: {d.describe()}. "
        f"The HOCBF row's own feasibility b_F[gap] = {why['bF'][0]:.4g} >= 0 is kept by the feasibility CBF, but the "
        f"feasibility CBF row itself needs more braking than c_d m g: its feasibility constraint "
        f"b_F[gap_F1] = {why['next_bF']:.4g} < 0 (same corner u = u_min for both rows, so the enlarged QP is "
        f"guaranteed only where every b_F >= 0, and b_F[gap_F1] is not enforced at depth 1). "
        f"Over the visited box {visited!r} the region check of the depth-1 QP finds "
        f"{100 * (1 - why['verification'].fraction_feasible):.2f}% of the safe states infeasible (worst margin "
        f"{why['verification'].worst_margin:.4g}); with one more level "
        f"{100 * (1 - why['verification_deeper'].fraction_feasible):.2f}% "
        f"(worst margin {why['verification_deeper'].worst_margin:.4g})."
    )
    print("  " + why_text)
    init = fz.check_initial_conditions(fail_enl.constraints, fail_model.x0)
    print("  " + init.describe())
    # b_F symbolic vs hand derivation (the feasibility constraint of the ACC row) at c_d = 0.30
    model = hocbf_acc(c_a=C_A, c_d=0.30)
    fc = fz.feasibility_constraint(model.cbf, _box(model))
    print(f"  b_F (symbolic, corner form) = {fc.expr}")

    # figures (a)
    cd_fig = bad_cd
    plain, one, two = (hocbf_acc_run(cd_fig, k)[0] for k in (0, 1, 2))
    ok_run = runs_a[0.30][1]
    path = out / "acc_hocbf_runs.png"
    fz.plot_monitors({plain.label: plain.monitor, one.label: one.monitor, two.label: two.monitor,
                      ok_run.label: ok_run.monitor}, path, states=("v", "z"), state_units={"v": "m/s", "z": "m"},
                     control_scale=MASS * GRAVITY, control_label="u / (m g)",
                     title="(a) HOCBF ACC, dt = 0.1 s")
    figures.append((str(path), f"(a) speed, gap, force and b = z - 10 of the plain QP and the feasibility CBF runs "
                               f"(c_d = {cd_fig:.3f} and 0.30)"))
    _acc_region_figure(out / "acc_hocbf_region.png", cd_fig, (plain, one, two), figures)

    md += [
        "## (a) HOCBF ACC (Xiao & Belta)", "",
        f"x0 = (0, 20, 100), b = z - 10, p1 = p2 = 1, c_a = {C_A}, dt = {DT_A} s ZOH, {DURATION_A:g} s, CLF-HOCBF-QP "
        "of `hocbf.models.hocbf_acc`, `SafetyFilter(infeasible='flag')`. Cells: first infeasible time (s) / "
        "minimum gap z (m).", "", *rows_a, "",
        f"The feasibility CBF (depth 1, k_F = {FCBF_PENALTY:g}) stops helping between c_d = {bad_cd:.3f} "
        "(infeasible) and "
        f"{good_cd:.3f} (feasible), grid step 0.005.", "", why_text, "", init.describe(), "",
        f"Symbolic b_F at c_d = 0.30: `{fc.expr}` (equal to F_r/M + c_d g + (p1+p2)(v_p - v) + p1 p2 (z - l_0); "
        "tested in tests/feasibility/test_constraint.py).", "",
    ]

    # ----- (b) -----
    print("(b) optimal-decay ACC: first infeasible time (s) / min h (m)")
    rows_b = ["| v(0) (m/s) | plain CLF-CBF-QP | + feasibility CBF |", "|---|---|---|"]
    runs_b = {}
    for v0 in V0_VALUES:
        plain_b, _ = optimal_decay_run(v0, False)
        fc_b, rows_fc = optimal_decay_run(v0, True)
        runs_b[v0] = (plain_b, fc_b)
        cells = [f"{_fmt_t(r.first_infeasible)} / {r.min_barrier:.3f}" for r in (plain_b, fc_b)]
        rows_b.append(f"| {v0:g} | " + " | ".join(cells) + " |")
        print(f"  v0={v0:g}: plain {cells[0]}   feasibility CBF {cells[1]}")
    results["b"] = runs_b
    _, cbf_b, _, box_b = optimal_decay_model()
    fc_b_expr = fz.feasibility_constraint(cbf_b, box_b)
    path = out / "acc_optimal_decay_runs.png"
    fz.plot_monitors({r.label: r.monitor for r in runs_b[32.0]} | {runs_b[30.0][0].label: runs_b[30.0][0].monitor},
                     path, states=("v", "z"), state_units={"v": "m/s", "z": "m"}, control_scale=MASS * GRAVITY,
                     control_label="u / (m g)", title="(b) optimal-decay ACC setting, dt = 0.01 s")
    figures.append((str(path), "(b) runs from v(0) = 32 (plain, feasibility CBF) and 30 (plain)"))
    path = out / "acc_optimal_decay_region.png"
    _b_region_figure(path, runs_b)
    figures.append((str(path), "(b) feasible region of the plain and enlarged QP over (v, z) with the v(0) = 32 runs"))
    md += [
        "## (b) Optimal-decay ACC setting (Zeng et al. 2021)", "",
        f"h = z - {HEADWAY} v, alpha {ALPHA_B}, desired {DESIRED_B:g} m/s, lead {LEAD_B:g} m/s, |u| <= {C_B} m g, "
        f"dt = {DT_B} s, {DURATION_B:g} s, z(0) = {GAP0_B:g} m, CLF rate {CLF_RATE_B:g}, slack weight {CLF_SLACK_B:g}, "
        f"H = 2/m^2, feasibility CBF k_F = {FCBF_PENALTY:g}. Cells: first infeasible time (s) / min h (m).", "",
        *rows_b, "", f"Symbolic b_F: `{fc_b_expr.expr}`.", "",
    ]

    # ----- (c) -----
    if not args.no_vehicle:
        print("(c) vehicle obstacle HOCBF under |a| <= 7, |omega| <= 1")
        from examples.vehicle.feasibility_rows import vehicle_obstacle_feasibility, vehicle_region

        obs, lanes = vehicle_rows()
        veh = vehicle_obstacle_feasibility(obs, lanes, lse_tolerance=LSE_TOLERANCE, n_samples=20000,
                                              certify=False)
        obs_fixed = _fixed_penalty_obstacle()
        fixed = vehicle_obstacle_feasibility(
            obs_fixed, (), region=vehicle_region(obs_fixed, disk_d=6.25), lse_tolerance=LSE_TOLERANCE,
            n_samples=20000, certify=True, max_cells=40000)
        results["c"] = (veh, fixed)
        print(veh.report.summary())
        print(fixed.verification.describe())
        _vehicle_figures(out, veh, fixed, figures)
        md += [
            "## (c) Vehicle obstacle HOCBF under |a| <= 7 m/s^2, |omega| <= 1 rad/s", "",
            "Layer model of `examples.vehicle.model`, obstacle disk r = 7.9 m, region = the states a closed loop "
            "visits (`examples.vehicle.feasibility_rows.vehicle_region`): s - s_c in [-20, 40] m, d in [-2, 2] m, "
            "mu in [-0.5, 0.5] rad, "
            "v in [0, 15] m/s, delta in [-0.75, 0.75] rad, disk centre d_c in [6, 6.5] m, kappa = 0, dCBF penalties "
            "p1, p2 in [0.2, 4] (the network's 4 sigmoid range). Call "
            "`examples.vehicle.feasibility_rows.vehicle_obstacle_feasibility(obstacle_row, lane_rows)`; "
            "`result.enlargement.constraints` is the ConstraintSet with the feasibility CBF for the SafetyFilter.", "",
            _vehicle_table(veh, fixed), "", "```", veh.report.summary(), "",
            "Fixed penalties p1 = p2 = 1, d_c = 6.25 m:",
            fixed.verification.describe(), "```", "",
        ]

    elapsed = time.time() - t_start
    info = run_info(command_line("python -m examples.acc_feasibility", argv), packages=("numpy", "casadi", "scipy"))
    head = [
        "# Feasibility CBF benchmarks", "",
        "Written by `examples/acc_feasibility.py`; every number below comes from that run.", "",
        *markdown_lines(info), f"- wall time: {elapsed:.1f} s", "",
    ]
    md += ["## Figures", ""] + [f"- `{p}`: {c}" for p, c in figures] + [""]
    res_path = Path(args.results)
    res_path.parent.mkdir(parents=True, exist_ok=True)
    res_path.write_text("\n".join(head + md) + "\n")
    print(f"wrote {res_path} and {len(figures)} figures to {out} in {elapsed:.1f} s")
    results["figures"] = figures
    return results


def _acc_region_figure(path: Path, c_d: float, runs, figures) -> None:
    from feasibility.plots import _pyplot

    plt = _pyplot()
    model = hocbf_acc(c_a=C_A, c_d=c_d, min_gap=MIN_GAP)
    box = _box(model)
    region = fz.Region({"p": 0.0, "v": (12.0, 26.0), "z": (0.0, 110.0)})
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    for depth, (ax, run) in enumerate(zip(axs, runs)):
        rows = model.constraints if depth == 0 else fz.enlarge(
            model.constraints, box, penalties=FCBF_PENALTY, max_depth=depth, region=ACC_REGION if depth > 1 else None,
            stop_when_conflict_free=False, n_samples=2000).constraints
        a = run.monitor.arrays()
        k = run.monitor.first_infeasible_index
        fz.plot_region_slice(rows, box, region, ("v", "z"), ax=ax, reference=model.constraints if depth else None,
                             trajectory=a["x"][:, 1:3], mark=None if k is None else a["x"][k, 1:3],
                             labels=("v (m/s)", "z (m)"), title=f"c_d = {c_d:.3f}: {run.label.split(' ', 1)[1]}")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    figures.append((str(path), f"(a) where the QP is feasible over (v, z) at c_d = {c_d:.3f}: plain, with one and with "
                               "two levels of feasibility CBFs (dashed: plain QP's boundary), with each run's path"))


def _b_region_figure(path: Path, runs_b) -> None:
    from feasibility.plots import _pyplot

    plt = _pyplot()
    system, cbf, clf, box = optimal_decay_model()
    enl = fz.enlarge(cbf, box, penalties=FCBF_PENALTY)
    region = fz.Region({"p": 0.0, "v": (14.0, 34.0), "z": (0.0, 110.0)})
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    for ax, rows, run in zip(axs, (ConstraintSet([cbf]), enl.constraints), runs_b[32.0]):
        a = run.monitor.arrays()
        k = run.monitor.first_infeasible_index
        fz.plot_region_slice(rows, box, region, ("v", "z"), ax=ax, reference=ConstraintSet([cbf]) if rows is not None
                             and rows.n_rows > 1 else None, trajectory=a["x"][:, 1:3],
                             mark=None if k is None else a["x"][k, 1:3], labels=("v (m/s)", "z (m)"),
                             title=run.label)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fixed_penalty_obstacle():
    from examples.vehicle.model import layer_model, obstacle_barrier

    return obstacle_barrier(layer_model(), 0, penalties=[1.0, 1.0])


def _vehicle_table(veh, fixed) -> str:
    lines = ["| check | safe samples | QP feasible | worst margin (m^2/s^2) |", "|---|---|---|---|"]
    for label, v in (("obstacle row alone, p in [0.2, 4]", veh.verification),
                     ("obstacle + lane rows, p in [0.2, 4]", veh.joint),
                     ("obstacle + its feasibility CBF, p in [0.2, 4]", veh.enlarged),
                     ("obstacle + lanes + feasibility CBF, p in [0.2, 4]", veh.joint_enlarged),
                     ("obstacle row alone, p1 = p2 = 1, d_c = 6.25", fixed.verification),
                     ("obstacle + feasibility CBF, p1 = p2 = 1", fixed.enlarged)):
        if v is not None:
            lines.append(f"| {label} | {v.n_in_scope} | {100 * v.fraction_feasible:.2f}% | {v.worst_margin:.4g} |")
    lines += ["", "Each fraction is over the samples inside that row set's own safe set (every C_i, which for the "
              "feasibility CBF includes b_F >= 0)."]
    cert = fixed.verification.certificate
    if cert is not None:
        lines += ["", f"Certified cells (p1 = p2 = 1, d_c = 6.25 m): {cert.describe()}."]
    return "\n".join(lines)


def _vehicle_figures(out: Path, veh, fixed, figures) -> None:
    from feasibility.plots import _pyplot

    plt = _pyplot()
    box, obs, fcbf = veh.box, veh.enlargement.base.constraints[0], veh.enlargement.new_rows[0]
    worst = veh.verification.worst_point
    at_worst = {k: worst[k] for k in ("d", "mu", "delta", "obs0_p1", "obs0_p2", "obs0_d") if k in worst}
    for axes, name, labels in ((("s", "v"), "s_v", ("s - s_c (m)", "v (m/s)")),
                               (("s", "d"), "s_d", ("s - s_c (m)", "d (m)"))):
        fix = {k: v for k, v in at_worst.items() if k not in axes}
        if "v" not in axes:
            fix["v"] = worst.get("v", 15.0)
        fig, axs = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
        fz.plot_region_slice(obs, box, veh.region, axes, ax=axs[0], fixed=fix, labels=labels,
                             title="obstacle row alone (through the worst sampled state)")
        fz.plot_region_slice([obs, fcbf], box, veh.region, axes, ax=axs[1], fixed=fix, reference=obs, labels=labels,
                             title="obstacle row + its feasibility CBF (dashed: row alone)")
        path = out / f"vehicle_obstacle_{name}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        figures.append((str(path), f"(c) obstacle row under |a| <= 7, |omega| <= 1 over ({labels[0]}, {labels[1]}) "
                                   "through the worst sampled state, without and with its feasibility CBF"))
    path = out / "vehicle_obstacle_p1_v.png"
    fix = {k: v for k, v in at_worst.items() if k != "obs0_p1"}
    fix["s"] = worst.get("s", -10.0)
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    fz.plot_region_slice(obs, box, veh.region, ("obs0_p1", "v"), ax=axs[0], fixed=fix, labels=("p1", "v (m/s)"),
                         title="obstacle row alone: dCBF penalty p1 vs speed")
    fz.plot_region_slice([obs, fcbf], box, veh.region, ("obs0_p1", "v"), ax=axs[1], fixed=fix, reference=obs,
                         labels=("p1", "v (m/s)"), title="obstacle row + its feasibility CBF")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    figures.append((str(path), "(c) the dCBF penalty p1 against the speed at the worst sampled state"))


if __name__ == "__main__":
    main()
