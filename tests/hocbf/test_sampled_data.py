"""Sampled-data rows: the a priori enclosure contains the flows, the bounds of psi_dot hold, and with them the
row stays >= 0 between samples under a zero-order hold where the plain row dips below (fine-step integration)."""

import dataclasses
import re

import casadi as ca
import numpy as np
import pytest

from benchmarks.robust_rows import scenarios, simulate
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import EnclosureError, NonFiniteInputError, ShapeError
from hocbf.robust import RobustRows
from hocbf.sampled import MESSAGES, HoldBounds, SampledDataMargin
from hocbf.uncertainty import BoxError
from tests.hocbf._systems import ROBUST_SYSTEMS, robust_system

T = 0.1


def _wall(penalties=(1.0, 2.0)):
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    return ConstraintSet([HOCBF(di, 1 - p, penalties=list(penalties), name="wall")])     # psi = -a - 3 v + 2 (1 - p)


def _flow(cs, x0, u, theta, steps=100, duration=T):
    """RK4 at duration / steps under the held u: states (steps + 1, B, n) of B samples."""
    step = cs.system.rk4_step(duration / steps).map(x0.shape[0])
    xs = [x0]
    for _ in range(steps):
        xs.append(np.asarray(step(xs[-1].T, u.T, theta.T[: cs.system.n_params])).T)
    return np.array(xs)


def _psi(cs, xs, u, theta):
    """psi_k(x(t), u) along flows xs (S, B, n): (S, B, r)."""
    fn = cs.function
    S, B, _ = xs.shape
    out = np.empty((S, B, cs.n_rows))
    for b in range(B):
        mapped = fn.map(S)(xs[:, b].T, np.tile(theta[b], (S, 1)).T)
        A, c = np.asarray(mapped[0]).T.reshape(S, cs.n_controls, cs.n_rows), np.asarray(mapped[1]).T
        out[:, b] = np.einsum("sqr,q->sr", A, u[b]) + c
    return out


def test_double_integrator_bounds_by_hand():
    """psi_dot = -2 v - 3 a; from x = (0, 1) the reachable speeds are [0.8, 1.2] (|a| <= 2, T = 0.1)."""
    zoh = SampledDataMargin(_wall(), T, -2.0, 2.0)
    hold = zoh.bounds([0.0, 1.0])
    assert np.isclose(hold.d0[0, 0], -2.4, atol=1e-9)
    assert np.allclose(hold.d1_lo, -3.0) and np.allclose(hold.d1_hi, -3.0) and np.allclose(hold.weight, 0.0)
    assert np.isclose(zoh.margin([0.0, 1.0])[0, 0], T * (2.4 + 6.0), rtol=1e-9)
    lo, hi = zoh.reach([0.0, 1.0])
    assert np.allclose(lo[0, 1], 0.8) and np.allclose(hi[0, 1], 1.2) and lo[0, 0] <= 0.0 and hi[0, 0] >= 0.12
    # braking is rewarded: the bound over the hold depends on the held control
    assert np.isclose(hold.rate(np.array([[-2.0]]))[0, 0], -2.4 + 6.0)
    assert np.isclose(hold.worst()[0, 0], T * 8.4, rtol=1e-9)


