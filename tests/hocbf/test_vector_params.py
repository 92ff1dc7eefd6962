"""Vector and matrix parameters: a single integrator avoiding N disk obstacles given as one (N, 2) matrix.

The same rows built with N x 2 + N scalar parameters are the reference (identical A, c), one obstacle is derived by
hand, the filter is checked against Clarabel (cvxpy), and the layer's gradient w.r.t. the matrix against finite
differences.
"""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter
from hocbf._params import MESSAGES
from hocbf._symbols import MESSAGES as SYMBOLS
from hocbf._validation import MESSAGES as CHECKS
from hocbf.errors import NameMismatchError, PenaltyError, ShapeError

N = 3                                                   # obstacles


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(20)


def plane():
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    return ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="plane")


def disk(system, centre, radius):
    x, y = system.state("x"), system.state("y")
    return (x - centre[0]) ** 2 + (y - centre[1]) ** 2 - radius**2


@pytest.fixture(scope="module")
def worked():
    """The matrix form: params obstacles (N, 2), radii (N,), and a symbolic penalty ``gain`` declared last."""
    system = plane()
    obstacles, radii = ca.SX.sym("obstacles", N, 2), ca.SX.sym("radii", N)
    rows = [HOCBF(system, disk(system, obstacles[i, :], radii[i]), penalties="gain", params=[obstacles, radii],
                  name=f"obs{i}") for i in range(N)]
    return system, ConstraintSet(rows, name="disks")


@pytest.fixture(scope="module")
def scalar_twin(worked):
    """The same rows with one scalar parameter per entry (the only form before vector parameters)."""
    system = worked[0]
    rows = []
    for i in range(N):
        ox, oy, r = ca.SX.sym(f"ox{i}"), ca.SX.sym(f"oy{i}"), ca.SX.sym(f"r{i}")
        rows.append(HOCBF(system, disk(system, (ox, oy), r), penalties="gain", params=[ox, oy, r], name=f"obs{i}"))
    return ConstraintSet(rows, name="scalars")


def values(rng, B=None):
    lead = () if B is None else (B,)
    return {"gain": 1.5, "obstacles": rng.uniform(-3, 3, lead + (N, 2)), "radii": rng.uniform(0.3, 1.0, lead + (N,))}


def twin_values(v):
    out = {"gain": v["gain"]}
    for i in range(N):
        out.update({f"ox{i}": v["obstacles"][..., i, 0], f"oy{i}": v["obstacles"][..., i, 1],
                    f"r{i}": v["radii"][..., i]})
    return out


def test_one_name_per_parameter_scalars_first_then_row_major_entries(worked, rng):
    _, cs = worked
    assert cs.param_names == ("gain", "obstacles", "radii")
    assert cs.param_shapes == ((), (N, 2), (N,))
    assert cs.theta.shape == (1 + 2 * N + N, 1)
    obstacles = cs.param_symbols[1]
    assert obstacles.shape == (N, 2)
    # row-major: obstacles[0, 0], obstacles[0, 1], obstacles[1, 0], ...
    assert [cs.theta[1 + j].name() for j in range(2 * N)] == [obstacles[i, k].name() for i in range(N) for k in (0, 1)]
    v = values(rng)
    flat = cs.params_vector(v)
    np.testing.assert_array_equal(flat, np.concatenate([[v["gain"]], v["obstacles"].ravel(), v["radii"]]))
    assert cs.positive_params == {"gain": ("penalty p1 of barrier 'obs0'", ": a non-positive penalty flips the "
                                           "safety condition")}


