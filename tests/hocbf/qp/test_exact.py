"""Solutions of the exact (q <= 3) and general methods against planted optima, Clarabel and KKT certificates."""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hocbf.qp import Status, n_candidates, solve_qp
from tests.hocbf.qp._reference import clarabel_qp, kkt_residuals, planted_qp, random_spd

TOL = 1e-8
METHODS_FOR = {1: ("exact", "general"), 2: ("exact", "general"), 3: ("exact", "general"), 4: ("general",),
               6: ("general",), 10: ("general",)}


def _batch(problems):
    H, F, G, h = (torch.tensor(np.stack([p[i] for p in problems])) for i in range(4))
    return H, F, G, h


def _cases(q):
    return [(q, method) for method in METHODS_FOR[q]]


@pytest.mark.parametrize("q,method", [c for q in (1, 2, 3, 4, 10) for c in _cases(q)])
@pytest.mark.parametrize("cond", [1.0, 1e3, 1e6])
def test_planted_solutions_in_one_batch(q, method, cond):
    rng = np.random.default_rng(q * 7 + int(np.log10(cond)))
    m = 2 * q + 3
    problems = [planted_qp(rng, q, m, k, cond=cond) for k in range(q + 1) for _ in range(4)]
    H, F, G, h = _batch(problems)
    res = solve_qp(H, F, G, h, method=method)
    u_star = np.stack([p[4] for p in problems])
    err = np.abs(res.u.numpy() - u_star).max(axis=1) / (1 + np.abs(u_star).max(axis=1))
    assert (res.status == Status.OPTIMAL).all()
    assert err.max() < TOL * max(1.0, cond / 1e3)
    active = np.stack([p[6] for p in problems])
    assert (res.active.numpy() == active).all(), "strictly active rows (lam > 0) must be the active set"
    lam = np.stack([p[5] for p in problems])
    assert np.abs(res.multipliers.numpy() - lam).max() < 1e-6 * max(1.0, cond / 1e3)


@pytest.mark.parametrize("q,method", _cases(2) + _cases(3))
def test_degenerate_vertex_and_weakly_active_rows(q, method):
    """More rows through the optimum than controls, some with zero multiplier and zero slack."""
    rng = np.random.default_rng(11 + q)
    problems = [planted_qp(rng, q, q + 5, k, weak=w) for k in range(q + 1) for w in (1, 2) for _ in range(3)]
    H, F, G, h = _batch(problems)
    res = solve_qp(H, F, G, h, method=method)
    u_star = np.stack([p[4] for p in problems])
    assert (res.status == Status.OPTIMAL).all()
    assert np.abs(res.u.numpy() - u_star).max() < TOL
    for p, u, lam, act in zip(problems, res.u.numpy(), res.multipliers.numpy(), res.active.numpy()):
        r = kkt_residuals(*p[:4], u, lam)
        assert max(r.values()) < 1e-9
        if method == "exact" and p[6].sum() < q:
            # ties go to the smallest active set: weakly active rows (lam = 0, slack 0) are left out
            assert (act == p[6]).all()


def test_degenerate_vertex_with_three_positive_multipliers():
    """Three lines through one point in the plane, all with positive multipliers: unique u, finite output."""
    G = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    u_star = np.array([0.3, -0.2])
    h = G @ u_star
    F = -u_star - G.T @ np.array([1.0, 2.0, 0.5])
    for method in ("exact", "general"):
        res = solve_qp(torch.eye(2, dtype=torch.float64), torch.tensor(F), torch.tensor(G), torch.tensor(h),
                       method=method)
        assert int(res.status) == Status.OPTIMAL
        assert np.abs(res.u.numpy() - u_star).max() < 1e-12
        r = kkt_residuals(np.eye(2), F, G, h, res.u.numpy(), res.multipliers.numpy())
        assert max(r.values()) < 1e-10


