"""The centred form expanded at the optimal point of each cell (``Feasible._lower_centred_bounds`` for the rows,
the upper-optimal one in ``Feasible._scope_bounds`` for the tightest psi): a hand derivation, containment at >= 10^5
random points and at the corners of the vehicle's rows, and what it certifies."""

import itertools

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.claims import build_claim
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.classk import linear
from hocbf.models import BICYCLE_U_MAX, BICYCLE_U_MIN
from tests._systems import driving_rows


def _integrator_claim():
    """``x' = u``, ``b = x`` with a symbolic penalty ``p``: the row is ``u + p x`` over ``z = (x, p)``."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    sysm = ControlAffineSystem(x, u, ca.SX(0.0), ca.SX(1.0), name="integrator")
    p = ca.SX.sym("p")
    row = HOCBF(sysm, x, class_k=[linear()], penalties=[p], name="wall")
    return build_claim("feasible", ConstraintSet([row]), ([-1.0], [1.0]), ("x", "p"), np.array([-1.0, 1.0]),
                       np.array([3.0, 2.0]), {"scope": "all"})


def _pieces(claim, lo, hi, u, lam=None, K=None):
    """The cells' enclosure data and the interval gradients of the rows at the law ``u + K (z - m)``."""
    E = claim._add_jacobian(claim._enclose(lo, hi))
    B = lo.shape[0]
    R, q = claim.rows.n_rows, claim.rows.n_controls
    lam = np.zeros((B, R, claim.P)) if lam is None else lam
    K = np.zeros((B, q, claim.k)) if K is None else K
    _, grad = claim._bounds(E, u, K, lam)
    return E, K, lam, grad


def test_hand_derivation_on_a_bilinear_row():
    """``u + p x`` on ``x in [-1, 3]``, ``p in [1, 2]``: gradient ``[p, x] in [1, 2] x [-1, 3]``. Midpoint
    ``(1, 1.5)``: ``u + 1.5 - 2 * 2 - 0.5 * 3 = u - 4``. Lower-optimal point: ``x = -1`` (increasing in x),
    ``p = (3 * 1 + 1 * 2) / 4 = 1.25``: ``u - 1.25 + [1, 2] [0, 4] + [-1, 3] [-0.25, 0.75] >= u - 2``, the exact
    minimum (at ``x = -1``, ``p = 2``); likewise at an affine control law."""
    claim = _integrator_claim()
    lo, hi = np.array([[-1.0, 1.0]]), np.array([[3.0, 2.0]])
    u = np.array([[0.5]])
    E, K, lam, grad = _pieces(claim, lo, hi, u)
    low = claim._lower_centred_bounds(E, u, K, lam, grad, np.full((1, 1), -np.inf))
    assert low[0, 0] == pytest.approx(0.5 - 2.0, abs=1e-12)
    assert low[0, 0] <= 0.5 - 2.0                                   # outward rounded: never above the minimum
    cen = E["val_c"][0] + 0.5 * E["val_A"][0] - 4.0                 # the midpoint form, for comparison
    assert cen[0, 0] == pytest.approx(0.5 + 1.5 - 4.0, abs=1e-12)
    # a row already proved is not recomputed
    assert claim._lower_centred_bounds(E, u, K, lam, grad, np.zeros((1, 1)))[0, 0] == -np.inf
    # the affine law u(z) = 0.5 + 0.25 (x - 1): row 0.25 + (p + 0.25) x, gradient [p + 0.25, x]; the same point
    # (-1, 1.25), where u = 0 and the row is -1.25, gives -1.25 + 0 - 0.75 = -2, the exact minimum
    K = np.array([[[0.25, 0.0]]])
    E, K, lam, grad = _pieces(claim, lo, hi, u, K=K)
    low = claim._lower_centred_bounds(E, u, K, lam, grad, np.full((1, 1), -np.inf))
    assert low[0, 0] == pytest.approx(-2.0, abs=1e-12) and low[0, 0] <= -2.0


@pytest.fixture(scope="module")
def vehicle_claim():
    cs = driving_rows()
    deployed = fz.enlarge(cs, (BICYCLE_U_MIN, BICYCLE_U_MAX), rows=["obs0"], max_depth=1, method="lse",
                          lse_tolerance=1.0)
    states = {"s": (-30.0, 45.0), "d": (-2.0, 1.3), "mu": (-0.33, 0.28), "v": (0.5, 7.0), "delta": (-0.34, 0.46)}
    params = {"obs0_s": 0.0, "obs0_d": (6.0, 6.5), "kappa": 0.0, "obs0_p1": (0.2, 4.0), "obs0_p2": (0.2, 4.0)}
    region = fz.Region(states, params).resolve(deployed.constraints.system.state_names,
                                               deployed.constraints.param_names)
    box = (BICYCLE_U_MIN, BICYCLE_U_MAX)
    return build_claim("feasible", deployed.constraints, box, region.names, region.lo, region.hi)


