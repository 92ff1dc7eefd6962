"""The vehicle model's rows as a user reads them: the lane rows' psi chain with the paper's gains 1 and 1, the
footprint barrier against its documented formula and against the boxes it must keep apart, the disk's shifted
centre, and the defaults of the driving constraint set."""

import casadi as ca
import numpy as np
import pytest

from examples.vehicle.constants import CAR_LENGTH, CAR_WIDTH, DISK_SHIFT, LANE_THRESHOLD
from examples.vehicle.model import (
    FOOTPRINT_HEADING_SLACK,
    FOOTPRINT_MARGIN,
    FOOTPRINT_POWER,
    disk_centre,
    driving_constraints,
    footprint_expression,
    footprint_values,
    lane_barriers,
    layer_model,
)


def test_lane_rows_have_the_papers_gains():
    """On a straight road with ``delta = 0`` (no slip, no drift in ``mu``): ``b = 2 -/+ d``, ``b' = -/+ v sin mu``,
    so ``psi_1 = b' + b`` and the row's free part ``c = L_f psi_1 + psi_1 = 2 b' + b`` (``L_f^2 b = 0`` there):
    ``psi_2 = b'' + 2 b' + b``."""
    system = layer_model()
    x = [3.0, 0.5, 0.1, 10.0, 0.0]
    for row, sign in zip(lane_barriers(system), (1.0, -1.0), strict=True):
        terms = ca.Function("terms", [system.x, system.theta], [*row.psi, row.c])
        values = [float(v) for v in terms(x, 0.0)]
        b, db = LANE_THRESHOLD - sign * x[1], -sign * x[3] * np.sin(x[2])
        np.testing.assert_allclose(values, [b, db + b, 2 * db + b], rtol=1e-12)


def _footprint_by_formula(ds, dd, mu, length=CAR_LENGTH, width=CAR_WIDTH):
    """The docstring's ``||(ds / A, dd / B)||_p - 1`` with ``A = c (L/2 + L/2 cos mu + W/2 sigma) + m``,
    ``B = c (W/2 + L/2 sigma + W/2 cos mu) + m``, ``c = 2^(1/p)``, ``sigma = sqrt(sin^2 mu + eps^2)``."""
    p = FOOTPRINT_POWER
    c, sigma = 2.0 ** (1.0 / p), np.sqrt(np.sin(mu) ** 2 + FOOTPRINT_HEADING_SLACK**2)
    A = c * (length / 2 + length / 2 * np.cos(mu) + width / 2 * sigma) + FOOTPRINT_MARGIN
    B = c * (width / 2 + length / 2 * sigma + width / 2 * np.cos(mu)) + FOOTPRINT_MARGIN
    return (np.abs(ds / A) ** p + np.abs(dd / B) ** p) ** (1.0 / p) - 1.0


POSES = np.array([[4.0, 1.0, 0.5], [-3.0, 2.2, -0.3], [6.0, -0.4, 0.8], [0.5, 3.0, 0.0], [-7.0, -1.5, 0.2]])


def test_footprint_values_follow_the_documented_formula():
    ds, dd, mu = POSES.T
    np.testing.assert_allclose(footprint_values(10.0 + ds, 1.0 + dd, mu, 10.0, 1.0), _footprint_by_formula(ds, dd, mu),
                               rtol=1e-12)


def test_footprint_expression_scales_with_the_box():
    ds, dd, mu = ca.SX.sym("ds"), ca.SX.sym("dd"), ca.SX.sym("mu")
    f = ca.Function("b", [ds, dd, mu], [footprint_expression(ds, dd, mu, length=4.0, width=1.5)])
    got = [float(f(*pose)) for pose in POSES]
    np.testing.assert_allclose(got, _footprint_by_formula(*POSES.T, length=4.0, width=1.5), rtol=1e-12)


@pytest.mark.parametrize("ds, dd", [(4.99, 1.99), (-4.99, 1.99), (4.99, 0.0), (0.0, -1.99)])
def test_aligned_boxes_that_overlap_have_a_negative_footprint_barrier(ds, dd):
    """Two aligned 5 x 2 m boxes overlap iff ``|ds| < 5`` and ``|dd| < 2``: 1 cm inside a corner or an edge."""
    assert footprint_values(ds, dd, 0.0, 0.0, 0.0) < 0.0


@pytest.mark.parametrize("ds, dd", [(6.0, 0.0), (-6.0, 0.0), (0.0, 2.6), (0.0, -2.6)])
def test_the_footprint_barrier_is_positive_a_metre_ahead_and_0_6_m_beside(ds, dd):
    """Not vacuous: 1 m of gap ahead or behind, 0.6 m beside, leave the barrier positive."""
    assert footprint_values(ds, dd, 0.0, 0.0, 0.0) > 0.0


def test_disk_centres_are_pushed_away_from_the_lane_centre():
    np.testing.assert_array_equal(disk_centre([1.2, 0.0, -1.2]), [1.2 + DISK_SHIFT, DISK_SHIFT, -1.2 - DISK_SHIFT])
    np.testing.assert_array_equal(disk_centre(-1.0, shift=0.5), -1.5)


def test_driving_constraints_default_to_one_disk_and_both_lanes_on_the_layer_model():
    rows = driving_constraints()
    assert rows.n_rows == 3 and rows.n_states == 5
    assert rows.row_names == ("obs0", "lane_left", "lane_right")


def test_driving_constraints_are_built_on_the_given_system():
    system = layer_model(l_r=1.0, l_f=2.0)
    rows = driving_constraints(system, n_obstacles=2)
    assert rows.system is system and rows.row_names == ("obs0", "obs1", "lane_left", "lane_right")