@pytest.mark.parametrize("angle", [1e-3, 1e-5, 1e-7])
@pytest.mark.parametrize("method", ["exact", "general"])
def test_nearly_parallel_rows(angle, method):
    """Two almost parallel rows active at the optimum (an acute vertex), and an almost duplicated row."""
    rng = np.random.default_rng(5)
    cases = []
    for _ in range(6):
        g = rng.standard_normal(2)
        g /= np.linalg.norm(g)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        G = np.stack([g, rot @ g, rng.standard_normal(2), g * (1 + 1e-9)])
        u_star = rng.standard_normal(2)
        h = G @ u_star + np.array([0.0, 0.0, 0.5, 1e-3])
        F = -u_star - G[:2].T @ np.array([1.0, 1.0])
        cases.append((np.eye(2), F, G, h, u_star))
    H, F, G, h = _batch(cases)
    res = solve_qp(H, F, G, h, method=method)
    assert (res.status == Status.OPTIMAL).all()
    err = np.abs(res.u.numpy() - np.stack([c[4] for c in cases])).max()
    assert err < max(TOL, 1e-15 / angle)
    assert torch.isfinite(res.multipliers).all()


@pytest.mark.parametrize("q,method", [c for q in (1, 2, 3, 6) for c in _cases(q)])
def test_infeasible_instances_are_flagged_not_solved(q, method):
    rng = np.random.default_rng(q)
    problems, infeasible = [], []
    for i in range(8):
        H, F, G, h, *_ = planted_qp(rng, q, q + 3, 1)
        if i % 2:  # g u <= -1 and -g u <= -1 cannot both hold
            G = np.vstack([G, G[:1], -G[:1]])
            h = np.concatenate([h, [-1.0, -1.0]])
        else:
            G = np.vstack([G, G[:1], G[:1]])
            h = np.concatenate([h, [10.0, 10.0]])
        problems.append((H, F, G, h))
        infeasible.append(bool(i % 2))
    H, F, G, h = _batch(problems)
    res = solve_qp(H, F, G, h, method=method, infeasible="flag")
    assert (res.status.numpy() == np.where(infeasible, Status.INFEASIBLE, Status.OPTIMAL)).all()
    assert torch.isfinite(res.u).all()
    for p, u, flag in zip(problems, res.u.numpy(), infeasible):
        ref, status = clarabel_qp(*p)
        if ref is None and "Infeasible" not in status:
            continue                                            # Clarabel did not solve it: no reference
        assert (ref is None) == flag, status
        if not flag:
            assert np.abs(u - ref).max() < TOL


@pytest.mark.parametrize("q", [1, 2, 3])
def test_exact_and_general_agree_on_random_problems(q):
    rng = np.random.default_rng(40 + q)
    B, m = 64, 3 * q + 1
    H = torch.tensor(np.stack([random_spd(rng, q, 100.0) for _ in range(B)]))
    F = torch.tensor(rng.standard_normal((B, q)) * 3)
    G = torch.tensor(rng.standard_normal((B, m, q)))
    h = torch.tensor(rng.standard_normal((B, m)) + 0.7)
    ex = solve_qp(H, F, G, h, method="exact", infeasible="flag")
    ge = solve_qp(H, F, G, h, method="general", infeasible="flag")
    assert (ex.status == ge.status).all()
    ok = ex.status == Status.OPTIMAL
    assert ok.sum() >= 5 and (~ok).sum() >= 5
    assert (ex.u[ok] - ge.u[ok]).abs().max() < 1e-9
    for b in range(B):
        ref, status = clarabel_qp(H[b].numpy(), F[b].numpy(), G[b].numpy(), h[b].numpy())
        if ref is None and "Infeasible" not in status:
            continue                                            # Clarabel did not solve it: no reference
        assert (ref is None) == (not bool(ok[b])), status
        if ref is not None:
            assert np.abs(ex.u[b].numpy() - ref).max() < TOL


