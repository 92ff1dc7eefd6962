"""The exact QP at its tolerances: infeasible by 1e-11, feasible to rounding, the rounding fallback, and the
two-control vertex of nearly parallel rows (compiled kernel and torch path side by side); with three controls the
smallest optimal active set at weakly active rows, absent rows, many rows and a batch split into chunks."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import hocbf.qp._planar_c as planar_c  # noqa: E402
from hocbf.qp import Status, solve_qp  # noqa: E402
from tests.hocbf.qp._reference import clarabel_qp, planted_qp  # noqa: E402

EPS = np.finfo(np.float64).eps


def _solve(H, F, G, h, **kw):
    res = solve_qp(*(torch.tensor(np.asarray(t, float)) for t in (H, F, G, h)), method="exact", infeasible="flag",
                   **kw)
    return res.u.numpy(), int(res.status), res.multipliers.numpy()


def _slab(q, gap, scale):
    """``u_1 <= scale`` and ``u_1 >= scale (1 + gap)`` (infeasible by the relative gap), plus loose rows on the
    other coordinates; ``u_ref = 0``."""
    G = np.zeros((2 + (q - 1), q))
    G[0, 0], G[1, 0] = 1.0, -1.0
    h = [scale, -scale * (1 + gap)]
    for j in range(1, q):
        G[1 + j, j] = 1.0
        h.append(5.0 * scale)
    return np.eye(q), np.zeros(q), G, np.array(h)


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
@pytest.mark.parametrize("q", [1, 3])
def test_infeasible_by_a_relative_gap_of_1e_11_is_infeasible(q, scale):
    _, status, _ = _solve(*_slab(q, 1e-11, scale))
    assert status == Status.INFEASIBLE


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
@pytest.mark.parametrize("q", [1, 3])
def test_a_gap_of_rounding_size_is_feasible_at_the_tighter_row(q, scale):
    # u_1 >= scale (1 + 1e-14) and u_1 <= scale: 45 ulps apart, within the 1000 eps tolerance; the closest point to
    # u_ref = 0 on the tighter row is u_1 = scale (1 + 1e-14), the other coordinates stay 0
    u, status, lam = _solve(*_slab(q, 1e-14, scale))
    assert status == Status.OPTIMAL
    assert abs(u[0] - scale * (1 + 1e-14)) <= 4 * EPS * scale and np.all(u[1:] == 0.0)
    assert lam[0] == 0.0 and lam[1] == pytest.approx(scale * (1 + 1e-14), rel=1e-12)


@pytest.mark.parametrize("u_ref, expected, lam", [(0.0, 1 + 1e-9, [0.0, 1 + 1e-9]), (3.0, 1.0, [2.0, 0.0])])
def test_no_clean_candidate_falls_back_to_the_dual_feasible_one(u_ref, expected, lam):
    # with tol = 1e-6, u <= 1 and u >= 1 + 1e-9 are both held by u = 1 and by u = 1 + 1e-9 (each breaks the other
    # row by 1e-9: not clean, but within tol): the answer is the one whose multiplier is >= 0
    u, status, got = _solve([[1.0]], [-u_ref], [[1.0], [-1.0]], [1.0, -(1 + 1e-9)], tol=1e-6)
    assert status == Status.OPTIMAL
    assert u[0] == pytest.approx(expected, abs=4 * EPS)
    np.testing.assert_allclose(got, lam, rtol=1e-12, atol=1e-15)


def _nearly_parallel(delta, y=0.5):
    """Rows u_1 <= 1 and u_1 + delta u_2 <= 1 + delta y meet at (1, y); u_ref = (3, y + delta) = (1, y) + g_1 + g_2,
    so the vertex is the solution with multipliers (1, 1) (by hand: u - u_ref + G^T lam = 0)."""
    return np.eye(2), -np.array([3.0, y + delta]), np.array([[1.0, 0.0], [1.0, delta]]), np.array([1.0, 1 + delta * y])


@pytest.mark.parametrize("delta", [1e-4, 1e-7, 1e-10, 1e-13, 1e-15])
def test_two_controls_nearly_parallel_rows_kernel_and_torch_agree(monkeypatch, delta):
    problem = _nearly_parallel(delta)
    u_c, status_c, lam_c = _solve(*problem)
    monkeypatch.setattr(planar_c, "available", lambda *t: False)
    u_t, status_t, lam_t = _solve(*problem)
    assert status_c == status_t == Status.OPTIMAL
    assert np.abs(u_c - u_t).max() <= 2 * EPS
    # the vertex (1, 0.5) to the conditioning of the rows (eps / delta); for rows parallel to rounding the
    # projection on either row is as good: within delta of the vertex
    assert u_c[0] == pytest.approx(1.0, abs=2 * EPS)
    assert abs(u_c[1] - 0.5) <= 10 * EPS / delta + 2 * delta
    G, h = problem[2], problem[3]
    assert np.all(G @ u_c - h <= 1000 * EPS * (np.abs(G) @ np.abs(u_c) + np.abs(h)))
    assert np.all(lam_c >= 0) and np.all(lam_t >= 0)


def test_two_controls_well_separated_vertex_multipliers():
    u, status, lam = _solve(*_nearly_parallel(1e-4))
    assert status == Status.OPTIMAL
    np.testing.assert_allclose(u, [1.0, 0.5], atol=1e-11)
    np.testing.assert_allclose(lam, [1.0, 1.0], atol=1e-6)


@pytest.mark.parametrize("q", [1, 2, 3])
def test_unconstrained_point_when_no_row_binds(q):
    # u_ref = 0.75 inside every row: u = u_ref exactly, no multiplier
    H, _, G, h = _slab(q, -0.5, 1.0)   # 0.5 <= u_1 <= 1, u_j <= 5
    u_ref = np.full(q, 0.75)
    u, status, lam = _solve(H, -u_ref, G, h)
    assert status == Status.OPTIMAL
    np.testing.assert_array_equal(u, u_ref)
    assert np.all(lam == 0.0)


@pytest.fixture(params=["kernel", "torch"])
def planar_path(request, monkeypatch):
    """The two-control method through the compiled kernel, or through its torch implementation."""
    if request.param == "torch":
        monkeypatch.setattr(planar_c, "available", lambda *t: False)
    return request.param


@pytest.mark.parametrize("u_ref, expected, lam", [((0.0, 0.3), (1 + 1e-9, 0.3), [0.0, 1 + 1e-9, 0.0]),
                                                  ((3.0, 0.3), (1.0, 0.3), [2.0, 0.0, 0.0])])
def test_two_controls_no_clean_candidate_falls_back_to_the_dual_feasible_one(planar_path, u_ref, expected, lam):
    # u_1 <= 1 and u_1 >= 1 + 1e-9 (within tol = 1e-6 of each other), u_2 <= 5 loose: as with one control
    u, status, got = _solve(np.eye(2), -np.array(u_ref), [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]],
                            [1.0, -(1 + 1e-9), 5.0], tol=1e-6)
    assert status == Status.OPTIMAL
    np.testing.assert_allclose(u, expected, rtol=0, atol=4 * EPS)
    np.testing.assert_allclose(got, lam, rtol=1e-12, atol=1e-15)


def test_two_controls_a_dual_feasible_vertex_that_breaks_a_third_row_is_not_chosen(planar_path):
    # u_1 <= 1, u_2 <= 1, u_1 + u_2 <= 1.5 and u_ref = (5, 2). By hand: the vertex of rows 0 and 1, (1, 1), has
    # multipliers (4, 1) >= 0 but breaks row 2 by 0.5; the projections on single rows break other rows; the
    # solution is the vertex of rows 0 and 2, (1, 0.5), with multipliers (2.5, 0, 1.5)
    u, status, lam = _solve(np.eye(2), [-5.0, -2.0], [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], [1.0, 1.0, 1.5])
    assert status == Status.OPTIMAL
    np.testing.assert_allclose(u, [1.0, 0.5], atol=4 * EPS)
    np.testing.assert_allclose(lam, [2.5, 0.0, 1.5], atol=1e-12)


@pytest.mark.parametrize("excess", [2e-14, 1e-13, 2e-13])
@pytest.mark.parametrize("q", [1, 2, 3])
def test_a_reference_outside_a_row_by_less_than_tol_is_projected_onto_it(excess, q, planar_path):
    # u_ref breaks u_1 <= 1 by 90 .. 900 ulps (within the 1000 eps tolerance, but not rounding): the projection,
    # which holds the row exactly, is returned, with the multiplier u_ref_1 - 1
    u_ref = np.full(q, 0.5)
    u_ref[0] = 1 + excess
    G = np.eye(q)
    u, status, lam = _solve(np.eye(q), -u_ref, G, np.ones(q))
    assert status == Status.OPTIMAL
    assert u[0] == 1.0 and np.all(u[1:] == 0.5)
    assert lam[0] == pytest.approx(excess, rel=0.02) and np.all(lam[1:] == 0.0)


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
@pytest.mark.parametrize("q", [1, 2, 3])
def test_the_feasibility_boundary_is_tol_times_the_rows_rounding_scale(q, scale, planar_path):
    # at the candidate u_1 = scale (1 + gap) the broken row u_1 <= scale has rounding scale |g| |u| + |h| = 2 scale:
    # a relative gap up to 2 tol = 4.4e-13 is rounding (feasible), beyond it the QP is infeasible
    assert _solve(*_slab(q, 4.0e-13, scale))[1] == Status.OPTIMAL
    assert _solve(*_slab(q, 4.6e-13, scale))[1] == Status.INFEASIBLE


def _planted_batch(problems):
    return [torch.tensor(np.stack([p[j] for p in problems])) for j in range(4)]


@pytest.mark.parametrize("n_active, weak", [(3, 0), (2, 1), (1, 1), (1, 2)])
def test_the_active_set_is_the_strictly_active_rows(n_active, weak):
    # vertices, and rows through the optimum with zero multiplier: the candidates with and without those are the
    # same point to rounding, and the smallest set, the strictly active rows, is the answer (its KKT gradient is the
    # one at a point where the weak rows could be dropped)
    rng = np.random.default_rng(30 + 3 * n_active + weak)
    problems = [planted_qp(rng, 3, 5, n_active, weak=weak) for _ in range(32)]
    res = solve_qp(*_planted_batch(problems), method="exact", infeasible="flag")
    assert torch.all(res.status == Status.OPTIMAL)
    for b, (_, _, _, _, u_star, lam, active) in enumerate(problems):
        assert res.active[b].tolist() == active.tolist(), b
        np.testing.assert_allclose(res.u[b].numpy(), u_star, rtol=0, atol=1e-12 * (1 + np.abs(u_star).max()))
        np.testing.assert_allclose(res.multipliers[b].numpy(), lam, rtol=0, atol=1e-10)


def test_an_absent_row_never_binds():
    # u_1 <= 0.5 and an absent row (h = +inf) on u_2: u_ref = (1, 1, 1) goes to (0.5, 1, 1)
    res = solve_qp(torch.eye(3, dtype=torch.float64), -torch.ones(3, dtype=torch.float64),
                   torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64),
                   torch.tensor([0.5, float("inf")], dtype=torch.float64), method="exact", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert res.u.tolist() == [0.5, 1.0, 1.0] and res.active.tolist() == [True, False]


def test_sixty_rows_beyond_the_chunk_budget_are_solved():
    # 60 rows: 36051 candidates x 60 rows exceed the chunk budget of 2^21 entries for a single instance, which is
    # still solved (against Clarabel)
    rng = np.random.default_rng(7)
    H, F, G, h, u_star, _, _ = planted_qp(rng, 3, 60, 2)
    res = solve_qp(*(torch.tensor(x) for x in (H, F, G, h)), method="exact")
    ref, status = clarabel_qp(H, F, G, h)
    assert status == "Solved" and int(res.status) == Status.OPTIMAL
    np.testing.assert_allclose(res.u.numpy(), u_star, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.u.numpy(), ref, rtol=0, atol=1e-7)


def test_a_batch_split_into_chunks_is_solved_instance_by_instance():
    # 20 rows (1351 candidates): 77 instances per chunk, so 80 instances take two chunks
    rng = np.random.default_rng(8)
    problems = [planted_qp(rng, 3, 20, 2) for _ in range(80)]
    res = solve_qp(*_planted_batch(problems), method="exact")
    assert torch.all(res.status == Status.OPTIMAL)
    np.testing.assert_allclose(res.u.numpy(), np.stack([p[4] for p in problems]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.multipliers.numpy(), np.stack([p[5] for p in problems]), rtol=0, atol=1e-10)


def test_random_qps_at_a_loose_tolerance_are_solved_to_their_optimum():
    # tol = 1e-2 widens the primal test: on these 400 random QPs (3 controls, 5 rows) every instance
    # Clarabel solves is still OPTIMAL at Clarabel's point, and every instance it proves infeasible is flagged
    rng = np.random.default_rng(7000)
    F, G, h = rng.standard_normal((400, 3)) * 3, rng.standard_normal((400, 5, 3)), rng.standard_normal((400, 5))
    res = solve_qp(None, *(torch.tensor(x) for x in (F, G, h)), method="exact", infeasible="flag", tol=1e-2)
    compared = 0
    for b in range(400):
        ref, status = clarabel_qp(np.eye(3), F[b], G[b], h[b])
        if ref is None:
            assert "Infeasible" not in status or int(res.status[b]) == Status.INFEASIBLE, b
            continue
        assert int(res.status[b]) == Status.OPTIMAL, b
        np.testing.assert_allclose(res.u[b].numpy(), ref, rtol=0, atol=1e-8, err_msg=str(b))
        compared += 1
    assert compared > 300
