"""The generated-source evaluators: numbers for one-entry inputs, comparisons and logic at equality, MX Functions,
their repr, and the rows they name when a row comes out NaN at finite inputs, against CasADi itself."""

import casadi as ca
import numpy as np
import pytest

from hocbf.backends import evaluator
from hocbf.errors import NonFiniteInputError, ShapeError


def test_a_one_entry_input_may_be_a_number_or_a_batch_column():
    x, y = ca.SX.sym("x"), ca.SX.sym("y", 2)
    ev = evaluator(ca.Function("f", [x, y], [x * y], ["x", "y"], ["out"]), "numpy")
    assert np.array_equal(ev(2.0, [1.0, 3.0])["out"], [2.0, 6.0])
    out = ev(np.array([[2.0], [-1.0]]), [1.0, 3.0])["out"]          # x (B, 1): a batch of two
    assert out.shape == (2, 2) and np.array_equal(out, [[2.0, 6.0], [-1.0, -3.0]])


def test_comparisons_and_logic_at_equality_match_casadi():
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    exprs = [a < b, a <= b, a == b, a != b, ca.logic_and(a, b), ca.logic_or(a, b), ca.logic_not(a)]
    fn = ca.Function("cmp", [a, b], [ca.vertcat(*exprs)], ["a", "b"], ["out"])
    ev = evaluator(fn, "numpy")
    pairs = np.array([[1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [0.0, 0.0], [-2.0, 3.0]])
    got = ev(pairs[:, :1], pairs[:, 1:])["out"]
    expected = np.array([np.array(fn(p, q)).ravel() for p, q in pairs])
    assert np.array_equal(got, expected)
    assert np.array_equal(expected[0], [0, 1, 1, 0, 1, 1, 0])       # a = b = 1, by hand


def test_an_mx_function_is_expanded_and_evaluated():
    x = ca.MX.sym("x", 2)
    fn = ca.Function("mx", [x], [ca.sin(x[0]) * x[1]], ["x"], ["out"])
    ev = evaluator(fn, "numpy")
    got = ev(np.array([[0.5, 2.0], [1.0, -1.0]]))["out"]
    assert np.allclose(got, [np.sin(0.5) * 2.0, -np.sin(1.0)], rtol=1e-15, atol=0)
    assert ev.function.is_a("SXFunction") and ev.function.name_in() == ["x"]     # the expansion it runs
    assert float(ev.function([0.5, 2.0])) == pytest.approx(np.sin(0.5) * 2.0, rel=1e-15)


def test_repr_names_the_function_and_its_inputs_and_outputs():
    x = ca.SX.sym("x")
    ev = evaluator(ca.Function("f", [x], [2 * x], ["x"], ["y"]), "numpy")
    assert repr(ev) == "NumpyFunction('f', inputs=('x',), outputs=('y',))"


def _rows():
    """Two rows: ``root`` (sqrt(x_0), NaN for x_0 < 0) and ``plain``; A (2, 2) and c (2,) per instance."""
    x = ca.SX.sym("x", 2)
    root = ca.sqrt(x[0])
    A = ca.vertcat(ca.horzcat(root, 1.0), ca.horzcat(x[1], 2.0))
    return ca.Function("rows", [x], [A, ca.vertcat(root, x[1])], ["x"], ["A", "c"])


@pytest.mark.filterwarnings("ignore:invalid value encountered in sqrt:RuntimeWarning")
def test_a_nan_row_at_finite_inputs_is_named_batched():
    ev = evaluator(_rows(), "numpy", row_names=["root", "plain"])
    x = np.array([[1.0, 2.0], [-1.0, 2.0], [4.0, 0.0]])
    assert ev(x[[0, 2]])["c"].shape == (2, 2)
    with pytest.raises(NonFiniteInputError) as err:
        ev(x)
    assert str(err.value).startswith("rows ['root'] of 'rows' evaluate to NaN or inf (batch entries [1]) although "
                                     "every input is finite")


@pytest.mark.filterwarnings("ignore:invalid value encountered in sqrt:RuntimeWarning")
def test_a_nan_row_at_finite_inputs_is_named_unbatched():
    ev = evaluator(_rows(), "numpy", row_names=["root", "plain"])
    with pytest.raises(NonFiniteInputError) as err:
        ev(np.array([-1.0, 2.0]))
    assert str(err.value).startswith("rows ['root'] of 'rows' evaluate to NaN or inf (at x=")


def test_row_names_must_match_a_scalar_output():
    x = ca.SX.sym("x")
    with pytest.raises(ShapeError) as err:
        evaluator(ca.Function("f", [x], [x], ["x"], ["b"]), "numpy", row_names=["one", "two"])
    assert str(err.value) == "row_names has 2 names but output 'b' of 'f' has 1 rows per instance"
