"""Higher-order CLFs: the double integrator's position error (relative degree 2) derived by hand, CLF rows with
their own class-K, the filter's QP in closed form, a closed loop that settles while a speed limit holds, errors."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ControlAffineSystem, SafetyFilter
from hocbf.barrier import MESSAGES as ORDERS
from hocbf.classk import power
from hocbf.clf import CLF, MESSAGES
from hocbf.errors import PenaltyError, RelativeDegreeError, ShapeError


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(7)


def double_integrator():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([p, v], [a], [v, a], name="di")


def hand_row(x, goal, p1, p2, alpha2=lambda s: s):
    """``V = e^2`` (``e = p - goal``): ``psi_1 = 2 e v + p1 e^2``, ``psi_1' = 2 v^2 + 2 p1 e v + 2 e a``, so
    ``psi_2 = 2 v^2 + 2 p1 e v + p2 alpha2(psi_1) + 2 e a <= delta``, stored as ``A = -2 e``, ``c = -(rest)``."""
    e, v = x[0] - goal, x[1]
    psi1 = 2 * e * v + p1 * e**2
    return np.array([-2 * e]), -(2 * v**2 + 2 * p1 * e * v + p2 * alpha2(psi1)), e**2, psi1


def test_position_error_has_relative_degree_2_and_the_row_of_the_hand_derivation(rng):
    di = double_integrator()
    goal = ca.SX.sym("goal")
    clf = CLF(di, (di.state("p") - goal) ** 2, rate=[1.5, 4.0], slack_weight=3.0, params=[goal], name="goal")
    assert clf.degree == 2 and clf.relative_degree.per_input == (2,)
    assert clf.rates == (1.5, 4.0) and clf.param_names == ("goal",)
    for _ in range(10):
        x, g = rng.uniform(-5, 5, 2), rng.uniform(-2, 2)
        A, c, V = clf.evaluate(x, {"goal": g})
        A_h, c_h, V_h, psi1 = hand_row(x, g, 1.5, 4.0)
        np.testing.assert_allclose(A, A_h, rtol=1e-14)
        np.testing.assert_allclose(c, c_h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(V, V_h, rtol=1e-14)
        np.testing.assert_allclose(float(ca.Function("psi1", [di.x, goal], [clf.psi[1]])(x, g)), psi1, rtol=1e-13)


def test_each_order_has_its_own_class_k_and_symbolic_rates(rng):
    di = double_integrator()
    clf = CLF(di, di.state("p") ** 2, rate=[2.0, "k2"], class_k=[power(1), power(3)], name="cubic")
    assert clf.param_names == ("k2",) and clf.positive_params == {"k2": ("rate p2 of CLF 'cubic'", "")}
    for _ in range(10):
        x, k2 = rng.uniform(-2, 2, 2), rng.uniform(0.5, 3)
        A, c, _ = clf.evaluate(x, {"k2": k2})
        A_h, c_h, _, _ = hand_row(x, 0.0, 2.0, k2, alpha2=lambda s: s**3)
        np.testing.assert_allclose(A, A_h, rtol=1e-14)
        np.testing.assert_allclose(c, c_h, rtol=1e-12, atol=1e-12)
    with pytest.raises(PenaltyError, match=re.escape("params['k2'] (rate p2 of CLF 'cubic') must be a finite number")):
        SafetyFilter(HOCBF(di, 10 - di.state("p"), penalties=[1.0, 1.0], name="far"), clf=clf).filter(
            [0.0, 0.0], [0.0], {"k2": -1.0})


def test_relative_degree_1_with_its_own_class_k(rng):
    """``V = (v - 3)^2``, ``alpha(s) = s^3``: ``A = -2 (v - 3)``, ``c = -rate V^3``; linear class-K: the classic row."""
    di = double_integrator()
    V = (di.state("v") - 3) ** 2
    cubic = CLF(di, V, rate=0.5, class_k=power(3), name="speed")
    classic = CLF(di, V, rate=0.5, name="speed")
    assert cubic.degree == 1 and cubic.rate == 0.5
    for _ in range(10):
        x = rng.uniform(-5, 5, 2)
        e = x[1] - 3
        A, c, _ = cubic.evaluate(x)
        np.testing.assert_allclose([A[0], c], [-2 * e, -0.5 * e**6], rtol=1e-13)
        A, c, _ = classic.evaluate(x)
        np.testing.assert_allclose([A[0], c], [-2 * e, -0.5 * e**2], rtol=1e-13)
    assert "class_k=[psi^3]" in repr(cubic) and "class_k" not in repr(classic)


def test_filter_solves_the_relaxed_row_in_closed_form(rng):
    """A far-away wall (never active), the relative-degree-2 CLF violated by ``u_ref``: the two-variable QP
    ``min 1/2 H (a - u_ref)^2 + 1/2 w delta^2  s.t.  A a + c + delta >= 0`` splits the violation by the weights;
    where ``u_ref`` keeps the row, it passes unchanged. ``u_ref`` is placed so that five draws break the row and five
    keep it (with ``|p| >= 1``, ``|u_ref| <= 48``: the wall, ``a <= 100 - p - 2 v``, stays inactive)."""
    di = double_integrator()
    wall = HOCBF(di, 100 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    H, w = 2.0, 0.5
    clf = CLF(di, di.state("p") ** 2, rate=[1.0, 2.0], slack_weight=w, name="goal")
    sf = SafetyFilter(wall, H=[H], clf=clf)
    for broken in [True, False] * 5:
        x = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(1, 3), rng.uniform(-3, 3)])     # |A| = 2 |p| >= 2
        A, c, V, _ = hand_row(x, 0.0, 1.0, 2.0)
        violation = rng.uniform(0.5, 5.0) * (1.0 if broken else -1.0)
        u_ref = -(c + violation) / A                                # A u_ref + c = -violation
        lam = max(violation, 0.0) / (A @ A / H + 1.0 / w)
        u, res = sf.filter(x, u_ref)
        np.testing.assert_allclose(u, u_ref + lam * A / H, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(res.clf_slack, [lam / w], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(res.clf_values, [V], rtol=1e-14)
        assert (res.clf_slack[0] > 0) == broken and res.active.tolist() == [False]


def closed_loop(rows, clf, x0, seconds, dt=0.01):
    sf = SafetyFilter(rows, clf=clf, u_min=-2.0, u_max=2.0)
    x, xs, margins, active = np.array(x0, dtype=float), [], [], []
    for _ in range(round(seconds / dt)):
        u, res = sf.filter(x, [0.0])
        xs.append(x)
        margins.append(res.margins)
        active.append(res.active)
        x = clf.system.step(x, u, dt)
    return np.array(xs), np.array(margins), np.array(active)


def test_closed_loop_settles_near_the_goal_while_the_speed_limit_holds():
    """From p = -4 at rest, the CLF (rates 2, 2) would drive the double integrator to the goal faster than the
    speed limit ``v <= 1`` (an HOCBF of relative degree 1) allows; the filter keeps the limit and ``V = p^2``
    still falls from 16 to a neighbourhood of 0 (it cannot reach 0 exactly: ``L_g L_f V = 2 p`` vanishes there,
    so the slack takes over close to the goal)."""
    di = double_integrator()
    goal = CLF(di, di.state("p") ** 2, rate=[2.0, 2.0], slack_weight=100.0, name="goal")
    limit = HOCBF(di, 1.0 - di.state("v"), penalties=5.0, name="speed_limit")
    xs, margins, active = closed_loop(limit, goal, [-4.0, 0.0], 12.0)
    V = xs[:, 0] ** 2
    assert np.all(1.0 - xs[:, 1] >= -1e-9) and np.all(margins >= -1e-9)
    assert active[:, 0].sum() * 0.01 > 1.0                        # the limit held the speed for over a second
    first = np.argmax(V < 0.1)
    assert first > 0 and np.all(np.diff(V[: first + 1]) <= 1e-12)   # V decreases until it is small
    assert V[-400:].max() < 1e-2 and V[-1] < 1e-3 and V[-400:].max() < V[400:800].max()
    # without the limit (a wall far away) the same CLF goes faster than 1: the HOCBF row did the work
    wall = HOCBF(di, 100 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    free, _, _ = closed_loop(wall, goal, [-4.0, 0.0], 3.0)
    assert free[:, 1].max() > 1.5


def test_errors():
    di = double_integrator()
    p = di.state("p")
    w, a = ca.SX.sym("w"), di.control("a")
    drifting = ControlAffineSystem.from_dynamics([p, di.state("v"), w], [a], [di.state("v"), a, -w], name="drift")
    message = MESSAGES["undefined"].format(name="clf", controls=["a"], n=3, V=w**2)
    with pytest.raises(RelativeDegreeError, match=re.escape(message)):
        CLF(drifting, w**2)                                        # w' = -w: the control never reaches w
    message = ORDERS["orders"].format(what="rate of CLF 'goal'", m=2, got=3)
    with pytest.raises(ShapeError, match=re.escape(message)):
        CLF(di, p**2, rate=[1.0, 2.0, 3.0], name="goal")
    message = ORDERS["orders"].format(what="class_k of CLF 'goal'", m=2, got=1)
    with pytest.raises(ShapeError, match=re.escape(message)):
        CLF(di, p**2, class_k=[power(3)], name="goal")
    with pytest.raises(PenaltyError, match=re.escape("rate p2 of CLF 'goal' must be a finite number > 0, got -1")):
        CLF(di, p**2, rate=[1.0, -1.0], name="goal")
    with pytest.raises(ShapeError, match=re.escape(MESSAGES["scalar"].format(name="goal", shape=(2, 1)))):
        CLF(di, ca.vertcat(p, p), name="goal")
    with pytest.raises(AttributeError, match=re.escape(MESSAGES["rate_order"].format(name="goal", m=2))):
        _ = CLF(di, p**2, rate=[1.0, 2.0], name="goal").rate
