"""Certification on several processes: the same certificate as one process, worker failures surface as errors."""

import importlib
import os
import warnings

import numpy as np
import pytest

import feasibility as fz
from feasibility._parallel import MESSAGES, ParallelAssess, fork_available
from feasibility.claims import Assessment, build_claim
from hocbf.models import hocbf_acc

certify_module = importlib.import_module("feasibility.certify")   # the module, not the function of that name
parallel_module = importlib.import_module("feasibility._parallel")
ACC_REGION = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)})
needs_fork = pytest.mark.skipif(not fork_available(), reason="forked worker processes need the fork start method")


@pytest.fixture(scope="module")
def acc():
    model = hocbf_acc(c_d=0.3)
    return model.constraints, fz.ControlBox([model.u_min], [model.u_max])


def _cells(n, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.c_[np.zeros(n), rng.uniform(0, 27, n), rng.uniform(0, 108, n)]
    return lo, lo + np.c_[np.zeros(n), rng.uniform(0.5, 3, n), rng.uniform(1, 12, n)]


def _assert_same(a: Assessment, b: Assessment):
    for field in ("certified", "kind", "index", "data", "score"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert a.aux.keys() == b.aux.keys()
    for key in a.aux:
        if key == "grad":
            for x, y in zip(a.aux[key], b.aux[key]):
                np.testing.assert_array_equal(x, y, err_msg=key)
        else:
            np.testing.assert_array_equal(a.aux[key], b.aux[key], err_msg=key)


def test_assessments_of_slices_join_into_the_assessment_of_the_batch(acc):
    """Cells are assessed independently, so the joined slices equal the whole batch, aux included (the sparse
    gradient's cell indices moved to the joined batch)."""
    rows, box = acc
    res = ACC_REGION.resolve(rows.system.state_names, rows.param_names)
    claim = build_claim("feasible", rows, box, res.names, res.lo, res.hi, {"scope": "safe"})
    lo, hi = _cells(300)
    whole = claim.assess(lo, hi)
    assert whole.certified.any() and not whole.certified.all() and whole.aux["grad"][0].size > 10
    cuts = [slice(0, 7), slice(7, 160), slice(160, 300)]
    _assert_same(Assessment.concatenate([claim.assess(lo[c], hi[c]) for c in cuts]), whole)


@needs_fork
def test_workers_find_the_counterexamples_one_process_finds(acc):
    """The counterexample search runs in the workers too, on each slice's own random numbers: the same points."""
    rows, box = acc
    res = ACC_REGION.resolve(rows.system.state_names, rows.param_names)
    claim = build_claim("feasible", rows, box, res.names, res.lo, res.hi, {"scope": "safe"})
    lo, hi = _cells(300)
    uniform = np.random.default_rng(1).random((300, 6, 3))
    a1, found1 = claim.examine(lo, hi, uniform)
    with ParallelAssess(claim, 2) as examine:
        a2, found2 = examine(lo, hi, uniform)
    _assert_same(a1, a2)
    points = [None if c is None else c.point.tolist() for c in found1]
    assert sum(p is not None for p in points) > 5
    assert points == [None if c is None else c.point.tolist() for c in found2]
    assert all(found1[i] is None for i in np.flatnonzero(a1.certified))


def test_a_key_one_slice_lacks_is_nan_on_its_cells():
    a = Assessment.empty(2, 3, 1)
    b = Assessment.empty(3, 3, 1)
    b.aux["bounds"] = np.ones((3, 4))
    joined = Assessment.concatenate([a, b])
    assert joined.aux["bounds"].shape == (5, 4)
    assert np.isnan(joined.aux["bounds"][:2]).all() and (joined.aux["bounds"][2:] == 1).all()


@needs_fork
def test_two_workers_give_the_certificate_of_one_process(acc):
    """Under a cell budget (not a time limit) the search is the same: tree, verdicts, witnesses, counterexamples."""
    rows, box = acc
    kw = {"box": box, "max_cells": 1500, "batch": 64, "time_limit": 600.0, "refute_depth": 16}
    one = fz.certify(rows, ACC_REGION, **kw)
    two = fz.certify(rows, ACC_REGION, workers=2, **kw)
    assert one.stats["workers"] == 1 and two.stats["workers"] == 2
    assert one.refuted > 0 and one.certified > 0.5 and one.unknown > 0 and one.stats["cells_assessed"] > 1400
    for field in ("tree", "verdict", "kind", "index"):
        np.testing.assert_array_equal(getattr(one, field), getattr(two, field), err_msg=field)
    for x, y in zip(one.witness, two.witness):
        np.testing.assert_array_equal(x, y)
    assert [c.point.tolist() for c in one.counterexamples] == [c.point.tolist() for c in two.counterexamples]
    assert two.replay(rows)["certified_leaves"] == int((two.verdict == 0).sum())


class _Claim:
    """A stand-in claim: fails (raises, or ends its process) on cells whose first lower edge is >= 0.5."""

    def __init__(self, how):
        self.how = how

    def assess(self, lo, hi):
        if lo[0, 0] >= 0.5:
            if self.how == "exit":
                os._exit(3)
            raise ZeroDivisionError("assessment failed on purpose")
        out = Assessment.empty(lo.shape[0], lo.shape[1], 1)
        out.certified[:] = True
        return out

    def examine(self, lo, hi, uniform):
        return self.assess(lo, hi), [None] * lo.shape[0]


def _batch(n=8):
    lo = np.c_[np.linspace(0.0, 1.0, n), np.zeros(n)]
    return lo, lo + 0.1, np.zeros((n, 1, 2))


@needs_fork
def test_a_worker_that_raises_reports_its_traceback():
    lo, hi, uniform = _batch()
    with ParallelAssess(_Claim("raise"), 2) as assess:
        assert assess.workers == 2
        assert assess(lo[:4], hi[:4], uniform[:4])[0].certified.all()      # both halves below 0.5: served
    with ParallelAssess(_Claim("raise"), 2) as assess, pytest.raises(RuntimeError) as info:
        assess(lo, hi, uniform)                 # a first call, in equal halves: the worker's starts at 4/7
    assert "a certification worker failed" in str(info.value) and "ZeroDivisionError" in str(info.value)


@needs_fork
def test_after_a_failure_the_workers_are_stopped_and_no_stale_reply_is_read():
    """Three workers, the middle slice fails: the last slice's reply is never read as the next call's."""

    class Scored(_Claim):
        def assess(self, lo, hi):
            out = super().assess(lo, hi)
            out.score[:, 0] = lo[:, 0]
            return out

    lo = np.c_[np.array([0.0, 0.1, 0.6, 0.7, 0.2, 0.3]), np.zeros(6)]
    uniform = np.zeros((6, 1, 2))
    assess = ParallelAssess(Scored("raise"), 3)
    with pytest.raises(RuntimeError):
        assess(lo, lo + 0.1, uniform)                   # slices [0, 0.1], [0.6, 0.7] (fails), [0.2, 0.3]
    assert assess.workers == 1
    fresh = np.c_[np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06]), np.zeros(6)]
    np.testing.assert_array_equal(assess(fresh, fresh + 0.1, uniform)[0].score[:, 0], fresh[:, 0])
    assess.close()


