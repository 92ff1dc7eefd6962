"""The independent references of the QP tests (``_reference.py``) checked before they judge the solver: Clarabel
recovers planted solutions and reports infeasibility, the KKT residuals detect a wrong point."""

from __future__ import annotations

import numpy as np
import pytest

from tests.hocbf.qp._reference import clarabel_qp, kkt_residuals, planted_qp


@pytest.mark.parametrize("q,m,k", [(1, 3, 1), (2, 6, 2), (3, 8, 2), (6, 12, 4)])
def test_clarabel_reference_recovers_planted_solutions(q, m, k):
    rng = np.random.default_rng(q * 100 + m)
    for _ in range(5):
        H, F, G, h, u_star, lam, _ = planted_qp(rng, q, m, k)
        u, status = clarabel_qp(H, F, G, h)
        assert status == "Solved"
        assert np.abs(u - u_star).max() < 1e-9


def test_clarabel_reference_reports_infeasible():
    u, status = clarabel_qp(np.eye(2), np.zeros(2), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0]))
    assert u is None and "Infeasible" in status


def test_kkt_residuals_detect_a_wrong_point():
    rng = np.random.default_rng(0)
    H, F, G, h, u_star, lam, _ = planted_qp(rng, 2, 4, 1)
    good = kkt_residuals(H, F, G, h, u_star, lam)
    assert max(good.values()) < 1e-12
    bad = kkt_residuals(H, F, G, h, u_star + 0.1, lam)
    assert max(bad.values()) > 1e-3
