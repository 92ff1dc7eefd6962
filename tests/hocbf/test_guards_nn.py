"""The barrier layer and its functional twin on problems solved by hand: an unbatched projection, one-sided and
open bounds, a linear cost term through from_constraints, and the refusals that name the bad argument."""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, NameMismatchError, ShapeError

torch = pytest.importorskip("torch")

from hocbf.nn import BarrierLayer, barrier_qp  # noqa: E402
from hocbf.nn.functional import MESSAGES as F_MESSAGES  # noqa: E402
from hocbf.nn.layer import MESSAGES  # noqa: E402

T = torch.float64


def _t(values):
    return torch.tensor(values, dtype=T)


def test_an_unbatched_problem_is_the_projection_onto_the_half_plane():
    """``u1 + u2 <= 1`` from ``u_ref = (1, 1)``: the projection is (0.5, 0.5), given as ``A`` (r, q), ``c`` (r,)."""
    out = barrier_qp(_t([1.0, 1.0]), _t([[-1.0, -1.0]]), _t([1.0]))
    np.testing.assert_allclose(out.u.reshape(-1).numpy(), [0.5, 0.5], atol=1e-12)


def test_batched_rows_of_several_instances():
    """Instances with their own rows (B, r, q): u1 <= 0.2, then u2 <= -1 (the second moves u2 only)."""
    out = barrier_qp(_t([[1.0, 1.0], [1.0, 1.0]]), _t([[[-1.0, 0.0]], [[0.0, -1.0]]]), _t([[0.2], [-1.0]]))
    np.testing.assert_allclose(out.u.numpy(), [[0.2, 1.0], [1.0, -1.0]], atol=1e-12)


def test_an_upper_bound_alone_is_enforced():
    out = barrier_qp(_t([[2.0, 2.0]]), _t([[[0.0, -1.0]]]), _t([[10.0]]), u_max=_t([1.0, 3.0]))
    np.testing.assert_allclose(out.u.numpy(), [[1.0, 2.0]], atol=1e-12)


def test_an_all_infinite_upper_bound_is_no_bound():
    ref, A, c = _t([[2.0, -3.0]]), _t([[[-1.0, 0.0]]]), _t([[5.0]])
    with_inf = barrier_qp(ref, A, c, u_min=_t([-1.0, -1.0]), u_max=_t([np.inf, np.inf]))
    without = barrier_qp(ref, A, c, u_min=_t([-1.0, -1.0]))
    np.testing.assert_allclose(with_inf.u.numpy(), [[2.0, -1.0]], atol=1e-12)
    np.testing.assert_array_equal(with_inf.u.numpy(), without.u.numpy())
    np.testing.assert_array_equal(with_inf.status.numpy(), without.status.numpy())


def test_a_linear_term_of_the_wrong_length_is_refused():
    with pytest.raises(ShapeError, match=re.escape(F_MESSAGES["F_shape"].format(q=2, shape=(3,)))):
        barrier_qp(_t([[0.0, 0.0]]), _t([[[-1.0, -1.0]]]), _t([[1.0]]), F=_t([1.0, 0.0, 0.0]))


def _plane_rows():
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    si = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy])
    return ConstraintSet([HOCBF(si, 1 - x - y, penalties=1.0, name="cap")])


def test_a_linear_cost_term_given_to_from_constraints_is_minimised():
    """``min |u - u_ref|^2 / 2 + F u`` with ``u_ref = 0``: ``u = -F = (-1, 0.5)``, inside ``u1 + u2 <= 1 - x - y``."""
    layer = BarrierLayer.from_constraints(_plane_rows(), F=[1.0, -0.5])
    out = layer(_t([[0.0, 0.0]]), _t([[0.0, 0.0]]))
    np.testing.assert_allclose(out.u.numpy(), [[-1.0, 0.5]], atol=1e-10)


def test_states_of_the_wrong_width_are_refused():
    layer = BarrierLayer.from_constraints(_plane_rows())
    with pytest.raises(ShapeError, match=re.escape(MESSAGES["x_states"].format(n=2, got=3))):
        layer(_t([[0.0, 0.0, 0.0]]), _t([[0.0, 0.0]]))


def test_a_layer_without_an_evaluator_needs_the_rows():
    layer = BarrierLayer(2, 1)
    with pytest.raises(ValueError, match=re.escape(MESSAGES["no_evaluator"])):
        layer(_t([[0.0, 0.0]]), _t([[0.0, 0.0]]))
    out = layer(None, _t([[1.0, 1.0]]), rows=(_t([[[-1.0, -1.0]]]), _t([[1.0]])))
    np.testing.assert_allclose(out.u.numpy(), [[0.5, 0.5]], atol=1e-12)


@pytest.mark.parametrize("q, r", [(0, 1), (2, -1)])
def test_sizes_that_cannot_be_a_layer_are_refused(q, r):
    with pytest.raises(ShapeError, match=re.escape(MESSAGES["sizes"].format(q=q, r=r))):
        BarrierLayer(q, r)


def test_symbolic_penalties_are_inputs_of_the_layer():
    """``b = 1 - x - y`` with a symbolic ``p``: ``c = p b``; at (0.25, 0.25) with ``p = 2`` the row is
    ``u1 + u2 <= 1``, so ``u_ref = (1, 1)`` projects to (0.5, 0.5); with ``p = 6``, to (1, 1) itself."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    si = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy])
    layer = BarrierLayer.from_constraints(ConstraintSet([HOCBF(si, 1 - x - y, penalties=None, name="cap")]))
    assert layer.penalty_names == ("cap_p1",)
    out = layer(_t([[0.25, 0.25], [0.25, 0.25]]), _t([[1.0, 1.0], [1.0, 1.0]]), penalties=_t([[2.0], [6.0]]))
    np.testing.assert_allclose(out.u.numpy(), [[0.5, 0.5], [1.0, 1.0]], atol=1e-12)


def test_penalty_names_must_be_parameters():
    message = MESSAGES["penalty_names"].format(unknown=["q"], names=["p"])
    with pytest.raises(NameMismatchError, match=re.escape(message)):
        BarrierLayer(2, 1, lambda x, theta: None, param_names=["p"], penalty_names=["q"])
