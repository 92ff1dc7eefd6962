"""feasibility: conflicts between HOCBF constraints and control bounds, found, resolved and verified.

* :func:`feasibility_constraint`: the symbolic feasibility constraint ``b_F(x, theta) >= 0`` of an HOCBF row
  under box bounds (support function), with a sign analysis of ``L_g L_f^{m-1} b`` (:func:`analyze_signs`):
  the smooth corner form where the signs are constant, a refused constraint or a documented smooth
  under-approximation where they change.
* :func:`feasibility_cbf`, :func:`enlarge`: enforce ``b_F >= 0`` with further HOCBFs, iterate while the new rows
  conflict, report where the enlarged QP is guaranteed feasible.
* :func:`diagnose` (one state: LP margins, conflicting rows, verified Farkas certificate),
  :func:`verify_region` (sampled/gridded feasibility), :func:`check_regularity`,
  :func:`check_initial_conditions` (Theorem 1), :class:`SimulationMonitor`, :class:`FeasibilityReport`, plots.
* :func:`certify`: sound verification over a whole region -- QP feasibility (and with it the feasibility-CBF
  chain's guarantee), Theorem 1's initial condition, regularity, class-K terms -- by branch and bound on
  outward-rounded interval enclosures; every cell ends certified, refuted (with a checked counterexample) or
  unknown, in a replayable :class:`Certificate` (JSON), mapped by :func:`plot_certificate`.

Everything takes the rows of :mod:`hocbf` (HOCBF, ConstraintSet) and a :class:`ControlBox`; matplotlib is only
imported by the plotting functions.
"""

from feasibility.box import ControlBox, as_box
from feasibility.certificate import Certificate, Counterexample
from feasibility.certify import certify
from feasibility.chain import ChainLink, Enlargement, LevelCheck, enlarge, feasibility_cbf
from feasibility.constraint import FeasibilityConstraint, feasibility_constraint
from feasibility.diagnosis import Diagnosis, FarkasCertificate, diagnose, diagnose_rows, farkas_certificate
from feasibility.errors import (
    BoundsError,
    CertificateError,
    FeasibilityError,
    FeasibilityWarning,
    IntervalUnsupportedError,
    SignChangeError,
    SignUndeterminedError,
)
from feasibility.interval import IntervalFunction, interval_eval
from feasibility.lp import chebyshev_margin, slack_margin
from feasibility.monitor import SimulationMonitor
from feasibility.plots import plot_certificate, plot_monitors, plot_region_slice, slice_grid
from feasibility.region import Region, ResolvedRegion
from feasibility.regularity import (
    InitialConditionReport,
    RegularityReport,
    check_initial_conditions,
    check_regularity,
)
from feasibility.report import FeasibilityReport
from feasibility.signs import EntrySign, SignAnalysis, analyze_signs
from feasibility.verify import RegionVerification, verify_region

__all__ = [
    # bounds and regions
    "ControlBox",
    "as_box",
    "Region",
    "ResolvedRegion",
    # feasibility constraints and CBFs
    "EntrySign",
    "SignAnalysis",
    "analyze_signs",
    "FeasibilityConstraint",
    "feasibility_constraint",
    "feasibility_cbf",
    "ChainLink",
    "LevelCheck",
    "Enlargement",
    "enlarge",
    # diagnosis and verification
    "Diagnosis",
    "FarkasCertificate",
    "diagnose",
    "diagnose_rows",
    "farkas_certificate",
    "slack_margin",
    "chebyshev_margin",
    "RegionVerification",
    "verify_region",
    "certify",
    "Certificate",
    "Counterexample",
    "IntervalFunction",
    "interval_eval",
    "RegularityReport",
    "check_regularity",
    "InitialConditionReport",
    "check_initial_conditions",
    # simulation, reports, plots
    "SimulationMonitor",
    "FeasibilityReport",
    "slice_grid",
    "plot_region_slice",
    "plot_certificate",
    "plot_monitors",
    # errors
    "FeasibilityError",
    "BoundsError",
    "SignChangeError",
    "SignUndeterminedError",
    "CertificateError",
    "IntervalUnsupportedError",
    "FeasibilityWarning",
]
