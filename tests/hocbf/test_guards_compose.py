"""Composition promises a user builds on: no overflow at any scale, the kappa checks, a polytope's faces as HOCBFs
with HOCBF's own defaults, its rows and length, and a point on a face counted inside."""

import math
import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ControlAffineSystem
from hocbf.compose import MESSAGES, Polytope, box, smooth_max, smooth_min


def _double_integrator():
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    return ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay])


def _value(expr, symbol, values):
    return float(ca.Function("f", [symbol], [expr])(values))


def test_smooth_max_and_min_do_not_overflow_far_apart_barriers():
    """``kappa (b_max - b_min) = 2000``: a naive ``exp`` overflows; the shifted form gives ``max - log(2) / kappa``
    and ``min`` (``exp(-2000)`` is lost in rounding)."""
    s = ca.SX.sym("s", 2)
    assert _value(smooth_max([s[0], s[1]], 2.0), s, [0.0, 1000.0]) == pytest.approx(1000.0 - math.log(2) / 2,
                                                                                   rel=1e-15)
    assert _value(smooth_min([s[0], s[1]], 2.0), s, [0.0, 1000.0]) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("kappa", [True, 0.0, -1.0, math.nan, "2"])
def test_a_kappa_that_is_not_a_positive_finite_number_is_refused(kappa):
    with pytest.raises(ValueError, match=re.escape(MESSAGES["kappa"].format(got=kappa))):
        smooth_min([ca.SX.sym("s")], kappa)


def test_polytope_faces_are_hocbfs_with_hocbfs_defaults():
    """``class_k``, ``penalties``, ``params``: as in HOCBF, so the default faces equal HOCBF's default rows."""
    di = _double_integrator()
    z = di.x[:2]
    H, h = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0.0, 2.0])
    tri = Polytope(di, z, H, h, name="tri")
    assert len(tri) == 3 and tri.row_names == ("tri0", "tri1", "tri2")
    assert all(isinstance(r, HOCBF) for r in tri.rows) and [r.name for r in tri.rows] == list(tri.row_names)
    state = np.array([0.3, 0.4, -0.5, 0.7])
    for i, row in enumerate(tri.rows):
        reference = HOCBF(di, float(h[i]) - ca.mtimes(ca.DM(H[i:i + 1]), z))
        for got, want in zip(row.evaluate(state), reference.evaluate(state), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-14)


def test_a_point_on_a_face_is_inside():
    """``x + y <= 1`` holds with equality at (0.5, 0.5): inside with ``tol = 0``; 1e-9 beyond it is outside."""
    di = _double_integrator()
    tri = Polytope(di, di.x[:2], [[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]], [0.0, 0.0, 1.0], penalties=[1.0, 1.0])
    assert tri.contains([0.5, 0.5, 0.0, 0.0])
    assert not tri.contains([0.5, 0.5 + 1e-9, 0.0, 0.0])
    assert tri.contains([0.5, 0.5 + 1e-9, 0.0, 0.0], tol=2e-9)


def test_a_box_has_one_face_per_finite_bound_with_the_given_penalties():
    di = _double_integrator()
    bx = box(di, di.x[:2], [-1.0, -np.inf], [2.0, np.inf], penalties=[2.0, 3.0], name="lane")
    assert len(bx) == 2 and [r.penalties for r in bx.rows] == [(2.0, 3.0), (2.0, 3.0)]
    np.testing.assert_array_equal(bx.h, [2.0, 1.0])


@pytest.mark.parametrize("H, h, what", [([[np.nan, 1.0]], [1.0], "H"), ([[1.0, 0.0]], [-np.inf], "h")])
def test_a_face_that_is_not_finite_is_refused(H, h, what):
    di = _double_integrator()
    with pytest.raises(ValueError, match=re.escape(MESSAGES["finite"].format(name="face", what=what))):
        Polytope(di, di.x[:2], H, h)


@pytest.mark.parametrize("lower, upper", [([0.0, np.nan], [1.0, 1.0]), ([2.0, 0.0], [1.0, 1.0]),
                                          ([-np.inf, -np.inf], [np.inf, np.inf])])
def test_a_box_without_a_valid_finite_bound_is_refused(lower, upper):
    di = _double_integrator()
    lo, hi = np.asarray(lower, dtype=float).tolist(), np.asarray(upper, dtype=float).tolist()
    with pytest.raises(ValueError, match=re.escape(MESSAGES["box"].format(name="box", lo=lo, hi=hi))):
        box(di, di.x[:2], lower, upper)