def _random_cells(claim, rng, n, scale):
    span = claim.hi - claim.lo
    centre = claim.lo + span * rng.random((n, span.size))
    width = span * rng.uniform(0.0, scale, (n, span.size))
    return np.maximum(centre - width, claim.lo), np.minimum(centre + width, claim.hi)


def _row_values(claim, z, u, lam, K, m):
    """The rows minus the multiplied psi at points ``z`` (N, n + k) under the laws ``u + K (z - m)``."""
    ev = claim.rows.evaluate(z)
    uz = u + np.einsum("nqk,nk->nq", K, (z - m)[:, claim.varying])
    return np.einsum("nrq,nq->nr", ev["A"], uz) + ev["c"] - np.einsum("nrp,np->nr", lam, ev["psi"])


def test_vehicle_rows_contain_their_values_at_random_points_and_corners(vehicle_claim):
    """1000 cells x 100 random points, and every corner (2^8) of 40 cells, at random controls, affine laws (a third
    of the cells) and multipliers: the bound is below every row value (a containment failure would be a false
    certificate), and the psi bounds contain the psi."""
    claim = vehicle_claim
    rng = np.random.default_rng(11)
    lo, hi = _random_cells(claim, rng, 1000, 0.06)
    B, R, P = lo.shape[0], claim.rows.n_rows, claim.P
    u = claim.box.u_min + (claim.box.u_max - claim.box.u_min) * rng.random((B, 2))
    lam = rng.uniform(0.0, 2.0, (B, R, P)) * (rng.random((B, R, P)) < 0.3)
    K = rng.normal(0.0, 0.05, (B, 2, claim.k)) * (rng.random((B, 1, 1)) < 0.3)
    E, K, lam, grad = _pieces(claim, lo, hi, u, lam, K)
    low = claim._lower_centred_bounds(E, u, K, lam, grad, np.full((B, R), -np.inf))
    assert np.isfinite(low).mean() > 0.9
    psi_lo, psi_hi = claim._scope_bounds(E)                 # with the upper-optimal expansion of the tightest psi
    for _ in range(100):
        z = lo + (hi - lo) * rng.random(lo.shape)
        vals = _row_values(claim, z, u, lam, K, E["m"])
        assert np.all(~np.isfinite(vals) | (vals >= low))
        psi = claim.rows.evaluate(z)["psi"]
        assert np.all((psi >= psi_lo) & (psi <= psi_hi))
    var = claim.varying
    bits = np.array(list(itertools.product([False, True], repeat=var.size)))
    for b in range(40):
        z = np.tile(lo[b], (bits.shape[0], 1))
        z[:, var] = np.where(bits, hi[b, var], lo[b, var])
        n = z.shape[0]
        vals = _row_values(claim, z, np.tile(u[b], (n, 1)), np.tile(lam[b], (n, 1, 1)), np.tile(K[b], (n, 1, 1)),
                           np.tile(E["m"][b], (n, 1)))
        assert np.all(~np.isfinite(vals) | (vals >= low[b]))
        psi = claim.rows.evaluate(z)["psi"]
        assert np.all((psi >= psi_lo[b]) & (psi <= psi_hi[b]))


def test_it_certifies_cells_the_midpoint_form_does_not_and_replay_reproves_them(vehicle_claim, monkeypatch):
    """On cells of the vehicle's region the lower-optimal expansion certifies more (measured: 1500 against 1417 of
    these 3000 cells; not a superset: the interval-linearised LP's control follows the bounds); every cell it
    certifies is re-proved from its witness."""
    claim = vehicle_claim
    rng = np.random.default_rng(5)
    lo, hi = _random_cells(claim, rng, 3000, 0.15)
    with_it = claim.assess(lo, hi)
    monkeypatch.setattr(type(claim), "_lower_centred_bounds", lambda self, E, u, K, lam, grad, best:
                        np.full(best.shape, -np.inf))
    without = claim.assess(lo, hi)
    monkeypatch.undo()
    assert with_it.certified.sum() >= without.certified.sum() + 0.02 * lo.shape[0]
    c = np.flatnonzero(with_it.certified)
    assert claim.recheck(lo[c], hi[c], with_it.kind[c], with_it.index[c], with_it.data[c]).all()
