"""The parameter packer: one state refuses a batch, missing parameters are named, a batch of the wrong length is
refused with the length it needed, a mapping of vectors is flattened in order, and a flat array comes back."""

import numpy as np
import pytest

from hocbf._params import MESSAGES, pack, unpack
from hocbf._validation import MESSAGES as CHECKS
from hocbf.errors import NameMismatchError, ShapeError

NAMES = ("r", "obs")
SHAPES = ((), (2,))                       # a scalar and a 2-vector: k = 3


def test_one_state_refuses_a_batch_of_flat_values():
    with pytest.raises(ShapeError) as err:
        pack(np.zeros((2, 2)), ("a", "b"), "this filter", single=True)
    assert str(err.value) == CHECKS["params_shape"].format(arg="params", expected="(2,)", names=["a", "b"],
                                                           shape=(2, 2))
    flat = np.array([1.0, 2.0])
    assert pack(flat, ("a", "b"), "this filter", single=True) is flat          # already what the C call needs


def test_missing_parameters_are_named():
    with pytest.raises(NameMismatchError) as err:
        pack(None, ("a",), "barrier 'wall'")
    assert str(err.value) == CHECKS["params_missing"].format(arg="params", owner="barrier 'wall'", names=["a"])
    assert pack(None, (), "this filter").shape == (0,) and pack(None, (), "this filter", batch=3).shape == (3, 0)


def test_a_scalar_batch_of_another_length_is_refused():
    with pytest.raises(ShapeError) as err:
        pack({"a": np.ones(3), "b": 1.0}, ("a", "b"), "this filter", batch=2)
    assert str(err.value) == CHECKS["params_entry"].format(arg="params", name="a", entry=" or have shape (2,)",
                                                           shape=(3,))
    np.testing.assert_array_equal(pack({"a": np.arange(2.0), "b": 5.0}, ("a", "b"), "this filter", batch=2),
                                  [[0.0, 5.0], [1.0, 5.0]])


def test_a_flat_vector_is_repeated_for_a_batch():
    np.testing.assert_array_equal(pack(np.array([1.0, 2.0]), ("a", "b"), "this filter", batch=3),
                                  np.tile([1.0, 2.0], (3, 1)))


def test_a_mapping_of_vectors_is_flattened_in_order():
    one = pack({"obs": [3.0, 4.0], "r": 0.5}, NAMES, "this filter", shapes=SHAPES)
    np.testing.assert_array_equal(one, [0.5, 3.0, 4.0])
    # a batch of vectors beside a shared scalar, and a shared vector beside a batch of scalars
    np.testing.assert_array_equal(pack({"r": 0.5, "obs": [[3.0, 4.0], [5.0, 6.0]]}, NAMES, "this filter",
                                       shapes=SHAPES), [[0.5, 3.0, 4.0], [0.5, 5.0, 6.0]])
    np.testing.assert_array_equal(pack({"r": [0.5, 0.7], "obs": [3.0, 4.0]}, NAMES, "this filter", shapes=SHAPES),
                                  [[0.5, 3.0, 4.0], [0.7, 3.0, 4.0]])
    got = unpack(one, NAMES, SHAPES)
    assert got["r"].shape == () and float(got["r"]) == 0.5
    np.testing.assert_array_equal(got["obs"], [3.0, 4.0])


def test_a_vector_batch_of_another_length_names_the_length_needed():
    with pytest.raises(ShapeError) as err:
        pack({"r": 0.5, "obs": np.ones((3, 2))}, NAMES, "this filter", batch=2, shapes=SHAPES)
    assert str(err.value) == MESSAGES["value_shape"].format(arg="params", name="obs", shape=(2,), batch=" or (2, 2)",
                                                            got=(3, 2))
    with pytest.raises(ShapeError) as err:
        pack({"r": 0.5, "obs": np.ones((3, 3))}, NAMES, "this filter", shapes=SHAPES)
    assert str(err.value) == MESSAGES["value_shape"].format(arg="params", name="obs", shape=(2,), batch=" or (B, 2)",
                                                            got=(3, 3))


def test_one_state_refuses_a_flat_batch_with_the_layout():
    with pytest.raises(ShapeError) as err:
        pack(np.zeros((1, 3)), NAMES, "this filter", single=True, shapes=SHAPES)
    assert str(err.value) == MESSAGES["flat_shape"].format(arg="params", expected="(3,)", k=3,
                                                           layout=["r", "obs (2,)"], shape=(1, 3))
