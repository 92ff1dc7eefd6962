"""Sound region verification (:func:`feasibility.certify`): planted suites, the ACC, a unicycle, the vehicle.

* **Planted suites**: 52 invalid and 52 valid candidates whose truth is known in closed form -- a double
  integrator whose QP bound is too tight for the row (or not), Theorem 1 initial sets that reach (or stay off)
  ``psi_1 = v + alpha p < 0``, penalty ranges of the wrong sign (and a decreasing "class-K" function), a row whose
  ``L_g b`` vanishes inside the region (or outside it), the HOCBF ACC over speed/gap boxes. Every invalid one must
  be refuted with a counterexample that the closed form confirms and the safety filter agrees with; every valid
  one must leave at most 5 % of the volume unknown; points sampled in certified leaves are checked against the
  closed form (a false "certified" would show there).
* **ACC** (Xiao & Belta) with its feasibility CBF over speed, gap and the braking bound ``c_d`` (the control is
  normalised, ``u = m g ((c_a - c_d) + (c_a + c_d) s) / 2``, ``|s| <= 1``, so ``c_d`` is a parameter), with the z3
  cross-check on its polynomial rows.
* **Unicycle** with a disk obstacle (``examples.robot_barriernet``) over the workspace, headings and speeds.
* **Vehicle**: obstacle + lane rows with the deployed feasibility CBF over the scenarios' operating region (the
  bounding box of the states the filtered closed loop visits in seeded scenarios, obstacle offsets, the dCBF
  penalty range).

Run ``python -m benchmarks.certify [--vehicle-seconds 580]``; results go to
``docs/results/feasibility/CERTIFY_RESULTS.md`` with the figures next to it.
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

import feasibility as fz
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf._provenance import command_line, markdown_lines, run_info
from hocbf.classk import ClassK

__all__ = ["Candidate", "planted_suite", "check_candidate", "acc_braking_range", "unknown_diagnosis", "vehicle_problem",
           "main", "RESULTS", "FIGURES"]

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results" / "feasibility" / "CERTIFY_RESULTS.md"
FIGURES = RESULTS.parent
PLANTED_BUDGET = {"time_limit": 20.0, "tolerance": 0.02, "refute_depth": 8}
VEHICLE_PENALTIES = (0.2, 4.0)      #: the dCBF penalty range (the network's 4 sigmoid, floored)
#: queue order of the vehicle's branch and bound (levels of priority per doubling of a cell's shortfall)
VEHICLE_FOCUS = 2.0
#: processes of the vehicle's branch and bound (the 2 cores) and cells per batch (unknown volume after 90 s on 2
#: workers: batches of 16384 left 13.66 %, 32768 13.26 %, 65536 13.67 %, 131072 14.55 %; reproduce with
#: ``python -m benchmarks.certify --vehicle-only --vehicle-seconds 90 --vehicle-batch N``)
VEHICLE_WORKERS, VEHICLE_BATCH = 2, 32768


@dataclass(frozen=True)
class Candidate:
    """A planted claim with its closed-form truth.

    Attributes
    ----------
    name, family : str
    constraints : hocbf.ConstraintSet
    box : (numpy.ndarray, numpy.ndarray)
        Control bounds ``(u_min, u_max)``.
    region : feasibility.Region
    claim : str
    valid : bool
        Whether the claim holds on the whole region.
    truth : callable
        ``truth(z (N, n + k)) -> (N,) bool``: whether the claim holds at each point (closed form).
    """

    name: str
    family: str
    constraints: ConstraintSet
    box: tuple
    region: fz.Region
    claim: str
    valid: bool
    truth: Callable


def _double_integrator() -> ControlAffineSystem:
    p, v, u = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("u")
    return ControlAffineSystem.from_dynamics([p, v], [u], [v, u], name="double_integrator")


def _bound_family(rng, n_each: int) -> list[Candidate]:
    """``p' = v, v' = u, |u| <= U``, ``b = p``, linear class-K: the row ``u + (a + b) v + a b p >= 0`` needs
    ``(a + b) v + a b p >= -U`` on the safe set; the minimum is at a vertex of ``{0 <= p <= P, |v| <= V,
    v + a p >= 0}``."""
    out, counts = [], {True: 0, False: 0}
    while min(counts.values()) < n_each:
        a, b = rng.uniform(0.3, 2.0, 2)
        P, V, U = rng.uniform(0.5, 5.0), rng.uniform(0.5, 5.0), rng.uniform(0.5, 6.0)
        verts = [(0.0, 0.0), (0.0, V), (P, V), (P, max(-a * P, -V))] + ([(V / a, -V)] if a * P > V else [])
        worst = min((a + b) * v + a * b * p for p, v in verts)
        if abs(worst + U) < 0.1 * U:
            continue                                               # too close to call: not planted
        valid = bool(worst >= -U)
        if counts[valid] >= n_each:
            continue
        counts[valid] += 1
        system = _double_integrator()
        row = HOCBF(system, system.state("p"), penalties=[float(a), float(b)], name="wall")

        def truth(z, a=a, b=b, U=U):
            p, v = z[:, 0], z[:, 1]
            return ~((p >= 0) & (v + a * p >= 0)) | ((a + b) * v + a * b * p >= -U)

        out.append(Candidate(f"bound_{len(out)}", "bound too tight for the row", ConstraintSet([row]),
                             (np.array([-U]), np.array([U])), fz.Region({"p": (0.0, P), "v": (-V, V)}), "feasible",
                             valid, truth))
    return out


def _initial_family(rng, n_each: int) -> list[Candidate]:
    """Theorem 1 initial set ``p in [p0, p1], v in [v0, v1]`` of ``psi_1 = v + a p``: valid iff ``v0 + a p0 >= 0``
    (``p0 >= 0``); the invalid ones reach small ``p`` with large negative ``v``."""
    out, counts = [], {True: 0, False: 0}
    while min(counts.values()) < n_each:
        a = rng.uniform(0.2, 3.0)
        p0 = rng.uniform(0.0, 2.0)
        p1 = p0 + rng.uniform(0.5, 4.0)
        v0 = rng.uniform(-6.0, 2.0)
        v1 = v0 + rng.uniform(0.5, 6.0)
        margin = v0 + a * p0
        if abs(margin) < 0.05:
            continue
        valid = bool(margin >= 0)
        if counts[valid] >= n_each:
            continue
        counts[valid] += 1
        system = _double_integrator()
        row = HOCBF(system, system.state("p"), penalties=[float(a), 1.0], name="wall")

        def truth(z, a=a):
            return (z[:, 0] >= 0) & (z[:, 1] + a * z[:, 0] >= 0)

        out.append(Candidate(f"initial_{len(out)}", "initial set outside C_2", ConstraintSet([row]),
                             (np.array([-1.0]), np.array([1.0])), fz.Region({"p": (p0, p1), "v": (v0, v1)}),
                             "initial", valid, truth))
    return out


def _class_k_family(rng, n_each: int) -> list[Candidate]:
    """Symbolic penalties over ranges (valid iff both ranges are positive), and a decreasing "class-K" function
    built around the validation of :func:`hocbf.custom` (always invalid where ``psi_0 >= 0``)."""
    out = []
    for k in range(2 * n_each):
        system = _double_integrator()
        if k < n_each:                                         # valid: positive penalty ranges
            lo1, lo2 = rng.uniform(0.1, 1.0, 2)
        elif k < n_each + n_each // 2:                         # invalid: a range reaching below 0
            lo1, lo2 = rng.uniform(-1.0, -0.1), rng.uniform(0.1, 1.0)
        else:
            lo1 = lo2 = None
        if lo1 is None:
            decreasing = ClassK("-psi", lambda s: -s)
            row = HOCBF(system, system.state("p"), class_k=[decreasing, ClassK("psi", lambda s: s)],
                        penalties=[1.0, 1.0], name="wall")
            region = fz.Region({"p": (0.0, 3.0), "v": (-2.0, 2.0)})

            def truth(z):
                return z[:, 0] < 0                                  # fails wherever psi_0 = p >= 0

            valid = False
        else:
            row = HOCBF(system, system.state("p"), penalties=None, name="wall")
            hi1, hi2 = lo1 + rng.uniform(0.5, 3.0), lo2 + rng.uniform(0.5, 3.0)
            region = fz.Region({"p": (0.0, 3.0), "v": (-2.0, 2.0)}, {"wall_p1": (lo1, hi1), "wall_p2": (lo2, hi2)})

            def truth(z):
                return (z[:, 2] > 0) & (z[:, 3] > 0)

            valid = bool(lo1 > 0 and lo2 > 0)
        out.append(Candidate(f"class_k_{k}", "wrong-sign class-K", ConstraintSet([row]),
                             (np.array([-1.0]), np.array([1.0])), region, "class_k", valid, truth))
    return out


def _regular_family(rng, n_each: int) -> list[Candidate]:
    """``x' = 1 + (y - a) u``, ``y' = 0``, ``b = 1 - x``, penalty 2: ``L_g b = -(y - a)`` vanishes at ``y = a``,
    where the row needs the control for ``x >= 1/2``. Valid iff ``a`` lies outside the region's ``y`` range."""
    out = []
    for k in range(2 * n_each):
        y0 = rng.uniform(-2.0, 0.0)
        y1 = y0 + rng.uniform(1.0, 3.0)
        valid = k < n_each
        a = (y1 + rng.uniform(0.2, 1.0)) if (valid and k % 2) else (y0 - rng.uniform(0.2, 1.0)) if valid else \
            rng.uniform(y0 + 0.1 * (y1 - y0), y1 - 0.1 * (y1 - y0))
        x, y, u = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("u")
        system = ControlAffineSystem.from_dynamics([x, y], [u], [1 + (y - a) * u, ca.SX(0)], name="drifting")
        row = HOCBF(system, 1 - x, penalties=2.0, name="edge")

        def truth(z, a=a):
            return ~((z[:, 0] <= 1) & (z[:, 0] >= 0.5) & (z[:, 1] == a))

        out.append(Candidate(f"regular_{k}", "L_g b vanishes inside the region", ConstraintSet([row]),
                             (np.array([-1.0]), np.array([1.0])), fz.Region({"x": (-1.0, 1.5), "y": (y0, y1)}),
                             "regular", valid, truth))
    return out


