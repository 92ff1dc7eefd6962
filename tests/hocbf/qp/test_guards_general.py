"""The general method verifies what it can: the compiled kernel's weakly active rows are verified optima, a feasible
QP far from v0 is no infeasibility certificate, a gap too small for a Farkas certificate is flagged as the torch
method flags it; the torch interior point and exact re-solve (:func:`hocbf.qp.general.solve_general`) return the
planted optimum, hold the active rows to the rounding of the point's own size, stop when converged and solve each
instance of a batch as it solves it alone; the fast path's final check is the validating path's formula."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import hocbf.qp._general_c as general_c  # noqa: E402
from hocbf.qp import Status, solve_qp  # noqa: E402
from hocbf.qp.general import solve_general  # noqa: E402
from hocbf.qp.solve import _verified  # noqa: E402
from tests.hocbf.qp._reference import planted_qp  # noqa: E402

EPS = np.finfo(np.float64).eps
TOL = 1000 * EPS
D = torch.float64


@pytest.fixture
def kernel():
    if not general_c.available(torch.zeros(1, dtype=D)):
        pytest.skip("the compiled general kernel is not available (no C compiler)")


def _batch(problems):
    """``(L, F, G, h)`` batched from planted problems ``(H, F, G, h, ...)``, with ``L`` the Cholesky factor of H."""
    return [torch.tensor(np.stack([np.linalg.cholesky(p[0]) if j == 0 else p[j] for p in problems]))
            for j in range(4)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weakly_active_rows_are_verified_by_the_kernel(kernel, seed):
    rng = np.random.default_rng(seed)
    # 2 strictly active rows, 1 weakly active (zero slack, zero multiplier), 3 inactive; u_star known by construction
    H, F, G, h, u_star, lam, _ = planted_qp(rng, 4, 6, 2, weak=1)
    t = [torch.tensor(x).unsqueeze(0) for x in (H, F, G, h)]
    sol = general_c.solve_general_c(*t, TOL, 50)
    assert int(sol.code[0]) == 0  # verified in C, not handed to the torch interior point
    np.testing.assert_allclose(sol.u[0].numpy(), u_star, atol=1e-12)
    np.testing.assert_allclose(sol.multipliers[0].numpy(), lam, atol=1e-10)


def test_a_feasible_region_far_from_v0_is_solved_not_declared_infeasible(kernel):
    # u_1 + d u_2 <= -1 and -u_1 + d u_2 <= -1 with d = 1e-3: feasible only for u_2 <= -1/d; min |u|^2 is at
    # (0, -1000, 0, 0) (by symmetry u_1 = 0, both rows active), 1000 data scales from v0 = 0
    d = 1e-3
    G = torch.tensor([[1.0, d, 0.0, 0.0], [-1.0, d, 0.0, 0.0]], dtype=torch.float64)
    res = solve_qp(torch.eye(4, dtype=torch.float64), torch.zeros(4, dtype=torch.float64), G,
                   torch.tensor([-1.0, -1.0], dtype=torch.float64), method="general", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    np.testing.assert_allclose(res.u.numpy(), [0.0, -1.0 / d, 0.0, 0.0], atol=1e-9)
    # stationarity by hand: u + G^T lam = 0 -> lam_1 = lam_2 = 1 / (2 d^2)
    np.testing.assert_allclose(res.multipliers.numpy(), [0.5 / d**2] * 2, rtol=1e-9)


def _slab4(gap, scale):
    """Four controls: u_1 <= scale and u_1 >= scale (1 + gap), u_j <= 5 scale for the others; u_ref = 0."""
    G = np.zeros((5, 4))
    G[0, 0], G[1, 0] = 1.0, -1.0
    G[2:, 1:] = np.eye(3)
    h = np.array([scale, -scale * (1 + gap), 5 * scale, 5 * scale, 5 * scale])
    return [torch.tensor(x) for x in (np.eye(4), np.zeros(4), G, h)]


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
def test_a_gap_within_the_rows_rounding_scale_is_optimal_and_beyond_it_is_flagged(kernel, scale):
    # the final check holds a row to tol (|g| (|u| + |F| / max H_jj) + |h|) = 2 tol scale here: 4e-13 is rounding
    res = solve_qp(*_slab4(4e-13, scale), method="general", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert abs(res.u[0].item() - scale * (1 + 4e-13)) <= 1e-15 * scale and torch.all(res.u[1:] == 0)
    # 1e-11 is no rounding: never optimal (too small a gap for a Farkas certificate: flagged inaccurate)
    res = solve_qp(*_slab4(1e-11, scale), method="general", infeasible="flag")
    assert int(res.status) in (Status.INFEASIBLE, Status.INACCURATE)


@pytest.mark.parametrize("gap, status", [(1e-11, Status.INACCURATE), (1e-3, Status.INACCURATE),
                                         (1e-2, Status.INFEASIBLE)])
def test_the_kernel_accepts_a_farkas_certificate_only_where_the_torch_method_does(kernel, monkeypatch, gap, status):
    # data scale 5 (the loose rows): y = (1/2, 1/2) on the two slab rows gives W^T y = 0 and a gap of gap / 10 data
    # scales; a certificate needs more than max(tol, eps^(1/2))^(1/2) = eps^(1/4) = 1.2e-4, i.e. gap > 1.2e-3:
    # below it the instance is flagged (never optimal, never called infeasible), whichever implementation solves it
    res = solve_qp(*_slab4(gap, 1.0), method="general", infeasible="flag")
    with monkeypatch.context() as mp:
        mp.setattr(general_c, "available", lambda *t: False)
        torch_res = solve_qp(*_slab4(gap, 1.0), method="general", infeasible="flag")
    assert int(res.status) == int(torch_res.status) == status


def test_the_final_checks_formula_at_its_rounding_boundary():
    # a row g . u <= h with g = (1, 0), h = 1, F = 0, H = I: an excess e is accepted while
    # e <= tol (||g|| ||u|| + |h|) = tol (2 + e); tol = 2^-30 makes every number below exact (the fused kernels
    # evaluate the same formula: test_speed_paths.py compares them)
    t = 2.0**-30
    u = torch.tensor([[1 + 1.5 * t, 0.0], [1 + 2.5 * t, 0.0]], dtype=D)
    G, h, F = torch.tensor([[[1.0, 0.0]]], dtype=D), torch.tensor([[1.0]], dtype=D), torch.zeros(2, 2, dtype=D)
    optimal = torch.full((2,), int(Status.OPTIMAL), dtype=torch.long)
    expected = [int(Status.OPTIMAL), int(Status.INACCURATE)]
    assert _verified(optimal, u, torch.eye(2, dtype=D).expand(2, 2, 2), F, G, h, t).tolist() == expected


# ---------------------------------------------------------------- the torch implementation (solve_general itself)

def test_a_feasible_unconstrained_minimiser_is_returned_with_no_active_row():
    # H = I, u_ref = -F = (1, 2, -0.5) holds u_1 <= 5 and u_2 <= 5 with slack
    F = torch.tensor([[-1.0, -2.0, 0.5]], dtype=D)
    G = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]], dtype=D)
    sol = solve_general(None, F, G, torch.tensor([[5.0, 5.0]], dtype=D), TOL)
    assert sol.status.tolist() == [Status.OPTIMAL]
    assert sol.u.tolist() == [[1.0, 2.0, -0.5]] and not sol.active_mask.any() and torch.all(sol.multipliers == 0)


@pytest.mark.parametrize("q, m", [(3, 5), (5, 8)])
def test_a_homogeneous_vertex_is_returned_exactly(q, m):
    # q rows through the origin with positive multipliers: u* = 0; any other point breaks a row g . u <= 0
    rng = np.random.default_rng(q)
    problems = [planted_qp(rng, q, m, q, cond=1.0, scale=0.0) for _ in range(8)]
    sol = solve_general(*_batch(problems), TOL)
    assert torch.all(sol.status == Status.OPTIMAL)
    assert torch.all(sol.u == 0.0)


@pytest.mark.parametrize("q, m", [(3, 5), (5, 8)])
def test_the_active_rows_hold_a_small_vertex_to_its_own_rounding(q, m):
    # the vertex is 1e-12 of the data scale (the multipliers and inactive slacks are of order 1): each active row
    # must hold u to the rounding of its own evaluation, |g . u - h| <= c eps (||g|| ||u|| + |h|), not to the
    # rounding of the data scale (which would be 1e12 times larger relative to u)
    rng = np.random.default_rng(q + 10)
    problems = [planted_qp(rng, q, m, q, cond=1.0, scale=1e-12) for _ in range(16)]
    sol = solve_general(*_batch(problems), TOL)
    assert torch.all(sol.status == Status.OPTIMAL)
    for b, (_, _, G, h, u_star, _, active) in enumerate(problems):
        u = sol.u[b].numpy()
        g, hb = G[active], h[active]
        excess = np.abs(g @ u - hb) / (np.linalg.norm(g, axis=1) * np.linalg.norm(u) + np.abs(hb))
        assert excess.max() <= 20 * EPS, b
        np.testing.assert_allclose(u, u_star, rtol=1e-12)


@pytest.mark.parametrize("c", [3.1, 4.0, 4.9])
def test_a_row_with_slack_beyond_the_rounding_tolerance_does_not_move_the_optimum(c):
    # H = I, u_ref = (0, 2), u_2 <= 1 active (u* = (0, 1)), u_1 <= c tol inactive; data scale max(||v0||, |h|) = 2,
    # unit-scale point (0, 1/2): a row counts as held with equality to tol (1 + 1/2) data scales = 3 tol; a slack of
    # c tol > 3 tol is not rounding, and u* is returned exactly
    F = torch.tensor([[0.0, -2.0]], dtype=D)
    G = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]], dtype=D)
    sol = solve_general(None, F, G, torch.tensor([[1.0, c * TOL]], dtype=D), TOL)
    assert sol.status.tolist() == [Status.OPTIMAL]
    assert sol.u.tolist() == [[0.0, 1.0]]
    np.testing.assert_allclose(sol.multipliers.numpy(), [[1.0, 0.0]], atol=1e-12)


@pytest.mark.parametrize("q, m, n_active, weak, seed", [(6, 20, 4, 2, 51), (8, 24, 5, 2, 101), (6, 20, 4, 2, 147)])
def test_planted_problems_are_solved_to_their_optimum(q, m, n_active, weak, seed):
    # vertices and edges with weakly active rows at scales 1e-3 to 1e3, where an interior point stopped before
    # its complementarity gap reaches tol (relative to 1 + ||v - v0||^2 / 2) guesses an active set the
    # corrections cannot repair
    rng = np.random.default_rng(seed)
    problem = planted_qp(rng, q, m, n_active, weak=weak, scale=10.0 ** rng.uniform(-3, 3))
    sol = solve_general(*_batch([problem]), TOL)
    u_star = problem[4]
    assert sol.status.tolist() == [Status.OPTIMAL]
    np.testing.assert_allclose(sol.u[0].numpy(), u_star, rtol=0, atol=1e-9 * (1 + np.abs(u_star).max()))


def test_the_interior_point_stops_once_converged_when_no_row_is_active():
    # u_ref = (1, 0) holds u_2 <= 1/2 with slack: the iterates converge in a few steps (the dual residual is
    # measured against 1 + max |v0| + max z, not against the vanishing multiplier alone)
    sol = solve_general(None, torch.tensor([[-1.0, 0.0]], dtype=D), torch.tensor([[[0.0, 1.0]]], dtype=D),
                        torch.tensor([[0.5]], dtype=D), TOL)
    assert sol.status.tolist() == [Status.OPTIMAL] and sol.u.tolist() == [[1.0, 0.0]]
    assert sol.iterations <= 10


def _active_sets(sol, b):
    return set(sol.active_index[b][sol.active_mask[b]].tolist())


@pytest.mark.parametrize("seed", [1, 2])
def test_an_instance_gets_the_same_active_set_in_a_batch_as_alone(seed):
    # two weakly active rows per instance (zero slack, zero multiplier): whether they are kept in the active set,
    # which the backward pass differentiates through, must not depend on the other instances of the batch
    rng = np.random.default_rng(seed)
    L, F, G, h = _batch([planted_qp(rng, 4, 8, 2, weak=2) for _ in range(8)])
    together = solve_general(L, F, G, h, TOL)
    for b in range(8):
        alone = solve_general(L[b:b + 1], F[b:b + 1], G[b:b + 1], h[b:b + 1], TOL)
        assert _active_sets(together, b) == _active_sets(alone, 0), b
        torch.testing.assert_close(together.u[b], alone.u[0], rtol=0, atol=1e-14)