@pytest.mark.parametrize("name", list(ROBUST_SYSTEMS))
def test_reach_encloses_the_flows_and_psi_dot_is_bounded(name):
    cs, _, lo_u, hi_u, case = robust_system(name)
    zoh = SampledDataMargin(cs, T, lo_u, hi_u)
    rng = np.random.default_rng(0)
    x, theta, eps, _ = case(rng, 12)
    half = 0.5 * eps
    r_lo, r_hi = zoh.reach(x - half, x + half, theta)
    hold = zoh.bounds(x - half, x + half, theta)
    for _ in range(3):
        x0 = x - half + 2 * half * rng.random(x.shape)
        u1, u2 = rng.uniform(lo_u, hi_u, (2,) + (x.shape[0], cs.n_controls))
        first = _flow(cs, x0, u1, theta, 50, T / 2)
        xs = np.r_[first, _flow(cs, first[-1], u2, theta, 50, T / 2)[1:]]       # a switching control inside U
        assert (xs >= r_lo - 1e-12).all() and (xs <= r_hi + 1e-12).all()
    # d psi / dt under a held u never falls below m(u) on the reachable box
    x_dot = ca.Function("f", [cs.system.x, cs.system.u, cs.system.theta], [cs.system.x_dot])
    u_sym = cs.system.u
    psi = ca.mtimes(cs.A, u_sym) + cs.c
    rate = ca.Function("rate", [cs.system.x, u_sym, cs.theta], [ca.mtimes(ca.jacobian(psi, cs.system.x),
                                                                          cs.system.x_dot)])
    assert x_dot.n_in() == 3
    for b in range(x.shape[0]):
        xi = r_lo[b] + (r_hi[b] - r_lo[b]) * rng.random((200, cs.n_states))
        us = rng.uniform(lo_u, hi_u, (200, cs.n_controls))
        values = np.asarray(rate.map(200)(xi.T, us.T, np.tile(theta[b], (200, 1)).T)).T
        bound = hold.take(np.full(200, b)).rate(us)
        assert (values >= bound - 1e-9 * (1 + np.abs(values))).all()


@pytest.mark.parametrize("name", list(ROBUST_SYSTEMS))
def test_hold_rows_keep_psi_nonnegative_between_samples(name):
    """With the hold rows the true row stays >= 0 over the hold from every state of the error box; the plain
    rows at the same samples dip below zero in between (fine-step integration at 1 ms)."""
    cs, rr, lo_u, hi_u, case = robust_system(name)
    zoh = SampledDataMargin(cs, T, lo_u, hi_u)
    rng = np.random.default_rng(3)
    x, theta, eps, u_ref = case(rng, 30)
    eps = 0.2 * eps
    held = rr.filter(x, u_ref, BoxError(eps), theta, hold=zoh.bounds(x - eps, x + eps, theta))
    plain = rr.filter(x, u_ref, BoxError(np.zeros_like(eps)), theta)
    ok = held.optimal & plain.optimal
    assert ok.sum() >= 15
    assert (held.held[ok] >= -1e-9).all()
    dips = 0
    for trial in range(2):
        x0 = x - eps + 2 * eps * rng.random(x.shape) if trial else x
        psi_held = _psi(cs, _flow(cs, x0[ok], held.u[ok], theta[ok]), held.u[ok], theta[ok])
        lower = held.held[ok][None]
        assert (psi_held >= np.minimum(lower, 0) - 1e-9 * (1 + np.abs(psi_held))).all()
        assert (psi_held >= -1e-9 * (1 + np.abs(psi_held))).all()
        psi_plain = _psi(cs, _flow(cs, x[ok], plain.u[ok], theta[ok]), plain.u[ok], theta[ok])
        dips += int((psi_plain.min(axis=0) < -1e-6).any(axis=1).sum())
    assert dips >= 1


def test_constant_margin_and_region():
    cs, rr, lo_u, hi_u, _ = robust_system("unicycle")
    region = (np.array([-1.0, -2.0, -np.pi, -0.5]), np.array([4.0, 2.0, np.pi, 2.0]))
    local = SampledDataMargin(cs, T, lo_u, hi_u)
    declared = SampledDataMargin(cs, T, lo_u, hi_u, region=region)
    x = np.array([[1.5, 0.2, 0.1, 0.8], [0.5, -0.5, -0.2, 1.0]])
    nu_local, nu_region = local.margin(x), declared.margin(x)
    assert (nu_region >= nu_local - 1e-12).all() and (nu_region > nu_local).any()
    assert np.allclose(nu_region[0], nu_region[1])                       # one constant over the region
    res = rr.filter(x, np.zeros((2, 2)), BoxError(np.zeros(4)), margin=nu_local)
    assert (res.lower >= nu_local - 1e-9).all()
    with pytest.raises(EnclosureError, match=re.escape("leave the declared region (state 'v')")):
        declared.margin([1.5, 0.2, 0.1, 1.95])
    lipschitz = rr.filter(x, np.zeros((2, 2)), BoxError(np.zeros(4)), form="lipschitz", hold=local.bounds(x))
    assert (lipschitz.lower >= nu_local - 1e-9).all()