def _acc_family(rng, n_each: int) -> list[Candidate]:
    """The HOCBF ACC (``hocbf.models.hocbf_acc``) over a speed/gap box: feasible iff ``b_F >= 0`` on the safe
    set; ``b_F`` grows with the gap, so its minimum over the safe set lies on the lower edge of the gap."""
    from hocbf.models import GRAVITY, LEAD_SPEED, MASS, drag, hocbf_acc

    out, counts = [], {True: 0, False: 0}
    while min(counts.values()) < n_each:
        c_d = rng.uniform(0.15, 0.45)
        p1, p2 = rng.uniform(0.5, 2.0, 2)
        v0, z0 = rng.uniform(0.0, 20.0), rng.uniform(0.0, 60.0)
        v1, z1 = v0 + rng.uniform(2.0, 15.0), z0 + rng.uniform(20.0, 80.0)

        def b_F(v, z, c_d=c_d, p1=p1, p2=p2):
            return drag(v) / MASS + c_d * GRAVITY + (p1 + p2) * (LEAD_SPEED - v) + p1 * p2 * (z - 10.0)

        vs = np.linspace(v0, v1, 20001)
        z_edge = np.maximum(np.maximum(10.0, 10.0 + (vs - LEAD_SPEED) / p1), z0)
        inside = z_edge <= z1
        if not inside.any():
            continue
        worst = float(b_F(vs[inside], z_edge[inside]).min())
        if abs(worst) < 0.05:
            continue
        valid = bool(worst >= 0)
        if counts[valid] >= n_each:
            continue
        counts[valid] += 1
        model = hocbf_acc(c_d=c_d, penalties=(float(p1), float(p2)))

        def truth(z, p1=p1, b_F=b_F):
            v, gap = z[:, 1], z[:, 2]
            safe = (gap >= 10.0) & ((LEAD_SPEED - v) + p1 * (gap - 10.0) >= 0)
            return ~safe | (b_F(v, gap) >= 0)

        out.append(Candidate(f"acc_{len(out)}", "ACC braking bound", model.constraints,
                             (np.array([model.u_min]), np.array([model.u_max])),
                             fz.Region({"p": 0.0, "v": (v0, v1), "z": (z0, z1)}), "feasible", valid, truth))
    return out


