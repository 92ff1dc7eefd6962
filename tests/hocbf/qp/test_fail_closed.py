"""The QP paths fail closed: no ``OPTIMAL`` for a control that breaks a row, whatever the scale of the data.

Each case is a concrete instance that an earlier version got wrong (a binding row dropped because another row
was longer, a violated zero row hidden by a large right-hand side, tolerances relative to ``|u_ref|``, half
precision, an empty batch, a relaxation that blamed a small ``H``). Every path is forced explicitly: the compiled
two-control kernel, the torch two-control path, the ``q = 1`` and ``q = 3`` enumerations and the general method.
"""

import numpy as np
import pytest
import torch

from hocbf.qp import Status, _general_c, _planar_c, solve_qp

D = torch.float64


@pytest.fixture(params=["kernel", "torch"])
def planar_path(request, monkeypatch):
    """Run the two-control cases through the compiled kernel and through the torch implementation."""
    if request.param == "torch":
        monkeypatch.setattr(_planar_c, "available", lambda *tensors: False)
    elif not _planar_c.available(torch.zeros(1, dtype=D)):
        pytest.skip("no C compiler: the kernel path is not available")
    return request.param


def t(x, dtype=D):
    return torch.tensor(x, dtype=dtype)


def excess(G, h, u):
    """Largest ``(g_i . u - h_i) / ||g_i||`` (a distance in control units)."""
    return float(((G @ u - h) / torch.linalg.vector_norm(G, dim=-1)).max())


@pytest.mark.parametrize("method", ["exact", "general"])
def test_a_short_binding_row_next_to_a_unit_row_is_kept(planar_path, method):
    # u1 <= 0.5 written with coefficients 1e-14 binds at u_ref = (1, 1); the unit row u2 <= 10 does not
    G, h = t([[1e-14, 0.0], [0.0, 1.0]]), t([0.5e-14, 10.0])
    res = solve_qp(None, t([-1.0, -1.0]), G, h, method=method)
    assert int(res.status) == Status.OPTIMAL
    assert torch.allclose(res.u, t([0.5, 1.0]), atol=1e-9)
    assert bool(res.active[0]) and not bool(res.active[1])


