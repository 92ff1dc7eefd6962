"""NumPy front end of :func:`hocbf.qp.solve_qp` (float64, no gradients)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from hocbf.qp.solve import solve_qp
from hocbf.qp.status import Status

__all__ = ["NumpyQPResult", "solve_qp_numpy"]


class NumpyQPResult(NamedTuple):
    """:class:`hocbf.qp.QPResult` with NumPy arrays (same fields and shapes).

    Attributes
    ----------
    u : ndarray, shape (B, q)
        Solution.
    status : ndarray of int, shape (B,)
        :class:`hocbf.qp.Status` per instance.
    active : ndarray of bool, shape (B, m)
        Rows in the active set.
    multipliers : ndarray, shape (B, m)
        Multipliers of the rows.
    bound_multipliers : ndarray, shape (B, q)
        Multipliers of the bounds (upper minus lower).
    slack : ndarray, shape (B, m)
        Elastic slack of relaxed instances (zero elsewhere).
    """

    u: np.ndarray
    status: np.ndarray
    active: np.ndarray
    multipliers: np.ndarray
    bound_multipliers: np.ndarray
    slack: np.ndarray

    @property
    def optimal(self) -> np.ndarray:
        """Boolean mask of instances with status ``OPTIMAL``."""
        return self.status == Status.OPTIMAL


def _to_torch(a):
    if a is None or isinstance(a, torch.Tensor):
        return a
    arr = np.asarray(a)
    if arr.dtype.kind in "biuf":
        arr = arr.astype(np.float64, copy=False)
    if arr.dtype.kind != "f":
        return a
    arr = np.ascontiguousarray(arr)
    return torch.from_numpy(arr if arr.flags.writeable else arr.copy())   # read-only views (broadcast_to) too


def solve_qp_numpy(H, F, G=None, h=None, *, lo=None, hi=None, **options) -> NumpyQPResult:
    """Solve the QP of :func:`hocbf.qp.solve_qp` on NumPy arrays, in float64.

    Parameters
    ----------
    H, F, G, h, lo, hi : array_like
        As in :func:`hocbf.qp.solve_qp`: ``H`` (q, q) or (B, q, q), ``F`` (q,) or (B, q), ``G`` (m, q) or
        (B, m, q), ``h`` (m,) or (B, m), ``lo``/``hi`` (q,) or (B, q).
    **options
        ``method``, ``infeasible``, ``relax_weight``, ``tol``, ``max_iter`` of :func:`hocbf.qp.solve_qp`.

    Returns
    -------
    NumpyQPResult

    Examples
    --------
    >>> import numpy as np
    >>> from hocbf.qp import solve_qp_numpy
    >>> solve_qp_numpy(np.eye(2), [-1.0, -1.0], [[1.0, 1.0]], [1.0]).u
    array([0.5, 0.5])
    """
    if "solve_dtype" in options:
        raise TypeError("solve_qp_numpy always solves in float64; solve_dtype is not accepted")
    args = [_to_torch(a) for a in (H, F, G, h, lo, hi)]
    with torch.no_grad():
        res = solve_qp(*args[:4], lo=args[4], hi=args[5], **options)
    return NumpyQPResult(*(t.detach().cpu().numpy() for t in res))