def planted_suite(seed: int = 0) -> list[Candidate]:
    """The planted candidates (52 valid and 52 invalid), deterministic in ``seed``.

    Parameters
    ----------
    seed : int

    Returns
    -------
    list of Candidate
    """
    rng = np.random.default_rng(seed)
    return (_bound_family(rng, 15) + _initial_family(rng, 10) + _class_k_family(rng, 10) + _regular_family(rng, 7)
            + _acc_family(rng, 10))


def check_candidate(cand: Candidate, samples_per_leaf: int = 8, seed: int = 0, **budget) -> dict:
    """Certify a planted candidate and check the outcome against its closed form.

    Parameters
    ----------
    cand : Candidate
    samples_per_leaf : int
        Points sampled in each certified leaf (up to 20000 in all) to look for a false "certified".
    seed : int
    **budget
        Passed to :func:`feasibility.certify` (default :data:`PLANTED_BUDGET`).

    Returns
    -------
    dict
        ``status``, volume fractions, ``seconds``, ``counterexamples``, ``counterexamples_confirmed`` (the closed
        form fails there and the filter agrees), ``false_certified`` (sampled points of certified leaves where
        the closed form fails), ``certificate``.
    """
    budget = {**PLANTED_BUDGET, **budget}
    t0 = time.perf_counter()
    cert = fz.certify(cand.constraints, cand.region, cand.claim, box=cand.box, **budget)
    seconds = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    lo, hi = cert.leaf_boxes()
    leaves = np.repeat(np.flatnonzero(cert.verdict == 0), samples_per_leaf)[:20000]
    pts = lo[leaves] + (hi[leaves] - lo[leaves]) * rng.random((leaves.size, lo.shape[1]))
    false_certified = int((~cand.truth(pts)).sum()) if leaves.size else 0
    ce = cert.counterexamples
    confirmed = sum(bool(~cand.truth(c.point[None])[0]) and c.filter_agrees for c in ce)
    return {"status": cert.status, "certified": cert.certified, "refuted": cert.refuted, "unknown": cert.unknown,
            "seconds": seconds, "counterexamples": len(ce), "counterexamples_confirmed": confirmed,
            "false_certified": false_certified, "certificate": cert}


def acc_braking_range(c_a: float = 0.4, penalties=(1.0, 1.0)):
    """The HOCBF ACC with the braking bound ``c_d`` a parameter: the control normalised to ``s in [-1, 1]``.

    ``u = mid + half s`` with ``mid = (c_a - c_d) m g / 2``, ``half = (c_a + c_d) m g / 2`` (N), so the rows of
    ``s`` are those of ``u`` at every ``c_d``.

    Parameters
    ----------
    c_a : float
        Acceleration bound as a fraction of ``m g``.
    penalties : (float, float)
        ``p1, p2`` of the gap HOCBF ``b = z - 10``.

    Returns
    -------
    gap : hocbf.HOCBF
    box : ControlBox
        ``[-1, 1]``.
    """
    from hocbf.models import GRAVITY, LEAD_SPEED, MASS, drag

    p, v, z, s, c_d = (ca.SX.sym(n) for n in ("p", "v", "z", "s", "c_d"))
    mid, half = (c_a - c_d) * MASS * GRAVITY / 2, (c_a + c_d) * MASS * GRAVITY / 2
    x_dot = [v, (mid + half * s - drag(v)) / MASS, LEAD_SPEED - v]
    system = ControlAffineSystem.from_dynamics([p, v, z], [s], x_dot, params=[c_d], name="acc_braking_range")
    gap = HOCBF(system, z - 10.0, penalties=list(penalties), name="gap")
    return gap, fz.ControlBox([-1.0], [1.0], names=["s"])


def _sampled_violation(constraints, box, region, n: int = 200000) -> float:
    """Volume fraction of random points inside the safe set where the QP is infeasible (for comparison only)."""
    from feasibility._rows import CompiledRows, as_constraint_set
    from feasibility.lp import slack_margin

    cs = as_constraint_set(constraints)
    res = region.resolve(cs.system.state_names, cs.param_names)
    z = res.sample(n, 0, include_corners=False)
    ev = CompiledRows(cs).evaluate(z)
    margin, _ = slack_margin(ev["A"], ev["c"], box.u_min, box.u_max)
    return float((np.all(ev["psi"] >= 0, axis=1) & (margin < 0)).mean())


def run_acc(seconds: float) -> dict:
    """The ACC with its feasibility CBF (one and two levels) over speed, gap and ``c_d``, and the z3 cross-check."""
    from feasibility.smt import cross_check

    gap, box = acc_braking_range()
    region = fz.Region({"p": 0.0, "v": (10.0, 25.0), "z": (0.0, 120.0)}, {"c_d": (0.25, 0.4)})
    out = {"region": region}
    for depth in (1, 2):
        enl = fz.enlarge([gap], box, max_depth=depth, region=region, stop_when_conflict_free=False, n_samples=4000)
        t0 = time.perf_counter()
        cert = fz.certify(enl.constraints, region, box=box, time_limit=seconds, tolerance=0.001, refute_depth=22)
        wall = time.perf_counter() - t0
        xc = cross_check(cert, enl.constraints, max_leaves=150, timeout_ms=20000)
        out[depth] = {"certificate": cert, "seconds": wall, "z3": xc, "rows": enl.constraints.row_names,
                      "sampled_violation": _sampled_violation(enl.constraints, box, region),
                      "replay": cert.replay(enl.constraints)}
    return out