def test_rows_equal_the_scalar_twin_and_the_hand_derivation(worked, scalar_twin, rng):
    system, cs = worked
    for _ in range(20):
        x, v = rng.uniform(-4, 4, 2), values(rng)
        out, ref = cs.evaluate(x, v), scalar_twin.evaluate(x, twin_values(v))
        np.testing.assert_allclose(out["A"], ref["A"], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(out["c"], ref["c"], rtol=1e-14, atol=1e-14)
        # obstacle 0 by hand: b = |p - o|^2 - r^2, A = 2 (p - o), c = gain b (single integrator, L_f b = 0)
        d = x - v["obstacles"][0]
        b = d @ d - v["radii"][0] ** 2
        np.testing.assert_allclose(out["A"][0], 2 * d, rtol=1e-14)
        np.testing.assert_allclose(out["c"][0], v["gain"] * b, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(cs.constraints[0].evaluate(x, v)[1], out["c"][0], rtol=1e-15)


def test_batches_by_name_in_every_backend(worked, scalar_twin, rng):
    torch = pytest.importorskip("torch")
    _, cs = worked
    B = 7
    X, v = rng.uniform(-4, 4, (B, 2)), values(rng, B)
    theta = cs.params_vector(v)
    assert theta.shape == (B, 1 + 3 * N)
    np.testing.assert_array_equal(theta, scalar_twin_order(scalar_twin, cs, twin_values(v)))
    ref = scalar_twin.evaluator("numpy")(X, scalar_twin.params_vector(twin_values(v)))
    for backend in ("numpy", "casadi"):
        out = cs.evaluator(backend)(X, theta)
        np.testing.assert_allclose(out["A"], ref["A"], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(out["c"], ref["c"], rtol=1e-14, atol=1e-14)
    tv = {k: torch.as_tensor(np.asarray(val)) for k, val in v.items()}
    out = cs.evaluator("torch")(torch.as_tensor(X), cs.params_vector(tv))
    np.testing.assert_allclose(out["c"].numpy(), ref["c"], rtol=1e-14, atol=1e-14)


def scalar_twin_order(scalar_twin, cs, twin):
    """The twin's values rearranged into the matrix form's flat theta (gain, obstacles row-major, radii)."""
    flat = scalar_twin.params_vector(twin)
    names = scalar_twin.param_names
    order = ["gain"] + [f"{a}{i}" for i in range(N) for a in ("ox", "oy")] + [f"r{i}" for i in range(N)]
    return flat[..., [names.index(n) for n in order]]


def test_torch_evaluator_is_differentiable_wrt_the_matrix(worked, rng):
    torch = pytest.importorskip("torch")
    _, cs = worked
    ev = cs.evaluator("torch")
    X = torch.as_tensor(rng.uniform(-4, 4, (4, 2)))
    v = values(rng, 4)
    radii = torch.as_tensor(v["radii"])

    def rows(obstacles):
        out = ev(X, cs.params_vector({"gain": 1.5, "obstacles": obstacles, "radii": radii}))
        return out["A"], out["c"]

    obstacles = torch.as_tensor(v["obstacles"]).requires_grad_(True)
    assert torch.autograd.gradcheck(rows, (obstacles,))


def test_filter_takes_the_matrix_and_matches_clarabel(worked, scalar_twin, rng):
    cp = pytest.importorskip("cvxpy")
    _, cs = worked
    sf, twin = SafetyFilter(cs, u_min=-3.0, u_max=3.0), SafetyFilter(scalar_twin, u_min=-3.0, u_max=3.0)
    assert sf.param_names == cs.param_names and sf.param_shapes == cs.param_shapes
    v = {"gain": 2.0, "obstacles": np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, -3.0]]), "radii": np.array([0.5, 0.8, 1.0])}
    active = 0
    for _ in range(15):
        x = rng.uniform(-1.5, 1.5, 2)
        while np.any(np.linalg.norm(x - v["obstacles"], axis=1) <= v["radii"]):
            x = rng.uniform(-1.5, 1.5, 2)
        u_ref = 2.0 * (v["obstacles"][0] - x)                       # straight at obstacle 0
        u, res = sf.filter(x, u_ref, v)
        np.testing.assert_array_equal(u, twin.filter(x, u_ref, twin_values(v))[0])
        rows = cs.evaluate(x, v)
        w = cp.Variable(2)
        cp.Problem(cp.Minimize(cp.sum_squares(w - u_ref)),
                   [rows["A"] @ w + rows["c"] >= 0, w >= -3.0, w <= 3.0]).solve(solver="CLARABEL", tol_gap_abs=1e-11,
                                                                               tol_gap_rel=1e-11, tol_feas=1e-11)
        np.testing.assert_allclose(u, w.value, atol=1e-6)
        assert np.all(rows["A"] @ u + rows["c"] >= -1e-9)
        active += int(res.active.any())
    assert active >= 5                                             # the obstacles did matter


