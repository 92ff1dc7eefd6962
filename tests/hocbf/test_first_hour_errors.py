"""Errors that suggest the right fix for the mistakes of a first hour with the package."""

import casadi as ca
import numpy as np
import pytest

from hocbf import CLF, HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter
from hocbf.errors import NameMismatchError


def double_integrator(name="system"):
    x, v, a = ca.SX.sym("x"), ca.SX.sym("v"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([x, v], [a], [v, a], name=name)


def test_a_barrier_that_uses_a_control_is_refused_as_such():
    di = double_integrator()
    x, a = di.state("x"), di.u[0]
    with pytest.raises(NameMismatchError) as err:
        HOCBF(di, x - a, penalties=1.0)
    assert str(err.value) == (
        "barrier 'b' uses the control(s) ['a']: it must be a function of the states and parameters only (the "
        "controls enter its row through the Lie derivatives of the chain)")
    with pytest.raises(NameMismatchError, match="CLF 'V' uses the control"):
        CLF(di, (di.state("v") - a) ** 2, name="V")


def test_two_systems_with_the_same_name_are_told_apart():
    one, two = double_integrator(), double_integrator()
    with pytest.raises(ValueError) as err:
        ConstraintSet([HOCBF(one, 1 - one.state("x"), name="wall"), HOCBF(two, one_more(two), name="floor")])
    assert str(err.value) == (
        "constraint 'floor' belongs to another system object also named 'system': all rows must be built on the "
        "same ControlAffineSystem object (give systems distinct names with name=... to tell them apart)")


def one_more(system):
    return system.state("x") + 1


def test_mx_symbols_are_refused_with_the_symbol_type_to_use():
    x, v, a = ca.MX.sym("x"), ca.MX.sym("v"), ca.MX.sym("a")
    with pytest.raises(TypeError) as err:
        ControlAffineSystem.from_dynamics([x, v], [a], [v, a])
    assert str(err.value) == ("states: casadi.MX symbols are not supported; create them with casadi.SX.sym (hocbf "
                              "builds SX graphs)")


def test_one_penalty_name_is_one_parameter_shared_by_orders_and_rows():
    di = double_integrator()
    x = di.state("x")
    wall, floor = HOCBF(di, 1 - x, penalties="k", name="wall"), HOCBF(di, x + 1, penalties="k", name="floor")
    assert wall.param_names == floor.param_names == ("k",)
    rows = ConstraintSet([wall, floor])
    assert rows.param_names == ("k",)
    # with k = 2 both chains are b'' + 4 b' + 4 b >= 0; at x = 0.5, v = 0 the wall row is -a + 4 (0.5) >= 0
    u, res = SafetyFilter(rows, u_min=[-10.0], u_max=[10.0]).filter([0.5, 0.0], [5.0], {"k": 2.0})
    assert res.status == "optimal"
    np.testing.assert_allclose(u, [2.0], rtol=0, atol=1e-12)
