"""ConstraintSet refuses what is not a set of rows of one system, with its table's messages; what it reads back
and its rows by hand."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import CLF, HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.constraints import MESSAGES
from hocbf.errors import NonFiniteInputError, PenaltyError, ShapeError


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


def _two_rows():
    sys = _system()
    return ConstraintSet([HOCBF(sys, sys.x[0], penalties=1.0, name="a"),
                          HOCBF(sys, 2 - sys.x[0], penalties=None, name="b")])


def test_repr_names_the_rows_and_the_parameters():
    assert repr(_two_rows()) == "ConstraintSet('constraints', rows=['a', 'b'], params=['b_p1'])"


def test_the_batched_evaluator_checks_symbolic_penalties_per_instance():
    ev = _two_rows().evaluator("numpy")
    out = ev(np.array([[0.5], [1.0]]), np.array([[2.0], [3.0]]))
    # rows x >= 0 and 2 - x >= 0 of x' = u: A = (1, -1), c = (1 * x, b_p1 (2 - x))
    np.testing.assert_array_equal(out["c"], [[0.5, 3.0], [1.0, 3.0]])
    with pytest.raises(PenaltyError) as err:
        ev(np.array([[0.5], [1.0]]), np.array([[2.0], [-3.0]]))
    assert str(err.value) == ("params['b_p1'] (penalty p1 of barrier 'b') must be a finite number > 0, got -3.0: a "
                              "non-positive penalty flips the safety condition")


def _mixed():
    """``p' = v``, ``v' = u``: a hard HOCBF ``1 - p`` with a symbolic ``p1`` and a CLF ``(v - 2)^2`` of weight 5."""
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    di = ControlAffineSystem.from_dynamics([p, v], [u], [v, u], name="di")
    wall = HOCBF(di, 1 - p, penalties=[None, 3.0], name="wall")
    return di, ConstraintSet([wall, CLF(di, (v - 2) ** 2, rate=0.5, slack_weight=5.0, name="speed")], name="mix")


def test_the_set_reads_back_its_system_sizes_and_weights():
    di, cs = _mixed()
    assert cs.system is di and (cs.n_states, cs.n_controls, cs.n_rows, len(cs)) == (2, 1, 2, 2)
    assert cs.slack_weights == (None, 5.0) and cs.param_names == ("wall_p1",)
    np.testing.assert_array_equal(cs.params_vector({"wall_p1": 2.0}), [2.0])


def test_the_rows_by_hand():
    """At ``(p, v) = (0.5, 1)`` with ``p1 = 2``: wall ``psi_1 = -v + 2 (1 - p)``, ``A = -1``,
    ``c = L_f psi_1 + 3 psi_1 = -2 v + 3 (-v + 1) = -2``, ``b = 0.5``; CLF ``A = -2 (v - 2) = 2``,
    ``c = -0.5 V = -0.5``, ``V = 1``."""
    _, cs = _mixed()
    expected = {"A": [[-1.0], [2.0]], "c": [-2.0, -0.5], "b": [0.5, 1.0]}
    out = cs.evaluate([0.5, 1.0], {"wall_p1": 2.0})
    for key, want in expected.items():
        np.testing.assert_allclose(out[key], want, rtol=1e-14)
    fn = ca.Function("rows", [cs.system.x, cs.theta], [cs.A, cs.c, cs.b])
    for got, key in zip(fn([0.5, 1.0], [2.0]), ("A", "c", "b"), strict=True):
        np.testing.assert_allclose(np.asarray(got).reshape(np.shape(expected[key])), expected[key], rtol=1e-14)
    for got, key in zip(cs.function([0.5, 1.0], [2.0]), ("A", "c", "b"), strict=True):
        np.testing.assert_allclose(np.asarray(got).reshape(np.shape(expected[key])), expected[key], rtol=1e-14)


def test_a_non_positive_symbolic_penalty_is_refused_at_one_state():
    _, cs = _mixed()
    with pytest.raises(PenaltyError, match=re.escape("params['wall_p1'] (penalty p1 of barrier 'wall') must be a "
                                                     "finite number > 0, got 0.0")):
        cs.evaluate([0.5, 1.0], {"wall_p1": 0.0})
