"""Private: validation of the front ends' inputs (shapes, finiteness, bounds, weights, parameter names), one table.

The safety filter, the constraint set and the named-parameter packer (:mod:`hocbf._params`) check their
arguments here, so one argument is refused with one message wherever it is passed. Every message names the
argument and says how to fix it; tests match the entries of :data:`MESSAGES`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hocbf import _symbols as sym
from hocbf.errors import NonFiniteInputError, NotPositiveDefiniteError, ShapeError

__all__ = ["MESSAGES", "vector", "rows", "finite", "finite_rows", "bounds", "weight"]

MESSAGES = {
    "bound_shape": "{name} must be a number or have shape ({q},) (one entry per control {controls}), got {shape}",
    "bound_nan": "{name} contains NaN; use -inf / +inf for an absent bound",
    "bound_inf": "{name} is {value} for control {control!r}, which no control satisfies; use {absent} for no bound",
    "bound_order": "u_min must not exceed u_max: control {control!r} has u_min={lo} > u_max={hi}",
    "H_shape": "H must have shape ({q}, {q}) or ({q},) (a diagonal), got {shape}",
    "H_finite": "H contains NaN or inf",
    "H_pd": "H must be symmetric positive definite (smallest eigenvalue {eig:.3g}); the QP must be strictly convex",
    "rows_shape": "{name} must have shape (N, {size}){label}, one row per state{extra}, got shape {shape}",
    "rows_batch": "{name} has {got} rows but {first} has {batch}; give one row per state",
    "batch_hint": "; evaluate a batch with evaluator('numpy')",
    "params_missing": "params are required: {owner} has parameters {names}",
    "params_names": ("params: unknown names {unknown}, missing names {missing}; expected {names} (the parameters of "
                     "{owner})"),
    "params_shape": "params must have shape {expected} ordered like {names}, got {shape}",
    "params_entry": "params[{name!r}] must be a number{entry}, got shape {shape}",
}


def _label(names: Sequence[str]) -> str:
    return f" ({', '.join(names)})" if names else ""


def finite(arr: np.ndarray, name: str, names: Sequence[str] = ()) -> None:
    """Raise :class:`~hocbf.errors.NonFiniteInputError` naming the NaN or inf entries of a 1-D ``arr``.

    One reduction when everything is finite (the per-call fast path of the filter).
    """
    if not math.isfinite(arr.sum()):
        sym.check_finite(arr, name, names)


def vector(value, size: int, name: str, names: Sequence[str] = (), hint: str = "") -> np.ndarray:
    """One finite float64 vector of shape (size,) (a number when ``size == 1``), the argument named in errors.

    Raises
    ------
    ShapeError
        ``value`` is not one vector of ``size`` entries (a batch included; ``hint`` says where batches go).
    NonFiniteInputError
        An entry is NaN or inf (the message lists them by index and name).
    """
    arr = sym.one_vector(value, size, name, names, hint)
    finite(arr, name, names)
    return arr


def rows(value, size: int, name: str, names: Sequence[str] = (), batch: int | None = None,
         first: str = "X") -> np.ndarray:
    """A float64 batch of shape (N, size), one row per state; NaN and inf are left for the caller to flag.

    Parameters
    ----------
    value : array_like, shape (N, size), or (size,) when ``batch`` is given (the same row for every state)
    size : int
    name : str
        Argument name used in messages.
    names : sequence of str
        Names of the columns (states, controls).
    batch : int, optional
        The batch size ``N`` fixed by an earlier argument (``first``); None: this argument sets it.
    first : str
        Name of the argument that set ``batch``.

    Raises
    ------
    ShapeError
        Wrong shape, or a number of rows other than ``batch``.
    """
    arr = np.asarray(value, dtype=float)
    if batch is not None and arr.shape == (size,):
        return np.broadcast_to(arr, (batch, size))
    if arr.ndim != 2 or arr.shape[1] != size:
        extra = "" if batch is None else f" (or ({size},) for all of them)"
        raise ShapeError(MESSAGES["rows_shape"].format(name=name, size=size, label=_label(names), extra=extra,
                                                       shape=arr.shape))
    if batch is not None and arr.shape[0] != batch:
        raise ShapeError(MESSAGES["rows_batch"].format(name=name, got=arr.shape[0], first=first, batch=batch))
    return arr


def finite_rows(*arrays: np.ndarray) -> np.ndarray:
    """Mask (N,) of the rows that are finite in every array (N, ...)."""
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for arr in arrays:
        if arr.size:
            ok &= np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1)
    return ok


def bounds(u_min, u_max, controls: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Control bounds ``(u_min, u_max)``, each of shape (q,); None or an infinite entry leaves a side open.

    Raises
    ------
    ShapeError
        A bound is neither a number nor of shape (q,).
    NonFiniteInputError
        A bound contains NaN, or ``u_min = +inf`` / ``u_max = -inf`` (no control at all).
    ValueError
        ``u_min > u_max`` for some control.
    """
    q = len(controls)
    out = []
    for name, value, fill in (("u_min", u_min, -np.inf), ("u_max", u_max, np.inf)):
        arr = np.full(q, fill) if value is None else np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(q, float(arr))
        if arr.shape != (q,):
            raise ShapeError(MESSAGES["bound_shape"].format(name=name, q=q, controls=list(controls), shape=arr.shape))
        if np.isnan(arr).any():
            raise NonFiniteInputError(MESSAGES["bound_nan"].format(name=name))
        wrong = np.nonzero(arr == -fill)[0]
        if wrong.size:
            raise NonFiniteInputError(MESSAGES["bound_inf"].format(name=name, value=-fill, control=controls[wrong[0]],
                                                                   absent=f"{fill} (or None)"))
        out.append(arr.copy())
    lo, hi = out
    bad = np.nonzero(lo > hi)[0]
    if bad.size:
        j = int(bad[0])
        raise ValueError(MESSAGES["bound_order"].format(control=controls[j], lo=lo[j], hi=hi[j]))
    return lo, hi


def weight(H, q: int) -> np.ndarray:
    """The symmetric positive definite QP weight, shape (q, q), from a matrix, a diagonal (q,) or None (identity).

    Raises
    ------
    ShapeError, NonFiniteInputError, NotPositiveDefiniteError
        Wrong shape; NaN or inf; not positive definite (the message gives the smallest eigenvalue).
    """
    if H is None:
        return np.eye(q)
    arr = np.asarray(H, dtype=float)
    if arr.shape == (q,):
        arr = np.diag(arr)
    elif arr.ndim == 0 and q == 1:
        arr = arr.reshape(1, 1)
    if arr.shape != (q, q):
        raise ShapeError(MESSAGES["H_shape"].format(q=q, shape=np.shape(H)))
    if not np.isfinite(arr).all():
        raise NonFiniteInputError(MESSAGES["H_finite"])
    arr = 0.5 * (arr + arr.T)
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError:
        raise NotPositiveDefiniteError(MESSAGES["H_pd"].format(eig=float(np.linalg.eigvalsh(arr).min()))) from None
    return arr
