"""Regions (samples, corners, grids, cells, copies), region verification and sign analysis on closed forms."""

import itertools

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.signs import analyze_signs
from hocbf import HOCBF, ControlAffineSystem

PLANE = fz.Region({"x": (0.0, 2.0), "y": (-1.0, 1.0), "p": 3.0}, {"k": (0.5, 1.5)})
NAMES = (("x", "y", "p"), ("k",))


UNIT = fz.Region({"x": (0.0, 1.0)})


@pytest.fixture(scope="module")
def plane():
    return PLANE.resolve(*NAMES)


def test_with_ranges_replaces_only_the_parameters_named(plane):
    r = PLANE.with_ranges(params={"k": 2.0})
    assert r.states == PLANE.states and r.params == {"k": (2.0, 2.0)}
    assert r.resolve(*NAMES).varying_names == ("x", "y")


def test_one_sample_is_allowed_and_zero_refused(plane):
    z = plane.sample(1, rng=0, include_corners=False)
    assert z.shape == (1, 4) and np.all((z >= plane.lo) & (z <= plane.hi))
    with pytest.raises(ValueError) as err:
        plane.sample(0)
    assert str(err.value) == "n must be >= 1, got 0"


def test_samples_start_with_every_corner_of_the_varying_coordinates(plane):
    z = plane.sample(5, rng=0)
    assert z.shape == (8 + 5, 4)
    want = {(x, y, 3.0, k) for x, y, k in itertools.product((0.0, 2.0), (-1.0, 1.0), (0.5, 1.5))}
    assert {tuple(row) for row in z[:8].tolist()} == want


def test_ten_varying_coordinates_still_get_their_corners_eleven_do_not():
    ten = fz.Region({f"x{i}": (0.0, 1.0) for i in range(10)}).resolve([f"x{i}" for i in range(10)], [])
    assert ten.sample(1).shape == (2**10 + 1, 10)
    eleven = fz.Region({f"x{i}": (0.0, 1.0) for i in range(11)}).resolve([f"x{i}" for i in range(11)], [])
    assert eleven.sample(1).shape == (1, 11)


def test_one_grid_point_is_the_midpoint(plane):
    z = plane.grid({"x": 3})
    np.testing.assert_array_equal(z, [[0.0, 0.0, 3.0, 1.0], [1.0, 0.0, 3.0, 1.0], [2.0, 0.0, 3.0, 1.0]])
    assert plane.grid(1).tolist() == [[1.0, 0.0, 3.0, 1.0]]
    with pytest.raises(ValueError) as err:
        plane.grid({"y": 0})
    assert str(err.value) == "grid points for 'y' must be >= 1, got 0"


def test_a_fixed_region_grids_to_its_one_point():
    fixed = fz.Region({"x": 1.0, "y": 2.0}).resolve(("x", "y"), ())
    assert fixed.grid(4).tolist() == [[1.0, 2.0]]


def test_cells_tile_the_box(plane):
    lo, hi = plane.cells({"x": 2, "y": 1, "k": 2})
    want = {((x0, -1.0, 3.0, k0), (x0 + 1.0, 1.0, 3.0, k0 + 0.5)) for x0 in (0.0, 1.0) for k0 in (0.5, 1.0)}
    assert {(tuple(a), tuple(b)) for a, b in zip(lo.tolist(), hi.tolist())} == want
    lo1, hi1 = plane.cells(1)
    np.testing.assert_array_equal(lo1, [plane.lo])
    np.testing.assert_array_equal(hi1, [plane.hi])


def _entry_row(g):
    """The HOCBF of b = x on x' = g(x) u: its one entry L_g b is g(x)."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    return HOCBF(ControlAffineSystem.from_dynamics([x], [u], [g(x) * u], name="scaled"), x, penalties=1.0, name="b")


def _entry(row, point):
    return float(row.evaluate([point["x"]])[0][0])


def test_the_sign_proof_keeps_to_its_box_budget():
    """a = x^2 - x + 0.6 >= 0.35 on [0, 1]. Natural bounds: [0, 1] gives [-0.4, 1.6]; [0, 1/2] gives [0.1, 0.85]
    (proved), [1/2, 1] gives [-0.15, 1.1]; its halves give [0.1, 0.6625] and [0.1625, 0.85]. Five boxes prove the
    sign; with four the root and its halves are evaluated and [1/2, 1] (half the region) is left unproved."""
    row = _entry_row(lambda x: x * x - x + 0.6)
    four, five = (analyze_signs(row, UNIT, max_boxes=k).entries[0] for k in (4, 5))
    assert (four.status, four.sign, four.uncertified_fraction) == ("sampled", 1, 0.5)
    assert (five.status, five.sign, five.uncertified_fraction) == ("certified", 1, 0.0)
    assert five.lower == pytest.approx(0.1, abs=1e-12) and five.upper == pytest.approx(0.85, abs=1e-12)


def test_an_entry_vanishing_at_a_fixed_point_is_only_sampled():
    """a = x - 1 at the single point x = 1: zero there, so its sign cannot be proved; the whole region is left
    unproved and the entry counts as sampled nonnegative."""
    e = analyze_signs(_entry_row(lambda x: x - 1.0), fz.Region({"x": 1.0})).entries[0]
    assert (e.status, e.sign, e.uncertified_fraction, e.lower, e.upper) == ("sampled", 1, 1.0, 0.0, 0.0)


def test_a_sign_change_the_samples_miss_has_witnesses_of_both_strict_signs():
    """a = x ((x - 1/2)^2 - 1e-6) is negative only on |x - 1/2| < 1e-3, which the samples (the corners x = 0, where
    a = 0, and x = 1, and one random point) miss; the bisection's first centre x = 1/2 finds it. The positive
    witness is a sample where a > 0 strictly."""
    row = _entry_row(lambda x: x * ((x - 0.5) ** 2 - 1e-6))
    e = analyze_signs(row, UNIT, n_samples=1).entries[0]
    assert e.status == "changes" and e.sign is None
    assert e.witnesses["negative"] == {"x": 0.5}
    assert _entry(row, e.witnesses["negative"]) < 0 < _entry(row, e.witnesses["positive"])
