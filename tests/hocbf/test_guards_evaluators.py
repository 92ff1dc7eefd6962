"""The thin evaluators: CasADi's own ``map`` backend on batched, unbatched and mixed inputs against the Function
itself and naming a NaN row, the generated C written where asked, and the class-K penalty head (values by hand,
strictly positive where the sigmoid underflows, every bad argument refused with its message)."""

import casadi as ca
import numpy as np
import pytest
import torch

from hocbf._compiled import CACHE_ENV, compiler_available
from hocbf.backends import evaluator
from hocbf.backends.c_backend import compile_c, generate_c
from hocbf.errors import NonFiniteInputError
from hocbf.nn.penalty import positive_penalty


def _fn():
    """``out = (x_0 * p, x_1 + p, x_0 x_1)`` and a scalar ``s = p^2``: x (2,), p (1,)."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    return ca.Function("f", [x, p], [ca.vertcat(x[0] * p, x[1] + p, x[0] * x[1]), p ** 2], ["x", "p"], ["out", "s"])


def test_the_map_backend_agrees_with_the_function_batched_unbatched_and_mixed():
    fn = _fn()
    ev = evaluator(fn, "casadi")
    assert ev.function is fn and ev.input_names == ("x", "p") and ev.output_names == ("out", "s")
    single = ev([2.0, 3.0], 0.5)
    assert np.array_equal(single["out"], [1.0, 3.5, 6.0]) and single["out"].shape == (3,)
    x = np.array([[2.0, 3.0], [-1.0, 4.0], [0.5, -2.0]])
    p = np.array([[0.5], [2.0], [-3.0]])
    both = ev(x, p)
    assert both["out"].shape == (3, 3) and both["s"].shape == (3,)
    for b in range(3):
        assert np.array_equal(both["out"][b], np.array(fn(x[b], p[b, 0])[0]).ravel())
    assert np.array_equal(both["s"], [0.25, 4.0, 9.0])
    mixed = ev(x, 2.0)                                  # a batched x with one shared p
    assert np.array_equal(mixed["out"], [[4.0, 5.0, 6.0], [-2.0, 6.0, -4.0], [1.0, 0.0, -1.0]])
    shared = ev([2.0, 3.0], p)                          # one shared x with a batched p
    assert np.array_equal(shared["out"], [[1.0, 3.5, 6.0], [4.0, 5.0, 6.0], [-6.0, 0.0, 6.0]])


@pytest.mark.filterwarnings("ignore:invalid value encountered in sqrt:RuntimeWarning")
def test_the_map_backend_names_a_row_that_comes_out_nan_at_finite_inputs():
    x = ca.SX.sym("x", 2)
    fn = ca.Function("rows", [x], [ca.vertcat(ca.sqrt(x[0]), x[1])], ["x"], ["c"])
    ev = evaluator(fn, "casadi", row_names=["root", "plain"])
    assert np.array_equal(ev(np.array([[4.0, 1.0], [9.0, 2.0]]))["c"], [[2.0, 1.0], [3.0, 2.0]])
    with pytest.raises(NonFiniteInputError) as err:
        ev(np.array([[4.0, 1.0], [-1.0, 2.0]]))
    assert str(err.value).startswith("rows ['root'] of 'rows' evaluate to NaN or inf (batch entries [1]) although "
                                     "every input is finite")


def test_generate_c_creates_missing_parent_folders_and_rewrites_an_existing_one(tmp_path):
    fn = _fn()
    path = generate_c(fn, tmp_path / "a" / "b")
    assert path == tmp_path / "a" / "b" / "f.c" and path.is_file() and (tmp_path / "a" / "b" / "f.h").is_file()
    again = generate_c(fn, tmp_path / "a" / "b", with_header=False)
    assert again == path and "casadi_int f_n_in(void) { return 2;}" in again.read_text()       # x and p


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_compile_c_writes_the_source_only_where_asked_and_runs_the_compiled_code(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))          # a fresh private cache: the library is built here
    fn = _fn()
    compiled = compile_c(fn, tmp_path / "src")
    assert (tmp_path / "src" / "f.c").is_file() and (tmp_path / "src" / "f.h").is_file()
    assert np.array_equal(np.array(compiled([2.0, 3.0], 0.5)[0]).ravel(), [1.0, 3.5, 6.0])
    plain = compile_c(fn)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "src"]     # the cache and the folder asked for
    assert float(plain([2.0, 3.0], 3.0)[1]) == 9.0


def test_penalty_values_by_hand():
    z = torch.tensor([[0.0, float(np.log(3.0))]], dtype=torch.float64)
    assert torch.allclose(positive_penalty(z), torch.tensor([[2.0, 3.0]], dtype=torch.float64), rtol=1e-15, atol=0)
    got = positive_penalty(z, "softplus", scale=3.0, minimum=1.0)          # 1 + 3 log(1 + e^z)
    want = torch.tensor([[1.0 + 3.0 * np.log(2.0), 1.0 + 3.0 * np.log(4.0)]], dtype=torch.float64)
    assert torch.allclose(got, want, rtol=1e-15, atol=0)
    assert torch.allclose(positive_penalty(z, minimum=0.5, scale=2.0), torch.tensor([[1.5, 2.0]], dtype=torch.float64),
                          rtol=1e-15, atol=0)


@pytest.mark.parametrize("dtype", [torch.float16, torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["sigmoid", "softplus"])
def test_penalty_stays_strictly_positive_where_the_head_underflows(kind, dtype):
    z = torch.tensor([[-1e4, -200.0, 0.0]], dtype=dtype)
    p = positive_penalty(z, kind)
    assert bool((p > 0).all()) and p.dtype == dtype
    assert float(p[0, 0]) == torch.finfo(dtype).tiny


@pytest.mark.parametrize("kwargs, message", [
    ({"kind": "relu"}, "kind must be one of ('sigmoid', 'softplus'), got 'relu'"),
    ({"scale": 0.0}, "scale must be > 0, got 0.0"),
    ({"scale": float("nan")}, "scale must be > 0, got nan"),
    ({"minimum": -1e-300}, "minimum must be >= 0, got -1e-300"),
    ({"minimum": float("nan")}, "minimum must be >= 0, got nan"),
])
def test_penalty_refuses_bad_arguments(kwargs, message):
    with pytest.raises(ValueError) as err:
        positive_penalty(torch.zeros(1, 2), **kwargs)
    assert str(err.value) == message


def test_penalty_accepts_the_boundary_arguments():
    for kind in ("sigmoid", "softplus"):
        p = positive_penalty(torch.zeros(1, 1, dtype=torch.float64), kind, scale=1e-300, minimum=0.0)
        assert float(p) > 0
