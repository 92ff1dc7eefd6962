"""The queue order (``focus``) and the skipped monotonicity test on the examples' rows: the unicycle's disk and the
vehicle's obstacle, lanes and deployed feasibility CBF."""

import numpy as np
import pytest

import feasibility as fz


@pytest.fixture(scope="module")
def unicycle_runs():
    from examples.robot_barriernet import EXPERT_PENALTIES, U_MAX, U_MIN, obstacle_constraints, unicycle

    cs = obstacle_constraints(unicycle())
    region = fz.Region({"px": (0.0, 9.0), "py": (0.0, 9.0), "theta": (-np.pi, np.pi), "v": (0.0, 2.0)},
                       {"obstacle_p1": float(EXPERT_PENALTIES[0]), "obstacle_p2": float(EXPERT_PENALTIES[1])})
    return cs, {f: fz.certify(cs, region, box=(U_MIN, U_MAX), max_cells=4000, batch=64, time_limit=120, focus=f)
                for f in (0.0, 1.0)}


def test_focus_decides_more_volume_on_the_same_cell_budget_and_stays_sound(unicycle_runs):
    """On the unicycle's disk with 4000 cells, refining first the cells closest to being decided certifies more
    of the volume than breadth first (measured: 73 % against 71 %), and every certified leaf replays."""
    cs, certs = unicycle_runs
    bfs, foc = certs[0.0], certs[1.0]
    assert foc.budget["focus"] == 1.0 and bfs.budget["focus"] == 0.0
    assert foc.stats["cells_assessed"] == bfs.stats["cells_assessed"] <= 4000
    assert foc.certified > bfs.certified + 0.01
    report = foc.replay(cs)
    assert report["certified_leaves"] == int(np.sum(foc.verdict == 0))


def test_the_monotonicity_test_is_skipped_only_where_it_cannot_decide(monkeypatch):
    """On the vehicle's rows (obstacle, lanes, deployed feasibility CBF) the face test decides cells; skipping it
    on cells with a row far below 0 (FACE_REACH) keeps nearly all of them (the interval-linearised LP's control
    moves with the first candidate's bounds, so the sets differ slightly), and replay (which tries every row)
    re-proves every cell each setting certifies."""
    import feasibility.claims as claims_module
    from examples.vehicle.constants import U_MAX, U_MIN
    from examples.vehicle.feasibility_rows import vehicle_region
    from examples.vehicle.model import driving_constraints
    from feasibility.claims import build_claim

    cs = driving_constraints()
    rows = fz.enlarge(cs, (U_MIN, U_MAX), rows=["obs0"], max_depth=1, method="lse", lse_tolerance=1.0).constraints
    region = vehicle_region(cs.constraints[0], s_rel=(-31.5, 46.5), d=(-2.0, 1.3), mu=(-0.33, 0.27), v=(0.5, 7.0),
                            delta=(-0.34, 0.46), penalties=(0.2, 4.0))
    res = region.resolve(rows.system.state_names, rows.param_names)
    claim = build_claim("feasible", rows, fz.ControlBox(U_MIN, U_MAX), res.names, res.lo, res.hi, {"scope": "safe"})
    rng = np.random.default_rng(2)
    width = (res.hi - res.lo) * 2.0 ** -rng.integers(2, 5, (1500, res.lo.size))
    lo = res.lo + (res.hi - res.lo - width) * rng.random((1500, res.lo.size))
    hi = np.where(res.hi > res.lo, lo + width, lo)
    got, default = {}, claims_module.FACE_REACH
    for reach in (np.inf, default, 0.0):
        monkeypatch.setattr(claims_module, "FACE_REACH", reach)
        got[reach] = claim.assess(lo, hi)
    everywhere, skipped, never = got[np.inf].certified, got[default].certified, got[0.0].certified
    # the face test still decides cells the other forms leave (15 of 1500 here: the centred form at the optimal
    # expansion point now certifies most of the cells it used to add)
    assert everywhere.sum() - never.sum() >= 10
    assert skipped.sum() >= 0.95 * everywhere.sum()
    for a in got.values():
        c = np.flatnonzero(a.certified)
        assert np.all(claim.recheck(lo[c], hi[c], a.kind[c], a.index[c], a.data[c]))
