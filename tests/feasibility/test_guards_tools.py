"""The feasibility tools on hand-solved instances: box pairs, diagnosis text and binding sets, the monitor's first
infeasible step, regularity at its tolerance, and the SMT export of divisions and of the claim's scope."""

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.box import as_box
from feasibility.diagnosis import diagnose_rows
from feasibility.smt import MESSAGES, smtlib_query, z3_check
from hocbf import HOCBF, ControlAffineSystem
from hocbf.errors import NotPolynomialError

UNIT = fz.ControlBox([-1.0], [1.0])


def _line(barrier, penalty=1.0):
    """``x' = u`` with the row built on ``barrier(x)``: ``b'(x) u + b'(x) 0 + penalty b(x) >= 0``."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    system = ControlAffineSystem.from_dynamics([x], [u], [u], name="line")
    return HOCBF(system, barrier(x), penalties=penalty, name="row")


def test_a_triple_is_not_a_pair_of_bounds():
    """(u_min, u_max, extra) is refused, not read as the box of its first two entries."""
    with pytest.raises(TypeError, match=r"^box must be a ControlBox or a pair \(u_min, u_max\), got tuple$"):
        as_box(([-1.0], [1.0], [0.0]))
    box = as_box(([-1.0], [2.0]))
    assert box.u_min.tolist() == [-1.0] and box.u_max.tolist() == [2.0]


def test_an_infeasible_diagnosis_reports_its_verified_certificate():
    """u - 2 >= 0 with |u| <= 1: the certificate y = (1/2, 1/2, 0) on the row and u <= 1 has
    -h^T y = -(1/2 (-2) + 1/2 (1)) = 1/2 and residual 0, so its gap is 1/2."""
    d = diagnose_rows([[1.0]], [-2.0], UNIT)
    assert not d.feasible and d.conflicting == ("row0", "u_max[u0]")
    assert d.certificate.gap == pytest.approx(0.5, abs=1e-9)
    assert "conflicting ['row0', 'u_max[u0]']; Farkas certificate verified (gap 0.5)" in d.describe()


def test_the_chebyshev_ball_touches_a_weighted_row_and_both_upper_bounds():
    """2 a + w + 1 >= 0 on a in [-1, 1], w in [-2, 2]. In box units s = (u - mid) / half_width the row is
    2 s_a + 2 s_w + 1 >= 0; the largest ball touching both upper bounds has centre (1 - r, 1 - r) at distance
    (5 - 4 r) / (2 sqrt 2) = r from the row, so r = 5 / (4 + 2 sqrt 2): the row and both upper bounds bind."""
    box = fz.ControlBox([-1.0, -2.0], [1.0, 2.0], names=["a", "w"])
    d = diagnose_rows([[2.0, 1.0]], [1.0], box)
    r = 5.0 / (4.0 + 2.0 * np.sqrt(2.0))
    assert d.chebyshev_radius == pytest.approx(r, rel=1e-9)
    np.testing.assert_allclose(d.chebyshev_centre, [1.0 - r, 2.0 * (1.0 - r)], rtol=1e-9)
    assert d.binding == ("row0", "u_max[a]", "u_max[w]")


def test_a_row_pushing_down_binds_the_lower_bound():
    """-2 u + 1 >= 0 (u <= 1/2) on [-1, 1]: the ball is [-1, 1/2], centre -1/4, radius 3/4 of the half width."""
    d = diagnose_rows([[-2.0]], [1.0], UNIT)
    assert d.chebyshev_radius == pytest.approx(0.75) and d.chebyshev_centre[0] == pytest.approx(-0.25)
    assert d.binding == ("row0", "u_min[u0]")


@pytest.mark.parametrize("gap, binds_lower", [(5e-8, True), (2e-7, False)])
def test_a_bound_within_the_binding_tolerance_binds(gap, binds_lower):
    """u + 1 - gap >= 0 on [-1, 1]: the ball is [-1 + gap, 1], so the lower bound is gap away from it (box
    units); it counts as binding within 1e-7 and not beyond."""
    d = diagnose_rows([[1.0]], [1.0 - gap], UNIT)
    assert d.binding == ("row0", "u_max[u0]") + (("u_min[u0]",) if binds_lower else ())


def test_the_monitor_finds_the_first_step_not_solved_as_posed():
    mon = fz.SimulationMonitor(_line(lambda x: x), UNIT)
    for k, status in enumerate(["optimal", "optimal", "infeasible", "optimal", "relaxed"]):
        mon.record(0.1 * k, [1.0], [0.0], status=status)
    assert mon.first_infeasible_index == 2 and mon.first_infeasible_time == pytest.approx(0.2)
    assert mon.n_infeasible == 2
    clean = fz.SimulationMonitor(_line(lambda x: x), UNIT)
    clean.record(0.0, [1.0], [0.0])
    assert clean.first_infeasible_index is None and clean.first_infeasible_time is None


def test_a_norm_equal_to_the_tolerance_is_singular():
    """b = x with x' = u: ||L_g b|| = 1 at every state. With tol = 1 every boundary state is singular (and the
    row is not regular); with the next float below 1 none is."""
    row, region = _line(lambda x: x), fz.Region({"x": (-1.0, 1.0)})
    at = fz.check_regularity(row, region, n_samples=64, tol=1.0)
    assert at.n_boundary > 0 and not at.regular
    assert at.singular_points.shape[0] == at.n_boundary
    below = fz.check_regularity(row, region, n_samples=64, tol=float(np.nextafter(1.0, 0.0)))
    assert below.regular and below.singular_points.shape[0] == 0


def test_division_by_a_constant_is_exported_exactly():
    """b = x / 2: psi_0 = x / 2 < 0 somewhere in [-1, -1/2], nowhere in [1/2, 1]."""
    row = _line(lambda x: x / 2)
    assert z3_check(smtlib_query(row, "initial", [-1.0], [-0.5]))[0] == "sat"
    assert z3_check(smtlib_query(row, "initial", [0.5], [1.0]))[0] == "unsat"


@pytest.mark.parametrize("barrier", [lambda x: 1 / x, lambda x: x / (x + 2)], ids=["inverse", "quotient"])
def test_division_by_a_state_has_no_smtlib_form(barrier):
    with pytest.raises(NotPolynomialError, match=f"^{MESSAGES['divisor'].format(name='row_rows_sx')}$"):
        smtlib_query(_line(barrier), "initial", [0.5], [1.0])


def test_the_feasible_claim_reaches_outside_the_safe_set_only_with_scope_all():
    """Row u + x >= 0 with |u| <= 1 fails exactly for x < -1. On x in [-2, 2] it holds inside C = {x >= 0}
    (unsat) but fails outside it (sat, with x < -1)."""
    row = _line(lambda x: x)
    assert z3_check(smtlib_query(row, "feasible", [-2.0], [2.0], box=UNIT, scope="safe"))[0] == "unsat"
    answer, model = z3_check(smtlib_query(row, "feasible", [-2.0], [2.0], box=UNIT, scope="all"))
    assert answer == "sat" and model["z0"] < -1.0
