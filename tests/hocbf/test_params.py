"""The named-parameter packer: by name or by position, one state or a batch, NumPy or torch, every message."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter
from hocbf._params import pack
from hocbf._validation import MESSAGES
from hocbf.errors import NameMismatchError, ShapeError

NAMES = ("obs0_s", "kappa", "p1")


def test_a_mapping_is_ordered_like_the_names():
    out = pack({"p1": 3.0, "obs0_s": 1.0, "kappa": 2.0}, NAMES, "f")
    assert out.dtype == np.float64 and out.tolist() == [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(pack([1.0, 2.0, 3.0], NAMES, "f"), out)


def test_numbers_and_per_state_arrays_make_a_batch():
    out = pack({"p1": 3.0, "obs0_s": np.array([1.0, 4.0]), "kappa": 2.0}, NAMES, "f")
    np.testing.assert_array_equal(out, [[1.0, 2.0, 3.0], [4.0, 2.0, 3.0]])
    fixed = pack({"p1": 3.0, "obs0_s": 1.0, "kappa": 2.0}, NAMES, "f", batch=4)
    np.testing.assert_array_equal(fixed, np.tile([1.0, 2.0, 3.0], (4, 1)))
    np.testing.assert_array_equal(pack([1.0, 2.0, 3.0], NAMES, "f", batch=4), fixed)
    rows = np.arange(12.0).reshape(4, 3)
    assert pack(rows, NAMES, "f", batch=4) is rows                 # already right: no copy


def test_no_parameters():
    assert pack(None, (), "f").shape == (0,) and pack(None, (), "f", batch=3).shape == (3, 0)
    assert pack({}, (), "f", batch=3).shape == (3, 0)


ERRORS = [
    (dict(values=None), NameMismatchError,
     MESSAGES["params_missing"].format(arg="params", owner="f", names=list(NAMES))),
    (dict(values={"obs0_s": 1.0, "kappa": 2.0, "p2": 1.0}), NameMismatchError,
     MESSAGES["params_names"].format(arg="params", unknown=["p2"], missing=["p1"], names=list(NAMES), owner="f")),
    (dict(values=[1.0, 2.0]), ShapeError,
     MESSAGES["params_shape"].format(arg="params", expected="(3,) or (B, 3)", names=list(NAMES), shape=(2,))),
    (dict(values=np.zeros((2, 3)), single=True), ShapeError,
     MESSAGES["params_shape"].format(arg="params", expected="(3,)", names=list(NAMES), shape=(2, 3))),
    (dict(values=np.zeros((2, 3)), batch=4), ShapeError,
     MESSAGES["params_shape"].format(arg="params", expected="(4, 3) or (3,)", names=list(NAMES), shape=(2, 3))),
    (dict(values={"obs0_s": [1.0, 2.0], "kappa": 0.0, "p1": 1.0}, single=True), ShapeError,
     MESSAGES["params_entry"].format(arg="params", name="obs0_s", entry="", shape=(2,))),
    (dict(values={"obs0_s": [1.0, 2.0], "kappa": [0.0, 1.0, 2.0], "p1": 1.0}), ShapeError,
     MESSAGES["params_entry"].format(arg="params", name="kappa", entry=" or have shape (2,)", shape=(3,))),
    (dict(values={"obs0_s": np.zeros((2, 2)), "kappa": 0.0, "p1": 1.0}), ShapeError,
     MESSAGES["params_entry"].format(arg="params", name="obs0_s", entry=" or have shape (B,)", shape=(2, 2))),
    (dict(values={"obs0_s": np.zeros(2), "kappa": 0.0, "p1": 1.0}, batch=3), ShapeError,
     MESSAGES["params_entry"].format(arg="params", name="obs0_s", entry=" or have shape (3,)", shape=(2,))),
]


@pytest.mark.parametrize("kwargs, exc, message", ERRORS, ids=[m[:50] for _, _, m in ERRORS])
def test_every_error_names_the_parameters(kwargs, exc, message):
    kwargs = dict(kwargs)
    values = kwargs.pop("values")
    with pytest.raises(exc, match=re.escape(message)):
        pack(values, NAMES, "f", **kwargs)


def test_every_front_end_packs_the_same_way():
    """HOCBF, ConstraintSet and SafetyFilter take the same forms and name themselves when one is wrong."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    plane = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="plane")
    cx, cy = ca.SX.sym("cx"), ca.SX.sym("cy")
    disk = HOCBF(plane, (x - cx) ** 2 + (y - cy) ** 2 - 1, penalties=1.0, params=[cx, cy], name="disk")
    cs, sf = ConstraintSet([disk], name="rows"), SafetyFilter(disk)
    for obj, owner in ((disk, "barrier 'disk'"), (cs, "constraint set 'rows'"), (sf, "this filter")):
        np.testing.assert_array_equal(obj.params_vector({"cy": 2.0, "cx": 1.0}), [1.0, 2.0])
        np.testing.assert_array_equal(obj.params_vector({"cy": [2.0, 3.0], "cx": 1.0}), [[1.0, 2.0], [1.0, 3.0]])
        message = MESSAGES["params_names"].format(arg="params", unknown=["cz"], missing=["cy"], names=["cx", "cy"],
                                                  owner=owner)
        with pytest.raises(NameMismatchError, match=re.escape(message)):
            obj.params_vector({"cx": 1.0, "cz": 0.0})


def test_tensors_give_a_differentiable_tensor_on_their_dtype_and_device():
    torch = pytest.importorskip("torch")
    s = torch.tensor([1.0, 4.0], dtype=torch.float64, requires_grad=True)
    out = pack({"p1": 3.0, "obs0_s": s, "kappa": torch.tensor(2.0, dtype=torch.float64)}, NAMES, "f")
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float64 and out.shape == (2, 3)
    assert torch.equal(out.detach(), torch.tensor([[1.0, 2.0, 3.0], [4.0, 2.0, 3.0]], dtype=torch.float64))
    out.sum().backward()
    assert torch.equal(s.grad, torch.ones(2, dtype=torch.float64))


def test_like_sets_the_dtype_and_a_batch_is_expanded():
    torch = pytest.importorskip("torch")
    like = torch.zeros(5, 2, dtype=torch.float32)
    out = pack({"p1": 3.0, "obs0_s": 1.0, "kappa": 2.0}, NAMES, "f", batch=5, like=like)
    assert out.dtype == torch.float32 and out.shape == (5, 3)
    row = pack(np.array([1.0, 2.0, 3.0]), NAMES, "f", batch=5, like=like)
    assert torch.equal(row, out)
    with pytest.raises(ShapeError, match=re.escape(MESSAGES["params_shape"].format(arg="params",
            expected="(5, 3) or (3,)", names=list(NAMES), shape=(4, 3)))):
        pack(torch.zeros(4, 3), NAMES, "f", batch=5)


def test_messages_name_the_argument_that_was_passed():
    """A packer call for another argument (penalties, a parameter box) names that argument, not ``params``."""
    message = MESSAGES["params_names"].format(arg="param_lo", owner="f", unknown=["p2"], missing=["p1"],
                                              names=list(NAMES))
    with pytest.raises(NameMismatchError, match=re.escape(message)):
        pack({"obs0_s": 1.0, "kappa": 2.0, "p2": 1.0}, NAMES, "f", single=True, arg="param_lo")
    assert message.startswith("param_lo: unknown names ['p2']")
