"""ConstraintSet refuses what is not a set of rows of one system, with its table's messages."""

import casadi as ca
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.constraints import MESSAGES
from hocbf.errors import NonFiniteInputError, ShapeError


def _system(name="system"):
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    return ControlAffineSystem.from_dynamics([x], [u], [u], name=name)


def test_an_empty_set_is_refused():
    with pytest.raises(ShapeError) as err:
        ConstraintSet([])
    assert str(err.value) == MESSAGES["empty"]


@pytest.mark.parametrize("bad", ["x >= 0", 3.0, None])
def test_a_non_row_is_refused_by_type(bad):
    sys = _system()
    with pytest.raises(TypeError) as err:
        ConstraintSet([HOCBF(sys, sys.x[0], penalties=1.0, name="a"), bad])
    assert str(err.value) == MESSAGES["type"].format(got=type(bad).__name__)


def test_rows_of_two_systems_are_refused():
    one, other = _system("one"), _system("other")
    a, b = HOCBF(one, one.x[0], penalties=1.0, name="a"), HOCBF(other, other.x[0], penalties=1.0, name="b")
    with pytest.raises(ValueError) as err:
        ConstraintSet([a, b])
    assert str(err.value) == MESSAGES["system"].format(name="b", got="other", expected="one")


def test_a_row_outside_its_domain_is_named_with_the_state():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics([x], [u], [u])
    cs = ConstraintSet([HOCBF(sys, ca.sqrt(x) - 1, penalties=1.0, name="root")])
    with pytest.raises(NonFiniteInputError) as err:
        cs.evaluate([-1.0])
    assert str(err.value) == (
        "rows ['root'] of 'constraints' evaluate to NaN or inf (at x=[-1.], theta=[]) although every input is finite: "
        "the state or a parameter is outside a barrier's domain (a square root of a negative number, a division by "
        "zero, ...)")
    with pytest.raises(NonFiniteInputError) as err:
        cs.evaluate([float("nan")])
    assert str(err.value) == "input 'x' of 'constraints' contains NaN or inf (entries [0])"