def run_unicycle(seconds: float) -> dict:
    """The unicycle of ``examples.robot_barriernet`` with its disk HOCBF at the expert's penalties."""
    from examples.robot_barriernet import EXPERT_PENALTIES, U_MAX, U_MIN, obstacle_constraints, unicycle

    system = unicycle()
    cs = obstacle_constraints(system)
    region = fz.Region({"px": (0.0, 9.0), "py": (0.0, 9.0), "theta": (-np.pi, np.pi), "v": (0.0, 2.0)},
                       {"obstacle_p1": float(EXPERT_PENALTIES[0]), "obstacle_p2": float(EXPERT_PENALTIES[1])})
    t0 = time.perf_counter()
    cert = fz.certify(cs, region, box=(U_MIN, U_MAX), time_limit=seconds, tolerance=0.005)
    return {"certificate": cert, "seconds": time.perf_counter() - t0, "region": region,
            "replay": cert.replay(cs)}


def vehicle_operating_region(episodes: int = 200, seed: int = 0, margin: float = 0.1):
    """The scenarios' operating region: the states the filtered closed loop visits near its obstacle.

    The lane-keeping LQR behind the CBF-QP filter (``examples.vehicle.expert.filtered``) drives ``episodes``
    seeded scenarios (paper protocol, 200 steps); states within 40 m of the obstacle disk are mirrored to a disk
    on the left (``d, mu, delta -> -d, -mu, -delta`` for obstacles on the right, a symmetry of the rows), and the
    bounding box of ``(s - s_c, d, mu, v, delta)``, widened by ``margin`` of each range (``d`` kept in the lane),
    is the region. Disk centres ``|d_c| in [6, 6.5]`` m follow from the obstacle offsets, the penalties from the
    dCBF network's range.

    Parameters
    ----------
    episodes, seed : int
    margin : float

    Returns
    -------
    ranges : dict
        ``{"s", "d", "mu", "v", "delta"}`` ranges (m, m, rad, m/s, rad).
    seconds : float
        Wall time of the closed loops.
    """
    from examples.vehicle.constants import LANE_THRESHOLD
    from examples.vehicle.expert.filtered import SafetyFiltered
    from examples.vehicle.expert.lqr import LaneLQR
    from examples.vehicle.sim.scenarios import sample_scenarios
    from examples.vehicle.sim.simulate import simulate

    t0 = time.perf_counter()
    sc = sample_scenarios(episodes, seed)
    traj = simulate(sc, SafetyFiltered(LaneLQR()), steps=200, check_dt=None)
    x = traj.states                                                      # (B, T + 1, 5)
    rows = []
    for t in range(x.shape[1]):
        alive = np.isfinite(x[:, t, 0])
        if not alive.any():
            continue
        s_ego = np.where(alive, x[:, t, 0], 0.0)
        disks = sc.disks(s_ego)
        s_rel, d_c = s_ego - disks.s[:, 0], disks.d[:, 0]
        near = alive & (np.abs(s_rel) <= 40.0) & ~disks.moving[:, 0]
        sign = np.where(d_c >= 0, 1.0, -1.0)
        state = x[near, t]
        rows.append(np.c_[s_rel[near], sign[near] * state[:, 1], sign[near] * state[:, 2], state[:, 3],
                          sign[near] * state[:, 4]])
    pts = np.vstack(rows)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = margin * (hi - lo)
    lo, hi = lo - pad, hi + pad
    ranges = {name: (float(a), float(b)) for name, a, b in zip(("s", "d", "mu", "v", "delta"), lo, hi)}
    ranges["d"] = (max(ranges["d"][0], -LANE_THRESHOLD), min(ranges["d"][1], LANE_THRESHOLD))
    ranges["v"] = (max(ranges["v"][0], 0.0), ranges["v"][1])
    return ranges, time.perf_counter() - t0


def vehicle_problem(ranges: dict):
    """The vehicle's obstacle and lane rows with the deployed feasibility CBF, the region over the state ranges
    ``ranges`` (as from :func:`vehicle_operating_region`) and the control box.

    Returns
    -------
    rows : hocbf.ConstraintSet
    region : feasibility.Region
    box : feasibility.ControlBox
    """
    from examples.vehicle.constants import U_MAX, U_MIN
    from examples.vehicle.feasibility_rows import vehicle_region
    from examples.vehicle.model import driving_constraints

    cs = driving_constraints()
    deployed = fz.enlarge(cs, (U_MIN, U_MAX), rows=["obs0"], max_depth=1, method="lse", lse_tolerance=1.0)
    region = vehicle_region(cs.constraints[0], s_rel=ranges["s"], d=ranges["d"], mu=ranges["mu"], v=ranges["v"],
                            delta=ranges["delta"], penalties=VEHICLE_PENALTIES)
    return deployed.constraints, region, fz.ControlBox(U_MIN, U_MAX, names=cs.system.control_names)


def run_vehicle(seconds: float, episodes: int = 200, focus: float = VEHICLE_FOCUS, batch: int = VEHICLE_BATCH
                ) -> dict:
    """The obstacle and lane rows with the deployed feasibility CBF over the operating region.

    Parameters
    ----------
    seconds : float
        Time limit of the branch and bound (s).
    episodes : int
        Closed-loop scenarios behind the operating region.
    focus : float
        Queue order (:func:`feasibility.certify`'s ``focus``).
    batch : int
        Cells per batch.
    """
    ranges, sim_seconds = vehicle_operating_region(episodes)
    rows, region, box = vehicle_problem(ranges)
    t0 = time.perf_counter()
    cert = fz.certify(rows, region, box=box, time_limit=seconds, max_cells=50_000_000,
                      refute_depth=14, batch=batch, focus=focus, workers=VEHICLE_WORKERS)
    wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    replay = cert.replay(rows)
    return {"certificate": cert, "seconds": wall, "region": region, "ranges": ranges, "sim_seconds": sim_seconds,
            "constraints": rows, "box": box, "replay": replay,
            "replay_seconds": time.perf_counter() - t1,
            "sampled_violation": _sampled_violation(rows, box, region),
            "diagnosis": unknown_diagnosis(cert, rows, box)}


