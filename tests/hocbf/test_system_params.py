"""Vector and matrix *system* parameters: a planar double integrator ``p'' = M u + w``.

The input (mixing) matrix ``M`` (2, 2) and the wind ``w`` (2,) are system parameters, each one parameter passed by
name as an array; a disk obstacle of centre ``c`` (2,) (a row parameter) is kept by a relative-degree-2 HOCBF. The
system, its rows (HOCBF, CLF, adaptive, stochastic, box) and the filter are checked against hand derivations, the
same system written with eight scalar parameters (identical to 1e-12) and an independent QP solve (Clarabel).

Hand derivation (``d = p - c``, ``b = |d|^2 - r^2``, linear class-K, penalties ``p1``, ``p2``)::

    L_f b = 2 d.v,   L_f^2 b = 2 |v|^2 + 2 d.w,   L_g L_f b = 2 d^T M,
    psi_1 = 2 d.v + p1 b,   A = 2 d^T M,   c = 2 |v|^2 + 2 d.w + 2 p1 d.v + p2 psi_1.
"""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter
from hocbf._params import MESSAGES as PACK
from hocbf._symbols import MESSAGES as SYMBOLS
from hocbf._validation import MESSAGES as CHECKS
from hocbf.adaptive import MESSAGES as ADAPTIVE
from hocbf.adaptive import AdaptiveHOCBF, with_gains
from hocbf.clf import CLF
from hocbf.compose import box
from hocbf.errors import NameMismatchError, NonFiniteInputError, ShapeError
from hocbf.lie import relative_degree
from hocbf.stochastic import StochasticCBF
from tests.hocbf.qp._reference import clarabel_qp

P1 = 1.5                                              #: fixed first penalty of the disk (1/s)
U_MAX = 4.0                                           #: control box |u_j| <= U_MAX


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(2020)


def states():
    return [ca.SX.sym(n) for n in ("px", "py", "vx", "vy")], [ca.SX.sym("ux"), ca.SX.sym("uy")]


def plane():
    """The matrix form: params M (2, 2) and w (2,)."""
    (px, py, vx, vy), u = states()
    M, w = ca.SX.sym("M", 2, 2), ca.SX.sym("w", 2)
    return ControlAffineSystem([px, py, vx, vy], u, ca.vertcat(vx, vy, w), ca.vertcat(ca.SX(2, 2), M),
                               params=[M, w], name="plane")


def plane_scalars():
    """The same system with one scalar parameter per entry (the only form before)."""
    (px, py, vx, vy), u = states()
    m = [[ca.SX.sym(f"m{i}{j}") for j in range(2)] for i in range(2)]
    w0, w1 = ca.SX.sym("w0"), ca.SX.sym("w1")
    g = ca.vertcat(ca.SX(2, 2), ca.vertcat(ca.horzcat(*m[0]), ca.horzcat(*m[1])))
    return ControlAffineSystem([px, py, vx, vy], u, ca.vertcat(vx, vy, w0, w1), g,
                               params=[m[0][0], m[0][1], m[1][0], m[1][1], w0, w1], name="plane_scalars")


def disk(system, centre, radius):
    px, py = system.state("px"), system.state("py")
    return (px - centre[0]) ** 2 + (py - centre[1]) ** 2 - radius**2


@pytest.fixture(scope="module")
def worked():
    """The disk HOCBF on the matrix system: centre c (2,), radius r and penalty k2 (scalars) as row parameters."""
    system = plane()
    c, r = ca.SX.sym("c", 2), ca.SX.sym("r")
    row = HOCBF(system, disk(system, c, r), penalties=[P1, "k2"], params=[c, r], name="disk")
    return system, row


@pytest.fixture(scope="module")
def twin():
    system = plane_scalars()
    cx, cy, r = ca.SX.sym("cx"), ca.SX.sym("cy"), ca.SX.sym("r")
    return system, HOCBF(system, disk(system, (cx, cy), r), penalties=[P1, "k2"], params=[cx, cy, r], name="disk")


