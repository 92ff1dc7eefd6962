"""The plumbing between the QP front end and its kernels: the symbolic enumeration's exact vertices and
triangular inverse (what the filter compiles), the compiled kernels' checks of a caller's tensors, and the
two-control kernel's backward pass when it checks its own inputs."""

import casadi as ca
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import hocbf.qp._general_c as general_c  # noqa: E402
import hocbf.qp._planar_c as planar_c  # noqa: E402
from hocbf._compiled import compiler_available  # noqa: E402
from hocbf.errors import ShapeError  # noqa: E402
from hocbf.qp._enumerate import exact_qp_sx, lower_inverse_sx  # noqa: E402

EPS = np.finfo(np.float64).eps
D = torch.float64
needs_planar = pytest.mark.skipif(planar_c._library() is None, reason="no C compiler: the kernel is not built")
needs_general = pytest.mark.skipif(general_c._library() is None, reason="no C compiler: the kernel is not built")


def test_lower_inverse_is_the_inverse_of_a_lower_triangular_matrix():
    L = np.array([[2.0, 0.0, 0.0, 0.0], [-1.0, 0.5, 0.0, 0.0], [3.0, 4.0, 1.5, 0.0], [0.25, -2.0, 1.0, 4.0]])
    M = np.array(ca.evalf(lower_inverse_sx(ca.SX(ca.DM(L)))))
    assert np.allclose(M, np.linalg.inv(L), rtol=0, atol=1e-14)
    assert np.array_equal(np.triu(M, 1), np.zeros((4, 4)))


def test_state_dependent_weight_gives_the_solution_of_the_constant_weight():
    # P an SX expression (factorised in the graph) or the same constant: the same QP, the same minimiser;
    # min 1/2 (z - z0)^T P (z - z0) s.t. z_1 + z_2 + z_3 <= 0 has z = z0 - P^-1 a (a^T z0) / (a^T P^-1 a)
    P = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, -0.5], [0.5, -0.5, 2.0]])
    a, z0 = np.ones(3), np.array([1.0, 2.0, -0.5])
    expected = z0 - np.linalg.solve(P, a) * (a @ z0) / (a @ np.linalg.solve(P, a))
    w = ca.SX.sym("w", 3, 3)
    qp = exact_qp_sx(w, ca.SX(ca.DM(z0)), ca.SX(ca.DM(a[None, :])), ca.SX(ca.DM([0.0])))
    z, found, pd = ca.Function("qp", [w], [qp.z, qp.found, qp.positive_definite])(P)
    assert float(found) == 1.0 and float(pd) == 1.0
    assert np.allclose(np.array(z).ravel(), expected, rtol=0, atol=1e-13)


@pytest.mark.parametrize("angle", [0.3, 0.7, 2.0, 2.9])
def test_vertex_of_nearly_parallel_rows_holds_its_rows_to_rounding(angle):
    # two rows 1e-4 rad apart: the closed-form inverse is off by ~1e-12 relative; the one refinement on the
    # active rows brings both rows to the rounding of the vertex's own terms (|h_i| + |G_i| |z|)
    d, v = 1e-4, np.array([3.0, -2.0])
    G = np.array([[np.cos(angle), np.sin(angle)], [np.cos(angle + d), np.sin(angle + d)]])
    h = G @ v
    z0 = v + G[0] + G[1]          # in the cone of both rows: the vertex is the optimum
    zs, Gs, hs = ca.SX.sym("z0", 2), ca.SX.sym("G", 2, 2), ca.SX.sym("h", 2)
    qp = exact_qp_sx(np.eye(2), zs, Gs, hs)
    z, found, active = (np.array(o).ravel() for o in ca.Function("qp", [zs, Gs, hs],
                                                                 [qp.z, qp.found, qp.active])(z0, G, h))
    assert found[0] == 1.0 and np.array_equal(active, [1.0, 1.0])
    terms = np.abs(h) + np.abs(G) @ np.abs(z)
    assert np.all(np.abs(G @ z - h) <= 4 * EPS * terms)


