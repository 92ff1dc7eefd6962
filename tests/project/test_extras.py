"""A base install names the extra to install at the first use of a feature that needs it."""

import json
import subprocess
import sys
import textwrap

import pytest
import tomllib

from hocbf import _extras
from hocbf.errors import HocbfError, MissingExtraError
from tests.conftest import REPO_ROOT


def _missing(extra: str, feature: str, module: str) -> str:
    return f'{feature} needs {module!r}, which is not installed; install it with: pip install "hocbf[{extra}]"'


def test_first_use_without_the_extra_names_it():
    """torch, shapely and gymnasium not importable (a base install): each feature's first use names its extra."""
    code = textwrap.dedent(
        """
        import json, sys

        class NotInstalled:      # a finder that answers "No module named ..." for torch and shapely
            def find_spec(self, name, path=None, target=None):
                if name.partition(".")[0] in ("torch", "shapely", "gymnasium", "z3"):
                    raise ModuleNotFoundError(f"No module named {name!r}", name=name)

        sys.meta_path.insert(0, NotInstalled())
        import hocbf, hocbf.backends, perception
        from hocbf.errors import MissingExtraError
        out = {}

        def attempt(key, fn):
            try:
                fn()
            except MissingExtraError as exc:
                out[key] = [str(exc), isinstance(exc, ImportError)]

        def nn():
            import hocbf.nn

        def learned():
            perception.LearnedEstimator(["d"], (8, 8))

        def sim():
            from examples.vehicle.expert.lqr import LaneLQR
            from examples.vehicle.sim.scenarios import sample_scenarios
            from examples.vehicle.sim.simulate import simulate
            simulate(sample_scenarios(1, seed=0), LaneLQR(), steps=2)

        def gym():
            import hocbf.gym

        def qp():
            from hocbf.qp import solve_qp

        def torch_evaluator():
            import casadi as ca
            x = ca.SX.sym("x")
            hocbf.backends.evaluator(ca.Function("f", [x], [2 * x]), "torch")

        def z3_check():
            from feasibility.smt import z3_check
            z3_check("(check-sat)")

        attempt("z3", z3_check)
        attempt("nn", nn)
        attempt("qp", qp)
        attempt("torch_evaluator", torch_evaluator)
        attempt("gym", gym)
        attempt("learned", learned)
        attempt("simulate", sim)
        print(json.dumps(out))
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout)
    assert got == {
        "nn": [_missing("torch", "hocbf.nn", "torch"), True],
        "z3": [_missing("verify", "the z3 cross-check (feasibility.smt)", "z3"), True],
        "qp": [_missing("torch", "hocbf.qp.solve_qp", "torch"), True],
        "torch_evaluator": [_missing("torch", 'evaluator("torch")', "torch"), True],
        "gym": [_missing("gym", "hocbf.gym", "gymnasium"), True],
        "learned": [_missing("torch", "perception.LearnedEstimator", "torch"), True],
        "simulate": [_missing("vehicle", "examples.vehicle.sim.simulate", "shapely"), True],
    }


def test_require_returns_the_module():
    import torch

    assert _extras.require("torch", feature="a test") is torch


def test_an_installed_module_with_a_missing_dependency_keeps_its_own_error(tmp_path, monkeypatch):
    (tmp_path / "needs_more.py").write_text("import a_module_that_is_not_there\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(_extras.EXTRAS, "needs_more", "more")
    with pytest.raises(ModuleNotFoundError) as info:
        _extras.require("needs_more", feature="a test")
    assert not isinstance(info.value, MissingExtraError)
    assert info.value.name == "a_module_that_is_not_there"


def test_unknown_module_is_refused():
    with pytest.raises(ValueError) as info:
        _extras.require("numpy", feature="a test")
    assert str(info.value) == _extras.MESSAGES["unknown"].format(choices=sorted(_extras.EXTRAS), got="numpy")


def test_error_is_an_import_error_of_the_package():
    assert issubclass(MissingExtraError, ImportError) and issubclass(MissingExtraError, HocbfError)


def test_every_extra_named_exists_in_pyproject():
    extras = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert set(_extras.EXTRAS.values()) <= set(extras)
