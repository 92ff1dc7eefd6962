"""Regions (samples, corners, grids, cells, copies), region verification and sign analysis on closed forms."""

import itertools

import numpy as np
import pytest

import feasibility as fz

PLANE = fz.Region({"x": (0.0, 2.0), "y": (-1.0, 1.0), "p": 3.0}, {"k": (0.5, 1.5)})
NAMES = (("x", "y", "p"), ("k",))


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