def test_a_feasible_problem_with_a_short_row_is_not_called_infeasible(planar_path):
    # 1e-14 u1 <= -1e-14 (u1 <= -1) and u1 + u2 <= 1e-3: feasible, solution (-1, 0) from u_ref = (0, 0)... or on
    # the second row; the short row used to count as a violated zero row next to the longer one
    G, h = t([[1e-14, 0.0], [1.0, 1.0]]), t([-1e-14, 1e-3])
    res = solve_qp(None, t([0.0, 0.0]), G, h, infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert torch.allclose(res.u, t([-1.0, 0.0]), atol=1e-12)


@pytest.mark.parametrize("q", [1, 2, 3, 4])
def test_a_violated_zero_row_is_infeasible_next_to_a_large_right_hand_side(planar_path, q):
    G = torch.zeros(2, q, dtype=D)
    G[1, 0] = 1.0
    h = t([-1e-3, 1e10])  # 0 u <= -1e-3 can never hold
    res = solve_qp(None, torch.zeros(q, dtype=D), G, h, infeasible="flag", method="auto" if q < 4 else "general")
    assert int(res.status) == Status.INFEASIBLE


@pytest.mark.parametrize("q", [1, 2, 3])
@pytest.mark.parametrize("u_ref", [1e4, 1e8])
def test_infeasible_float32_stays_infeasible_for_a_large_u_ref(planar_path, q, u_ref):
    # u1 <= 0 and u1 >= 1: infeasible by a gap of 1, far from the unconstrained point
    G = torch.zeros(2, q, dtype=torch.float32)
    G[0, 0], G[1, 0] = 1.0, -1.0
    h = t([0.0, -1.0], torch.float32)
    F = torch.full((q,), -u_ref, dtype=torch.float32)
    res = solve_qp(None, F, G, h, infeasible="flag")
    assert int(res.status) == Status.INFEASIBLE


@pytest.mark.parametrize("q,method", [(1, "exact"), (2, "exact"), (3, "exact"), (4, "general"), (6, "general")])
@pytest.mark.parametrize("row_scale", [1e-12, 1e12])
def test_status_and_solution_are_invariant_to_row_scaling(planar_path, q, method, row_scale):
    gen = torch.Generator().manual_seed(q)
    m = q + 3
    G = torch.randn(m, q, generator=gen, dtype=D)
    h = torch.rand(m, generator=gen, dtype=D) - 0.2
    F = -3.0 * torch.randn(q, generator=gen, dtype=D)
    base = solve_qp(None, F, G, h, method=method, infeasible="flag")
    factors = torch.ones(m, dtype=D)
    factors[::2] = row_scale  # every other row rescaled, next to unit rows
    scaled = solve_qp(None, F, G * factors[:, None], h * factors, method=method, infeasible="flag")
    assert int(base.status) == int(scaled.status) == Status.OPTIMAL
    assert torch.allclose(base.u, scaled.u, rtol=1e-9, atol=1e-9)
    assert torch.equal(base.active, scaled.active)


@pytest.mark.parametrize("scale", [1e-8, 1e8])
def test_general_method_is_invariant_to_the_scale_of_the_whole_problem(scale):
    gen = torch.Generator().manual_seed(7)
    q, m = 5, 9
    G = torch.randn(m, q, generator=gen, dtype=D)
    h = torch.rand(m, generator=gen, dtype=D) - 0.3
    F = -2.0 * torch.randn(q, generator=gen, dtype=D)
    base = solve_qp(None, F, G, h, method="general")
    scaled = solve_qp(None, F * scale, G, h * scale, method="general")  # u -> scale * u
    assert int(base.status) == int(scaled.status) == Status.OPTIMAL
    assert torch.allclose(scaled.u / scale, base.u, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("scale", [1e-8, 1e8])
def test_general_method_calls_an_infeasible_problem_infeasible_at_any_scale(scale):
    gen = torch.Generator().manual_seed(3)
    q = 4
    g = torch.randn(q, generator=gen, dtype=D)
    G = torch.cat((torch.randn(4, q, generator=gen, dtype=D), g[None], -g[None]))
    h = torch.cat((torch.rand(4, generator=gen, dtype=D), t([-1.0, 0.5]))) * scale  # g.u <= -1 and g.u >= 0.5
    res = solve_qp(None, torch.zeros(q, dtype=D), G, h, method="general", infeasible="flag")
    assert int(res.status) == Status.INFEASIBLE
    with pytest.raises(RuntimeError):
        solve_qp(None, torch.zeros(q, dtype=D), G, h, method="general")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_solved_in_float32(planar_path, dtype):
    G, h = t([[1.0, 0.0], [-1.0, 0.0]], dtype), t([0.0, -0.01], dtype)  # u1 <= 0 and u1 >= 0.01
    res = solve_qp(None, t([-1.0, -1.0], dtype), G, h, infeasible="flag")
    assert int(res.status) == Status.INFEASIBLE  # 1000 eps of bfloat16 is ~8: it used to pass as feasible
    G2, h2 = t([[1.0, 1.0]], dtype), t([0.5], dtype)
    ok = solve_qp(None, t([-1.0, -1.0], dtype), G2, h2)
    assert ok.u.dtype == dtype and int(ok.status) == Status.OPTIMAL
    assert torch.allclose(ok.u.float(), torch.tensor([0.25, 0.25]), atol=1e-2)


@pytest.mark.parametrize("q", [1, 2, 3, 5])
def test_an_empty_batch_gives_empty_outputs(q):
    res = solve_qp(None, torch.zeros(0, q, dtype=D), torch.zeros(0, 4, q, dtype=D), torch.zeros(0, 4, dtype=D))
    assert res.u.shape == (0, q) and res.status.shape == (0,) and res.multipliers.shape == (0, 4)
    assert res.active.shape == (0, 4) and res.bound_multipliers.shape == (0, q) and res.slack.shape == (0, 4)


@pytest.mark.parametrize("h_scale,weight", [(1e-9, 1e6), (1.0, 1e12), (1e6, 1e-3)])
def test_the_relaxation_solves_for_a_small_h_or_a_large_weight(planar_path, h_scale, weight):
    G, h = t([[1.0, 0.0], [-1.0, 0.0]]), t([0.0, -1.0])  # u1 <= 0 and u1 >= 1
    H = h_scale * torch.eye(2, dtype=D)
    F = -H @ t([3.0, 2.0])
    res = solve_qp(H, F, G, h, infeasible="relax", relax_weight=weight)
    assert int(res.status) == Status.RELAXED
    # optimality of the relaxation in u1: h (u1 - 3) + weight (u1 + (u1 - 1)) = 0; u2 = 2 is free
    u1 = (3.0 * h_scale + weight) / (h_scale + 2.0 * weight)
    assert torch.allclose(res.u, t([u1, 2.0]), rtol=1e-8, atol=1e-10)
    assert torch.allclose(res.slack, t([max(u1, 0.0), max(1.0 - u1, 0.0)]), rtol=1e-6, atol=1e-10)


def test_optimal_is_never_reported_for_a_violating_point(monkeypatch):
    """If a path returned a point that breaks a row, the final check demotes it to INACCURATE (the validating
    path's check; the compiled fast path runs the same formula in C, ``verified_one`` of ``qp_checks.c``, compared
    with it in test_speed_paths.py)."""
    from hocbf.qp import solve as solve_module

    real = solve_module._planar_core
    monkeypatch.setattr(solve_module, "_fast_path", lambda *args: None)

    def broken(tol):
        core = real(tol)

        def solver(H, F, G, h):
            sol = core(H, F, G, h)
            return sol._replace(u=sol.u + 1.0)  # a deliberately wrong answer, still labelled optimal

        return solver

    monkeypatch.setattr(solve_module, "_planar_core", broken)
    G, h = t([[1.0, 1.0]]), t([0.5])
    res = solve_qp(None, t([-1.0, -1.0]), G, h, infeasible="flag")
    assert int(res.status) == Status.INACCURATE
    with pytest.raises(RuntimeError, match="without a verified optimum"):
        solve_qp(None, t([-1.0, -1.0]), G, h)


def test_general_method_returns_a_degenerate_vertex_at_the_origin_exactly():
    # five rows through u* = 0 (more than q = 4 active, one weakly), a weakly active lower bound: the optimum is
    # the vertex 0, where any non-zero point breaks a homogeneous row by its whole (relative) size
    H = torch.tensor([[3.0, -2.0, 1.0, -1.0], [-2.0, 8.0, 1.0, -2.0], [1.0, 1.0, 10.0, 0.0], [-1.0, -2.0, 0.0, 4.0]])
    G = torch.tensor([[2.0, 3.0, 1.0, 2.0], [2.0, 1.0, 2.0, 2.0], [-1.0, 3.0, 0.0, 3.0], [0.0, -2.0, 0.0, -3.0],
                      [-1.0, -2.0, -3.0, -1.0], [1.0, -1.0, -2.0, 0.0], [0.0, 3.0, 0.0, 3.0]])
    h = torch.tensor([2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    lo = torch.tensor([-2.0, -2.0, 0.0, 0.0])
    hi = torch.tensor([2.0, 2.0, float("inf"), float("inf")])
    F = torch.tensor([[2.0, 4.0, 8.0, 2.0]])
    res = solve_qp(H.double(), F.double(), G.double(), h.double(), lo=lo.double(), hi=hi.double(), method="general")
    assert int(res.status[0]) == Status.OPTIMAL
    assert torch.equal(res.u[0], torch.zeros(4, dtype=torch.float64))


def _homogeneous_face(seed: int):
    """``k < q`` rows through 0 (one duplicated) and a linear term pressing ``u`` onto them, with a small component
    along the face on odd seeds: the optimum lies on rows that do not span R^q, so no vertex solve applies."""
    g = torch.Generator().manual_seed(seed)
    q = int(torch.randint(3, 7, (1,), generator=g))
    k = int(torch.randint(1, q, (1,), generator=g))
    G = torch.randn(k, q, generator=g, dtype=D)
    F = -(G.T @ (torch.rand(k, generator=g, dtype=D) + 0.1))
    if seed % 2:
        face = torch.linalg.qr(G.T, mode="complete").Q[:, k:]
        F = F - face @ torch.randn(q - k, generator=g, dtype=D) * 1e-3
    return F, torch.cat([G, 3.0 * G[:1]])


@pytest.mark.parametrize("path", ["kernel", "torch"])
def test_general_method_holds_homogeneous_rows_that_do_not_span_at_their_own_scale(monkeypatch, path):
    # u2 <= u3, u2 >= 0, minimise |u|^2 / 2 + u3 (optimum 0), then random faces of 1-5 homogeneous rows in R^3..R^6:
    # the projection onto such rows left a residue of the size of v0 (1e-32 .. 1e-17 here), which broke them by
    # many times their relative tolerance (the kernel at the first instance, the torch path at 78 of 300 faces)
    if path == "torch":
        monkeypatch.setattr(_general_c, "available", lambda *args: False)
    cases = [(torch.tensor([0.0, 0.0, 1.0], dtype=D), torch.tensor([[0.0, 1.0, -1.0], [0.0, -1.0, 0.0]], dtype=D))]
    cases += [_homogeneous_face(seed) for seed in range(60)]
    for F, G in cases:
        res = solve_qp(None, F, G, torch.zeros(G.shape[0], dtype=D), method="general")
        assert int(res.status) == Status.OPTIMAL
        u = res.u.reshape(-1)
        excess = G @ u
        assert bool((excess <= 1e-12 * torch.linalg.vector_norm(G, dim=1) * torch.linalg.vector_norm(u)).all()), (
            F, G, excess)


@pytest.mark.parametrize("infeasible", ["flag", "relax"])
def test_the_relaxed_point_stays_inside_the_box(infeasible):
    # a violated zero row (infeasible) and a row of norm 3e6 pushing u below its lower bound: the relaxation's
    # interior point met the bound only to its tolerance and returned u 1e-8 below it
    H = torch.tensor([[0.39983871505765056]], dtype=D)
    F = torch.tensor([-1.4308896706362157], dtype=D)
    G = torch.tensor([[0.0], [0.6896862473645787], [-0.8770030507700027], [2782863.6858290154]], dtype=D)
    h = torch.tensor([-3.448932589571295e-08, float("inf"), 2.1579912134566914, -181178887.3780483], dtype=D)
    lo = torch.tensor([-2.3602560411696842], dtype=D)
    res = solve_qp(H, F, G, h, lo=lo, method="exact", infeasible=infeasible)
    assert int(res.status) == (Status.RELAXED if infeasible == "relax" else Status.INFEASIBLE)
    assert float(res.u[0]) == float(lo[0])  # on the bound, not below it


@pytest.mark.parametrize("infeasible", ["flag", "relax"])
def test_a_relaxation_too_degenerate_at_the_largest_weight_ratio_is_solved_at_a_smaller_one(infeasible):
    # H of size 3e-8 against relax_weight 1e6: the weight ratio is capped at 1e10, where the least-violation QP has
    # two rows with slack ~1e-10 and its interior point does not verify; the relaxation was reported INACCURATE
    H = torch.tensor([[3.0871009655735624e-08, -1.231054727927319e-08],
                      [-1.231054727927319e-08, 2.909651274685811e-08]], dtype=D)
    F = torch.tensor([-9.97732069101612e-08, 3.97290436153846e-08], dtype=D)
    G = torch.tensor([[0.8222168012321228, 0.4668020710926987], [0.6927354255818842, -1.0185262480167616],
                      [-0.27004113463046026, -0.8563154479346935], [-2.1986414910288317, -0.02207080800440768],
                      [0.7121124432086906, 0.22812383304767958]], dtype=D)
    h = torch.tensor([1.2055954795046224, 1.6748287021194488, -1.4087208336451529, -0.0894184394955645,
                      float("inf")], dtype=D)
    hi = torch.tensor([float("inf"), 0.63827612703249], dtype=D)
    res = solve_qp(H, F, G, h, hi=hi, infeasible=infeasible)
    assert int(res.status) == (Status.RELAXED if infeasible == "relax" else Status.INFEASIBLE)
    # the least-violation point: rows 0 and 2 violated, the bound u_1 <= hi_1 active
    assert float(res.u[1]) == float(hi[1])
    assert torch.all(res.slack[[1, 3, 4]] <= 1e-8) and torch.all(res.slack[[0, 2]] > 0.1)


def test_one_control_degenerate_point_is_feasible_whatever_the_scale_of_h():
    # rows u >= -1, u >= 0, u <= 0, u <= 3: the feasible set is the point u = 0. Whitened by sqrt(H) the row
    # normals are 1 only to rounding, and the projection of v0 left v0 (1 - w^2) ~ 1e-16 off the point, which broke
    # the rows through it: INFEASIBLE
    H, F = torch.tensor([[2.4302225879894204]], dtype=D), torch.tensor([2.4302225879894204], dtype=D)
    G, h = torch.tensor([[-3.0], [-1.0], [1.0], [1.0]], dtype=D), torch.tensor([3.0, 0.0, 0.0, 3.0], dtype=D)
    res = solve_qp(H, F, G, h, lo=t([-2.0]), hi=t([2.0]), method="exact", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert float(res.u[0]) == 0.0


def test_three_control_degenerate_point_on_two_homogeneous_rows_is_exact():
    # u_1 <= u_2 and u_1 >= 0 with F = (0, 0, 1): the optimum 0 lies where both rows meet; v0 is in their span,
    # so the part of v0 off the rows is a pure rounding residue (1e-32) that broke them: INFEASIBLE (exact)
    G = torch.tensor([[0.0, 1.0, -1.0], [0.0, -1.0, 0.0]], dtype=D)
    res = solve_qp(torch.eye(3, dtype=D), t([0.0, 0.0, 1.0]), G, torch.zeros(2, dtype=D), method="exact",
                   infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert bool((G @ res.u <= 0).all())


@pytest.mark.parametrize("q", [3, 5])
def test_a_plain_relaxation_is_solved_as_posed_not_with_reduced_weights(q):
    """The relaxation of these infeasible instances (weight 1e6, well-conditioned H, unit-size rows) did not verify
    on the torch path at the documented weights, so the smaller weight caps took over and the returned point
    minimised a different problem (relative objective excess up to 1e-4). Each relaxed point must be the minimiser
    of the documented problem, against Clarabel on ``(u, s)``."""
    from benchmarks.stress_qp import make_family, relaxation_weights, relaxed_objective, relaxed_reference, run_qp

    P = make_family("infeasible", {3: 30444092, 5: 346}[q], 8, q)
    res = run_qp(P, "exact" if q == 3 else "general", infeasible="relax", relax_weight=1e6)
    checked = 0
    for i in np.nonzero(res.status == Status.RELAXED)[0]:
        one = P.take(slice(i, i + 1))
        w = relaxation_weights(one, 1e6)
        ref = relaxed_reference(P, i, w[0])
        if ref is None:
            continue
        J, J_ref = (float(relaxed_objective(one, x[None], w)[0]) for x in (res.u[i], ref))
        assert J - J_ref <= 1e-9 * abs(J_ref), (i, res.u[i], ref)
        checked += 1
    assert checked >= 1


def _float32_scaled_instance():
    """An instance of the stress benchmark's ``scaled`` family (rows of norm 1e-5 .. 90), cast to float32: in
    float64 it is infeasible (the last row cannot hold with the others and the box)."""
    f32 = torch.float32
    H = torch.tensor([[19.226749420166016, 44.902748107910156], [44.902748107910156, 251.6642303466797]], dtype=f32)
    F = torch.tensor([681.6945190429688, 2564.99853515625], dtype=f32)
    G = torch.tensor([[-0.000328138645272702, -0.004439882002770901], [-3.614090474002296e-06, 1.6588573998888023e-05],
                      [-3.2549760931033234e-07, 8.069994692050386e-06], [15.772165298461914, 89.49036407470703],
                      [-0.03277478367090225, -0.04224875569343567]], dtype=f32)
    h = torch.tensor([0.013508685864508152, -8.405392691201996e-06, 1.4756910786672961e-05, -159.5596923828125,
                      -0.08831632137298584], dtype=f32)
    lo = torch.tensor([-float("inf"), -2.993602991104126], dtype=f32)
    hi = torch.tensor([6.458899021148682, float("inf")], dtype=f32)
    return H, F, G, h, lo, hi


def test_float32_inputs_are_decided_in_float64_by_default():
    """Solved in float32, this infeasible QP came back OPTIMAL with its last row broken by 1.06e-4 of its terms
    (the float32 tolerance is 1000 eps = 1.2e-4); by default every dtype is solved in float64 and cast back."""
    H, F, G, h, lo, hi = _float32_scaled_instance()
    res64 = solve_qp(H.double(), F.double(), G.double(), h.double(), lo=lo.double(), hi=hi.double(), infeasible="flag")
    res32 = solve_qp(H, F, G, h, lo=lo, hi=hi, infeasible="flag")
    assert int(res64.status) == int(res32.status) == Status.INFEASIBLE
    assert res32.u.dtype == torch.float32
    torch.testing.assert_close(res32.u.double(), res64.u, atol=1e-6, rtol=1e-6)
    # asked for, float32 is honoured, with its documented tolerance: this instance is then called feasible
    opt = solve_qp(H, F, G, h, lo=lo, hi=hi, infeasible="flag", solve_dtype=torch.float32)
    assert int(opt.status) == Status.OPTIMAL
    u = opt.u.double().reshape(-1)
    excess = (G.double() @ u - h.double()) / (torch.linalg.vector_norm(G.double(), dim=1) * u.norm() + h.double().abs())
    assert 1e-4 < float(excess.max()) < 1.2e-4


def test_torch_general_path_solves_a_degenerate_vertex_its_active_set_misses(monkeypatch):
    """An instance of the stress benchmark's ``degenerate`` family (q = 4): the optimum 0 lies on more homogeneous
    rows than the interior point's active set holds; the torch path returned 1.8e-17 off it (breaking a row by a
    quarter of its relative size) where the compiled kernel gives 0. Rows held with equality join the projection."""
    monkeypatch.setattr(_general_c, "available", lambda *args: False)
    H = torch.tensor([[7.0, 5.0, -2.0, -1.0], [5.0, 7.0, -5.0, -3.0], [-2.0, -5.0, 11.0, 0.0], [-1.0, -3.0, 0.0, 10.0]],
                     dtype=D)
    F = torch.tensor([-1.0, -2.0, 1.0, 0.0], dtype=D)
    G = torch.tensor([[1.0, 0.0, -3.0, -3.0], [1.0, -2.0, 1.0, 2.0], [3.0, -1.0, 2.0, 3.0], [3.0, -3.0, 3.0, -2.0],
                      [3.0, -2.0, 1.0, 0.0], [1.0, 2.0, -1.0, 0.0], [2.0, -2.0, 1.0, -1.0]], dtype=D)
    h = torch.tensor([1.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0], dtype=D)
    inf = float("inf")
    res = solve_qp(H, F, G, h, lo=torch.tensor([-2.0, -2.0, -inf, 0.0], dtype=D),
                   hi=torch.tensor([2.0, 2.0, inf, inf], dtype=D), method="general", infeasible="flag")
    assert int(res.status) == Status.OPTIMAL
    assert torch.equal(res.u.reshape(-1), torch.zeros(4, dtype=D))