def test_filter_batch_takes_a_batch_of_matrices(worked, rng):
    _, cs = worked
    sf = SafetyFilter(cs, u_min=-3.0, u_max=3.0)
    B = 6
    v = values(rng, B)
    v["obstacles"][:, :, :] += 10.0                                  # away from the states
    v["obstacles"][:, 0, :] = rng.uniform(0.8, 1.2, (B, 2))         # one obstacle near each state
    X, U = rng.uniform(-0.3, 0.3, (B, 2)), np.ones((B, 2))
    u, res = sf.filter_batch(X, U, v)
    for i in range(B):
        one = {"gain": v["gain"], "obstacles": v["obstacles"][i], "radii": v["radii"][i]}
        np.testing.assert_allclose(u[i], sf.filter(X[i], U[i], one)[0], rtol=1e-12, atol=1e-12)
    assert res.active.any()


def test_a_non_positive_penalty_is_refused_although_it_is_declared_after_the_matrix(worked, rng):
    """The scalars come first in theta, so the penalty check reads the penalty, not an obstacle coordinate."""
    _, cs = worked
    sf = SafetyFilter(cs)
    v = values(rng)
    v["obstacles"][0, 0] = -1.0
    message = CHECKS["positive_param"].format(name="gain", what="penalty p1 of barrier 'obs0'", value=-2.0,
                                              why=": a non-positive penalty flips the safety condition")
    for call in (lambda: sf.filter(np.zeros(2), np.zeros(2), {**v, "gain": -2.0}),
                 lambda: cs.evaluate(np.zeros(2), {**v, "gain": -2.0}),
                 lambda: cs.evaluator("numpy")(np.zeros(2), cs.params_vector({**v, "gain": -2.0}))):
        with pytest.raises(PenaltyError, match=re.escape(message)):
            call()


def test_layer_takes_the_matrix_and_its_gradient_matches_finite_differences(worked, rng):
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    _, cs = worked
    layer = BarrierLayer.from_constraints(cs, u_min=-3.0, u_max=3.0)
    assert layer.penalty_names == ("gain",) and layer.other_names == ("obstacles", "radii")
    B = 4
    v = values(rng, B)
    v["obstacles"][:, 1:, :] += 10.0                                 # the others away from the states
    v["obstacles"][:, 0, :] = rng.uniform(0.8, 1.2, (B, 2))
    v["radii"][:, 0] = 0.5
    x = torch.as_tensor(rng.uniform(-0.2, 0.2, (B, 2)))
    u_ref = torch.as_tensor(v["obstacles"][:, 0, :] * 2.0) - x     # towards obstacle 0: its row is active
    radii = torch.as_tensor(v["radii"])
    gain = torch.full((B, 1), 1.5, dtype=torch.float64)
    weights = torch.as_tensor(rng.normal(size=(B, 2)))

    def loss(obstacles):
        out = layer(x, u_ref, gain, {"obstacles": obstacles, "radii": radii})
        return (out.u * weights).sum()

    obstacles = torch.as_tensor(v["obstacles"]).requires_grad_(True)
    out = layer(x, u_ref, gain, {"obstacles": obstacles, "radii": radii})
    assert bool(out.active[:, 0].all()) and not bool(out.active[:, 1:].any())
    sf = SafetyFilter(cs, u_min=-3.0, u_max=3.0)
    for i in range(B):
        one = {"gain": 1.5, "obstacles": v["obstacles"][i], "radii": v["radii"][i]}
        np.testing.assert_allclose(out.u[i].detach().numpy(), sf.filter(x[i].numpy(), u_ref[i].numpy(), one)[0],
                                   atol=1e-9)
    (grad,) = torch.autograd.grad(loss(obstacles), obstacles)
    assert grad[:, 0].abs().min() > 1e-3 and grad[:, 1:].abs().max() == 0     # inactive rows: no gradient
    eps, fd = 1e-6, np.zeros((B, N, 2))
    for idx in np.ndindex(B, N, 2):
        step = torch.zeros_like(obstacles)
        step[idx] = eps
        fd[idx] = (loss(obstacles.detach() + step) - loss(obstacles.detach() - step)).item() / (2 * eps)
    np.testing.assert_allclose(grad.numpy(), fd, rtol=1e-6, atol=1e-8)


