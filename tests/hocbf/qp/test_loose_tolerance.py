"""A loose ``tol`` loosens the exact methods' primal test only: OPTIMAL stays the optimum, vertices stay candidates.

The three-control instance below has an active set whose conditioning is near ``1e-2``. With the dual test scaled
by ``tol``, the exact method at ``tol = 1e-2`` accepted a multiplier of -28 there and returned, as OPTIMAL, a point
3.4 from the optimum with twice its objective (Clarabel and the general method agree on the optimum). With two
controls, vertices of rows nearer parallel than ``tol`` were dropped and feasible QPs flagged infeasible.
"""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hocbf.qp import Status, solve_qp  # noqa: E402
from tests.hocbf.qp._reference import clarabel_qp  # noqa: E402

D = torch.float64
F = [-0.33934660818495005, -2.0969648889547106, -1.7883918605381686]
G = [[-0.8141824175951572, 1.1681351996413725, 0.7187066598443508],
     [0.01649562880702954, -1.80898486390768, 0.9287906245040053],
     [-0.055414237817782104, -0.23130402687805704, -1.5272809683564323],
     [-0.42359504597117587, -2.3421783563336858, -1.2062292566034531],
     [0.23424141465662981, 1.3622568556407517, 1.9702222385607937]]
h = [0.5926724725255998, 0.22692703420307903, 1.937219705366725, -0.6411879318380463, -1.5885478563604256]


def test_an_optimal_answer_at_a_loose_tolerance_is_the_optimum():
    ref, status = clarabel_qp(np.eye(3), np.array(F), np.array(G), np.array(h))
    assert status == "Solved"
    general = solve_qp(None, torch.tensor(F, dtype=D), torch.tensor(G, dtype=D), torch.tensor(h, dtype=D),
                       method="general", tol=1e-2)
    np.testing.assert_allclose(general.u.numpy(), ref, rtol=0, atol=1e-7)
    res = solve_qp(None, torch.tensor(F, dtype=D), torch.tensor(G, dtype=D), torch.tensor(h, dtype=D),
                   method="exact", infeasible="flag", tol=1e-2)
    assert int(res.status) == Status.OPTIMAL
    np.testing.assert_allclose(res.u.numpy(), ref, rtol=0, atol=1e-7)
    assert float(res.multipliers.min()) >= -1e-9


def _two_control_instances():
    """Seven random two-control QPs (5 rows) whose optimum is a vertex of two rows with |det| 1e-3 to 7e-3."""
    rng = np.random.default_rng(1)
    F, G, h = 3 * rng.standard_normal((3000, 2)), rng.standard_normal((3000, 5, 2)), rng.standard_normal((3000, 5))
    pick = [148, 710, 1007, 1080, 1377, 2328, 2737]
    return F[pick], G[pick], h[pick]


@pytest.mark.parametrize("kernel", ["compiled", "torch"])
def test_two_controls_at_a_loose_tolerance_keep_vertices_of_nearly_parallel_rows(kernel, monkeypatch):
    """A vertex whose rows' determinant is below ``tol = 1e-2`` is still a candidate: the QPs are solved to
    Clarabel's optimum, not flagged infeasible."""
    import hocbf.qp._planar_c as planar_c

    if kernel == "torch":
        monkeypatch.setattr(planar_c, "available", lambda *t: False)
    elif planar_c._library() is None:
        pytest.skip("no C compiler: the kernel is not built")
    F, G, h = _two_control_instances()
    res = solve_qp(None, torch.tensor(F, dtype=D), torch.tensor(G, dtype=D), torch.tensor(h, dtype=D),
                   method="exact", infeasible="flag", tol=1e-2)
    assert (res.status == Status.OPTIMAL).all()
    for i in range(len(F)):
        ref, status = clarabel_qp(np.eye(2), F[i], G[i], h[i])
        assert status == "Solved"
        np.testing.assert_allclose(res.u[i].numpy(), ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_dual_and_degeneracy_tolerance_is_the_tighter_of_tol_and_the_default(dtype):
    from hocbf.qp._whiten import default_tol, rounding_tol

    default = default_tol(dtype)
    assert rounding_tol(default, dtype) == default           # the default tol: every test as before
    assert rounding_tol(1e-2, dtype) == default              # a looser tol leaves these tests at the default
    assert rounding_tol(default / 8, dtype) == default / 8   # a tighter tol tightens them