def values(rng, B=None):
    lead = () if B is None else (B,)
    M = np.eye(2) + rng.uniform(-0.3, 0.3, lead + (2, 2))
    return {"M": M, "w": rng.uniform(-0.5, 0.5, lead + (2,)), "c": rng.uniform(2.0, 3.0, lead + (2,)), "r": 1.0,
            "k2": rng.uniform(1.0, 3.0, lead)}


def twin_values(v):
    M, w, c = v["M"], v["w"], v["c"]
    return {"m00": M[..., 0, 0], "m01": M[..., 0, 1], "m10": M[..., 1, 0], "m11": M[..., 1, 1], "w0": w[..., 0],
            "w1": w[..., 1], "cx": c[..., 0], "cy": c[..., 1], "r": v["r"], "k2": v["k2"]}


def system_values(v):
    return {"M": v["M"], "w": v["w"]}


def hand_disk(x, v):
    """``(A, c, L_f^2 b, L_g L_f b)`` of the disk row, from the module docstring."""
    p, vel = x[:2], x[2:]
    d = p - v["c"]
    b = d @ d - v["r"] ** 2
    psi1 = 2 * d @ vel + P1 * b
    lf2 = 2 * vel @ vel + 2 * d @ v["w"]
    lglf = 2 * d @ v["M"]
    return lglf, lf2 + 2 * P1 * d @ vel + v["k2"] * psi1, lf2, lglf


# --- the system ---------------------------------------------------------------------------------------------
def test_a_matrix_and_a_vector_are_one_parameter_each(rng):
    system = plane()
    assert system.param_names == ("M", "w") and system.param_shapes == ((2, 2), (2,))
    assert system.n_params == 6 and system.param_symbols[0].shape == (2, 2)
    M = system.param("M")
    assert M.shape == (2, 2) and ca.is_equal(M, system.param_symbols[0])
    # theta is flat, row-major: M[0, 0], M[0, 1], M[1, 0], M[1, 1], w[0], w[1]
    assert [system.theta[i].name() for i in range(6)] == [M[i, j].name() for i in range(2) for j in range(2)] + \
        ["w_0", "w_1"]
    v = values(rng)
    np.testing.assert_array_equal(system.params_vector(system_values(v)), np.concatenate([v["M"].ravel(), v["w"]]))
    assert repr(system) == ("ControlAffineSystem('plane', states=['px', 'py', 'vx', 'vy'], controls=['ux', 'uy'], "
                            "params=['M', 'w'])")


def test_a_scalar_only_system_keeps_its_order_and_names():
    system = plane_scalars()
    assert system.param_names == ("m00", "m01", "m10", "m11", "w0", "w1")
    assert system.param_shapes == ((),) * 6 and system.param_entry_names == system.param_names
    assert [system.theta[i].name() for i in range(6)] == list(system.param_names)


def test_evaluate_step_and_linearize_by_name_flat_and_against_the_hand_derivation(rng):
    system, scalars = plane(), plane_scalars()
    for _ in range(10):
        x, u, v = rng.uniform(-2, 2, 4), rng.uniform(-2, 2, 2), values(rng)
        sv, flat = system_values(v), system.params_vector(system_values(v))
        acc = v["M"] @ u + v["w"]
        np.testing.assert_allclose(system.evaluate(x, u, sv), np.concatenate([x[2:], acc]), rtol=1e-14, atol=1e-14)
        np.testing.assert_array_equal(system.evaluate(x, u, flat), system.evaluate(x, u, sv))
        twin = {k: val for k, val in twin_values(v).items() if k in scalars.param_names}
        np.testing.assert_allclose(system.evaluate(x, u, sv), scalars.evaluate(x, u, twin), rtol=1e-14, atol=1e-14)
        dt = 0.2                                          # constant acceleration: RK4 is exact
        expected = np.concatenate([x[:2] + dt * x[2:] + dt**2 / 2 * acc, x[2:] + dt * acc])
        np.testing.assert_allclose(system.step(x, u, dt, sv), expected, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(np.asarray(system.rk4_step(dt)(x, u, flat)).ravel(), expected, rtol=1e-13,
                                   atol=1e-13)
        A, B = system.linearize(x, u, sv)
        np.testing.assert_array_equal(A, np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]]))
        np.testing.assert_allclose(B, np.vstack([np.zeros((2, 2)), v["M"]]), rtol=1e-15)