def test_layer_flat_params_are_row_major(worked, rng):
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    _, cs = worked
    layer = BarrierLayer.from_constraints(cs)
    v = values(rng, 2)
    x, u_ref = torch.zeros(2, 2, dtype=torch.float64), torch.ones(2, 2, dtype=torch.float64)
    gain = torch.full((2, 1), 1.5, dtype=torch.float64)
    by_name = layer.rows(x, gain, {k: torch.as_tensor(v[k]) for k in ("obstacles", "radii")})
    flat = torch.as_tensor(np.concatenate([v["obstacles"].reshape(2, -1), v["radii"]], axis=1))
    for a, b in zip(by_name, layer.rows(x, gain, flat)):
        assert torch.equal(a, b)
    assert layer(x, u_ref, gain, flat).u.shape == (2, 2)


def shape_errors():
    """Built at collection, before any fixture: fixed values of the right shapes (only the shapes matter)."""
    base = {"gain": 1.0, "obstacles": np.arange(2.0 * N).reshape(N, 2), "radii": np.full(N, 0.5)}
    flat = "(10,) or (B, 10)"
    layout = ["gain", f"obstacles {(N, 2)}", f"radii {(N,)}"]
    return [
        ("evaluate", {**base, "obstacles": np.zeros((2, N))},
         MESSAGES["value_shape"].format(arg="params", name="obstacles", shape=(N, 2), batch=" or (B, 3, 2)",
                                        got=(2, N))),
        ("evaluate", {**base, "radii": 0.5},
         MESSAGES["value_shape"].format(arg="params", name="radii", shape=(N,), batch=" or (B, 3)", got=())),
        ("evaluate", {**base, "obstacles": np.zeros((4, N, 2)), "radii": np.zeros((5, N))},
         MESSAGES["value_shape"].format(arg="params", name="radii", shape=(N,), batch=" or (4, 3) (the batch of "
                                        "'obstacles')", got=(5, N))),
        ("evaluate", np.zeros(9),
         MESSAGES["flat_shape"].format(arg="params", expected=flat, k=10, layout=layout, shape=(9,))),
        ("filter", {**base, "obstacles": np.zeros((4, N, 2))},
         MESSAGES["value_shape"].format(arg="params", name="obstacles", shape=(N, 2), batch="", got=(4, N, 2))),
        ("filter_batch", {**base, "obstacles": np.zeros((4, N, 2))},
         MESSAGES["value_shape"].format(arg="params", name="obstacles", shape=(N, 2), batch=" or (5, 3, 2)",
                                        got=(4, N, 2))),
        ("filter_batch", np.zeros((5, 9)),
         MESSAGES["flat_shape"].format(arg="params", expected="(5, 10) or (10,)", k=10, layout=layout,
                                       shape=(5, 9))),
    ]


@pytest.mark.parametrize("door, params, message", shape_errors(), ids=lambda v: v if isinstance(v, str) else None)
def test_a_wrong_shape_names_the_parameter_and_its_shape(worked, door, params, message):
    _, cs = worked
    sf = SafetyFilter(cs)
    call = {"evaluate": lambda: cs.evaluate(np.zeros(2), params),
            "filter": lambda: sf.filter(np.zeros(2), np.zeros(2), params),
            "filter_batch": lambda: sf.filter_batch(np.zeros((5, 2)), np.zeros(2), params)}[door]
    with pytest.raises(ShapeError, match=re.escape(message)):
        call()


