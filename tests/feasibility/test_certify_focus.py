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
