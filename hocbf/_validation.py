"""Private: validation of the front ends' inputs (shapes, finiteness, bounds, weights, parameter names), one table.

The system, the rows, the constraint set, the safety filter, the BarrierNet layer and the named-parameter
packer (:mod:`hocbf._params`) check their arguments here, so one argument is refused with one message wherever
it is passed. Every message names the argument and says how to fix it; tests match the entries of
:data:`MESSAGES`. NumPy only: the layer validates a detached copy of its tensors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hocbf.errors import NonFiniteInputError, NotPositiveDefiniteError, PenaltyError, ShapeError

__all__ = ["MESSAGES", "one_vector", "vector", "rows", "finite", "finite_rows", "batch_finite", "positive", "bounds",
           "weight"]

MESSAGES = {
    "one_vector": "{what} must have shape ({length},){label}{hint}, got shape {shape}",
    "nonfinite": "{what} contains NaN or inf at entries {where}{label}",
    "batch_nonfinite": "{what} contains NaN or inf at instances {where}{label}; every input must be finite",
    "positive_param": "params[{name!r}] ({what}) must be a finite number > 0, got {value}{why}",
    "bound_shape": ("{name} must be a number or have shape ({q},){batch} (one entry per control {controls}), got "
                    "{shape}"),
    "bound_nan": "{name} contains NaN; use -inf / +inf for an absent bound",
    "bound_inf": "{name} is {value} for control {control!r}, which no control satisfies; use {absent} for no bound",
    "bound_batch": "u_min has shape {lo} but u_max has shape {hi}; give both the same batch (B, q), or one shape (q,)",
    "bound_order": "u_min must not exceed u_max: control {control!r} has u_min={lo} > u_max={hi}",
    "H_shape": "H must have shape ({q}, {q}) or ({q},) (a diagonal), got {shape}",
    "H_finite": "H contains NaN or inf",
    "H_pd": "H must be symmetric positive definite (smallest eigenvalue {eig:.3g}); the QP must be strictly convex",
    "rows_shape": "{name} must have shape (N, {size}){label}, one row per state{extra}, got shape {shape}",
    "rows_batch": "{name} has {got} rows but {first} has {batch}; give one row per state",
    "batch_hint": "; evaluate a batch with evaluator('numpy')",
    "params_missing": "{arg} are required: {owner} has parameters {names}",
    "params_names": ("{arg}: unknown names {unknown}, missing names {missing}; expected {names} (the parameters of "
                     "{owner})"),
    "params_shape": "{arg} must have shape {expected} ordered like {names}, got {shape}",
    "params_entry": "{arg}[{name!r}] must be a number{entry}, got shape {shape}",
}


def _label(names: Sequence[str]) -> str:
    return f" ({', '.join(names)})" if names else ""


def one_vector(value, size: int, name: str, names: Sequence[str] = (), hint: str = "") -> np.ndarray:
    """One float64 vector of shape (size,) (a number when ``size == 1``); NaN and inf are left to the caller.

    Raises
    ------
    ShapeError
        ``value`` is not one vector of ``size`` entries; a 2-D batch is refused rather than evaluated column-wise
        (``hint`` says where batches go).
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.shape != (size,):
        raise ShapeError(MESSAGES["one_vector"].format(what=name, length=size, label=_label(names), hint=hint,
                                                       shape=arr.shape))
    return arr


def finite(arr: np.ndarray, name: str, names: Sequence[str] = ()) -> None:
    """Raise :class:`~hocbf.errors.NonFiniteInputError` naming the NaN or inf entries of a 1-D ``arr``.

    One reduction when everything is finite (the per-call fast path of the filter).
    """
    if math.isfinite(arr.sum()):
        return
    bad = np.nonzero(~np.isfinite(arr))[0]
    if bad.size:
        label = f" ({', '.join(names[i] for i in bad)})" if len(names) == arr.size else ""
        raise NonFiniteInputError(MESSAGES["nonfinite"].format(what=name, where=bad.tolist(), label=label))