def test_dynamic_extension_and_gains_keep_the_shaped_parameters(rng):
    system = plane()
    extended = system.dynamic_extension(["ux"], ["jx"])
    assert extended.param_names == ("M", "w") and extended.param_shapes == ((2, 2), (2,))
    v = system_values(values(rng))
    x, u = rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 2)
    np.testing.assert_allclose(extended.evaluate(np.append(x, u[0]), [u[1], 0.0], v)[:4], system.evaluate(x, u, v),
                               rtol=1e-15)
    gains = with_gains(system, ["omega"])
    assert gains.param_names == ("M", "w") and gains.param_shapes == ((2, 2), (2,))
    with pytest.raises(NameMismatchError, match=re.escape(ADAPTIVE["names"].format(got=["M_0"]))):
        with_gains(system, ["M_0"])                      # an entry name of M is taken


# --- rows on the system -------------------------------------------------------------------------------------
def test_the_disk_row_carries_the_system_parameters_and_matches_the_hand_derivation(worked, twin, rng):
    system, row = worked
    assert row.param_names == ("r", "k2", "M", "w", "c")           # scalars first, then vectors and matrices
    assert row.param_shapes == ((), (), (2, 2), (2,), (2,))
    assert row.degree == 2 and row.relative_degree.per_input == (2, 2)
    assert relative_degree(system, row.barrier, params=[ca.SX.sym("c", 2), ca.SX.sym("r")]).degree == 2
    for _ in range(20):
        x, v = rng.uniform(-2, 2, 4), values(rng)
        A, c, psi = row.evaluate(x, v)
        hand_A, hand_c, lf2, lglf = hand_disk(x, v)
        np.testing.assert_allclose(A, hand_A, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c, hand_c, rtol=1e-12, atol=1e-12)
        ref = twin[1].evaluate(x, twin_values(v))
        np.testing.assert_allclose(A, ref[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c, ref[1], rtol=1e-12, atol=1e-12)
        terms = ca.Function("terms", [system.x, row.theta], [row.terms.lf_m_b, row.terms.lg_lf_b])
        lf_m_b, lg_lf_b = terms(x, row.params_vector(v))
        np.testing.assert_allclose(float(lf_m_b), lf2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(lg_lf_b).ravel(), lglf, rtol=1e-12, atol=1e-12)


def test_clf_adaptive_stochastic_and_box_rows_carry_the_matrix(rng):
    system = plane()
    vx, vy = system.state("vx"), system.state("vy")
    vel = ca.vertcat(vx, vy)
    goal = ca.SX.sym("goal", 2)                                      # a desired velocity, a row vector parameter
    clf = CLF(system, ca.sumsqr(vel - goal), rate=2.0, params=[goal], name="speed")
    assert clf.param_names == ("M", "w", "goal")
    sigma = ca.vertcat(ca.SX(2, 2), 0.3 * ca.SX.eye(2))             # noise on the velocities
    stoch = StochasticCBF(system, 4.0 - ca.sumsqr(vel), sigma, penalty=2.0, name="vmax")
    lanes = box(system, ca.vertcat(vx), [-1.0], [1.0], penalties=3.0, name="vx")
    gains = with_gains(system, ["omega"])
    c, r = ca.SX.sym("c", 2), ca.SX.sym("r")
    adaptive = AdaptiveHOCBF(gains, disk(gains, c, r), gain="omega", penalties=P1, params=[c, r], name="disk")
    assert adaptive.param_names == ("r", "M", "w", "c")
    for _ in range(10):
        x, v = rng.uniform(-2, 2, 4), values(rng)
        sv, vel_x = system_values(v), x[2:]
        e = vel_x - np.array([0.5, -0.5])
        A, c_clf, V = clf.evaluate(x, {**sv, "goal": [0.5, -0.5]})
        np.testing.assert_allclose(A, -2 * e @ v["M"], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(c_clf, -(2 * e @ v["w"] + 2.0 * e @ e), rtol=1e-13, atol=1e-13)
        A, c_st, h = stoch.evaluate(x, sv)                          # generator: 1/2 tr(sigma^T Hess sigma) = -2 s^2
        np.testing.assert_allclose(A, -2 * vel_x @ v["M"], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(c_st, -2 * vel_x @ v["w"] - 2 * 0.09 + 2.0 * (4.0 - vel_x @ vel_x), rtol=1e-13)
        out = ConstraintSet(list(lanes)).evaluate(x, sv)            # face 0, vx <= 1: A = -M[0], c = -w0 + 3 (1 - vx)
        np.testing.assert_allclose(out["A"][0], -v["M"][0], rtol=1e-15)
        np.testing.assert_allclose(out["c"][0], -v["w"][0] + 3.0 * (1.0 - x[2]), rtol=1e-14)
        A, c_ad, psi = adaptive.evaluate(x, {k: v[k] for k in ("r", "M", "w", "c")})
        d = x[:2] - v["c"]
        psi1 = 2 * d @ vel_x + P1 * (d @ d - 1.0)
        np.testing.assert_allclose(A, np.append(2 * d @ v["M"], psi1), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c_ad, 2 * vel_x @ vel_x + 2 * d @ v["w"] + 2 * P1 * d @ vel_x, rtol=1e-12,
                                   atol=1e-12)


# --- the constraint set, its evaluators, the filter and the layer -------------------------------------------
@pytest.fixture(scope="module")
def rows(worked):
    system, row = worked
    wall = HOCBF(system, 3.0 - system.state("py"), penalties=[1.0, 2.0], name="wall")
    return ConstraintSet([row, wall], name="plane_rows")


def test_set_evaluators_take_batches_of_matrices_by_name(rows, rng):
    torch = pytest.importorskip("torch")
    assert rows.param_names == ("r", "k2", "M", "w", "c") and rows.param_shapes[2] == (2, 2)
    B = 6
    X, v = rng.uniform(-2, 2, (B, 4)), values(rng, B)
    theta = rows.params_vector(v)
    assert theta.shape == (B, 2 + 4 + 2 + 2)
    one = [rows.evaluate(X[i], {k: (val[i] if np.ndim(val) else val) for k, val in v.items()}) for i in range(B)]
    for backend in ("numpy", "casadi"):
        out = rows.evaluator(backend)(X, theta)
        np.testing.assert_allclose(out["A"], np.stack([o["A"] for o in one]), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(out["c"], np.stack([o["c"] for o in one]), rtol=1e-13, atol=1e-13)
    tv = {k: torch.as_tensor(np.asarray(val)) for k, val in v.items()}
    out = rows.evaluator("torch")(torch.as_tensor(X), rows.params_vector(tv))
    np.testing.assert_allclose(out["c"].numpy(), np.stack([o["c"] for o in one]), rtol=1e-13, atol=1e-13)
    for i in range(B):
        hand_A, hand_c, _, _ = hand_disk(X[i], {k: (val[i] if np.ndim(val) else val) for k, val in v.items()})
        np.testing.assert_allclose(out["A"][i, 0].numpy(), hand_A, rtol=1e-12, atol=1e-12)


def test_compiled_c_rows_take_the_flat_row_major_theta(rows, tmp_path, rng):
    from hocbf.backends.c_backend import compile_c
    from hocbf.errors import CompileError

    try:
        fn = compile_c(rows.function, tmp_path)
    except CompileError as err:
        pytest.skip(f"no working C compiler: {err}")
    x, v = rng.uniform(-2, 2, 4), values(rng)
    theta = rows.params_vector(v)
    for got, ref in zip(fn(x, theta), rows.function(x, theta)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(np.asarray(fn(x, theta)[1]).ravel()[0], hand_disk(x, v)[1], rtol=1e-12)


def test_filter_takes_the_matrix_by_name_and_matches_clarabel_and_the_scalar_twin(rows, twin, rng):
    sf = SafetyFilter(rows, u_min=-U_MAX, u_max=U_MAX)
    twin_rows = ConstraintSet([twin[1], HOCBF(twin[0], 3.0 - twin[0].state("py"), penalties=[1.0, 2.0], name="wall")])
    sf_twin = SafetyFilter(twin_rows, u_min=-U_MAX, u_max=U_MAX)
    assert sf.param_names == rows.param_names and sf.param_shapes == rows.param_shapes
    active = 0
    for _ in range(20):
        v = values(rng)
        x = np.concatenate([rng.uniform(0.0, 1.0, 2), rng.uniform(0.0, 1.0, 2)])    # moving towards the disk
        u_ref = 3.0 * (v["c"] - x[:2])
        u, res = sf.filter(x, u_ref, v)
        out = rows.evaluate(x, v)
        ref, status = clarabel_qp(2 * np.eye(2), -2 * u_ref, -out["A"], out["c"], lo=-U_MAX, hi=U_MAX)
        assert status == "Solved"
        np.testing.assert_allclose(u, ref, atol=1e-7)
        np.testing.assert_allclose(u, sf_twin.filter(x, u_ref, twin_values(v))[0], rtol=1e-10, atol=1e-10)
        assert np.all(out["A"] @ u + out["c"] >= -1e-9)
        active += int(res.active[0])
    assert active >= 5                                             # the disk mattered
    B = 5
    v, X = values(rng, B), np.concatenate([rng.uniform(0.0, 1.0, (B, 2)), rng.uniform(0.0, 1.0, (B, 2))], axis=1)
    U = 3.0 * (v["c"] - X[:, :2])
    u, res = sf.filter_batch(X, U, v)
    for i in range(B):
        one = {k: (val[i] if np.ndim(val) else val) for k, val in v.items()}
        np.testing.assert_allclose(u[i], sf.filter(X[i], U[i], one)[0], rtol=1e-10, atol=1e-10)


def test_layer_takes_the_matrix_and_differentiates_with_respect_to_it(rows, rng):
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    layer = BarrierLayer.from_constraints(rows, u_min=-U_MAX, u_max=U_MAX)
    assert layer.penalty_names == ("k2",) and layer.other_names == ("r", "M", "w", "c")
    B = 3
    v = values(rng, B)
    x = torch.as_tensor(np.concatenate([rng.uniform(0.5, 1.0, (B, 2)), rng.uniform(0.5, 1.0, (B, 2))], axis=1))
    u_ref = torch.as_tensor(3.0 * v["c"]) - 3.0 * x[:, :2]
    k2 = torch.as_tensor(v["k2"])[:, None]
    other = {"r": torch.full((B,), 1.0, dtype=torch.float64), "w": torch.as_tensor(v["w"]),
             "c": torch.as_tensor(v["c"])}
    M = torch.as_tensor(v["M"]).requires_grad_(True)
    out = layer(x, u_ref, k2, {**other, "M": M})
    sf = SafetyFilter(rows, u_min=-U_MAX, u_max=U_MAX)
    for i in range(B):
        one = {"r": 1.0, "k2": v["k2"][i], "M": v["M"][i], "w": v["w"][i], "c": v["c"][i]}
        np.testing.assert_allclose(out.u[i].detach().numpy(), sf.filter(x[i].numpy(), u_ref[i].numpy(), one)[0],
                                   atol=1e-9)
    assert bool(out.active[:, 0].all())
    weights = torch.as_tensor(rng.normal(size=(B, 2)))

    def loss(m):
        return (layer(x, u_ref, k2, {**other, "M": m}).u * weights).sum()

    (grad,) = torch.autograd.grad(loss(M), M)
    eps, fd = 1e-6, np.zeros((B, 2, 2))
    for idx in np.ndindex(B, 2, 2):
        step = torch.zeros_like(M)
        step[idx] = eps
        fd[idx] = (loss(M.detach() + step) - loss(M.detach() - step)).item() / (2 * eps)
    assert np.abs(fd).max() > 1e-3
    np.testing.assert_allclose(grad.numpy(), fd, rtol=1e-6, atol=1e-8)


# --- errors ----------------------------------------------------------------------------------------------------
def test_a_wrong_shape_a_missing_name_and_a_wrong_flat_length_are_refused_by_name(rng):
    system = plane()
    x, u, v = np.zeros(4), np.zeros(2), system_values(values(rng))
    cases = [
        ({**v, "M": np.eye(3)}, ShapeError,
         PACK["value_shape"].format(arg="params", name="M", shape=(2, 2), batch=" or (B, 2, 2)", got=(3, 3))),
        ({**v, "w": 0.5}, ShapeError,
         PACK["value_shape"].format(arg="params", name="w", shape=(2,), batch=" or (B, 2)", got=())),
        ({"M": v["M"]}, NameMismatchError,
         CHECKS["params_names"].format(arg="params", owner="system 'plane'", unknown=[], missing=["w"],
                                       names=["M", "w"])),
        (np.zeros(5), ShapeError,
         PACK["flat_shape"].format(arg="params", expected="(6,) or (B, 6)", k=6, layout=["M (2, 2)", "w (2,)"],
                                   shape=(5,))),
        (None, NameMismatchError,
         CHECKS["params_missing"].format(arg="params", owner="system 'plane'", names=["M", "w"])),
    ]
    doors = (lambda p: system.evaluate(x, u, p), lambda p: system.step(x, u, 0.1, p),
             lambda p: system.linearize(x, u, p))
    for params, error, message in cases:
        for door in doors:
            with pytest.raises(error, match=re.escape(message)):
                door(params)
    batch = {"M": np.zeros((3, 2, 2)), "w": np.zeros((3, 2))}       # one state: a batch is refused
    with pytest.raises(ShapeError, match=re.escape(CHECKS["one_vector"].format(
            what="params", length=6, label=" (M[0,0], M[0,1], M[1,0], M[1,1], w[0], w[1])", hint="",
            shape=(3, 6)))):
        system.evaluate(x, u, batch)
    bad = {**v, "M": np.array([[1.0, np.nan], [0.0, 1.0]])}
    with pytest.raises(NonFiniteInputError, match=re.escape(CHECKS["nonfinite"].format(what="params", where=[1],
                                                                                        label=" (M[0,1])"))):
        system.step(x, u, 0.1, bad)


def test_a_name_clash_between_a_system_and_a_row_parameter_is_refused():
    system = plane()
    other_m = ca.SX.sym("M", 2)                                      # a row vector also named M
    with pytest.raises(NameMismatchError, match=re.escape(SYMBOLS["param_twice"].format(
            what="parameters of barrier 'clash'", name="M"))):
        HOCBF(system, disk(system, other_m, 1.0), penalties=[1.0, 1.0], params=[other_m], name="clash")
    entry = ca.SX.sym("M_1")                                         # a scalar named like an entry of the matrix
    with pytest.raises(NameMismatchError, match=re.escape(SYMBOLS["param_entry"].format(
            what="parameters of barrier 'entry'", entry="M_1", first="the parameter 'M_1'",
            second="an entry of the parameter 'M'"))):
        HOCBF(system, disk(system, (entry, 0.0), 1.0), penalties=[1.0, 1.0], params=[entry], name="entry")
    (px, py, vx, vy), u = states()
    M = ca.SX.sym("M", 2, 2)
    with pytest.raises(NameMismatchError, match=re.escape("states/controls/params: the name 'M_0' is used twice")):
        ControlAffineSystem([px, py, vx, ca.SX.sym("M_0")], u, ca.vertcat(vx, vy, 0, 0), ca.vertcat(ca.SX(2, 2), M),
                            params=[M])


# --- the modules that take the rows' parameters by name -------------------------------------------------------
@pytest.fixture(scope="module")
def twin_rows(twin):
    system, row = twin
    return ConstraintSet([row, HOCBF(system, 3.0 - system.state("py"), penalties=[1.0, 2.0], name="wall")])


def near_disk(rng, B):
    """States moving towards the disk, and their parameters (one value of each)."""
    v = values(rng)
    X = np.concatenate([rng.uniform(0.0, 1.0, (B, 2)), rng.uniform(0.0, 1.0, (B, 2))], axis=1)
    return X, 3.0 * (v["c"] - X[:, :2]), v


def test_closed_loop_iosystem_takes_the_system_matrix_from_the_filter_params(rows, twin_rows, rng):
    pytest.importorskip("control")
    from hocbf.interop import closed_loop_iosystem

    system = rows.system
    sf, sf_twin = SafetyFilter(rows, u_min=-U_MAX, u_max=U_MAX), SafetyFilter(twin_rows, u_min=-U_MAX, u_max=U_MAX)
    X, U, v = near_disk(rng, 4)
    loop = closed_loop_iosystem(system, None, sf, params=v)
    loop_twin = closed_loop_iosystem(twin_rows.system, None, sf_twin, params=twin_values(v))
    for x, u_ref in zip(X, U):
        u_safe = sf.filter(x, u_ref, v)[0]
        np.testing.assert_allclose(loop.dynamics(0.0, x, u_ref), system.evaluate(x, u_safe, system_values(v)),
                                   rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(loop.dynamics(0.0, x, u_ref), loop_twin.dynamics(0.0, x, u_ref), rtol=1e-10,
                                   atol=1e-10)


def test_gym_wrapper_takes_the_matrix_from_info(rows, rng):
    gymnasium = pytest.importorskip("gymnasium")
    from hocbf.gym import SafetyFilterWrapper

    system = rows.system
    X, U, v = near_disk(rng, 1)

    class Plane(gymnasium.Env):
        action_space = gymnasium.spaces.Box(-U_MAX, U_MAX, (2,), dtype=np.float64)
        observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (4,), dtype=np.float64)

        def reset(self, *, seed=None, options=None):
            self.x = X[0].copy()
            return self.x, {"state": self.x, "params": {**v, "unused": 1.0}}

        def step(self, action):
            self.x = system.step(self.x, action, 0.05, system_values(v))
            return self.x, 0.0, False, False, {"state": self.x, "params": v}

    env = SafetyFilterWrapper(Plane(), rows, infeasible="raise")
    env.reset()
    sf = env.safety_filter
    for _ in range(3):
        x = env.unwrapped.x.copy()
        _, _, _, _, info = env.step(U[0])
        np.testing.assert_array_equal(info["safety"]["u"], sf.filter(x, U[0], v)[0])


def test_robust_rows_sampled_margin_and_tightened_rows_equal_the_scalar_twin(rows, twin_rows, rng):
    from hocbf.robust import MESSAGES as ROBUST
    from hocbf.robust import RobustRows
    from hocbf.sampled import SampledDataMargin
    from hocbf.uncertainty import BoxError

    X, U, v = near_disk(rng, 4)
    eps = BoxError([0.02, 0.02, 0.01, 0.01])
    robust, robust_twin = (RobustRows(cs, u_min=-U_MAX, u_max=U_MAX) for cs in (rows, twin_rows))
    res, ref = robust.filter(X, U, eps, v), robust_twin.filter(X, U, eps, twin_values(v))
    np.testing.assert_allclose(res.u, ref.u, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(res.status, ref.status)
    flat = rows.params_vector(v)                                   # the flat row-major form gives the same
    np.testing.assert_array_equal(robust.filter(X, U, eps, flat).u, res.u)
    zoh, zoh_twin = (SampledDataMargin(cs, period=0.05, u_min=-U_MAX, u_max=U_MAX) for cs in (rows, twin_rows))
    np.testing.assert_allclose(zoh.margin(X, params=v), zoh_twin.margin(X, params=twin_values(v)), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_array_equal(zoh.margin(X, params=flat), zoh.margin(X, params=v))
    lo, hi = {**v, "k2": 1.0, "M": v["M"] - 0.05, "w": v["w"] - 0.05}, {**v, "k2": 3.0, "M": v["M"] + 0.05,
                                                                         "w": v["w"] + 0.05}
    region = ([0.0, 0.0, -1.0, -1.0], [1.0, 1.0, 1.0, 1.0])
    tight = robust.lipschitz_rows(*region, param_lo=lo, param_hi=hi)
    tight_twin = robust_twin.lipschitz_rows(*region, param_lo=twin_values(lo), param_hi=twin_values(hi))
    np.testing.assert_allclose(tight.weights, tight_twin.weights, rtol=1e-12)
    assert tight.param_shapes == rows.param_shapes + ((),) * 4
    labels = ["r", "k2", "M[0,0]", "M[0,1]", "M[1,0]", "M[1,1]", "w[0]", "w[1]", "c[0]", "c[1]"]
    with pytest.raises(ShapeError, match=re.escape(ROBUST["region_shape"].format(name="param_lo", size=10,
                                                                                  names=labels, shape=(9,)))):
        robust.lipschitz_rows(*region, param_lo=np.zeros(9), param_hi=hi)


def test_tightened_rows_in_the_layer_take_the_matrix_by_name(rows, twin_rows, rng):
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer
    from hocbf.robust import RobustRows

    X, U, v = near_disk(rng, 3)
    lo, hi = {**v, "k2": 1.0, "M": v["M"] - 0.05}, {**v, "k2": 3.0, "M": v["M"] + 0.05}
    region = ([-0.5, -0.5, -0.5, -0.5], [1.5, 1.5, 1.5, 1.5])
    layers = [BarrierLayer.from_constraints(RobustRows(cs, u_min=-U_MAX, u_max=U_MAX).lipschitz_rows(
        *region, param_lo=a, param_hi=b), u_min=-U_MAX, u_max=U_MAX)
        for cs, a, b in ((rows, lo, hi), (twin_rows, twin_values(lo), twin_values(hi)))]
    eps = {f"eps_{s}": torch.full((3,), 0.01, dtype=torch.float64) for s in ("px", "py", "vx", "vy")}
    x, u_ref, k2 = torch.as_tensor(X), torch.as_tensor(U), torch.full((3, 1), float(v["k2"]), dtype=torch.float64)
    params = {k: torch.as_tensor(np.broadcast_to(v[k], (3,) + np.shape(v[k])).copy()) for k in ("r", "M", "w", "c")}
    twin = {k: torch.as_tensor(np.broadcast_to(val, (3,)).copy()) for k, val in twin_values(v).items() if k != "k2"}
    out, ref = layers[0](x, u_ref, k2, {**params, **eps}), layers[1](x, u_ref, k2, {**twin, **eps})
    np.testing.assert_allclose(out.u.numpy(), ref.u.numpy(), rtol=1e-10, atol=1e-10)
    assert bool(out.active[:, 0].any())


def test_export_c_refuses_the_system_matrix_by_name(rows):
    from hocbf.export import export_c
    from hocbf.export.library import MESSAGES as EXPORT

    sf = SafetyFilter(rows, u_min=-U_MAX, u_max=U_MAX, compile=False)
    with pytest.raises(ValueError, match=re.escape(EXPORT["vector_params"].format(names=["M", "w", "c"]))):
        export_c(sf, prefix="plane")
