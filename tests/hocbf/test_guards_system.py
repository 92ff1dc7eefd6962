"""System set-up: a single control's input matrix g given as a row is its column."""

import casadi as ca
import numpy as np

from hocbf import ControlAffineSystem


def test_a_single_controls_g_given_as_a_row_is_its_column():
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    sys = ControlAffineSystem([p, v], [u], [v, 0], [[0, 1]])
    assert sys.g.shape == (2, 1)
    np.testing.assert_array_equal(np.asarray(ca.DM(sys.g)), [[0.0], [1.0]])
    np.testing.assert_allclose(sys.evaluate([0.0, 2.0], [3.0]), [2.0, 3.0])
