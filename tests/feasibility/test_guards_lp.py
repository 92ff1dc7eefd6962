"""The small LPs on hand-solved instances: margins past three controls, Farkas multipliers, the vertex tolerance."""

import numpy as np
import pytest
from scipy.optimize import linprog

from feasibility.lp import MAX_ENUMERATED_CONTROLS, slack_margin, slack_multipliers


def test_four_controls_are_solved_by_highs_with_the_same_margin():
    """Rows u_i + c_i >= 0 on the box [-1, 1]^4: every row is best served by u_i = 1, so the margin is
    1 + min c_i; HiGHS on the same LP agrees."""
    q = MAX_ENUMERATED_CONTROLS + 1
    A = np.eye(q)[None]
    c = np.array([[-0.5, 0.25, 0.0, 2.0]])
    lo, hi = -np.ones(q), np.ones(q)
    t, u = slack_margin(A, c, lo, hi)
    assert t[0] == pytest.approx(0.5, abs=1e-9)
    assert np.all(A[0] @ u[0] + c[0] >= t[0] - 1e-9) and np.all((u[0] >= lo - 1e-9) & (u[0] <= hi + 1e-9))
    ref = linprog(np.r_[np.zeros(q), -1.0], A_ub=np.c_[-A[0], np.ones(q)], b_ub=c[0],
                  bounds=[(-1.0, 1.0)] * q + [(None, None)], method="highs")
    assert ref.status == 0 and t[0] == pytest.approx(ref.x[-1], abs=1e-9)
    # the multipliers are not enumerated past three controls: NaN, with the same margin
    t4, y4 = slack_multipliers(A, c, lo, hi)
    assert t4[0] == pytest.approx(0.5, abs=1e-9) and np.all(np.isnan(y4))


def test_the_farkas_multipliers_of_two_opposed_rows():
    """u - 1/2 >= 0 and -u - 1/2 >= 0 with |u| <= 1: the margin is -1/2 at u = 0, and y = (1/2, 1/2) (sum 1)
    proves infeasibility: y^T (A u + c) = -1/2 for every u."""
    A = np.array([[[1.0], [-1.0]]])
    c = np.array([[-0.5, -0.5]])
    t, y = slack_multipliers(A, c, np.array([-1.0]), np.array([1.0]))
    assert t[0] == pytest.approx(-0.5, abs=1e-15)
    np.testing.assert_allclose(y[0], [0.5, 0.5], atol=1e-15)
    assert (y[0] @ A[0])[0] == pytest.approx(0.0, abs=1e-15) and y[0] @ c[0] == pytest.approx(-0.5, abs=1e-15)


def test_two_controls_with_a_box_bound_in_the_certificate():
    """u1 >= 1.5 cannot hold with u1 <= 1 (u2 free in [-1, 1], row u2 >= -1 slack): the margin is -1/2 at
    u1 = 1, and the certificate puts all its weight on the first row (the box bound takes the rest)."""
    A = np.array([[[1.0, 0.0], [0.0, 1.0]]])
    c = np.array([[-1.5, 1.0]])
    t, y = slack_multipliers(A, c, -np.ones(2), np.ones(2))
    assert t[0] == pytest.approx(-0.5, abs=1e-15)
    np.testing.assert_allclose(y[0], [1.0, 0.0], atol=1e-15)


def test_a_vertex_violating_a_row_by_more_than_the_tolerance_is_not_taken():
    """Rows u >= 0, -u >= 0 and a row no control enters, 0 u - 1.5e-9 >= 0: the QP is infeasible by 1.5e-9 and
    the margin is -1.5e-9 (at u = -1.5e-9 .. 1.5e-9). The vertex u = 0 of the first two rows has t = 0 but breaks the
    third row by 1.5e-9, more than the vertex tolerance 1e-9 (1 + |c|): it must not be taken."""
    A = np.array([[[1.0], [-1.0], [0.0]]])
    c = np.array([[0.0, 0.0, -1.5e-9]])
    t, _ = slack_margin(A, c, np.array([-1.0]), np.array([1.0]))
    assert t[0] == pytest.approx(-1.5e-9, rel=1e-6) and t[0] < 0


def test_the_slack_lp_skips_only_active_sets_that_are_always_singular(monkeypatch):
    """Rows first, then the q upper and q lower faces: every kept set has a row and no two faces of one control;
    the pruned enumeration gives the same margins, controls and multipliers as every set."""
    import feasibility.lp as lp_module

    kept = lp_module._box_subsets(4, 2)
    assert len(kept) == 44 and len(lp_module._subsets(8, 3)) == 56
    assert all(min(s) < 4 and not ({4, 6} <= set(s) or {5, 7} <= set(s)) for s in kept.tolist())
    rng = np.random.default_rng(3)
    A, c = rng.normal(size=(3000, 4, 2)), rng.normal(size=(3000, 4))
    box = (np.array([-1.0, -2.0]), np.array([1.0, 0.5]))
    pruned = lp_module.slack_margin(A, c, *box), lp_module.slack_multipliers(A, c, *box)
    monkeypatch.setattr(lp_module, "_box_subsets", lambda r, q: lp_module._subsets(r + 2 * q, q + 1))
    full = lp_module.slack_margin(A, c, *box), lp_module.slack_multipliers(A, c, *box)
    for got, want in zip(pruned, full):
        for x, y in zip(got, want):
            np.testing.assert_array_equal(x, y)
    assert np.isfinite(pruned[0][0]).all() and (pruned[0][0] < 0).any() and (pruned[0][0] > 0).any()
