"""RobustRows' extra margin: one entry per row, given as (r,), (1, r) or (B, r), tightens the filter."""

import numpy as np
import pytest

from hocbf.errors import NotPositiveDefiniteError, ShapeError
from hocbf.robust import MESSAGES, RobustRows
from hocbf.uncertainty import BoxError
from tests.hocbf._systems import robust_system

X = np.array([1.5, 0.0, 0.0, 0.5])


@pytest.fixture(scope="module")
def unicycle():
    cs, rr, *_ = robust_system("unicycle")
    return cs, rr


def test_a_margin_of_shape_r_1_r_and_b_r_is_the_same_margin(unicycle):
    cs, rr = unicycle
    r = len(cs.row_names)
    box = BoxError([0.1] * 4)
    base = np.asarray(rr.filter(X, [0.0, 0.0], box).u)
    per_row = np.asarray(rr.filter(X, [0.0, 0.0], box, margin=np.full(r, 0.05)).u)
    assert not np.allclose(per_row, base)          # a margin of 0.05 on both rows moves the filtered control
    for shape in [(1, r), (2, r)]:          # for a batch of two states: one row shared, or one row each
        got = np.asarray(rr.filter(np.tile(X, (2, 1)), [0.0, 0.0], box, margin=np.full(shape, 0.05)).u)
        np.testing.assert_allclose(got, np.broadcast_to(per_row, got.shape), rtol=1e-12, atol=1e-14)


def test_a_margin_of_another_shape_is_refused_naming_the_rows(unicycle):
    cs, rr = unicycle
    with pytest.raises(ShapeError) as err:
        rr.filter(X, [0.0, 0.0], BoxError([0.1] * 4), margin=np.full(3, 0.05))
    assert str(err.value) == MESSAGES["margin"].format(r=2, rows=["disk0", "disk1"], why="shape (3,)")


@pytest.mark.parametrize("bad", [np.ones(4), [0.1] * 4, None])
def test_initial_conditions_need_an_error_model(unicycle, bad):
    _, rr = unicycle
    with pytest.raises(TypeError) as err:
        rr.initial_conditions(X, bad)
    assert str(err.value) == MESSAGES["error_type"].format(got=type(bad).__name__)


@pytest.mark.parametrize("H, eig", [([1.0, 0.0], 0.0), ([[1.0, 2.0], [2.0, 1.0]], -1.0)])
def test_a_weight_that_is_not_positive_definite_is_refused(unicycle, H, eig):
    cs, rr = unicycle
    with pytest.raises(NotPositiveDefiniteError) as err:
        RobustRows(cs, rr.u_min, rr.u_max, H=H)
    assert str(err.value) == MESSAGES["H_pd"].format(eig=eig)