def test_candidate_count():
    assert n_candidates(2, 3) == 1 + 3 + 3
    assert n_candidates(3, 2) == 1 + 2 + 1
    assert n_candidates(2, 0) == 1


_small_ints = st.integers(-4, 4).map(float)


@st.composite
def integer_qps(draw):
    """QPs with small integer data: exact degeneracies (parallel rows, many rows through a vertex) abound."""
    q = draw(st.integers(1, 3))
    m = draw(st.integers(0, 6))
    A = draw(hnp.arrays(np.float64, (q, q), elements=_small_ints))
    H = A @ A.T + np.eye(q)
    F = draw(hnp.arrays(np.float64, (q,), elements=_small_ints))
    G = draw(hnp.arrays(np.float64, (m, q), elements=_small_ints))
    h = draw(hnp.arrays(np.float64, (m,), elements=_small_ints))
    return H, F, G, h


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(integer_qps(), st.sampled_from(["exact", "general"]))
def test_hypothesis_integer_qps_match_clarabel(problem, method):
    H, F, G, h = problem
    res = solve_qp(*(torch.tensor(t) for t in problem), method=method, infeasible="flag")
    assert torch.isfinite(res.u).all() and torch.isfinite(res.multipliers).all()
    ref, status = clarabel_qp(H, F, G, h)
    if int(res.status) == Status.OPTIMAL:
        r = kkt_residuals(H, F, G, h, res.u.numpy(), res.multipliers.numpy())
        assert r["primal"] < 1e-10 and r["dual"] < 1e-9 and r["stationarity"] < 1e-10
        assert r["complementarity"] < 1e-9
        if ref is not None:
            # an interior point method only reaches ~sqrt(tol) at degenerate optima (weakly active rows):
            # the KKT certificate above is the exact check, Clarabel a sanity check
            assert np.abs(res.u.numpy() - ref).max() < 1e-5
    else:
        assert int(res.status) == Status.INFEASIBLE
        assert ref is None, status


def test_two_control_fast_path_matches_the_full_enumeration(monkeypatch):
    """Large batches row-check only dual-feasible candidates; the choice must equal the full enumeration."""
    import hocbf.qp._planar_c as planar_c
    import hocbf.qp.planar as planar

    monkeypatch.setattr(planar_c, "available", lambda *t: False)  # the torch implementation (both selections)

    rng = np.random.default_rng(77)
    B, m = 600, 8
    H = torch.tensor(np.stack([random_spd(rng, 2, 10.0) for _ in range(B)]))
    F = torch.tensor(3 * rng.standard_normal((B, 2)))
    G = torch.tensor(rng.standard_normal((B, m, 2)))
    h = torch.tensor(rng.standard_normal((B, m)) + 0.8)
    G[::7, 1] = -G[::7, 0]  # some infeasible instances (g u <= -1 and -g u <= -1) ...
    h[::7, :2] = -1.0
    G[3::11, 2] = G[3::11, 3]  # ... and some exactly parallel / degenerate rows
    h[3::11, 2] = h[3::11, 3]
    fast = solve_qp(H, F, G, h, infeasible="flag")
    monkeypatch.setattr(planar, "_COMPACT_MIN_BATCH", 10**9)
    full = solve_qp(H, F, G, h, infeasible="flag")
    assert torch.equal(fast.status, full.status) and (fast.status == Status.INFEASIBLE).sum() >= B // 7
    assert torch.equal(fast.active, full.active)
    assert (fast.u - full.u).abs().max() < 1e-12
    for b in range(0, B, 37):
        ref, status = clarabel_qp(H[b].numpy(), F[b].numpy(), G[b].numpy(), h[b].numpy())
        if ref is None and "Infeasible" not in status:
            continue                                            # Clarabel did not solve it: no reference
        assert (ref is None) == (int(fast.status[b]) != Status.OPTIMAL), status
        if ref is not None:
            assert np.abs(fast.u[b].numpy() - ref).max() < TOL
