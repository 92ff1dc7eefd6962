"""The Clarabel reference of the QP tests is a reference only when Clarabel reports ``Solved``."""

import numpy as np
import pytest

from tests.hocbf.qp import _reference
from tests.hocbf.qp._reference import clarabel_qp


class _Solution:
    def __init__(self, status):
        self.status, self.x = status, [0.25, -0.5]


@pytest.mark.parametrize("status", ["AlmostSolved", "MaxIterations", "InsufficientProgress", "AlmostPrimalInfeasible"])
def test_a_status_other_than_solved_gives_no_reference(monkeypatch, status):
    class Solver:
        def __init__(self, *args):
            pass

        def solve(self):
            return _Solution(status)

    monkeypatch.setattr(_reference.clarabel, "DefaultSolver", Solver)
    u, got = clarabel_qp(np.eye(2), np.zeros(2), np.array([[1.0, 1.0]]), np.array([1.0]))
    assert u is None and got == status


def test_solved_gives_the_point():
    # min 1/2 |u|^2 - u1 - u2  s.t. u1 + u2 <= 1: u = (1/2, 1/2) by symmetry and the active row
    u, status = clarabel_qp(np.eye(2), -np.ones(2), np.array([[1.0, 1.0]]), np.array([1.0]))
    assert status == "Solved"
    np.testing.assert_allclose(u, [0.5, 0.5], atol=1e-9)
