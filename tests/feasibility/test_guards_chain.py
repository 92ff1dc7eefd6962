"""feasibility_cbf's default class-K penalty is 1: psi_1 = L_f b_F + 1 * b_F."""

import numpy as np
import pytest

import feasibility as fz
from feasibility.chain import feasibility_cbf
from hocbf.models import hocbf_acc


@pytest.fixture(scope="module")
def acc():
    model = hocbf_acc(c_d=0.3)
    return model, fz.ControlBox([model.u_min], [model.u_max], names=["u"])


def test_the_default_penalty_is_one(acc):
    model, box = acc
    default, one, two = (feasibility_cbf(model.cbf, box, **kw) for kw in ({}, {"penalties": 1.0},
                                                                            {"penalties": 2.0}))
    x = [0.0, 20.0, 50.0]
    (A_d, c_d, b_d), (A_1, c_1, b_1), (_, c_2, _) = (h.evaluate(x) for h in (default, one, two))
    np.testing.assert_array_equal(A_d, A_1)
    np.testing.assert_array_equal(c_d, c_1)
    # c = L_f b_F + p b_F: doubling the penalty adds b_F once more
    np.testing.assert_allclose(c_2 - c_1, b_1, rtol=1e-12)
