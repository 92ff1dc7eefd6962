"""Batched NumPy evaluation of a CasADi SX Function, generated from its expression graph."""

from __future__ import annotations

import numpy as np

from hocbf.backends._batched import BatchedFunction
from hocbf.backends._pysource import NUMPY_NAMESPACE

__all__ = ["NumpyFunction"]


def _stack(items, shape):
    return np.stack([np.broadcast_to(item, shape) for item in items], axis=-1)


def _full(value, shape, like):
    return np.full(shape, value, dtype=like.dtype)


class NumpyFunction(BatchedFunction):
    """Evaluate ``fn`` on NumPy arrays with a leading batch dimension (float64).

    ``NumpyFunction(fn)(x, theta)`` with ``x`` (B, n) or (n,), ``theta`` (B, k) or (k,) returns a
    dict of outputs shaped (B, ...) (no batch axis when no input is batched).

    Parameters
    ----------
    fn : casadi.Function
        The Function to evaluate.
    shapes : dict of str to tuple of int, optional
        Output name -> per-instance shape of that output (flat outputs reshaped to it).
    row_names : sequence of str, optional
        Names of the rows, used in the message when an output is NaN or inf.
    positive : dict, optional
        Input name -> ``(index, name, what, why)`` entries that must be ``> 0``
        (see ``hocbf._symbols.positive_checks``).
    """

    _namespace = {**NUMPY_NAMESPACE, "stack": _stack, "full": _full}

    def _convert(self, inputs):
        return [np.asarray(a, dtype=np.float64) for a in inputs]

    @staticmethod
    def _transpose(a):
        return np.moveaxis(a, -1, 0)

    _isfinite = staticmethod(np.isfinite)
