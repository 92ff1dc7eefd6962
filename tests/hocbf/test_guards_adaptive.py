"""Optimal-decay and stochastic rows against hand derivations: the gain's column carries the last class-K function,
a scalar sigma is sigma times the identity, the refusals, and the exit-probability bound at its boundaries."""

import math
import re

import casadi as ca
import numpy as np
import pytest

from hocbf import ControlAffineSystem, NotAffineError
from hocbf.adaptive import AdaptiveHOCBF, with_gains
from hocbf.classk import linear, power
from hocbf.stochastic import MESSAGES, StochasticCBF, exit_probability_bound


def test_the_gain_column_is_the_last_class_k_function_of_psi():
    """Double integrator, ``b = 1 - p``, ``alpha_1`` linear with ``p_1 = 2``, ``alpha_2 = psi^3``:
    ``psi_1 = -v + 2 (1 - p)``, so ``A = [-1, psi_1^3]`` and ``c = L_f psi_1 = -2 v``."""
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = with_gains(ControlAffineSystem.from_dynamics([p, v], [a], [v, a]), ["omega"])
    row = AdaptiveHOCBF(di, 1 - p, gain="omega", class_k=[linear(), power(3)], penalties=2.0, name="wall")
    A, c, psi = row.evaluate([0.5, 0.2])
    psi1 = -0.2 + 2 * 0.5
    np.testing.assert_allclose(A, [-1.0, psi1**3], rtol=1e-14)
    np.testing.assert_allclose([c, *psi], [-0.4, 0.5, psi1], rtol=1e-14)
    assert row.penalties == (2.0,)


def _plane():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    return ControlAffineSystem(x, u, ca.SX.zeros(2), ca.SX.eye(2), name="si2"), x, u


def test_a_scalar_sigma_is_the_same_noise_on_every_state():
    """``h = 1 - |x|^2``, Hess = -2 I: the Ito term ``1/2 tr(sigma^T Hess sigma)`` is ``-2 sigma^2`` for
    ``sigma = 0.5`` given as a number or as ``0.5 I``."""
    si, x, _ = _plane()
    scalar = StochasticCBF(si, 1 - ca.sumsqr(x), sigma=0.5, penalty=2.0)
    matrix = StochasticCBF(si, 1 - ca.sumsqr(x), sigma=0.5 * np.eye(2), penalty=2.0)
    point = [0.3, -0.4]
    expected_c = -2 * 0.25 + 2.0 * (1 - 0.25)
    for row in (scalar, matrix):
        assert row.sigma.shape == (2, 2)
        A, c, h = row.evaluate(point)
        np.testing.assert_allclose(A, [-0.6, 0.8], rtol=1e-14)
        assert (c, h) == (pytest.approx(expected_c, rel=1e-14), pytest.approx(0.75, rel=1e-14))


def test_a_diffusion_that_depends_on_the_controls_is_refused():
    si, x, u = _plane()
    with pytest.raises(NotAffineError, match=re.escape(MESSAGES["sigma_u"].format(label="stochastic barrier 'h'"))):
        StochasticCBF(si, 1 - ca.sumsqr(x), sigma=ca.diag(ca.vertcat(0.1, u[0])))


def test_a_class_k_that_is_not_a_classk_is_refused():
    """A bare callable skips the checks a ClassK has passed (zero at 0, increasing)."""
    si, x, _ = _plane()
    with pytest.raises(TypeError, match=re.escape(MESSAGES["class_k"].format(label="stochastic barrier 'h'",
                                                                             got="function"))):
        StochasticCBF(si, 1 - ca.sumsqr(x), sigma=0.5, class_k=lambda h: h)


def test_exit_probability_bound_by_hand():
    assert exit_probability_bound(1.0, 4.0, 0.5, 2.0) == pytest.approx(1 - 0.25 * math.exp(-1.0), rel=1e-15)


def test_starting_at_the_top_of_the_barrier_is_allowed():
    """``h0 = h_sup`` is the safest start: the bound is ``1 - exp(-rate T)``, 0 for ``T = 0``."""
    assert exit_probability_bound(3.0, 3.0, 0.5, 2.0) == pytest.approx(1 - math.exp(-1.0), rel=1e-15)
    assert exit_probability_bound(3.0, 3.0, 0.5, 0.0) == 0.0


def test_a_zero_h_sup_is_refused():
    with pytest.raises(ValueError, match=re.escape(MESSAGES["bound"].format(h0=0.0, h_sup=0.0, rate=1.0,
                                                                            horizon=1.0))):
        exit_probability_bound(0.0, 0.0, 1.0, 1.0)