def test_declaration_errors():
    system = plane()
    obstacles = ca.SX.sym("obstacles", N, 2)
    b0 = disk(system, obstacles[0, :], 1.0)
    other = ca.SX.sym("obstacles", N)                     # a different symbol under the same name
    message = SYMBOLS["param_twice"].format(what="parameters of 'both'", name="obstacles")
    with pytest.raises(NameMismatchError, match=re.escape(message)):
        ConstraintSet([HOCBF(system, b0, params=[obstacles], name="a"),
                       HOCBF(system, disk(system, (other[0], other[1]), 1.0), params=[other], name="b")], name="both")
    message = SYMBOLS["param_entry"].format(what="params of barrier 'a'", entry="obstacles_0",
                                            first="the parameter 'obstacles_0'",
                                            second="an entry of the parameter 'obstacles'")
    with pytest.raises(NameMismatchError, match=re.escape(message)):
        HOCBF(system, b0, params=[obstacles, obstacles[0, 0]], name="a")
    with pytest.raises(TypeError, match=re.escape(SYMBOLS["param_symbol"].format(what="params of barrier 'a'",
                                                                                 value=2.0))):
        HOCBF(system, b0, params=[obstacles, 2.0], name="a")
    with pytest.raises(NameMismatchError, match=r"depends on unknown symbol\(s\) \['obstacles_0', 'obstacles_3'\]"):
        HOCBF(system, b0, name="a")


def test_a_vertcat_of_scalars_stays_scalar_parameters():
    """Only a symbol made whole by casadi.SX.sym(name, n) is one vector parameter; a vertcat is a list of scalars."""
    system = plane()
    cx, cy = ca.SX.sym("cx"), ca.SX.sym("cy")
    row = HOCBF(system, disk(system, (cx, cy), 1.0), params=ca.vertcat(cx, cy), name="a")
    assert row.param_names == ("cx", "cy") and row.param_shapes == ((), ())
    centre = ca.SX.sym("centre", 2)
    row = HOCBF(system, disk(system, centre, 1.0), params=centre, name="a")
    assert row.param_names == ("centre",) and row.param_shapes == ((2,),)
    np.testing.assert_allclose(row.evaluate([1.0, 0.0], {"centre": [0.0, 0.0]})[1], 0.0, atol=1e-15)


def test_layer_refuses_inconsistent_shapes():
    pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer
    from hocbf.nn.layer import MESSAGES as LAYER

    def ev(x, theta):
        return {}

    with pytest.raises(ShapeError, match=re.escape(LAYER["param_shapes"].format(got=1, k=2, names=["a", "b"]))):
        BarrierLayer(1, 1, ev, param_names=["a", "b"], param_shapes=[(2,)])
    with pytest.raises(ShapeError, match=re.escape(LAYER["penalty_shape"].format(names=["a"]))):
        BarrierLayer(1, 1, ev, param_names=["a"], penalty_names=["a"], param_shapes=[(2,)])


def test_nan_in_a_matrix_entry_fails_closed(worked, rng):
    from hocbf.errors import NonFiniteInputError
    from hocbf.qp.status import Status

    _, cs = worked
    sf = SafetyFilter(cs)
    v = values(rng)
    v["obstacles"][1, 0] = np.nan
    with pytest.raises(NonFiniteInputError, match=re.escape("params contains NaN or inf at entries [3]")):
        sf.filter(np.zeros(2), np.zeros(2), v)
    with pytest.raises(NonFiniteInputError, match="input 'theta'"):
        cs.evaluate(np.zeros(2), v)
    batch = values(rng, 3)
    batch["obstacles"][1, 2, 1] = np.inf
    u, res = sf.filter_batch(rng.uniform(5, 6, (3, 2)), np.zeros(2), batch)
    assert res.status.tolist() == [Status.OPTIMAL, Status.NONFINITE, Status.OPTIMAL] and np.isnan(u[1]).all()
