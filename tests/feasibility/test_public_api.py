"""The public surface of feasibility: small, explicit, documented, light to import; the rest stays in its modules."""

import importlib
import inspect
import subprocess
import sys

import pytest

import feasibility as fz
import feasibility.errors as errs

#: what the README, the user guide and the case studies call, by topic
SURFACE = {
    "bounds and regions": {"ControlBox", "Region"},
    "feasibility constraints and CBFs": {"feasibility_constraint", "enlarge", "Enlargement"},
    "diagnosis and verification": {"diagnose", "verify_region", "check_regularity", "check_initial_conditions",
                                   "SimulationMonitor"},
    "sound verification": {"certify", "Certificate", "IntervalFunction", "interval_eval"},
    "plots": {"plot_region_slice", "plot_certificate", "plot_monitors"},
    "errors": {"FeasibilityError", "BoundsError", "SignChangeError", "SignUndeterminedError", "CertificateError",
               "IntervalUnsupportedError", "FeasibilityWarning"},
}

#: names that left the package's surface, each in the ``__all__`` of the module that defines it
MODULE_NAMES = [
    ("feasibility.box", "as_box"),
    ("feasibility.region", "ResolvedRegion"),
    ("feasibility.signs", "EntrySign"),
    ("feasibility.signs", "SignAnalysis"),
    ("feasibility.signs", "analyze_signs"),
    ("feasibility.constraint", "FeasibilityConstraint"),
    ("feasibility.chain", "feasibility_cbf"),
    ("feasibility.chain", "ChainLink"),
    ("feasibility.chain", "LevelCheck"),
    ("feasibility.diagnosis", "Diagnosis"),
    ("feasibility.diagnosis", "FarkasCertificate"),
    ("feasibility.diagnosis", "diagnose_rows"),
    ("feasibility.diagnosis", "farkas_certificate"),
    ("feasibility.lp", "slack_margin"),
    ("feasibility.lp", "chebyshev_margin"),
    ("feasibility.verify", "RegionVerification"),
    ("feasibility.certificate", "Counterexample"),
    ("feasibility.regularity", "RegularityReport"),
    ("feasibility.regularity", "InitialConditionReport"),
    ("feasibility.report", "FeasibilityReport"),
    ("feasibility.plots", "slice_grid"),
]


def test_the_surface_is_the_documented_small_set():
    assert len(fz.__all__) == len(set(fz.__all__))
    assert set(fz.__all__) == set().union(*SURFACE.values())
    assert len(fz.__all__) <= 25


def test_every_public_name_exists_and_is_documented():
    for name in fz.__all__:
        obj = getattr(fz, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), f"feasibility.{name} has no docstring"


@pytest.mark.parametrize("module, name", MODULE_NAMES, ids=lambda v: v)
def test_names_off_the_surface_are_public_in_their_module(module, name):
    mod = importlib.import_module(module)
    assert name not in fz.__all__
    assert name in mod.__all__ and getattr(mod, name).__module__ == module


def test_every_error_is_public_and_subclasses_a_builtin():
    assert set(errs.__all__) <= set(fz.__all__)
    for exc in (fz.BoundsError, fz.SignChangeError, fz.SignUndeterminedError):
        assert issubclass(exc, ValueError) and issubclass(exc, errs.HocbfError)
    assert issubclass(fz.CertificateError, RuntimeError)


def test_import_loads_neither_matplotlib_nor_torch():
    code = "import feasibility, sys; assert 'matplotlib' not in sys.modules; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
