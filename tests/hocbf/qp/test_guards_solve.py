"""solve_qp's tolerance argument ((0, 1) only, named in the message), the status type of the torch two-control path,
the retry of an unverified relaxation at the smaller weight caps, and the partition limit at its boundary."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import hocbf.qp.solve as qp_solve  # noqa: E402
from hocbf.errors import ShapeError  # noqa: E402
from hocbf.qp import Status, solve_qp  # noqa: E402
from hocbf.qp._validate import MESSAGES  # noqa: E402
from hocbf.qp.solve import MAX_RELAX_PARTITIONS  # noqa: E402

D = torch.float64


@pytest.mark.parametrize("tol", [0.0, 1.0, 1.5, -1e-9, math.nan, math.inf, "1e-9"])
def test_tol_outside_the_open_unit_interval_is_refused(tol):
    with pytest.raises(ValueError) as err:
        solve_qp(torch.eye(2, dtype=D), torch.zeros(2, dtype=D), torch.ones(1, 2, dtype=D), torch.ones(1, dtype=D),
                 tol=tol)
    assert str(err.value) == MESSAGES["tol"].format(got=tol)


@pytest.mark.parametrize("tol", [1e-12, 0.5, 0.999])
def test_tol_inside_is_taken(tol):
    res = solve_qp(torch.eye(2, dtype=D), -torch.ones(2, dtype=D), torch.ones(1, 2, dtype=D), torch.ones(1, dtype=D),
                   tol=tol)
    # min 1/2 |u|^2 - u_1 - u_2 with u_1 + u_2 <= 1: (1/2, 1/2) by symmetry
    assert torch.allclose(res.u, torch.tensor([0.5, 0.5], dtype=D), atol=1e-12)


def test_the_torch_two_control_path_reports_int64_statuses():
    # float32 is solved by the torch planar method (the compiled one takes float64 only); u_1 <= -1 with
    # u_1 >= 1 cannot hold in the second instance
    G = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [-1.0, 0.0]]])
    h = torch.tensor([[1.0, 1.0], [-1.0, -1.0]])
    res = solve_qp(torch.eye(2), torch.zeros(2, 2), G, h, infeasible="flag", solve_dtype=torch.float32)
    assert res.status.dtype == torch.int64
    assert res.status.tolist() == [Status.OPTIMAL, Status.INFEASIBLE]


def test_an_unverified_relaxation_is_solved_again_at_each_smaller_cap(monkeypatch):
    # u_1 <= -1 and u_1 >= 1 with H = diag(1e-6, 1) and relax_weight 1e6: both rows' ratios w ||g||^2 / lambda_min(H)
    # are 1e12, capped at 1e10 (weights 1e4). The first relaxation is made to fail verification: the retry divides
    # the weights so that the largest ratio is the next cap, 1e7 (weights 10), and that one's point is returned
    H = torch.tensor([[1e-6, 0.0], [0.0, 1.0]], dtype=D)
    G, h = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=D), torch.tensor([-1.0, -1.0], dtype=D)
    relax, seen = qp_solve._relax, []

    def first_fails(c, idx, weight, tol, max_iter):
        out = list(relax(c, idx, weight, tol, max_iter))
        seen.append(weight.clone())
        if len(seen) == 1:
            out[-1] = torch.full_like(out[-1], int(Status.INACCURATE))
        return out

    monkeypatch.setattr(qp_solve, "_relax", first_fails)
    res = solve_qp(H, torch.zeros(2, dtype=D), G, h, infeasible="relax", relax_weight=1e6)
    assert len(seen) == 2
    torch.testing.assert_close(seen[0], torch.tensor([[1e4, 1e4]], dtype=D), rtol=1e-12, atol=0)
    torch.testing.assert_close(seen[1], torch.tensor([[10.0, 10.0]], dtype=D), rtol=1e-12, atol=0)
    # with weight w on both slacks the relaxed optimum is u_1 = 0 by symmetry, each slack 1
    assert int(res.status) == Status.RELAXED
    torch.testing.assert_close(res.u, torch.zeros(2, dtype=D), rtol=0, atol=1e-12)
    torch.testing.assert_close(res.slack, torch.ones(2, dtype=D), rtol=0, atol=1e-12)


def test_a_relaxation_with_exactly_the_partition_limit_is_solved():
    # 12 relaxed rows: 2^12 = MAX_RELAX_PARTITIONS partitions, accepted (13 are refused). u_1 <= -1 and u_1 >= 1
    # conflict; with the L1 penalty the violation 2 is the same for every u_1 in [-1, 1], so the relaxation
    # minimises 1/2 |u|^2 - 0.5 u_1 - 0.3 u_2 there: u = (0.5, 0.3), slacks 1.5 and 0.5; the ten other rows hold
    # u with slack 1 to 2
    rng = np.random.default_rng(0)
    g = rng.standard_normal((10, 2))
    G = torch.tensor(np.vstack([[[1.0, 0.0], [-1.0, 0.0]], g]))
    h = torch.tensor(np.concatenate([[-1.0, -1.0], g @ np.array([0.5, 0.3]) + rng.uniform(1.0, 2.0, 10)]))
    assert 2 ** G.shape[0] == MAX_RELAX_PARTITIONS
    res = solve_qp(torch.eye(2, dtype=D), torch.tensor([-0.5, -0.3], dtype=D), G, h, infeasible="relax",
                   relax_penalty="l1", relax_weight=10.0)
    assert int(res.status) == Status.RELAXED
    torch.testing.assert_close(res.u, torch.tensor([0.5, 0.3], dtype=D), rtol=0, atol=1e-12)
    torch.testing.assert_close(res.slack, torch.tensor([1.5, 0.5] + [0.0] * 10, dtype=D), rtol=0, atol=1e-12)


FAST = dict(H=torch.eye(2, dtype=D), F=torch.zeros(2, 2, dtype=D), G=torch.ones(1, 1, 2, dtype=D),
            h=torch.ones(1, 1, dtype=D))     # CPU float64, two controls: the compiled fast path's inputs


@pytest.mark.parametrize("change, message", [
    (dict(h=torch.ones(1, 1, 1, dtype=D)), MESSAGES["h_shape"].format(m=1, shape=(1, 1, 1))),
    (dict(h=torch.ones(1, 3, dtype=D)), MESSAGES["h_shape"].format(m=1, shape=(1, 3))),
    (dict(G=torch.ones(3, 1, 2, dtype=D)), MESSAGES["batch"].format(name="F", got=2, batch=3)),
    (dict(G=torch.ones(1, 1, 3, dtype=D)), MESSAGES["g_shape"].format(q=2, shape=(1, 1, 3))),
])
def test_inputs_the_fast_path_cannot_take_get_the_validating_paths_message(change, message):
    # the fast path reads G and h as (1 or B, m, q) and (1 or B, m) blocks: anything else must reach the checks
    with pytest.raises(ShapeError) as err:
        solve_qp(**{**FAST, **change})
    assert str(err.value) == message


def test_a_relaxed_row_at_its_slack_cap_reports_the_sensitivity_of_the_optimal_value():
    # u <= h_0 = -1 may give way by at most 2.5 (weight 1), u >= 1 is hard, u_ref = 10: the relaxed point sits at
    # the cap, u = h_0 + 2.5 = 1.5; its value 1/2 u^2 - 10 u + 1/2 2.5^2 has d/dh_0 = u - 10 = -8.5, so the row's
    # multiplier is 8.5 (penalty rate 2.5 plus the cap's multiplier 6 from u - 10 + 2.5 + lam_cap = 0)
    def relaxed(h0):
        res = solve_qp(torch.eye(1, dtype=D), torch.tensor([-10.0], dtype=D), torch.tensor([[1.0], [-1.0]], dtype=D),
                       torch.tensor([h0, -1.0], dtype=D), infeasible="relax", relax_rows=[0], max_slack=2.5,
                       relax_weight=1.0)
        u = float(res.u[0])
        return res, 0.5 * u * u - 10.0 * u + 0.5 * float(res.slack[0]) ** 2

    res, value = relaxed(-1.0)
    assert int(res.status) == Status.RELAXED and float(res.u[0]) == 1.5 and float(res.slack[0]) == 2.5
    torch.testing.assert_close(res.multipliers, torch.tensor([8.5, 0.0], dtype=D), rtol=0, atol=1e-12)
    step = 1e-6
    slope = (relaxed(-1.0 + step)[1] - relaxed(-1.0 - step)[1]) / (2 * step)
    assert float(res.multipliers[0]) == pytest.approx(-slope, rel=1e-6)


@pytest.mark.parametrize("relax_rows", [[5], [0, 0], []])
def test_bad_relax_rows_are_refused_even_when_the_qp_is_feasible(relax_rows):
    # FAST is feasible (u = 0): the relaxation is never needed, but the argument is still wrong and must say so
    with pytest.raises(ValueError) as err:
        solve_qp(**FAST, infeasible="relax", relax_rows=relax_rows)
    assert str(err.value) == qp_solve.MESSAGES["relax_rows"].format(m=1, got=relax_rows)
