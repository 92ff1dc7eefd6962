"""The general method's compiled kernel verifies what it can on its own: weakly active rows (zero multiplier on a
row the optimum holds with equality) are verified optima, and a feasible QP whose rows are far from v0 is no
infeasibility certificate."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import hocbf.qp._general_c as general_c  # noqa: E402
from hocbf.qp import Status, solve_qp  # noqa: E402
from tests.hocbf.qp._reference import planted_qp  # noqa: E402

TOL = 1000 * np.finfo(np.float64).eps


@pytest.fixture(autouse=True)
def _kernel():
    if not general_c.available(torch.zeros(1, dtype=torch.float64)):
        pytest.skip("the compiled general kernel is not available (no C compiler)")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weakly_active_rows_are_verified_by_the_kernel(seed):
    rng = np.random.default_rng(seed)
    # 2 strictly active rows, 1 weakly active (zero slack, zero multiplier), 3 inactive; u_star known by construction
    H, F, G, h, u_star, lam, _ = planted_qp(rng, 4, 6, 2, weak=1)
    t = [torch.tensor(x).unsqueeze(0) for x in (H, F, G, h)]
    sol = general_c.solve_general_c(*t, TOL, 50)
    assert int(sol.code[0]) == 0  # verified in C, not handed to the torch interior point
    np.testing.assert_allclose(sol.u[0].numpy(), u_star, atol=1e-12)
    np.testing.assert_allclose(sol.multipliers[0].numpy(), lam, atol=1e-10)


def test_a_feasible_region_far_from_v0_is_solved_not_declared_infeasible():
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
def test_a_gap_within_the_rows_rounding_scale_is_optimal_and_beyond_it_is_flagged(scale):
    # the final check holds a row to tol (|g| (|u| + |F| / max H_jj) + |h|) = 2 tol scale here: 4e-13 is rounding
    res = solve_qp(*_slab4(4e-13, scale), method="general", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert abs(res.u[0].item() - scale * (1 + 4e-13)) <= 1e-15 * scale and torch.all(res.u[1:] == 0)
    # 1e-11 is no rounding: never optimal (too small a gap for a Farkas certificate: flagged inaccurate)
    res = solve_qp(*_slab4(1e-11, scale), method="general", infeasible="flag")
    assert int(res.status) in (Status.INFEASIBLE, Status.INACCURATE)
