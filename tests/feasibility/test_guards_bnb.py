"""The branch and bound's stopping rules: tolerance 0 decides every cell, the reason names the budget that stopped."""

import types

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
import feasibility.bnb as bnb
from hocbf import HOCBF, ControlAffineSystem
from tests.feasibility._lines import LINE_REGION, line_row


@pytest.fixture(scope="module")
def far():
    """b = 1 - 2^-20 - x on the single integrator x' = u: C_1 misses only (1 - 2^-20, 1]."""
    return line_row(lambda x: 1.0 - 2.0**-20 - x, "far")


def test_tolerance_zero_decides_every_cell_even_when_only_counterexample_cells_are_queued(far):
    """One cell per batch: after the root, the open left half is taken first and certified, leaving only the right
    half (it holds the counterexample x = 1) in the queue, with no open volume. Tolerance 0 must still bisect it
    down to the refute depth: the refuted leaf is [1 - 2^-4, 1]."""
    cert = fz.certify(far, LINE_REGION, "initial", divisions=1, batch=1, refute_depth=4, tolerance=0.0)
    assert cert.budget["stopped"] == "every cell decided"
    assert cert.refuted == 2.0**-4 and cert.certified == 1.0 - 2.0**-4 and cert.unknown == 0.0
    lo, hi = cert.leaf_boxes()
    assert [lo[cert.verdict == 1, 0].tolist(), hi[cert.verdict == 1, 0].tolist()] == [[1.0 - 2.0**-4], [1.0]]


def test_a_cell_budget_stop_is_not_reported_as_the_time_limit(far, monkeypatch):
    """A clock standing exactly at the time limit has not passed it: the search goes on until the cell budget
    stops it, and says so."""
    ticks = iter([0.0])
    clock = types.SimpleNamespace(perf_counter=lambda: next(ticks, 2.0))
    monkeypatch.setattr(bnb, "time", clock)
    cert = fz.certify(far, LINE_REGION, "initial", divisions=1, max_cells=2, time_limit=2.0)
    assert cert.budget["stopped"] == "cell budget"
    assert cert.stats["cells_assessed"] == 1          # the root; its two halves would pass the budget of 2


def test_a_clock_past_the_limit_stops_the_search_on_time(far, monkeypatch):
    ticks = iter([0.0])
    clock = types.SimpleNamespace(perf_counter=lambda: next(ticks, 2.5))
    monkeypatch.setattr(bnb, "time", clock)
    cert = fz.certify(far, LINE_REGION, "initial", divisions=1, time_limit=2.0)
    assert cert.budget["stopped"] == "time limit"
    assert cert.stats["cells_assessed"] == 0 and cert.unknown == 1.0


def test_an_open_cell_is_bisected_along_the_coordinate_its_claim_depends_on():
    """psi = x^2 - x + 0.6 >= 0.35 on [0, 1]^2 of (y, x), y irrelevant: the root is undecided (centred bounds
    [-0.15, 0.85]), no point refutes it, and it is bisected along x, not along y (listed first, as wide): the halves'
    centred bounds [0.1625, 0.6625] prove both. Three cells, two leaves spanning the whole y range."""
    y, x, u = ca.SX.sym("y"), ca.SX.sym("x"), ca.SX.sym("u")
    plane = ControlAffineSystem.from_dynamics([y, x], [u], [0 * y, u], name="plane")
    row = HOCBF(plane, x * x - x + 0.6, penalties=1.0, name="bowl")
    cert = fz.certify(row, fz.Region({"y": (0.0, 1.0), "x": (0.0, 1.0)}), "initial", divisions=1)
    assert cert.holds and cert.stats["cells_assessed"] == 3
    lo, hi = cert.leaf_boxes()
    assert lo.tolist() == [[0.0, 0.0], [0.0, 0.5]] and hi.tolist() == [[1.0, 0.5], [1.0, 1.0]]


def test_the_tree_code_is_the_pre_order_walk_and_the_depths_are_the_decoded_levels():
    """The vectorised encoding against a plain pre-order walk of random trees, and the leaf depths against the
    levels the certificate decodes from the code (along the varying axes only, as its volumes)."""
    from feasibility.bnb import _Nodes
    from feasibility.certificate import LEAF, decode_tree

    rng = np.random.default_rng(0)
    nodes, open_ = _Nodes(), np.zeros(1, np.int64)
    for _ in range(14):
        take = open_[rng.random(open_.size) < 0.75]
        left = nodes.split(take, rng.integers(0, 5, take.size))
        open_ = np.concatenate([open_[~np.isin(open_, take)], left, left + take.size])
    varying = np.array([True, True, False, True, True])         # axis 2 is fixed: its splits halve no volume
    code, order, depth = nodes.encode(varying)
    axis, kids = nodes._axis[:nodes.size], nodes._kids[:nodes.size]
    walk, leaves, stack = [], [], [0]
    while stack:
        node = stack.pop()
        walk.append(int(axis[node]) if axis[node] >= 0 else LEAF)
        if axis[node] >= 0:
            stack += [int(kids[node, 1]), int(kids[node, 0])]
        else:
            leaves.append(node)
    assert len(leaves) > 300 and depth.max() > 10
    np.testing.assert_array_equal(code, walk)
    np.testing.assert_array_equal(order, leaves)
    np.testing.assert_array_equal(depth, decode_tree(code, 5)[1][:, varying].sum(axis=1))