def batch_finite(arr: np.ndarray, name: str, names: Sequence[str] = ()) -> None:
    """Raise :class:`~hocbf.errors.NonFiniteInputError` naming the instances (rows) of a batch that hold NaN or inf.

    Parameters
    ----------
    arr : ndarray, shape (B, ...)
        A batch, one instance per row.
    name : str
        Argument name used in the message.
    names : sequence of str
        Names of the columns of a 2-D ``arr``; the message lists the columns that hold NaN or inf.
    """
    bad = ~np.isfinite(arr.reshape(arr.shape[0], -1))
    rows = np.nonzero(bad.any(axis=1))[0]
    if rows.size:
        cols = np.nonzero(bad.any(axis=0))[0]
        label = f" (columns {[names[j] for j in cols]})" if arr.ndim == 2 and len(names) == arr.shape[1] else ""
        raise NonFiniteInputError(MESSAGES["batch_nonfinite"].format(what=name, where=rows[:10].tolist(), label=label))


def positive(theta: np.ndarray, checks: Sequence[tuple[int, str, str, str]]) -> None:
    """Raise :class:`~hocbf.errors.PenaltyError` unless ``theta[..., i] > 0`` for every check ``(i, name, what, why)``.

    Parameters
    ----------
    theta : ndarray, shape (k,) or (B, k)
        Parameter values.
    checks : sequence of tuple
        ``(index in theta, name, what it is, why it must be > 0)``, from :func:`hocbf._symbols.positive_checks`;
        the message names the parameter and its first offending value.
    """
    for i, name, what, why in checks:
        if theta.ndim == 1 and theta.item(i) > 0:         # the one-state fast path: no array temporaries
            continue
        column = np.ravel(theta[..., i])
        if not np.all(column > 0):
            value = column[np.argmax(~(column > 0))]
            raise PenaltyError(MESSAGES["positive_param"].format(name=name, what=what, value=float(value), why=why))


def vector(value, size: int, name: str, names: Sequence[str] = (), hint: str = "") -> np.ndarray:
    """One finite float64 vector of shape (size,) (a number when ``size == 1``), the argument named in errors.

    Raises
    ------
    ShapeError
        ``value`` is not one vector of ``size`` entries (a batch included; ``hint`` says where batches go).
    NonFiniteInputError
        An entry is NaN or inf (the message lists them by index and name).
    """
    arr = one_vector(value, size, name, names, hint)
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


def bounds(u_min, u_max, controls: Sequence[str], batch: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Control bounds ``(u_min, u_max)``, each of shape (q,); None or an infinite entry leaves a side open.

    Parameters
    ----------
    u_min, u_max : None, float or array_like, shape (q,), or shape (B, q) when ``batch``
        Lower and upper bounds (units of the controls).
    controls : sequence of str
        Names of the ``q`` controls, used in messages.
    batch : bool
        Also accept one row of bounds per instance, shape (B, q) (the two sides broadcast against each other).

    Returns
    -------
    tuple of ndarray
        ``(u_min, u_max)``, float64 copies of shape (q,) (or (B, q) for a batched side); None becomes -inf / +inf.

    Raises
    ------
    ShapeError
        A bound is neither a number nor of shape (q,) (or (B, q) when ``batch``).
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
        if arr.shape != (q,) and not (batch and arr.ndim == 2 and arr.shape[1] == q):
            raise ShapeError(MESSAGES["bound_shape"].format(name=name, q=q, batch=f" or (B, {q})" if batch else "",
                                                            controls=list(controls), shape=arr.shape))
        if np.isnan(arr).any():
            raise NonFiniteInputError(MESSAGES["bound_nan"].format(name=name))
        wrong = np.nonzero(arr == -fill)
        if wrong[0].size:
            raise NonFiniteInputError(MESSAGES["bound_inf"].format(name=name, value=-fill,
                                                                   control=controls[wrong[-1][0]],
                                                                   absent=f"{fill} (or None)"))
        out.append(arr.copy())
    lo, hi = out
    try:
        lo_b, hi_b = np.broadcast_arrays(lo, hi)
    except ValueError:
        raise ShapeError(MESSAGES["bound_batch"].format(lo=lo.shape, hi=hi.shape)) from None
    bad = np.argwhere(lo_b > hi_b)
    if bad.size:
        where = tuple(bad[0])
        raise ValueError(MESSAGES["bound_order"].format(control=controls[where[-1]], lo=lo_b[where], hi=hi_b[where]))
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
