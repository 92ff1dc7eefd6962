"""The compile cache refuses a cache path that is not a directory, and a compiled Function computes what the CasADi
Function computes."""

import os

import casadi as ca
import numpy as np
import pytest

import hocbf._compiled as compiled
from hocbf.errors import CompileError


def test_a_regular_file_is_not_a_cache_directory(tmp_path):
    plain = tmp_path / "cache"
    plain.write_text("not a directory\n")
    os.chmod(plain, 0o600)                        # private, owned by the user: only its kind is wrong
    with pytest.raises(CompileError) as err:
        compiled.usable_directory(plain)
    assert str(err.value) == compiled.MESSAGES["dir_kind"].format(path=os.path.realpath(plain))


@pytest.mark.skipif(not compiled.compiler_available(), reason="no C compiler")
def test_a_compiled_function_of_several_inputs_computes_what_casadi_computes(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(compiled, "_FAILED", {})
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    fn = ca.Function("several", [x, y], [ca.vertcat(ca.dot(x, x), y[0] * x[2] - ca.sin(y[1])), ca.mtimes(x, y.T)])
    lib = compiled.compiled_or_none(fn, purpose="the test")
    assert isinstance(lib, compiled.CompiledFunction) and lib.function is fn
    xs, ys = np.array([1.0, -2.0, 0.5]), np.array([3.0, 0.25])
    for got, want in zip(lib(xs, ys), fn(xs, ys)):
        np.testing.assert_allclose(got, np.asarray(want).ravel(order="F"), rtol=1e-15, atol=1e-15)