@needs_fork
def test_a_worker_that_dies_is_an_error_not_a_hang():
    lo, hi, uniform = _batch()
    with ParallelAssess(_Claim("exit"), 2) as assess, pytest.raises(RuntimeError) as info:
        assess(lo, hi, uniform)
    assert str(info.value) == MESSAGES["died"].format(code=3)


def test_one_worker_assesses_in_this_process():
    lo, hi, uniform = _batch()
    with ParallelAssess(_Claim("raise"), 1) as assess:
        assert assess.workers == 1 and assess(lo, hi, uniform)[0].certified.all()   # the whole batch: first cell < 0.5
        with pytest.raises(ZeroDivisionError):
            assess(lo[4:], hi[4:], uniform[4:])


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_workers_is_checked(acc, bad):
    rows, box = acc
    with pytest.raises(ValueError) as info:
        fz.certify(rows, ACC_REGION, box=box, workers=bad)
    assert str(info.value) == certify_module.MESSAGES["positive_int"].format(name="workers", got=bad)


def test_without_fork_certify_warns_and_uses_one_process(acc, monkeypatch):
    rows, box = acc
    monkeypatch.setattr(parallel_module, "fork_available", lambda: False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cert = fz.certify(rows, ACC_REGION, box=box, workers=2, max_cells=200)
    assert cert.stats["workers"] == 1
    assert [str(w.message) for w in caught if w.category is RuntimeWarning] == [
        MESSAGES["no_fork"].format(workers=2)]
