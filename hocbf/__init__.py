"""hocbf: high-order and differentiable control barrier functions from one symbolic definition.

Define a control-affine system and barriers once in CasADi; get every Lie derivative, the HOCBF
constraint rows, and fast evaluators in CasADi, NumPy, C and batched PyTorch.
"""

from hocbf.adaptive import AdaptiveHOCBF, with_gains
from hocbf.barrier import HOCBF, HOCBFTerms
from hocbf.classk import ClassK, custom, linear, power
from hocbf.clf import CLF
from hocbf.compose import Polytope, smooth_max, smooth_min
from hocbf.constraints import ConstraintSet
from hocbf.errors import (
    CompileError,
    CompileWarning,
    EnclosureError,
    HocbfError,
    InfeasibleQPError,
    IntervalUnsupportedError,
    NameMismatchError,
    NonFiniteInputError,
    NotAffineError,
    NotPositiveDefiniteError,
    PenaltyError,
    RelativeDegreeError,
    ShapeError,
    SolverError,
    UncertaintyError,
)
from hocbf.filter import FilterBatchResult, FilterResult, SafetyFilter
from hocbf.interop import LQRController, closed_loop_iosystem, lqr_controller
from hocbf.lie import RelativeDegree, lie_f, lie_f_power, lie_g, relative_degree
from hocbf.qp.status import Status
from hocbf.robust import RobustRows
from hocbf.row import Row
from hocbf.sampled import SampledDataMargin
from hocbf.stochastic import StochasticCBF, exit_probability_bound
from hocbf.system import ControlAffineSystem
from hocbf.uncertainty import BoxError, GaussianError

__version__ = "0.1.0"

__all__ = [
    "ControlAffineSystem",
    "HOCBF",
    "HOCBFTerms",
    "Row",
    "ConstraintSet",
    "CLF",
    "SafetyFilter",
    "FilterResult",
    "FilterBatchResult",
    "Status",
    "LQRController",
    "lqr_controller",
    "closed_loop_iosystem",
    "ClassK",
    "linear",
    "power",
    "custom",
    "RelativeDegree",
    "relative_degree",
    "lie_f",
    "lie_g",
    "lie_f_power",
    "HocbfError",
    "NotAffineError",
    "RelativeDegreeError",
    "ShapeError",
    "NameMismatchError",
    "PenaltyError",
    "NonFiniteInputError",
    "NotPositiveDefiniteError",
    "InfeasibleQPError",
    "SolverError",
    "BoxError",
    "GaussianError",
    "RobustRows",
    "SampledDataMargin",
    "UncertaintyError",
    "EnclosureError",
    "IntervalUnsupportedError",
    "CompileError",
    "CompileWarning",
    "Polytope",
    "smooth_min",
    "smooth_max",
    "StochasticCBF",
    "exit_probability_bound",
    "AdaptiveHOCBF",
    "with_gains",
]
