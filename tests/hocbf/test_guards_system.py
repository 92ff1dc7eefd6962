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


def test_rk4_step_by_default_is_one_exact_step_of_the_double_integrator():
    # RK4 is exact on p' = v, v' = u with u held: p + v dt + u dt^2 / 2, v + u dt
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    sys = ControlAffineSystem.from_dynamics([p, v], [u], [v, u])
    step = sys.rk4_step(0.5)
    np.testing.assert_allclose(np.asarray(step([1.0, 2.0], [4.0], [])).ravel(), [1.0 + 1.0 + 0.5, 2.0 + 2.0],
                               rtol=1e-15)
    np.testing.assert_allclose(np.asarray(sys.rk4_step(0.5, substeps=3)([1.0, 2.0], [4.0], [])).ravel(), [2.5, 4.0],
                               rtol=1e-14)
