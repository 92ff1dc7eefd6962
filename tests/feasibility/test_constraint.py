"""Symbolic feasibility constraint b_F: ACC hand derivation, corners, signs, smooth form, errors."""

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.chain import feasibility_cbf
from feasibility.signs import analyze_signs
from hocbf import HOCBF, ControlAffineSystem
from hocbf.errors import NameMismatchError
from hocbf.models import F0, F1, F2, GRAVITY, LEAD_SPEED, MASS, hocbf_acc


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(7)


def acc_box(model):
    return fz.ControlBox([model.u_min], [model.u_max], names=["u"])


def hand_bF(v, z, c_d, p1, p2, l0=10.0):
    """Hand derivation: b_F = F_r/M + c_d g + (p1 + p2)(v_p - v) + p1 p2 (z - l_0)."""
    fr = F0 + F1 * v + F2 * v**2
    return fr / MASS + c_d * GRAVITY + (p1 + p2) * (LEAD_SPEED - v) + p1 * p2 * (z - l0)


@pytest.mark.parametrize("c_d, p1, p2", [(0.3, 1.0, 1.0), (0.2, 0.5, 2.0), (0.4, 3.0, 0.7)])
def test_acc_bF_equals_hand_derivation(c_d, p1, p2, rng):
    model = hocbf_acc(c_d=c_d, penalties=(p1, p2))
    fc = fz.feasibility_constraint(model.cbf, acc_box(model))
    assert fc.is_exact and fc.max_error == 0.0
    assert fc.corner[0] == pytest.approx(-c_d * MASS * GRAVITY)          # L_g L_f b = -1/M < 0 -> u_min
    assert fc.signs.entries[0].status == "constant" and fc.signs.entries[0].sign == -1
    for _ in range(50):
        x = np.array([rng.uniform(0, 100), rng.uniform(0, 40), rng.uniform(-20, 150)])
        smooth, exact = fc.evaluate(x)
        assert smooth == pytest.approx(hand_bF(x[1], x[2], c_d, p1, p2), rel=1e-12, abs=1e-10)
        assert exact == pytest.approx(smooth, rel=1e-12, abs=1e-10)
        # b_F is the row psi_2 at the corner
        A, c, _ = model.cbf.evaluate(x)
        assert smooth == pytest.approx(c + A[0] * fc.corner[0], rel=1e-12, abs=1e-10)


def test_acc_bF_with_symbolic_penalties():
    model = hocbf_acc(c_d=0.3, penalties=(None, None))
    fc = fz.feasibility_constraint(model.cbf, acc_box(model))
    assert fc.param_names == ("gap_p1", "gap_p2")
    x = np.array([0.0, 22.0, 40.0])
    assert fc.evaluate(x, {"gap_p1": 0.4, "gap_p2": 1.5})[0] == pytest.approx(hand_bF(22.0, 40.0, 0.3, 0.4, 1.5))


def test_feasibility_cbf_relative_degree_found_structurally():
    model = hocbf_acc(c_d=0.3)
    h = feasibility_cbf(model.cbf, acc_box(model), penalties=0.5, name="gap_F")
    assert h.degree == 1 and h.relative_degree.is_uniform
    # its row: L_g b_F = ((f1 + 2 f2 v)/M - (p1 + p2)) / M
    v = 20.0
    A, _, psi = h.evaluate([0.0, v, 50.0])
    assert A[0] == pytest.approx(((F1 + 2 * F2 * v) / MASS - 2.0) / MASS)
    assert psi[0] == pytest.approx(hand_bF(v, 50.0, 0.3, 1.0, 1.0))


