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


def test_the_one_path_from_rows_to_control_is_exported():
    """The row base, the status every front end reports and the batched filter's result are top-level names."""
    from hocbf.filter import FilterBatchResult
    from hocbf.qp.status import Status
    from hocbf.row import Row

    assert {"Row", "Status", "FilterBatchResult"} <= set(hocbf.__all__)
    assert hocbf.Row is Row and hocbf.Status is Status and hocbf.FilterBatchResult is FilterBatchResult
    assert issubclass(hocbf.HOCBF, hocbf.Row) and issubclass(hocbf.CLF, hocbf.Row)
    assert hocbf.Status.OPTIMAL == "optimal"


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


def test_the_row_kinds_beyond_hocbf_are_exported():
    assert {"Polytope", "smooth_min", "smooth_max", "StochasticCBF", "exit_probability_bound", "AdaptiveHOCBF",
            "with_gains"} <= set(hocbf.__all__)
    assert issubclass(hocbf.StochasticCBF, hocbf.Row) and issubclass(hocbf.AdaptiveHOCBF, hocbf.Row)
