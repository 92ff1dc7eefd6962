"""feasibility: conflicts between HOCBF constraints and control bounds, found, resolved and verified.

* :func:`feasibility_constraint`: the symbolic feasibility constraint ``b_F(x, theta) >= 0`` of an HOCBF row
  under box bounds (support function), with a sign analysis of ``L_g L_f^{m-1} b``: the smooth corner form where
  the signs are constant, a refused constraint or a documented smooth under-approximation where they change.
* :func:`enlarge`: enforce ``b_F >= 0`` with further HOCBFs, iterate while the new rows conflict, report where the
  enlarged QP is guaranteed feasible (an :class:`Enlargement`, whose ``filter()`` is a safety filter).
* :func:`diagnose` (one state: LP margins, conflicting rows, verified Farkas certificate),
  :func:`verify_region` (sampled/gridded feasibility), :func:`check_regularity`,
  :func:`check_initial_conditions` (Theorem 1), :class:`SimulationMonitor` (a closed loop's margins).
* :func:`certify`: sound verification over a whole region -- QP feasibility (and with it the feasibility-CBF
  chain's guarantee), Theorem 1's initial condition, regularity, class-K terms -- by branch and bound on
  outward-rounded interval enclosures (:class:`IntervalFunction`, :func:`interval_eval`); every cell ends
  certified, refuted (with a checked counterexample) or unknown, in a replayable :class:`Certificate` (JSON).
* Plots: :func:`plot_region_slice`, :func:`plot_certificate`, :func:`plot_monitors` (matplotlib is only imported
  when one is called).

Everything takes the rows of :mod:`hocbf` (HOCBF, ConstraintSet), a :class:`ControlBox` and, where a region is
needed, a :class:`Region`. The result types and the lower-level tools (sign analysis, the feasibility CBF of one
row, LP margins, Farkas certificates, reports, the plotting grid) are importable from their modules:
:mod:`feasibility.signs`, :mod:`feasibility.constraint`, :mod:`feasibility.chain`, :mod:`feasibility.diagnosis`,
:mod:`feasibility.lp`, :mod:`feasibility.verify`, :mod:`feasibility.regularity`, :mod:`feasibility.report`,
:mod:`feasibility.certificate`, :mod:`feasibility.region`, :mod:`feasibility.box`, :mod:`feasibility.plots`.
"""

from feasibility.box import ControlBox
from feasibility.certificate import Certificate
from feasibility.certify import certify
from feasibility.chain import Enlargement, enlarge
from feasibility.constraint import feasibility_constraint
from feasibility.diagnosis import diagnose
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
from feasibility.monitor import SimulationMonitor
from feasibility.plots import plot_certificate, plot_monitors, plot_region_slice
from feasibility.region import Region
from feasibility.regularity import check_initial_conditions, check_regularity
from feasibility.verify import verify_region

__all__ = [
    # bounds and regions
    "ControlBox",
    "Region",
    # feasibility constraints and CBFs
    "feasibility_constraint",
    "enlarge",
    "Enlargement",
    # diagnosis and verification
    "diagnose",
    "verify_region",
    "check_regularity",
    "check_initial_conditions",
    "SimulationMonitor",
    # sound verification over regions
    "certify",
    "Certificate",
    "IntervalFunction",
    "interval_eval",
    # plots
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