def _conflicts(cert, row_names) -> list[tuple[str, int, dict]]:
    """Counterexamples grouped by the rows their Farkas multipliers use: ``(rows, count, coordinate ranges)``."""
    groups: dict[str, list] = {}
    for c in cert.counterexamples:
        y = np.asarray(c.evidence.get("farkas_y", []), dtype=float)
        key = " + ".join(n for n, v in zip(row_names, y) if v > 1e-9 * max(float(y.max(initial=0.0)), 1e-300))
        groups.setdefault(key or "?", []).append(c.point)
    out = []
    for key, pts in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        pts = np.array(pts)
        ranges = {cert.names[i]: (float(pts[:, i].min()), float(pts[:, i].max())) for i in cert.varying}
        out.append((key, len(pts), ranges))
    return out


def _fmt_ranges(ranges: dict) -> str:
    return ", ".join(f"{k} in [{a:.3g}, {b:.3g}]" for k, (a, b) in ranges.items())


def _fraction_line(cert) -> str:
    kinds = ", ".join(f"{k} {100 * v:.2f}%" for k, v in cert.stats.get("by_kind", {}).items())
    return (f"{100 * cert.certified:.2f}% certified ({kinds}), {100 * cert.refuted:.2f}% refuted, "
            f"{100 * cert.unknown:.2f}% unknown; {cert.n_leaves} leaves, {cert.stats['cells_assessed']} cells "
            f"assessed, {cert.stats['wall_s']:.1f} s ({cert.budget['stopped']})")


def _planted_table(results) -> list[str]:
    lines = ["| family | candidates (invalid / valid) | invalid refuted | counterexamples (confirmed by the closed "
             "form and the filter) | valid: max unknown | valid: refuted | false certified (sampled points) | "
             "max time (s) |", "|---|---|---|---|---|---|---|---|"]
    families = sorted({c.family for c, _ in results})
    for fam in families:
        rows = [(c, r) for c, r in results if c.family == fam]
        inv = [r for c, r in rows if not c.valid]
        val = [r for c, r in rows if c.valid]
        n_ce = sum(r["counterexamples"] for r in inv)
        n_ok = sum(r["counterexamples_confirmed"] for r in inv)
        lines.append(
            f"| {fam} | {len(inv)} / {len(val)} | {sum(r['status'] == 'refuted' for r in inv)} / {len(inv)} | "
            f"{n_ok} / {n_ce} | {100 * max((r['unknown'] for r in val), default=0):.2f}% | "
            f"{sum(r['status'] == 'refuted' for r in val)} | {sum(r['false_certified'] for c, r in rows)} | "
            f"{max(r['seconds'] for c, r in rows):.1f} |")
    return lines


def _figures(veh, acc, uni) -> list[str]:
    from feasibility.plots import plot_certificate

    made = []
    cert = veh["certificate"]
    worst = min(cert.counterexamples, key=lambda c: c.evidence.get("lp_margin", 0.0), default=None)
    at = {} if worst is None else {n: float(v) for n, v in zip(cert.names, worst.point)}
    for axes, labels in ((("s", "v"), ("s - s_c (m)", "v (m/s)")), (("s", "d"), ("s - s_c (m)", "d (m)")),
                         (("obs0_p1", "v"), ("p1 (1/s)", "v (m/s)"))):
        path = FIGURES / f"certify_vehicle_{axes[0]}_{axes[1]}.png"
        fixed = {k: v for k, v in at.items() if k not in axes and k in cert.names}
        plot_certificate(cert, axes, path, fixed=fixed, labels=labels,
                         title="vehicle: obstacle + lanes + deployed feasibility CBF, at the worst counterexample")
        made.append(path.name)
    c2 = acc[2]["certificate"]
    path = FIGURES / "certify_acc_v_z.png"
    plot_certificate(c2, ("v", "z"), path, fixed={"c_d": 0.25}, labels=("v (m/s)", "z (m)"),
                     title="ACC + 2 levels of feasibility CBFs, c_d = 0.25")
    made.append(path.name)
    cu = uni["certificate"]
    path = FIGURES / "certify_unicycle_px_py.png"
    plot_certificate(cu, ("px", "py"), path, fixed={"theta": 0.8, "v": 1.5}, labels=("px (m)", "py (m)"),
                     title="unicycle disk HOCBF, theta = 0.8 rad, v = 1.5 m/s")
    made.append(path.name)
    return made


def _explain(rows: str) -> str:
    """What a conflict between the vehicle's rows and the bounds means."""
    names = set(rows.split(" + "))
    lanes = {n for n in names if n.startswith("lane")}
    if "obs0" in names and lanes:
        return ("The disk row asks for more swerving or braking than the bounds give without breaking the "
                f"{' and '.join(sorted(lanes))} row: at high dCBF penalties the obstacle's HOCBF reacts late and "
                "hard, and the lane row forbids the swerve it needs.")
    if names == {"obs0_F1"}:
        return ("The feasibility CBF's own row needs more than the bounds: one level keeps the disk row's b_F >= 0 "
                "but not its own feasibility (a second level would protect it), at high penalties and speed just "
                "before the obstacle.")
    if "obs0_F1" in names:
        return ("The feasibility CBF's row and the lane row pull apart: keeping the disk row feasible needs a "
                "steering the lane row forbids.")
    if lanes and len(names) == len(lanes):
        return ("A lane row alone cannot be met within the steering-rate bound: at the region's edge (top speed, "
                "largest steering angle, heading out) the car cannot unsteer fast enough.")
    return "These rows conflict with the bounds there."


