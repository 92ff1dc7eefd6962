"""The branch and bound's queue order (``focus``): cells closest to being decided first, verdicts still proved."""

import numpy as np
import pytest

import feasibility as fz
from feasibility.bnb import MAX_SHRINK_LEVELS, _focus_levels, _Queue
from feasibility.certify import MESSAGES
from hocbf.models import hocbf_acc

ACC_REGION = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)})


def _chunk(levels, cex=None):
    """Cells of a 2-coordinate region at the given total levels (all on the first coordinate)."""
    lev = np.array([[k, 0] for k in levels], dtype=np.int64)
    ids = np.arange(len(levels), dtype=np.int64)
    cex = np.full(len(levels), -1, np.int64) if cex is None else np.asarray(cex, dtype=np.int64)
    return ids, np.zeros_like(lev), lev, cex


def test_queue_takes_the_smallest_keys_first_in_order_and_tracks_the_open_volume():
    q = _Queue(np.array([[True, True]]))
    ids, idx, lev, cex = _chunk([1, 1, 2, 2], cex=[-1, -1, -1, 5])
    q.append((ids, idx, lev, cex), np.array([7, 3, 3, 9]))
    q.append((ids + 10, idx, lev, cex), np.array([3, 3, 3, 3]))
    # open volume: counterexample holders are not open; 2^-1 + 2^-1 + 2^-2 per chunk
    assert q.open_volume == pytest.approx(2 * (0.5 + 0.5 + 0.25))
    got = q.take(3)[0].tolist()
    assert got == [1, 2, 10]                           # key 3, first in first out across chunks
    assert q.open_volume == pytest.approx(2.5 - (0.5 + 0.25 + 0.5))
    assert q.take(100)[0].tolist() == [11, 12, 13, 0, 3]   # the rest of key 3, then 7, then 9
    assert not q and q.open_volume == 0.0


def test_focus_levels_follow_the_shrink_factor():
    shrink = np.array([1.0, 0.5, 2.0, 8.0, 3.0, np.inf, np.nan, 2.0**40])
    sel = np.arange(shrink.size)
    # floor(focus * log2(shrink)), at least 0, capped at focus * MAX_SHRINK_LEVELS; unknown (NaN) = the cap
    cap = int(2 * MAX_SHRINK_LEVELS)
    assert cap == 4
    assert _focus_levels(shrink, sel, 2.0).tolist() == [0, 0, 2, 4, 3, cap, cap, cap]    # log2 3 = 1.58: 3
    assert _focus_levels(shrink, sel[2:5], 1.5).tolist() == [1, 3, 2]
    assert _focus_levels(shrink, sel, 0.0).tolist() == [0] * shrink.size
    assert _focus_levels(None, sel, 2.0).tolist() == [0] * shrink.size


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), True, "3"])
def test_focus_is_checked(bad):
    model = hocbf_acc()
    with pytest.raises(ValueError) as info:
        fz.certify(model.constraints, ACC_REGION, box=([model.u_min], [model.u_max]), focus=bad)
    assert str(info.value) == MESSAGES["focus"].format(got=bad)


def test_assessment_estimates_how_much_each_open_cell_must_shrink():
    """``aux["shrink"]`` of a cell the centred stage assessed: 1 where it certified a control, > 1 on open cells,
    and by hand on a one-row cell: ``(v - b) / v`` with ``v`` the row at the centre and ``b`` its lower bound."""
    from feasibility.claims import CONTROL, build_claim

    model = hocbf_acc(c_d=0.3)
    box = fz.ControlBox([model.u_min], [model.u_max])
    res = ACC_REGION.resolve(model.constraints.system.state_names, model.constraints.param_names)
    claim = build_claim("feasible", model.constraints, box, res.names, res.lo, res.hi, {"scope": "safe"})
    rng = np.random.default_rng(0)
    lo = np.c_[np.zeros(400), rng.uniform(0, 27, 400), rng.uniform(0, 108, 400)]
    hi = lo + np.c_[np.zeros(400), rng.uniform(0.5, 3, 400), rng.uniform(1, 12, 400)]
    a = claim.assess(lo, hi)
    shrink = a.aux["shrink"]
    scored = ~np.isnan(shrink)
    assert np.all(shrink[a.certified & scored & (a.kind == CONTROL)] == 1.0)
    assert np.all(shrink[~a.certified & scored] > 1.0)
    assert (~a.certified & scored).sum() > 10 and (a.certified & scored).sum() >= 3
    # by hand on a row: value 2 at the centre, lower bound -1, so its enclosure must shrink by (2 + 1) / 2; psi -1
    # at the centre with upper bound 4 over the cell: by (4 + 1) / 1 (the other psi, 1 > 0, cannot help); the
    # smaller decides
    E = {"pt_A": (np.zeros((1, 1, 1)),) * 2, "pt_c": (np.array([[2.0]]),) * 2, "pt_psi": (np.array([[-1.0, 1.0]]),) * 2}
    claim.P = 2
    got = claim._shrink(E, np.zeros((1, 1)), np.zeros((1, 1, 2)), np.array([[-1.0]]), np.array([[4.0, 2.0]]))
    assert got.tolist() == [1.5]
    got = claim._shrink(E, np.zeros((1, 1)), np.zeros((1, 1, 2)), np.array([[-9.0]]), np.array([[4.0, 2.0]]))
    assert got.tolist() == [5.0]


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
    assert never.sum() < 0.92 * everywhere.sum()                     # the face test decides cells here
    assert skipped.sum() >= 0.95 * everywhere.sum()
    for a in got.values():
        c = np.flatnonzero(a.certified)
        assert np.all(claim.recheck(lo[c], hi[c], a.kind[c], a.index[c], a.data[c]))