def test_finite_escape_time_has_no_enclosure():
    """x' = x^2 + u blows up at t = 1 from x = 1 (u = 0): no enclosure over T = 2, a valid one over T = 0.2."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    system = ControlAffineSystem.from_dynamics([x], [u], [x**2 + u])
    rows = ConstraintSet([HOCBF(system, 10 - x, penalties=[1.0], name="cap")])
    with pytest.raises(EnclosureError, match=re.escape("no a priori enclosure of the states reachable within "
                                                       "T = 2.0 s (batch entries [0])")):
        SampledDataMargin(rows, 2.0, -0.1, 0.1).reach([1.0])
    lo, hi = SampledDataMargin(rows, 0.2, -0.1, 0.1).reach([1.0])
    exact_fast = np.sqrt(0.1) * np.tan(np.arctan(1 / np.sqrt(0.1)) + np.sqrt(0.1) * 0.2)   # u = 0.1
    assert lo[0, 0] <= 1.0 and hi[0, 0] >= exact_fast > 1 / (1 - 0.2)


def test_bad_inputs():
    cs, rr, lo_u, hi_u, _ = robust_system("unicycle")
    with pytest.raises(EnclosureError, match=MESSAGES["box"].split(":")[0]):
        SampledDataMargin(cs, T, [-1.0, -np.inf], [1.0, 1.0])
    with pytest.raises(NonFiniteInputError, match=MESSAGES["box_nan"]):
        SampledDataMargin(cs, T, [-1.0, np.nan], [1.0, 1.0])
    with pytest.raises(ValueError, match=re.escape(MESSAGES["period"].format(got=0.0))):
        SampledDataMargin(cs, 0.0, lo_u, hi_u)
    with pytest.raises(ValueError, match=re.escape(MESSAGES["box_order"].format(control="omega", lo=2.0, hi=1.0))):
        SampledDataMargin(cs, T, [2.0, -1.0], [1.0, 1.0])
    zoh = SampledDataMargin(cs, T, lo_u, hi_u)
    with pytest.raises(ShapeError, match=re.escape("x_lo must have shape (n,) or (B, n) with n = 4")):
        zoh.margin([0.0, 0.0])
    with pytest.raises(NonFiniteInputError, match=re.escape(MESSAGES["x_nan"].format(name="x_lo", where=[0]))):
        zoh.margin([np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=re.escape(MESSAGES["x_order"].format(where=[0]))):
        zoh.margin([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    x = np.array([1.0, 0.0, 0.0, 0.5])
    with pytest.raises(TypeError, match="hold must be a hocbf.sampled.HoldBounds"):
        rr.filter(x, [0.0, 0.0], BoxError(np.zeros(4)), hold=np.zeros((1, 2)))
    narrow = SampledDataMargin(cs, T, 0.5 * lo_u, 0.5 * hi_u)
    with pytest.raises(ValueError, match="does not contain this filter's"):
        rr.filter(x, [0.0, 0.0], BoxError(np.zeros(4)), hold=narrow.bounds(x))
    assert isinstance(zoh.bounds(x), HoldBounds)
    wide = RobustRows(cs, 0.5 * lo_u, 0.5 * hi_u)
    assert wide.filter(x, [0.0, 0.0], BoxError(np.zeros(4)), hold=zoh.bounds(x)).optimal[0]


def test_closed_loop_smoke():
    """A few ACC episodes at 1 ms between 0.1 s samples: the plain row dips between samples, the hold rows do not;
    with noise the box form keeps the true barrier >= 0 (the full evidence: benchmarks/robust_rows.py)."""
    sc = dataclasses.replace(scenarios()["acc"], steps=80)
    plain = simulate(sc, "plain", np.zeros(3), 6, seed=1)
    held = simulate(sc, "zoh", np.zeros(3), 6, seed=1)
    assert plain["psimin"].min() < 0 <= held["psimin"].min() and held["bmin"].min() >= 0
    box = simulate(sc, "box", sc.noise[-1], 6, seed=2)
    assert box["bmin"].min() >= 0 and box["not_optimal"] == 0