def _targets(planted, acc, uni, veh) -> list[str]:
    """The requirements of this verifier against what the run measured."""
    invalid = [r for c, r in planted if not c.valid]
    valid = [r for c, r in planted if c.valid]
    false_cert = sum(r["false_certified"] for _, r in planted) + sum(r["status"] == "certified" for r in invalid)
    all_refuted = all(r["status"] == "refuted" and r["counterexamples_confirmed"] == r["counterexamples"] > 0
                      for r in invalid)
    worst_unknown = max(r["unknown"] for r in valid)
    cv = veh["certificate"]
    rows = [
        ("zero false certified on >= 50 invalid candidates, each refuted with checked counterexamples",
         f"{len(invalid)} invalid: {false_cert} false certified, all refuted and confirmed: {all_refuted}",
         len(invalid) >= 50 and false_cert == 0 and all_refuted),
        ("<= 5 % unknown volume on >= 50 valid candidates",
         f"{len(valid)} valid: worst unknown {100 * worst_unknown:.2f}%", len(valid) >= 50 and worst_unknown <= 0.05),
    ]
    for depth in (1, 2):
        c = acc[depth]["certificate"]
        rows.append((f"ACC with its feasibility CBF ({depth} level{'s' if depth > 1 else ''}): >= 99 % certified "
                     "in < 60 s", f"{100 * c.certified:.2f}% in {acc[depth]['seconds']:.1f} s",
                     c.certified >= 0.99 and acc[depth]["seconds"] < 60))
    cu = uni["certificate"]
    rows.append(("unicycle with a disk: >= 99 % certified in < 60 s",
                 f"{100 * cu.certified:.2f}% in {uni['seconds']:.1f} s", cu.certified >= 0.99 and uni["seconds"] < 60))
    rows.append(("vehicle: >= 95 % certified or refuted, <= 5 % unknown, <= 10 min",
                 f"{100 * (cv.certified + cv.refuted):.2f}% certified or refuted, {100 * cv.unknown:.2f}% unknown, "
                 f"{veh['seconds']:.0f} s", cv.certified + cv.refuted >= 0.95 and cv.unknown <= 0.05
                 and veh["seconds"] <= 600))
    return ["## Requirements", "", "| requirement | measured | met |", "|---|---|---|",
            *(f"| {a} | {b} | {'yes' if ok else '**no**'} |" for a, b, ok in rows), ""]


def _vehicle_summary(veh: dict) -> list[str]:
    """The vehicle's region, verdict fractions and sampled violation (markdown list items)."""
    cv = veh["certificate"]
    return [f"- region: {cv.describe().splitlines()[1].strip()}",
            f"- result: {_fraction_line(cv)}; queue order focus = {cv.budget.get('focus', 0.0)}; "
            f"{cv.stats.get('workers', 1)} processes, batches of {cv.budget['batch']} cells",
            f"- certified or refuted: {100 * (cv.certified + cv.refuted):.2f}% of the volume; unknown "
            f"{100 * cv.unknown:.2f}%; sampled violation {100 * veh['sampled_violation']:.3f}% of the volume"]


def _vehicle_remarks(cert) -> list[str]:
    """Where the vehicle's unknown volume lies: the finest level reached per coordinate, by verdict."""
    _, lev = cert.leaf_coordinates()
    vol = cert.volumes()
    lines = ["Where the unknown volume lies: mean bisections per coordinate, volume-weighted, of the leaves of each "
             "verdict (a coordinate bisected k times is resolved to 2^-k of its range):", "",
             "| verdict | " + " | ".join(cert.names[i] for i in cert.varying) + " |",
             "|---|" + "---|" * cert.varying.size]
    for code, name in enumerate(("certified", "refuted", "unknown")):
        sel = cert.verdict == code
        if sel.any():
            mean = (lev[sel][:, cert.varying] * vol[sel, None]).sum(axis=0) / vol[sel].sum()
            lines.append(f"| {name} | " + " | ".join(f"{m:.1f}" for m in mean) + " |")
    return lines


def unknown_diagnosis(cert, constraints, box, leaves: int = 400, samples: int = 64, seed: int = 0) -> dict:
    """Why the unknown leaves of a ``"feasible"`` certificate are unknown, measured on a volume-weighted sample.

    Each sampled leaf is assessed again (as the branch and bound would): ``budget`` is the share the assessment
    now certifies (cells the budget never reached); on the others, each row's lower bound at the picked witness
    (box-normalised: 1 is the whole control authority over the box) tells how far the enclosures are from a proof,
    and ``samples`` random points plus the leaf's corners (of its varying coordinates) tell what the truth looks
    like there (floating point, not proofs).

    Parameters
    ----------
    cert : feasibility.Certificate
    constraints : hocbf.ConstraintSet
        The certificate's rows.
    box : feasibility.ControlBox
    leaves, samples, seed : int

    Returns
    -------
    dict
        ``budget`` (fraction), ``failing`` (row -> fraction of the assessed leaves where its bound is < 0),
        ``shortfall`` (quantiles 10/25/50/75/90 % of the worst normalised bound), ``refutable`` (a sample in the safe
        set with no control), ``outside`` (no sample in the safe set), ``fixed_control`` (one control meets every
        row at every sample in the safe set), ``margin`` (median normalised LP margin of that control).
    """
    from scipy.optimize import linprog

    from feasibility.certificate import UNKNOWN
    from feasibility.claims import _row_weights, build_claim
    from feasibility.lp import slack_margin

    unknown = np.flatnonzero(cert.verdict == UNKNOWN)
    if not unknown.size:
        return {}
    lo_all, hi_all = cert.leaf_boxes()
    vol = cert.volumes()[unknown]
    rng = np.random.default_rng(seed)
    pick = unknown[rng.choice(unknown.size, size=min(leaves, unknown.size), replace=False, p=vol / vol.sum())]
    lo, hi = lo_all[pick], hi_all[pick]
    claim = build_claim("feasible", constraints, box, cert.names, cert.lo, cert.hi, cert.options)
    a = claim.assess(lo, hi)
    rest = np.flatnonzero(~a.certified)
    missing = np.full((a.certified.size, claim.rows.n_rows), np.nan)       # cells the centred form never reached
    bounds, weights = a.aux.get("bounds", missing)[rest], a.aux.get("weights", missing)[rest]
    reached = np.all(np.isfinite(weights), axis=1)
    bounds, weights, rest = bounds[reached], weights[reached], rest[reached]
    worst = np.min(np.where(np.isnan(bounds), -np.inf, bounds * weights), axis=1)
    refutable = outside = fixed = 0
    margins = []
    corners = np.array(list(itertools.product((0.0, 1.0), repeat=cert.varying.size)))      # (2^k, k)
    for b in rest:
        z = lo[b] + (hi[b] - lo[b]) * rng.random((samples + corners.shape[0], lo.shape[1]))
        z[samples:, cert.varying] = lo[b, cert.varying] + (hi[b] - lo[b])[cert.varying] * corners
        ev = claim.rows.evaluate(z)
        inside = np.all(ev["psi"] >= 0, axis=1)
        if not inside.any():
            outside += 1
            continue
        A, c = ev["A"][inside], ev["c"][inside]
        w = _row_weights(A, c, box.half_width)
        lp_a, lp_c = (w[..., None] * A).reshape(-1, A.shape[2]), (w * c).reshape(-1)
        point, _ = slack_margin(A, c, box.u_min, box.u_max, w)
        refutable += bool(np.any(point < 0))
        res = linprog(np.r_[np.zeros(A.shape[2]), -1.0], A_ub=np.c_[-lp_a, np.ones(lp_c.size)], b_ub=lp_c,
                      bounds=[*zip(box.u_min, box.u_max), (None, None)], method="highs")
        if res.status == 0 and -res.fun >= 0:
            fixed += 1
            margins.append(-res.fun)
    n = max(rest.size, 1)
    return {"leaves": int(pick.size), "budget": float(a.certified.mean()),
            "failing": {name: float(np.mean(~(bounds[:, r] >= 0))) if rest.size else float("nan")
                        for r, name in enumerate(claim.cs.row_names)},
            "shortfall": np.quantile(worst, [0.1, 0.25, 0.5, 0.75, 0.9]).tolist() if rest.size else [],
            "refutable": refutable / n, "outside": outside / n, "fixed_control": fixed / n,
            "margin": float(np.median(margins)) if margins else float("nan")}