@needs_planar
def test_planar_backward_checking_its_inputs_gives_the_hand_derived_gradient():
    # min 1/2 |u|^2 + F^T u, u_1 <= 1, F = (-3, -2): u = (1, 2), the row active with multiplier 2.
    # d(u_1 + u_2)/dh = 1, d/dF = (0, -1) (u_2 = -F_2), d/dG_11 = -1 (u_1 = h / G_11); G_12 from a finite difference
    F, G, h = (torch.tensor([[-3.0, -2.0]], dtype=D), torch.tensor([[[1.0, 0.0]]], dtype=D),
               torch.tensor([[1.0]], dtype=D))
    sol = planar_c.solve_planar_c(None, F, G, h, 1e-9)
    assert torch.allclose(sol.u, torch.tensor([[1.0, 2.0]], dtype=D), rtol=0, atol=1e-14)
    gH, gF, gG, gh = planar_c.planar_backward_c(sol, sol.feasible, torch.ones(1, 2, dtype=D), 1)
    assert torch.allclose(gh, torch.tensor([[1.0]], dtype=D), rtol=0, atol=1e-12)
    assert torch.allclose(gF, torch.tensor([[0.0, -1.0]], dtype=D), rtol=0, atol=1e-12)
    step = 1e-6
    Gp, Gm = G.clone(), G.clone()
    Gp[0, 0, 1], Gm[0, 0, 1] = step, -step
    fd = (planar_c.solve_planar_c(None, F, Gp, h, 1e-9).u.sum() - planar_c.solve_planar_c(None, F, Gm, h, 1e-9)
          .u.sum()) / (2 * step)
    assert abs(float(gG[0, 0, 0]) + 1.0) < 1e-12 and abs(float(gG[0, 0, 1]) - float(fd)) < 1e-6


@needs_general
def test_inputs_check_of_the_general_kernel_checks_shapes_by_default():
    # a G with three columns for two controls would be read with the wrong stride: the check names it
    F, G, h = torch.zeros(2, 2, dtype=D), torch.zeros(1, 4, 3, dtype=D), torch.zeros(1, 4, dtype=D)
    with pytest.raises(ShapeError, match=r"^G must have shape \(1, 4, 2\) or \(2, 4, 2\) for the compiled kernel, "
                                         r"got \(1, 4, 3\)$"):
        general_c.solve_general_c(None, F, G, h, 1e-10, 10)


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
@pytest.mark.parametrize("q", [2, 4])
def test_with_a_compiler_solve_qp_takes_the_compiled_fast_path(monkeypatch, q):
    """Where a C compiler exists both QP kernels build (the torch fallback would pass every other test, only
    slower), and a contiguous CPU float64 batch is solved by one fused call, with its gradients."""
    from hocbf.qp import solve_qp

    kernel = planar_c if q == 2 else general_c
    assert planar_c._library() is not None and general_c._library() is not None
    calls = []
    real = kernel.fused_solve
    monkeypatch.setattr(kernel, "fused_solve", lambda *a, **k: calls.append(1) or real(*a, **k))
    F = torch.linspace(-1.0, 1.0, 3 * q, dtype=D).reshape(3, q).requires_grad_(True)
    G, h = torch.eye(q, dtype=D).unsqueeze(0), torch.full((1, q), 0.5, dtype=D)
    res = solve_qp(None, F, G, h)
    res.u.sum().backward()
    assert calls == [1] and torch.allclose(res.u, torch.clamp(-F.detach(), max=0.5), rtol=0, atol=1e-15)
    assert torch.equal(F.grad, torch.where(-F.detach() < 0.5, -1.0, 0.0).to(D))


@needs_general
def test_the_general_kernel_copies_non_contiguous_inputs():
    # column slices (strides 2) read as the contiguous copies they stand for, not with the wrong stride
    rng = np.random.default_rng(3)
    F2, G2, h2 = (torch.tensor(rng.standard_normal(s)) for s in ((5, 8), (5, 6, 8), (5, 12)))
    F, G, h = F2[:, ::2], G2[:, :, ::2], h2.abs()[:, ::2]
    assert not (F.is_contiguous() or G.is_contiguous() or h.is_contiguous())
    strided = general_c.solve_general_c(None, F, G, h, 1e-10, 50)
    copied = general_c.solve_general_c(None, F.contiguous(), G.contiguous(), h.contiguous(), 1e-10, 50)
    assert torch.equal(strided.u, copied.u) and torch.equal(strided.code, copied.code)
    assert (strided.code == 0).all()
