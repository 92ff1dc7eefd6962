"""The doors of a row: numbers for one-entry vectors, the parameter vector of a row without parameters, the
control bounds and QP weight a filter is given (their messages), and the declared parameters' sizes."""

import casadi as ca
import numpy as np
import pytest

import hocbf._symbols as sym
import hocbf._validation as val
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import NonFiniteInputError, ShapeError


def _integrator():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    return ControlAffineSystem.from_dynamics([x], [u], [u], name="integrator")


def test_one_state_and_one_control_may_be_given_as_numbers():
    # x' = u, b = 1 - x, alpha(b) = 2 b: margin = -u + 2 (1 - x) = 0.9 at x = 0.3, u = 0.5
    system = _integrator()
    row = HOCBF(system, 1 - system.x[0], penalties=2.0, name="wall")
    assert row.margin(0.3, 0.5) == pytest.approx(0.9, abs=1e-15)
    assert row.margin([0.3], [0.5]) == pytest.approx(0.9, abs=1e-15)


def test_a_row_without_parameters_has_an_empty_column_theta():
    system = _integrator()
    row = HOCBF(system, 1 - system.x[0], penalties=2.0, name="wall")
    assert row.theta.shape == (0, 1)
    assert ConstraintSet([row]).function.size_in("theta") == (0, 1)
    extra = ca.SX.sym("p", 2)
    assert ca.vertcat(row.theta, extra).shape == (2, 1)      # stacks with a caller's own parameters


def test_an_empty_list_is_an_empty_column():
    assert sym.as_column([], "z").shape == (0, 1)
    assert ca.vertcat(sym.as_column([], "z"), ca.SX.sym("y")).shape == (1, 1)


def test_a_declared_parameter_counts_its_entries():
    # a (2, 3) matrix parameter takes 6 entries of theta, a scalar 1
    params, entries = sym.declared_params([ca.SX.sym("k"), ca.SX.sym("W", 2, 3)], "row")
    assert [(p.name, p.size) for p in params] == [("k", 1), ("W", 6)]
    assert [p.flat.shape[0] for p in params] == [1, 6] and len(entries) == 7


def test_bounds_of_a_batch_are_one_row_per_instance():
    lo, hi = val.bounds(np.zeros((3, 2)), [[1.0, 2.0]] * 3, ["a", "b"], batch=True)
    assert lo.shape == hi.shape == (3, 2) and np.array_equal(hi[:, 1], [2.0, 2.0, 2.0])
    with pytest.raises(ShapeError) as err:
        val.bounds(np.zeros((3, 3)), None, ["a", "b"], batch=True)
    assert str(err.value) == ("u_min must be a number or have shape (2,) or (B, 2) (one entry per control "
                              "['a', 'b']), got (3, 3)")


def test_a_nan_bound_is_refused():
    with pytest.raises(NonFiniteInputError) as err:
        val.bounds([0.0, np.nan], None, ["a", "b"])
    assert str(err.value) == "u_min contains NaN; use -inf / +inf for an absent bound"


def test_a_bound_no_control_satisfies_is_refused():
    # u_max = -inf on the second control leaves no control at all: refused, naming that control
    with pytest.raises(NonFiniteInputError) as err:
        val.bounds(None, [1.0, -np.inf], ["a", "b"])
    assert str(err.value) == "u_max is -inf for control 'b', which no control satisfies; use inf (or None) for no bound"


def test_weight_from_a_number_a_diagonal_or_a_matrix():
    assert np.array_equal(val.weight(2.5, 1), [[2.5]])
    assert np.array_equal(val.weight([1.0, 4.0], 2), [[1.0, 0.0], [0.0, 4.0]])
    assert np.array_equal(val.weight([[2.0, 1.0], [0.0, 2.0]], 2), [[2.0, 0.5], [0.5, 2.0]])   # symmetric part
