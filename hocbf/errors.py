"""All exceptions raised by hocbf, in one place.

Each subclasses the built-in exception a user would catch anyway, so
``except ValueError`` keeps working while ``except hocbf.NotAffineError``
is available for precise handling.
"""

__all__ = [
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
    "CompileError",
    "CompileWarning",
    "IntervalUnsupportedError",
    "UncertaintyError",
    "EnclosureError",
    "MissingExtraError",
    "ExportError",
    "NotPolynomialError",
]


class HocbfError(Exception):
    """Base class of every error raised by this package."""


class NotAffineError(HocbfError, ValueError):
    """The dynamics are not affine in the controls."""


class RelativeDegreeError(HocbfError, ValueError):
    """A barrier has no (or no uniform) relative degree for the system."""


class ShapeError(HocbfError, ValueError):
    """An array or expression has the wrong shape."""


class NameMismatchError(HocbfError, KeyError):
    """A state, control or parameter name is unknown or duplicated."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class PenaltyError(HocbfError, ValueError):
    """A class-K penalty is not strictly positive."""


class NonFiniteInputError(HocbfError, ValueError):
    """An input contains NaN or infinity."""


class NotPositiveDefiniteError(HocbfError, ValueError):
    """A QP Hessian is not symmetric positive definite."""


class InfeasibleQPError(HocbfError, RuntimeError):
    """A QP has no feasible point (raised in ``infeasible='raise'`` mode)."""


class SolverError(HocbfError, RuntimeError):
    """A numerical solver failed for a reason other than infeasibility."""


class CompileError(HocbfError, RuntimeError):
    """Generated C could not be compiled, verified or loaded (compiler missing or failing, unusable cache)."""


class CompileWarning(HocbfError, RuntimeWarning):
    """Compiled code is unavailable and a documented slower path runs instead."""


class IntervalUnsupportedError(HocbfError, NotImplementedError):
    """An expression uses a CasADi operation the interval evaluator has no enclosure for."""


class UncertaintyError(HocbfError, ValueError):
    """An error model is invalid (negative bound, covariance not positive semidefinite, level outside (0, 1))."""


class EnclosureError(HocbfError, ValueError):
    """An interval enclosure a guarantee rests on is unbounded, undefined, or leaves its declared region."""


class MissingExtraError(HocbfError, ImportError):
    """An optional dependency is not installed; the message names the ``pip install "hocbf[extra]"`` to run."""


class ExportError(HocbfError, RuntimeError):
    """A filter cannot be exported as standalone C, or its exported C failed when run."""


class NotPolynomialError(HocbfError, ValueError):
    """An expression uses an operation outside polynomial arithmetic, so it has no exact SMT-LIB (QF_NRA) form."""
