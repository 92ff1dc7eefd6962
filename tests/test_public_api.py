"""The public surface of hocbf: explicit, documented, and light to import."""

import inspect
import subprocess
import sys

import hocbf


def test_every_public_name_exists_and_is_documented():
    assert len(set(hocbf.__all__)) == len(hocbf.__all__)
    for name in hocbf.__all__:
        obj = getattr(hocbf, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), f"hocbf.{name} has no docstring"


def test_errors_subclass_builtins():
    assert issubclass(hocbf.NotAffineError, ValueError)
    assert issubclass(hocbf.RelativeDegreeError, ValueError)
    assert issubclass(hocbf.InfeasibleQPError, RuntimeError)
    assert issubclass(hocbf.NameMismatchError, KeyError)


def test_import_loads_no_optional_dependency():
    code = ("import sys, hocbf, feasibility, perception; "
            "print(sorted(m for m in ('torch', 'cv2', 'rerun', 'matplotlib', 'control') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
