"""All exceptions raised by :mod:`perception`, in one place.

Each subclasses the built-in a caller would catch anyway (``except ValueError`` keeps working).
"""

__all__ = ["PerceptionError", "ObservationError", "NotFittedError", "CalibrationError"]


class PerceptionError(Exception):
    """Base class of every error raised by this package."""


class ObservationError(PerceptionError, ValueError):
    """An observation is missing a field, has the wrong shape or dtype, or contains NaN/infinity."""


class NotFittedError(PerceptionError, RuntimeError):
    """A learned estimator was asked for something that needs training or calibration first."""


class CalibrationError(PerceptionError, ValueError):
    """Calibration data or levels are unusable (NaN, negative std, too few scores, alpha outside (0, 1))."""
