"""Exceptions raised by :mod:`feasibility`, in one place.

They extend :mod:`hocbf.errors`: every class subclasses :class:`hocbf.errors.HocbfError` and the built-in
exception a user would catch anyway (``except ValueError`` keeps working). Unknown state, control or parameter
names raise :class:`hocbf.errors.NameMismatchError` (a ``KeyError``) as in the core package.
"""

from __future__ import annotations

from hocbf.errors import HocbfError

__all__ = [
    "FeasibilityError",
    "BoundsError",
    "SignChangeError",
    "SignUndeterminedError",
    "CertificateError",
    "FeasibilityWarning",
    "IntervalUnsupportedError",
]


class FeasibilityError(HocbfError):
    """Base class of the errors specific to :mod:`feasibility`."""


class BoundsError(FeasibilityError, ValueError):
    """A control box or a region has a lower bound above its upper bound, or a non-finite bound."""


class SignChangeError(FeasibilityError, ValueError):
    """An entry of ``L_g L_f^{m-1} b`` changes sign on the region, so no single box corner is optimal.

    The smooth corner form of the feasibility constraint would be wrong there; use
    ``method="lse"`` (a smooth under-approximation) instead.
    """


class SignUndeterminedError(FeasibilityError, ValueError):
    """The sign of an entry of ``L_g L_f^{m-1} b`` could not be decided (no region, or not proved when required)."""


class FeasibilityWarning(UserWarning):
    """A result rests on samples rather than a proof (e.g. a sign seen on samples but not certified)."""


class CertificateError(FeasibilityError, RuntimeError):
    """A Farkas certificate (or another numerical certificate) failed its own verification."""


class IntervalUnsupportedError(FeasibilityError, NotImplementedError):
    """An expression uses a CasADi operation the interval evaluator has no enclosure for."""
