"""Composed barriers: smooth min/max against scipy's logsumexp and their stated bounds, the HOCBF row of a smooth
min against its hand gradient, a closed loop that stays in the intersection; polytope and box rows against hand
rows, the filter on them against cvxpy; the errors for bad inputs."""

import re

import casadi as ca
import numpy as np
import pytest
from scipy.special import logsumexp

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, ShapeError
from hocbf.compose import MESSAGES, Polytope, box, smooth_max, smooth_min
from hocbf.filter import SafetyFilter


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(5)


def planar_integrator():
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    return ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="si2")


def evaluate(expr, symbols, values):
    return float(ca.Function("f", [symbols], [expr])(values))


@pytest.mark.parametrize("scale", [1.0, 1e3, 1e-3])
def test_smooth_min_and_max_match_logsumexp_and_keep_their_bounds(scale, rng):
    s = ca.SX.sym("s", 4)
    kappa = 3.0 / scale
    smin = smooth_min([s[i] for i in range(4)], kappa)
    smax = smooth_max([s[i] for i in range(4)], kappa)
    for _ in range(20):
        v = scale * rng.uniform(-200, 200, 4)
        lo, hi = evaluate(smin, s, v), evaluate(smax, s, v)
        np.testing.assert_allclose(lo, -logsumexp(-kappa * v) / kappa, rtol=1e-12, atol=1e-12 * scale)
        np.testing.assert_allclose(hi, (logsumexp(kappa * v) - np.log(4)) / kappa, rtol=1e-12, atol=1e-12 * scale)
        gap = np.log(4) / kappa * (1 + 1e-12)
        assert v.min() - gap <= lo <= v.min() and v.max() - gap <= hi <= v.max()


def test_smooth_min_row_is_the_softmin_weighted_gradient(rng):
    """For x' = u and b = smooth_min(b_i): A = sum_i w_i grad b_i with w = softmax(-kappa b), c = p b."""
    si = planar_integrator()
    x, y = si.state("x"), si.state("y")
    parts = [1 - x, 1 - y, x + y + 1]
    kappa, p = 4.0, 1.5
    row = HOCBF(si, smooth_min(parts, kappa), penalties=p, name="cap")
    grads = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]])
    for pt in rng.uniform(-1, 1, (10, 2)):
        b = np.array([1 - pt[0], 1 - pt[1], pt.sum() + 1])
        w = np.exp(-kappa * b - logsumexp(-kappa * b))
        A, c, psi = row.evaluate(pt)
        np.testing.assert_allclose(A, w @ grads, rtol=1e-12, atol=1e-14)
        b_smooth = -logsumexp(-kappa * b) / kappa
        np.testing.assert_allclose([c, psi[0]], [p * b_smooth, b_smooth], rtol=1e-12)


def test_closed_loop_of_a_smooth_min_stays_in_the_intersection():
    si = planar_integrator()
    x, y = si.state("x"), si.state("y")
    parts = [1 - x, 1 - y, 0.5 - (x - y)]
    safe = SafetyFilter(ConstraintSet([HOCBF(si, smooth_min(parts, 10.0), penalties=2.0, name="cap")]))
    state, dt = np.zeros(2), 1e-2
    worst = np.inf
    for _ in range(400):               # the nominal control drives into the corner (1, 1), then beyond
        u, info = safe.filter(state, [3.0, 2.0])
        assert info.status == "optimal"
        state = si.step(state, u, dt)
        worst = min(worst, 1 - state[0], 1 - state[1], 0.5 - (state[0] - state[1]))
    assert worst >= 0.0
    assert worst < np.log(3) / 10.0 + 1e-3   # it got as close as the log(N) / kappa gap allows


def test_polytope_rows_match_the_hand_rows_and_box_faces(rng):
    """Double integrator, z = position, a triangle: b_i = h_i - H_i p, A_i = -H_i, c_i = -2 H_i v + h_i - H_i p
    for p1 = p2 = 1 (psi_1 = -H_i v + b_i)."""
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    di = ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay])
    H, h = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0.0, 2.0])
    tri = Polytope(di, ca.vertcat(px, py), H, h, penalties=[1.0, 1.0], name="tri")
    cs = ConstraintSet(list(tri))
    for state in rng.uniform(-2, 2, (5, 4)):
        out = cs.evaluate(state)
        p, v = state[:2], state[2:]
        np.testing.assert_allclose(out["A"], -H, rtol=1e-14)
        np.testing.assert_allclose(out["c"], -2 * H @ v + h - H @ p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out["b"], h - H @ p, rtol=1e-12, atol=1e-12)
        assert tri.contains(state) == bool(np.all(H @ p <= h))
    bx = box(di, ca.vertcat(px, py), [-1.0, -np.inf], [2.0, 3.0], penalties=[1.0, 1.0], name="bx")
    assert bx.row_names == ("bx0", "bx1", "bx2")
    np.testing.assert_array_equal(bx.H, [[1, 0], [0, 1], [-1, 0]])
    np.testing.assert_array_equal(bx.h, [2.0, 3.0, 1.0])


def test_filter_on_a_box_matches_cvxpy(rng):
    cp = pytest.importorskip("cvxpy")
    px, py, vx, vy, ax, ay = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ax", "ay"))
    di = ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay])
    bx = box(di, ca.vertcat(px, py), [-1.0, -1.0], [1.0, 1.0], penalties=[2.0, 1.0], name="room")
    cs = ConstraintSet(list(bx))
    safe = SafetyFilter(cs, u_min=[-5, -5], u_max=[5, 5])
    for _ in range(10):
        state = np.concatenate([rng.uniform(-0.9, 0.9, 2), rng.uniform(-0.5, 0.5, 2)])
        u_ref = rng.uniform(-5, 5, 2)
        out = cs.evaluate(state)
        u = cp.Variable(2)
        cp.Problem(cp.Minimize(cp.sum_squares(u - u_ref)),
                   [out["A"] @ u + out["c"] >= 0, u >= -5, u <= 5]).solve(solver="CLARABEL")
        np.testing.assert_allclose(safe.filter(state, u_ref)[0], u.value, atol=1e-6)


@pytest.mark.parametrize("call, exc, message", [
    (lambda s: smooth_min([s], 0.0), ValueError, re.escape(MESSAGES["kappa"].format(got=0.0))),
    (lambda s: smooth_max([s], float("inf")), ValueError, re.escape(MESSAGES["kappa"].format(got=float("inf")))),
    (lambda s: smooth_min([], 1.0), ShapeError, re.escape(MESSAGES["empty"].format(what="smooth_min"))),
    (lambda s: smooth_max([ca.vertcat(s, s)], 1.0), ShapeError, "barrier 0 must be a scalar"),
])
def test_bad_compositions(call, exc, message):
    with pytest.raises(exc, match=message):
        call(ca.SX.sym("s"))


@pytest.mark.parametrize("H, h, exc, message", [
    ([[1.0, 0.0]], [1.0, 2.0], ShapeError, "H must be \\(faces, m\\)"),
    ([[0.0, 0.0]], [1.0], ValueError, "row 0 of H is zero"),
    ([[1.0, 0.0]], [np.inf], ValueError, "h must be finite"),
])
def test_bad_polytopes(H, h, exc, message):
    si = planar_integrator()
    with pytest.raises(exc, match=message):
        Polytope(si, si.x, H, h)


def test_bad_box():
    si = planar_integrator()
    with pytest.raises(ValueError, match="lower <= upper"):
        box(si, si.x, [1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="at least one finite bound"):
        box(si, si.x, -np.inf, np.inf)
