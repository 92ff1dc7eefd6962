"""Every backend is generated from the one CasADi Function and must reproduce it."""

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from hocbf import ShapeError
from hocbf.backends import compile_c, evaluator
from tests._systems import driving_rows

torch = pytest.importorskip("torch")


@pytest.fixture
def rng():
    """A generator seeded afresh for each test: its draws do not depend on which tests ran before it."""
    return np.random.default_rng(1)


@pytest.fixture(scope="module")
def vehicle_rows():
    return driving_rows(n_obstacles=2)


def random_inputs(rng, cs, batch):
    lo = np.array([0.0, -2.0, -0.5, 0.0, -0.75])
    hi = np.array([50.0, 2.0, 0.5, 15.0, 0.75])
    x = rng.uniform(lo, hi, (batch, cs.n_states))
    theta = rng.uniform(0.1, 4.0, (batch, len(cs.param_names)))
    theta[:, cs.param_names.index("kappa")] = rng.uniform(-0.05, 0.05, batch)
    for i in range(2):
        theta[:, cs.param_names.index(f"obs{i}_s")] = rng.uniform(0, 50, batch)
        theta[:, cs.param_names.index(f"obs{i}_d")] = rng.uniform(-7, 7, batch)
    return x, theta


def casadi_reference(cs, x, theta):
    ref = {"A": [], "c": [], "b": []}
    for xi, ti in zip(x, theta):
        out = cs.evaluate(xi, ti)
        for k in ref:
            ref[k].append(out[k])
    return {k: np.stack(v) for k, v in ref.items()}


@pytest.mark.parametrize("backend", ["numpy", "torch", "casadi"])
def test_backend_values_equal_casadi(vehicle_rows, backend, rng):
    x, theta = random_inputs(rng, vehicle_rows, 64)
    ref = casadi_reference(vehicle_rows, x, theta)
    ev = vehicle_rows.evaluator(backend)
    args = (torch.tensor(x), torch.tensor(theta)) if backend == "torch" else (x, theta)
    out = ev(*args)
    for key in ("A", "c", "b"):
        got = np.asarray(out[key])
        assert got.shape == ref[key].shape
        np.testing.assert_allclose(got, ref[key], rtol=1e-12, atol=1e-10)


def test_torch_gradients_equal_casadi_jacobians(vehicle_rows, rng):
    x, theta = random_inputs(rng, vehicle_rows, 8)
    ev = vehicle_rows.evaluator("torch")
    xt = torch.tensor(x, requires_grad=True)
    tt = torch.tensor(theta, requires_grad=True)
    weights = torch.tensor(rng.normal(size=(vehicle_rows.n_rows,)))
    (ev(xt, tt)["c"] @ weights).sum().backward()
    fn = vehicle_rows.function
    xs, ts = ca.SX.sym("x", fn.size1_in(0)), ca.SX.sym("t", fn.size1_in(1))
    c = fn(xs, ts)[1]
    jac = ca.Function("j", [xs, ts], [ca.jacobian(ca.dot(ca.DM(weights.numpy()), c), ca.vertcat(xs, ts))])
    for i in range(8):
        g = np.asarray(jac(x[i], theta[i])).ravel()
        np.testing.assert_allclose(xt.grad[i].numpy(), g[: x.shape[1]], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(tt.grad[i].numpy(), g[x.shape[1]:], rtol=1e-10, atol=1e-10)


def test_torch_gradcheck(vehicle_rows, rng):
    x, theta = random_inputs(rng, vehicle_rows, 3)
    ev = vehicle_rows.evaluator("torch")
    xt = torch.tensor(x, requires_grad=True)
    tt = torch.tensor(theta, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: tuple(ev(a, b).values()), (xt, tt))


def test_torch_follows_dtype_and_broadcasts_parameters(vehicle_rows, rng):
    x, theta = random_inputs(rng, vehicle_rows, 5)
    ev = vehicle_rows.evaluator("torch")
    out = ev(torch.tensor(x, dtype=torch.float32), torch.tensor(theta[0]))
    assert out["A"].dtype == torch.float32 and out["A"].shape == (5, vehicle_rows.n_rows, 2)
    ref = ev(torch.tensor(x), torch.tensor(np.repeat(theta[:1], 5, axis=0)))
    np.testing.assert_allclose(out["c"].numpy(), ref["c"].numpy(), rtol=1e-4)
    single = ev(torch.tensor(x[0]), torch.tensor(theta[0]))
    assert single["A"].shape == (vehicle_rows.n_rows, 2)


def test_numpy_backend_shape_errors(vehicle_rows, rng):
    ev = vehicle_rows.evaluator("numpy")
    x, theta = random_inputs(rng, vehicle_rows, 4)
    with pytest.raises(ShapeError, match=r"input 'x' must have shape \(B, 5\)"):
        ev(x[:, :4], theta)
    with pytest.raises(ShapeError, match="batch size 3"):
        ev(x, theta[:3])
    with pytest.raises(TypeError, match="takes 2 inputs"):
        ev(x)
    with pytest.raises(ValueError, match="unknown backend"):
        evaluator(vehicle_rows.function, "jax")


def test_translation_covers_many_operations(rng):
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    exprs = [ca.exp(a), ca.log(b), ca.sqrt(b), ca.tanh(a), ca.fabs(a), ca.fmin(a, b), ca.fmax(a, 0.3),
             ca.atan2(a, b), b**a, ca.sinh(a), ca.cosh(a), ca.asin(a / 3), ca.acos(a / 3), ca.if_else(a > 0, b, 0),
             ca.sign(a), ca.floor(a), ca.ceil(b), ca.erf(a), ca.hypot(a, b), 1 / a, -a, ca.tan(a)]
    fn = ca.Function("ops", [ca.vertcat(a, b)], [ca.vertcat(*exprs)])
    pts = np.column_stack([rng.uniform(-2, 2, 10), rng.uniform(0.2, 3, 10)])
    ref = np.stack([np.asarray(fn(p)).ravel() for p in pts])
    np.testing.assert_allclose(evaluator(fn, "numpy")(pts)["o0"], ref, rtol=1e-13)
    np.testing.assert_allclose(evaluator(fn, "torch")(torch.tensor(pts))["o0"].numpy(), ref, rtol=1e-13)


def test_compiled_c_equals_python(vehicle_rows, tmp_path, rng):
    compiled = compile_c(vehicle_rows.function, tmp_path)
    assert (tmp_path / "driving.c").exists()
    x, theta = random_inputs(rng, vehicle_rows, 10)
    for xi, ti in zip(x, theta):
        for got, ref in zip(compiled(xi, ti), vehicle_rows.function(xi, ti)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-14, atol=1e-14)


def test_import_hocbf_does_not_import_torch():
    code = "import sys, hocbf, hocbf.backends; print('torch' in sys.modules, 'cv2' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