def _diagnosis_lines(diag: dict) -> list[str]:
    """The unknown-volume diagnosis as markdown."""
    if not diag:
        return []
    failing = ", ".join(f"{name} {100 * f:.0f} %" for name, f in diag["failing"].items())
    q = ", ".join(f"{v:.2f}" for v in diag["shortfall"])
    lines = [f"Why the unknown leaves are unknown (`benchmarks.certify.unknown_diagnosis`, {diag['leaves']} leaves "
             "sampled by volume, each assessed again, 64 random points and every corner each: a row that varies "
             "monotonically is lowest at a corner, which random points in 8 dimensions rarely come near):", "",
             f"- {100 * diag['budget']:.0f} % are certified by a new assessment: the budget ended before them;",
             f"- on the others, rows whose lower bound at the picked witness is negative: {failing}; the worst row's "
             f"box-normalised bound (1 = the whole control authority over the box), quantiles 10/25/50/75/90 %: {q}",
             f"- the truth at the samples: in {100 * diag['fixed_control']:.0f} % one control meets every row at "
             f"every sample in the safe set (median normalised margin {diag['margin']:.2f}); "
             f"{100 * diag['refutable']:.1f} % hold a sample in the safe set with no control (refutable, the search "
             f"did not find it); {100 * diag['outside']:.0f} % have no sample in the safe set."]
    if diag["fixed_control"] >= 0.5:
        lines.append("- So most of the unknown volume is feasible with margin: its enclosures over-estimate the rows' "
                     "variation over cells this wide (8 varying coordinates) by more than the margin the control "
                     "leaves; they shrink with bisection, so the budget (cells per second) decides how much of it is "
                     "resolved.")
    return lines


def _save(certs: dict) -> list[str]:
    """Write the certificates to ``out/certify`` (not committed: they are reproduced by this command)."""
    folder = RESULTS.parents[3] / "out" / "certify"
    return [str(c.to_json(folder / f"{name}.json").relative_to(RESULTS.parents[3])) for name, c in certs.items()]


