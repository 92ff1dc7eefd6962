"""Enclosures on hand-computed boxes: the intersection of both forms, shared lifted switches, columns, operations."""

import casadi as ca
import numpy as np
import pytest

from feasibility.enclosure import MESSAGES, Enclosure

Z = ca.SX.sym("z", 2)
# f = z0 z1 - z0^2 over [0.9, 1.1] x [1.9, 2.1] (centre (1, 2), offsets +-0.1)
PRODUCT = ca.Function("f", [Z], [Z[0] * Z[1] - Z[0] ** 2])
LO, HI = np.array([[0.9, 1.9]]), np.array([[1.1, 2.1]])


def test_bounds_are_the_intersection_of_the_natural_and_the_centred_form():
    """Natural: [0.9, 1.1] [1.9, 2.1] - [0.81, 1.21] = [0.5, 1.5]. Centred: f(1, 2) = 1, gradient
    (z1 - 2 z0, z0) in [-0.3, 0.3] x [0.9, 1.1], times +-0.1: 1 + [-0.14, 0.14] = [0.86, 1.14]."""
    enc = Enclosure(PRODUCT)
    (n_lo, n_hi), = enc.natural(LO, HI)
    (c_lo, c_hi), = enc.centred(LO, HI)
    (b_lo, b_hi), = enc.bounds(LO, HI)
    assert (n_lo[0, 0], n_hi[0, 0]) == pytest.approx((0.5, 1.5), abs=1e-12)
    assert (c_lo[0, 0], c_hi[0, 0]) == pytest.approx((0.86, 1.14), abs=1e-12)
    assert (b_lo[0, 0], b_hi[0, 0]) == (max(n_lo[0, 0], c_lo[0, 0]), min(n_hi[0, 0], c_hi[0, 0]))
    assert b_lo[0, 0] <= 0.86 and b_hi[0, 0] >= 1.14                   # outward rounded


def test_without_columns_the_bounds_are_the_natural_form():
    enc = Enclosure(PRODUCT, columns=[])
    assert not enc.has_centred_form and enc.centred(LO, LO) is None
    (b_lo, b_hi), = enc.bounds(LO, LO)
    (n_lo, n_hi), = enc.natural(LO, LO)
    assert (b_lo[0, 0], b_hi[0, 0]) == (n_lo[0, 0], n_hi[0, 0])
    assert b_lo[0, 0] <= 0.9 * 1.9 - 0.81 <= b_hi[0, 0]


def test_a_switch_computed_twice_is_lifted_into_one_symbol():
    """sign((z0 + 1) z1) z0 - sign((z0 + 1) z1) z0 with the two signs built apart: one lifted symbol, so the
    centred form sees sigma z0 - sigma z0 = 0 on a box where the sign switches (z1 through 0); the natural form
    only gets [-2, 2]."""
    a, b = ca.sign((Z[0] + 1) * Z[1]), ca.sign((Z[0] + 1) * Z[1])
    enc = Enclosure(ca.Function("g", [Z], [a * Z[0] - b * Z[0]]))
    assert enc.n_lifted == 1
    lo, hi = np.array([[0.5, -1.0]]), np.array([[1.0, 1.0]])
    (n_lo, n_hi), = enc.natural(lo, hi)
    (b_lo, b_hi), = enc.bounds(lo, hi)
    assert (n_lo[0, 0], n_hi[0, 0]) == pytest.approx((-2.0, 2.0), abs=1e-12)
    assert -1e-300 < b_lo[0, 0] <= 0.0 <= b_hi[0, 0] < 1e-300


@pytest.mark.parametrize("columns", [[2], [-1], [0, 0]])
def test_columns_must_be_distinct_coordinates_of_z(columns):
    with pytest.raises(ValueError) as err:
        Enclosure(PRODUCT, columns=columns)
    # the message names the argument, the valid range and the offending list as plain ints
    assert str(err.value) == MESSAGES["columns"].format(n=2, got=columns)


def test_the_operations_include_those_of_the_jacobian():
    fn = ca.Function("h", [Z], [ca.sin(Z[0]) * Z[1]])
    assert Enclosure(fn).operations == {"OP_SIN", "OP_COS", "OP_MUL"}      # d/dz0 sin = cos
    assert Enclosure(fn, columns=[]).operations == {"OP_SIN", "OP_MUL"}    # no Jacobian built
