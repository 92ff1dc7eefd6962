"""Interval evaluation of CasADi SX Functions; the evaluator lives in :mod:`hocbf.interval`.

This module keeps the names :mod:`feasibility` has always exported. The only difference from the core class:
an unsupported operation raises :class:`feasibility.IntervalUnsupportedError` (which ``except`` clauses written
against this package catch) rather than the core's :class:`hocbf.errors.IntervalUnsupportedError`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from feasibility.errors import IntervalUnsupportedError
from hocbf import errors as core_errors
from hocbf import interval as core

__all__ = ["IntervalFunction", "interval_eval"]


class IntervalFunction(core.IntervalFunction):
    """:class:`hocbf.interval.IntervalFunction` raising :class:`feasibility.IntervalUnsupportedError`.

    Parameters
    ----------
    fn : casadi.Function
        An SX function whose inputs are dense column vectors.
    domain : {"clip", "strict"}
        ``"clip"``: a box partly outside an operation's domain gives the enclosure over the part inside it;
        ``"strict"``: it gives NaN (no enclosure), so a finite enclosure also proves the expression defined on the
        whole box (see :class:`hocbf.interval.IntervalFunction`).

    Raises
    ------
    IntervalUnsupportedError
        If the function uses an operation with no enclosure (the message names it).
    """

    def __init__(self, fn: ca.Function, domain: str = "clip"):
        try:
            super().__init__(fn, domain)
        except core_errors.IntervalUnsupportedError as err:
            raise IntervalUnsupportedError(str(err)) from None


def interval_eval(fn: ca.Function, lo: np.ndarray, hi: np.ndarray,
                  domain: str = "clip") -> list[tuple[np.ndarray, np.ndarray]]:
    """Enclosures of the outputs of a one-input SX Function over boxes ``[lo, hi]``.

    Parameters
    ----------
    fn : casadi.Function
        An SX function of one dense column-vector input of size ``n``.
    lo, hi : numpy.ndarray, shape (B, n)
        Lower and upper ends of a batch of ``B`` boxes (input units; infinite ends allowed).
    domain : {"clip", "strict"}
        As in :class:`IntervalFunction`.

    Returns
    -------
    list of (lo, hi)
        One pair per output, each of shape (B, rows * cols) in column-major order; NaN marks an entry with no
        enclosure.
    """
    return IntervalFunction(fn, domain)([lo], [hi])
