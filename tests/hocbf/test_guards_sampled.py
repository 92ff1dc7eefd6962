"""SampledDataMargin's settings, parameter shapes, declared regions, the outward rounding of the margin and the row
named when d psi / dt has no bounded enclosure."""

import re
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import EnclosureError, ShapeError
from hocbf.sampled import MESSAGES, SampledDataMargin

T = 0.1


@pytest.fixture(scope="module")
def wall():
    """Double integrator ``p' = v, v' = a`` and a wall at the parameter ``w``: ``psi = -a - 2 v + (w - p)``."""
    p, v, a, w = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a"), ca.SX.sym("w")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    return ConstraintSet([HOCBF(di, w - p, penalties=[1.0, 1.0], params=[w], name="wall")])


def test_max_iter_must_be_at_least_one_and_the_period_is_kept(wall):
    with pytest.raises(ValueError) as err:
        SampledDataMargin(wall, T, -2.0, 2.0, max_iter=0)
    assert str(err.value) == MESSAGES["max_iter"].format(got=0)
    zoh = SampledDataMargin(wall, T, -2.0, 2.0, max_iter=1)
    assert zoh.period == T and zoh.constraints is wall


@pytest.mark.parametrize("params", [[1.0, 2.0], np.ones((3, 1)), np.ones((1, 1, 1))],
                         ids=["two values", "three rows for two states", "3-d"])
def test_params_of_another_shape_are_refused(wall, params):
    zoh = SampledDataMargin(wall, T, -2.0, 2.0)
    with pytest.raises(ShapeError) as err:
        zoh.margin(np.zeros((2, 2)), params=params)
    assert str(err.value) == MESSAGES["params_shape"].format(k=1, names=["w"], shape=np.shape(params))


def test_params_of_one_row_or_one_per_state_give_the_same_margin(wall):
    """psi_dot = -v - 2 a + 0 w: from v = 1 the reachable speeds are [0.8, 1.2], nu = T (1.2 + 4)."""
    zoh = SampledDataMargin(wall, T, -2.0, 2.0)
    x = np.array([[0.0, 1.0], [0.0, 1.0]])
    for params in ([1.0], np.ones((1, 1)), np.ones((2, 1)), {"w": 1.0}):
        np.testing.assert_allclose(zoh.margin(x, params=params), T * 5.2, rtol=1e-12)


def test_a_region_with_equal_ends_is_a_box(wall):
    """A region flat in ``v`` is a valid (degenerate) box; no reachable set fits strictly inside it, so a call
    says so. Ends in the wrong order are refused, naming the state."""
    zoh = SampledDataMargin(wall, T, -2.0, 2.0, region=([-1.0, 1.0], [2.0, 1.0]), params=[1.0])
    with pytest.raises(EnclosureError, match=re.escape("leave the declared region (state 'v')")):
        zoh.margin([0.0, 1.0], params=[1.0])
    with pytest.raises(ValueError) as err:
        SampledDataMargin(wall, T, -2.0, 2.0, region=([-1.0, 1.5], [2.0, 1.0]), params=[1.0])
    assert str(err.value) == MESSAGES["region_order"].format(state="v")


def test_the_margin_is_rounded_outward():
    """``psi = -a - 3 v + 2 (1 - p)``, ``psi_dot = -2 v - 3 a``; from ``(0, 1)`` the speeds reach [0.8, 1.2]:
    ``nu = T (2.4 + 6) = 0.84`` exactly, and the float margin never falls below it."""
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    rows = ConstraintSet([HOCBF(di, 1 - p, penalties=[1.0, 2.0], name="wall")])
    nu = float(SampledDataMargin(rows, T, -2.0, 2.0).margin([0.0, 1.0])[0, 0])
    exact = Fraction(1, 10) * (Fraction(12, 5) + 6)
    assert Fraction(nu) >= exact
    assert nu - float(exact) <= 1e-13


@pytest.mark.parametrize("h, name", [(lambda x: ca.sqrt(x), "root"), (lambda x: x**1.5, "corner")],
                         ids=["gradient", "hessian"])
def test_an_unbounded_psi_dot_names_its_row(h, name):
    """``x' = u`` in the plane: ``d psi / dt = u^T hess(h) u + grad(h) . u`` for the second row. On a reachable
    box that touches ``x = 0``, ``sqrt(x)`` has an unbounded gradient (the linear term) and ``x^1.5`` a bounded
    gradient but an unbounded Hessian (the quadratic term): either way the message names that row."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    plane = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy])
    rows = ConstraintSet([HOCBF(plane, 3.0 - y, penalties=[1.0], name="ceiling"),
                          HOCBF(plane, h(x), penalties=[1.0], name=name)])
    zoh = SampledDataMargin(rows, T, -1.0, 1.0)
    with pytest.raises(EnclosureError) as err:
        zoh.margin([0.05, 0.0])
    assert str(err.value) == MESSAGES["psi_dot"].format(row=name, where=[0])


def test_the_a_priori_enclosure_by_hand(wall):
    """From ``(p, v) = (0, 1)`` with ``|a| <= 2`` over ``T = 0.1``: every Euler hull has ``v`` in [0.8, 1.2]. Each
    candidate is the last hull inflated by a tenth of its width plus ``1e-9 (1 + |lo| + |hi|)``; the third
    candidate, ``v`` in [0.76 - 3e-9, 1.24 + 3e-9], holds its hull strictly, whose ``p`` reaches
    ``T (1.24 + 3e-9)``: as tight as the construction allows, and sound (the flow reaches ``p = 0.11``)."""
    zoh = SampledDataMargin(wall, T, -2.0, 2.0, max_iter=3)
    lo, hi = zoh.reach([0.0, 1.0], params=[1.0])
    assert hi[0, 0] == pytest.approx(T * (1.24 + 3e-9), abs=1e-15) and 0.0 >= lo[0, 0] >= -1e-300
    assert lo[0, 1] == pytest.approx(0.8, abs=1e-15) and hi[0, 1] == pytest.approx(1.2, abs=1e-15)
    with pytest.raises(EnclosureError):
        SampledDataMargin(wall, T, -2.0, 2.0, max_iter=2).reach([0.0, 1.0], params=[1.0])