def planar_row():
    """Single integrator, disk HOCBF: A = 2 (x - cx, y - cy) changes sign around the disk."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    cx = ca.SX.sym("cx")
    return s, HOCBF(s, (x - cx) ** 2 + y**2 - 1.0, penalties=1.0, params=[cx], name="disk")


def test_sign_change_refused_with_witnesses_and_lse_offered():
    s, row = planar_row()
    region = fz.Region({"x": (-3, 3), "y": (-3, 3)}, {"cx": 0.0})
    with pytest.raises(fz.SignChangeError, match=r"ux: CHANGES SIGN.*method='lse'"):
        fz.feasibility_constraint(row, ([-1, -1], [1, 1]), region=region)
    sa = analyze_signs(row, region)
    wit = sa.entries[0].witnesses
    assert wit["positive"]["x"] > 0 > wit["negative"]["x"]
    tol = 0.05
    fc = fz.feasibility_constraint(row, ([-1, -2], [1, 2]), region=region, method="lse", lse_tolerance=tol)
    assert not fc.is_exact and fc.max_error == pytest.approx(2 * tol)
    pts = region.resolve(("x", "y"), ("cx",)).sample(500, 3)
    for z in pts:
        smooth, exact = fc.evaluate(z[:2], [z[2]])
        assert smooth <= exact + 1e-12                      # sound: an under-approximation
        assert exact - smooth <= 2 * tol + 1e-12            # within the documented error
    h = fc.to_hocbf(penalties=1.0)
    assert h.degree == 1


def test_sign_certified_on_a_region_where_it_is_constant():
    s, row = planar_row()
    region = fz.Region({"x": (1.5, 3), "y": (-3, 3)}, {"cx": (-0.5, 0.5)})
    sa = analyze_signs(row, region)
    assert sa.entries[0].status == "certified" and sa.entries[0].sign == 1
    assert sa.entries[1].status == "changes"
    assert sa.changing == ("uy",)


def test_sign_unknown_without_region():
    s, row = planar_row()
    with pytest.raises(fz.SignUndeterminedError, match="region=Region"):
        fz.feasibility_constraint(row, ([-1, -1], [1, 1]))


def test_zero_entry_and_sampled_warning():
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux * (2 + ca.sin(x) * ca.sin(y)), 0 * uy], name="s")
    row = HOCBF(s, 1 - x, penalties=1.0, name="wall")
    sa = analyze_signs(row, fz.Region({"x": (-1, 1), "y": (-1, 1)}))
    assert [e.status for e in sa.entries] == ["certified", "zero"]
    assert sa.signs.tolist() == [-1, 0]
    # A = -((x - 1)^2 + 0.5) < 0, but its natural interval extension on x in [-1, 1] is [-4.5, 0.5]: only
    # bisection proves the sign; with no budget it stays "sampled" and warns
    s2 = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux * (x**2 - 2 * x + 1.5), uy], name="s2")
    row2 = HOCBF(s2, 1 - x, penalties=1.0, name="wall2")
    region = fz.Region({"x": (-1, 1), "y": (-3, 3)})
    assert analyze_signs(row2, region).entries[0].status == "certified"
    with pytest.warns(fz.FeasibilityWarning, match="not proved"):
        fz.feasibility_constraint(row2, ([-1, -1], [1, 1]), region=region, max_boxes=1)
    with pytest.raises(fz.SignUndeterminedError, match="require_certified"):
        fz.feasibility_constraint(row2, ([-1, -1], [1, 1]), region=region, max_boxes=1, require_certified=True)


@pytest.mark.parametrize("lo, hi, match", [
    ([1.0], [0.0], r"u_min\[0\] = 1.0 > u_max\[0\] = 0.0 for control 'u'"),
    ([np.nan], [1.0], "must be finite"),
    ([-np.inf], [1.0], "must be finite"),
])
def test_bad_bounds(lo, hi, match):
    model = hocbf_acc()
    with pytest.raises(fz.BoundsError, match=match):
        fz.feasibility_constraint(model.cbf, (lo, hi))
    with pytest.raises(ValueError):          # BoundsError is a ValueError
        fz.ControlBox(lo, hi, names=["u"])


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"method": "bogus"}, ValueError, "method must be one of"),
    ({"method": "lse"}, TypeError, "needs lse_tolerance"),
    ({"method": "lse", "lse_tolerance": -1.0}, ValueError, "lse_tolerance must be"),
    ({"lse_tolerance": 1.0}, TypeError, "only used with method='lse'"),
])
def test_bad_method_arguments(kwargs, exc, match):
    model = hocbf_acc()
    with pytest.raises(exc, match=match):
        fz.feasibility_constraint(model.cbf, acc_box(model), **kwargs)


def test_bad_region_names_and_ranges():
    s, row = planar_row()
    with pytest.raises(NameMismatchError, match=r"unknown state names \['q'\], missing state names \['y'\]"):
        analyze_signs(row, fz.Region({"x": (0, 1), "q": (0, 1)}, {"cx": 0.0}))
    with pytest.raises(NameMismatchError, match=r"unknown parameter names \['cz'\]"):
        analyze_signs(row, fz.Region({"x": (0, 1), "y": (0, 1)}, {"cx": 0.0, "cz": 1.0}))
    with pytest.raises(fz.BoundsError, match=r"states\['x'\] = \(2.0, 1.0\) has lo > hi"):
        fz.Region({"x": (2, 1), "y": 0.0})
    with pytest.raises(TypeError, match="box must be a ControlBox or a pair"):
        fz.feasibility_constraint(row, [-1, -1, 1])
    with pytest.raises(hocbf_errors().ShapeError, match="2 controls"):
        fz.feasibility_constraint(row, ([-1], [1]))


def hocbf_errors():
    import hocbf.errors

    return hocbf.errors