def report(planted, acc, uni, veh, figures, info: dict, wall: float, saved=()) -> str:
    """The results file (markdown): ``info`` from :func:`hocbf._provenance.run_info` at the start of the run,
    ``saved`` the certificate files the run wrote."""
    invalid = [r for c, r in planted if not c.valid]
    valid = [r for c, r in planted if c.valid]
    lines = ["# Sound region verification (feasibility.certify)", "", *markdown_lines(info),
             f"- wall time of the whole run: {wall:.0f} s on the 2 shared cores (the load average above is the "
             "machine's when the run started; other jobs ran beside it)", "",
             "Every verdict below comes from `feasibility.certify` (branch and bound on outward-rounded natural and "
             "centred interval enclosures, the latter expanded at the cell's centre and at its optimal point, see "
             "`docs/verification.md`): a **certified** cell is proved by interval "
             "bounds only; a **refuted** cell holds a counterexample proved at that point (interval Farkas bound "
             "or interval values) and checked with the rows and the safety filter; **unknown** cells ran out of "
             "budget. Refuted cells are bisected until they are 2^-refute_depth of the region, so the refuted "
             "volume over-covers the set where the claim fails by the cells along its edge; the sampled "
             "violation (random points, for comparison only) is given next to it.", "",
             "## Planted suites", "",
             f"{len(invalid)} invalid and {len(valid)} valid candidates with closed-form truth "
             f"(`benchmarks.certify.planted_suite(seed=0)`), budget {PLANTED_BUDGET}:", "",
             *_planted_table(planted), "",
             f"Invalid candidates certified: {sum(r['status'] == 'certified' for r in invalid)}; invalid candidates "
             f"without a confirmed counterexample: "
             f"{sum(not (r['counterexamples_confirmed'] == r['counterexamples'] > 0) for r in invalid)}; valid "
             f"candidates with more than 5 % unknown: {sum(r['unknown'] > 0.05 for r in valid)}. False certified: "
             "points sampled in certified leaves (8 per leaf) where the closed form says the claim fails.", ""]
    a1, a2 = acc[1], acc[2]
    lines += _targets(planted, acc, uni, veh)
    lines += ["## ACC with its feasibility CBF, c_d as a parameter", "",
              f"Region {acc['region']!r}; control normalised to s in [-1, 1] "
              "(`benchmarks.certify.acc_braking_range`), gap HOCBF b = z - 10, p1 = p2 = 1, feasibility CBFs from "
              "`feasibility.enlarge` (corner form, k_F = 1).", "",
              "| rows | certificate | sampled violation | z3 cross-check (leaves agree / checked, unknown) |",
              "|---|---|---|---|"]
    for depth, a in ((1, a1), (2, a2)):
        z = a["z3"]
        levels = f"{depth} level{'s' if depth > 1 else ''}"
        lines.append(f"| {list(a['rows'])} ({levels}) | {_fraction_line(a['certificate'])} "
                     f"| {100 * a['sampled_violation']:.3f}% | {z['agree']} / {z['checked']}, {z['unknown']} unknown, "
                     f"{len(z['disagreements'])} disagreements |")
    lines += ["", "With one level the QP is infeasible on a thin band at high speed and small b_F (the feasibility "
              "CBF's own row needs more braking than c_d m g); a second level removes most of it. Replay of both "
              f"certificates: {a1['replay']['certified_leaves']} and {a2['replay']['certified_leaves']} certified "
              "leaves re-proved from their witnesses, every counterexample re-checked.", ""]
    cu = uni["certificate"]
    lines += ["## Unicycle with a disk", "", f"`examples.robot_barriernet` disk HOCBF at the expert's penalties over "
              f"{uni['region']!r}, |omega| <= 3, |a| <= 2: {_fraction_line(cu)}; replay re-proved "
              f"{uni['replay']['certified_leaves']} certified leaves.", ""]
    cv = veh["certificate"]
    lines += ["## Vehicle: obstacle + lanes + the deployed feasibility CBF", "",
              "Rows `examples.vehicle.model.driving_constraints()` (obstacle disk with dCBF penalties, two lanes) "
              "plus the obstacle row's feasibility CBF as deployed (`feasibility.enlarge(..., method='lse', "
              "lse_tolerance=1.0)`), |a| <= 7 m/s^2, |omega| <= 1 rad/s. Operating region: the bounding box "
              f"(+10 %) of the states the filtered closed loop visits within 40 m of its obstacle in 200 seeded "
              f"scenarios (`benchmarks.certify.vehicle_operating_region`, {veh['sim_seconds']:.0f} s), disk centre "
              f"d_c in [6, 6.5] m, dCBF penalties p1, p2 in {list(VEHICLE_PENALTIES)}:", "",
              *_vehicle_summary(veh), "",
              "Refuted regions, by the rows the Farkas multipliers combine (each counterexample is a state where no "
              "control of the box meets those rows; the filter reports the QP infeasible there):", ""]
    for key, count, ranges in _conflicts(cv, veh["constraints"].row_names)[:6]:
        lines.append(f"- **{key}** with the bounds: {count} counterexamples, {_fmt_ranges(ranges)}. "
                     + _explain(key))
    disagree = [c for c in cv.counterexamples if not c.filter_agrees]
    lines += ["", f"Counterexamples where the filter disagrees: {len(disagree)}. Replay re-proved "
              f"{veh['replay']['certified_leaves']} certified leaves and re-checked "
              f"{veh['replay']['counterexamples']} counterexamples in {veh['replay_seconds']:.0f} s.", "",
              *_vehicle_remarks(cv), "", *_diagnosis_lines(veh.get("diagnosis", {})), "", "## Figures", ""]
    lines += [f"- `{name}`" for name in figures]
    if saved:
        lines += ["", "Certificates (JSON, replayable with `feasibility.Certificate.from_json(path).replay(rows)`) "
                  "were written to " + ", ".join(f"`{p}`" for p in saved) + " (not committed; this command "
                  "reproduces them)."]
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run every benchmark of this module and write :data:`RESULTS`; returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle-seconds", type=float, default=580.0,
                        help="time budget of the vehicle's branch and bound (s; the last batch, a few seconds, may "
                             "run over, building the certificate takes under a second)")
    parser.add_argument("--seconds", type=float, default=60.0, help="time budget of the ACC and the unicycle (s)")
    parser.add_argument("--no-write", action="store_true", help="print only, do not write the results file")
    parser.add_argument("--vehicle-only", action="store_true",
                        help="run only the vehicle case and print its result (writes nothing)")
    parser.add_argument("--vehicle-focus", type=float, default=VEHICLE_FOCUS,
                        help="queue order of the vehicle's branch and bound (0: breadth first)")
    parser.add_argument("--vehicle-batch", type=int, default=VEHICLE_BATCH, help="cells per batch of the vehicle")
    args = parser.parse_args(argv)
    if args.vehicle_only:
        veh = run_vehicle(args.vehicle_seconds, focus=args.vehicle_focus, batch=args.vehicle_batch)
        print("\n".join(_vehicle_summary(veh) + _diagnosis_lines(veh["diagnosis"])))
        return 0
    t0 = time.perf_counter()
    info = run_info(command_line("python -m benchmarks.certify", argv),
                    packages=("numpy", "scipy", "casadi", "z3-solver"))
    planted = [(c, check_candidate(c)) for c in planted_suite(0)]
    print("planted suites done", time.perf_counter() - t0)
    acc = run_acc(args.seconds)
    uni = run_unicycle(args.seconds)
    print("ACC and unicycle done", time.perf_counter() - t0)
    veh = run_vehicle(args.vehicle_seconds, focus=args.vehicle_focus, batch=args.vehicle_batch)
    print("vehicle done", time.perf_counter() - t0)
    figures, saved = [], []
    if not args.no_write:
        figures = _figures(veh, acc, uni)
        saved = _save({"acc_1_level": acc[1]["certificate"], "acc_2_levels": acc[2]["certificate"],
                       "unicycle": uni["certificate"], "vehicle": veh["certificate"]})
    text = report(planted, acc, uni, veh, figures, info, time.perf_counter() - t0, saved)
    print(text)
    if not args.no_write:
        RESULTS.write_text(text)
        print(f"written to {RESULTS}")
    return 0


if __name__ == "__main__":
    main()
