"""Private: the named-parameter packer, one for NumPy and torch.

Every front end takes its parameters either by name, ``{"obs0_s": ..., "obstacles": ...}`` (each value a number,
or an array of the parameter's shape for a vector or matrix parameter, with a leading axis of one value per state
for a batch), or as one flat array whose last axis is ordered like its ``param_names``, each vector and matrix
flattened row-major (C order); this module turns either form into that flat array (NumPy float64, or a torch
tensor when the values are tensors or a ``like`` tensor is given, differentiable with respect to them). The
messages of scalar parameters come from :data:`hocbf._validation.MESSAGES`, those of vector and matrix parameters
from :data:`MESSAGES`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence

import numpy as np

from hocbf._validation import MESSAGES as CHECKS
from hocbf.errors import NameMismatchError, ShapeError

__all__ = ["pack", "unpack", "layout", "MESSAGES"]

MESSAGES = {
    "value_shape": "{arg}[{name!r}] must have shape {shape}{batch} (the shape of that parameter), got shape {got}",
    "flat_shape": ("{arg} must have shape {expected}: the {k} entries of {layout} side by side, each vector or matrix "
                   "flattened row-major (numpy.ravel order); got shape {shape}"),
    "shapes": "{owner}: {count} parameter shapes given for the {names} parameters {names_list}",
}


def _torch_in(values, like):
    """The torch module when ``like`` or a value is a tensor (torch is then imported already), else None."""
    torch = sys.modules.get("torch")
    if torch is None:
        return None
    items = values.values() if isinstance(values, Mapping) else (values,)
    if isinstance(like, torch.Tensor) or any(isinstance(v, torch.Tensor) for v in items):
        return torch
    return None


def _expected(k: int, batch: int | None, single: bool) -> str:
    if single:
        return f"({k},)"
    if batch is not None:
        return f"({batch}, {k}) or ({k},)"
    return f"({k},) or (B, {k})"


def pack(values, names: Sequence[str], owner: str, *, batch: int | None = None, single: bool = False, like=None,
         arg: str = "params", shapes: Sequence[tuple[int, ...]] | None = None):
    """Parameter values as an array ordered like ``names``.

    Parameters
    ----------
    values : None, mapping or array_like
        A mapping ``name -> value`` must name every entry of ``names`` and nothing else; a value has the
        parameter's shape (a number for a scalar) or, for a batch, that shape after a leading axis of ``B``: (B,)
        for a scalar, (B, r, c) for an (r, c) matrix. An array (or tensor) is already flat and ordered like
        ``names`` on its last axis (each vector or matrix row-major): shape (k,) or (B, k). None is accepted only
        when ``names`` is empty.
    names : sequence of str
        The parameter names, in order.
    owner : str
        What the parameters belong to, named in messages (``"this filter"``, ``"barrier 'wall'"``).
    batch : int, optional
        Return shape (batch, k): numbers and (k,) arrays are repeated for every row.
    single : bool
        Return shape (k,) and refuse batches (one state).
    like : torch.Tensor, optional
        Return a tensor with its dtype and device.
    arg : str
        The argument's name in messages (``"params"``, ``"penalties"``, ``"param_lo"``).
    shapes : sequence of tuple of int, optional
        The shape of each parameter's value, ordered like ``names``: ``()`` (a scalar, the default for all),
        ``(n,)`` or ``(r, c)``; ``k`` is the total number of entries.

    Returns
    -------
    numpy.ndarray or torch.Tensor
        Shape (k,), (B, k), or (batch, k); float64 for NumPy. A tensor when ``like`` or a value is a tensor.

    Raises
    ------
    NameMismatchError
        ``values`` is None but parameters exist, or a mapping misses a name or names an unknown one.
    ShapeError
        An array of the wrong shape, or a mapping value that is neither of the parameter's shape nor a batch of it.
    """
    names = tuple(names)
    shapes = ((),) * len(names) if shapes is None else tuple(tuple(s) for s in shapes)
    if len(shapes) != len(names):
        raise ShapeError(MESSAGES["shapes"].format(owner=owner, count=len(shapes), names=len(names),
                                                   names_list=list(names)))
    k = sum(math.prod(s) for s in shapes)
    if like is None and type(values) is np.ndarray and values.dtype == np.float64 and (
            values.shape == (k,) if single else values.shape == (batch, k)):
        return values                                   # the per-call fast path of the filter: nothing to do
    torch = _torch_in(values, like)
    if values is None:
        if names:
            raise NameMismatchError(CHECKS["params_missing"].format(arg=arg, owner=owner, names=list(names)))
        shape = (0,) if batch is None else (batch, 0)
        if torch is None:
            return np.zeros(shape)
        return like.new_zeros(shape)
    if torch is None:
        def convert(v):
            return np.asarray(v, dtype=float)
    else:
        if not isinstance(like, torch.Tensor):          # the first tensor among the values decides
            items = values.values() if isinstance(values, Mapping) else (values,)
            like = next(v for v in items if isinstance(v, torch.Tensor))
        dtype = like.dtype if like.is_floating_point() else torch.get_default_dtype()
        device = like.device

        def convert(v):
            return torch.as_tensor(v, dtype=dtype, device=device)
    if isinstance(values, Mapping):
        unknown = sorted(set(values) - set(names))
        missing = [n for n in names if n not in values]
        if unknown or missing:
            raise NameMismatchError(CHECKS["params_names"].format(arg=arg, owner=owner, unknown=unknown,
                                                                  missing=missing, names=list(names)))
        cols = [convert(values[n]) for n in names]
        if all(s == () for s in shapes):
            return _stack(cols, names, batch, single, torch, arg)
        return _concatenate(cols, names, shapes, batch, single, torch, arg)
    arr = convert(values)
    shape = tuple(arr.shape)
    if batch is not None and shape == (k,):
        return arr.expand(batch, k) if torch is not None else np.broadcast_to(arr, (batch, k))
    if single:
        ok = shape == (k,)
    elif batch is not None:
        ok = shape == (batch, k)
    else:
        ok = len(shape) >= 1 and shape[-1] == k
    if not ok:
        expected = _expected(k, batch, single)
        if any(s != () for s in shapes):
            raise ShapeError(MESSAGES["flat_shape"].format(arg=arg, expected=expected, k=k,
                                                           layout=layout(names, shapes), shape=shape))
        raise ShapeError(CHECKS["params_shape"].format(arg=arg, expected=expected, names=list(names), shape=shape))
    return arr


def layout(names: Sequence[str], shapes: Sequence[tuple[int, ...]]) -> list[str]:
    """The parameters for messages: ``"r"`` for a scalar, ``"obstacles (3, 2)"`` for a vector or matrix.

    Parameters
    ----------
    names : sequence of str
        The parameter names, in order.
    shapes : sequence of tuple of int
        The shape of each parameter's value, ordered like ``names``.
    """
    return [n if tuple(s) == () else f"{n} {tuple(s)}" for n, s in zip(names, shapes)]


def unpack(theta: np.ndarray, names: Sequence[str], shapes: Sequence[tuple[int, ...]]) -> dict[str, np.ndarray]:
    """The inverse of :func:`pack` for one flat ``theta`` (k,): each parameter's value by name, of its shape.

    Parameters
    ----------
    theta : numpy.ndarray, shape (k,)
        Flat values ordered like ``names``, each vector and matrix row-major (already validated by :func:`pack`).
    names : sequence of str
        The parameter names, in order.
    shapes : sequence of tuple of int
        The shape of each parameter's value, ordered like ``names``.

    Returns
    -------
    dict
        ``name -> value``: a 0-d array for a scalar, an array of the parameter's shape otherwise (views of ``theta``).
    """
    out, start = {}, 0
    for name, shape in zip(names, shapes):
        size = math.prod(shape)
        out[name] = theta[start: start + size].reshape(shape)
        start += size
    return out


def _stack(cols: list, names: tuple[str, ...], batch: int | None, single: bool, torch, arg: str):
    """The mapping's values side by side: each a number or one value per row, ``B`` rows in all."""
    lengths = {}
    for name, col in zip(names, cols):
        shape = tuple(col.shape)
        if shape == ():
            continue
        if single or len(shape) != 1 or (batch is not None and shape[0] != batch):
            entry = "" if single else f" or have shape ({batch if batch is not None else 'B'},)"
            raise ShapeError(CHECKS["params_entry"].format(arg=arg, name=name, entry=entry, shape=shape))
        lengths.setdefault(shape[0], name)
    if len(lengths) > 1:
        first, second = sorted(lengths.items(), key=lambda item: names.index(item[1]))[:2]
        raise ShapeError(CHECKS["params_entry"].format(arg=arg, name=second[1], entry=f" or have shape ({first[0]},)",
                                                       shape=(second[0],)))
    rows = batch if batch is not None else next(iter(lengths), None)
    lead = () if rows is None else (rows,)
    if torch is None:
        out = np.empty(lead + (len(cols),))
        for j, col in enumerate(cols):
            out[..., j] = col
        return out
    if not cols:
        return torch.zeros(lead + (0,), dtype=torch.get_default_dtype())
    return torch.stack([col.expand(lead) for col in cols], dim=-1)


def _concatenate(cols: list, names: tuple[str, ...], shapes: tuple[tuple[int, ...], ...], batch: int | None,
                 single: bool, torch, arg: str):
    """The mapping's values flattened row-major and side by side: each of its parameter's shape, or a batch of it."""
    rows, first, flat = batch, None, []
    for name, col, shape in zip(names, cols, shapes):
        got = tuple(col.shape)
        size = math.prod(shape)
        if got == shape:
            flat.append((col.reshape(size), False))
            continue
        lead = got[:1]
        if single or got[1:] != shape or len(got) != len(shape) + 1 or (rows is not None and lead != (rows,)):
            if single:
                more = ""
            elif rows is not None:
                more = f" or {(rows,) + shape}" + (f" (the batch of {first!r})" if first else "")
            else:
                more = f" or {('B',) + shape}".replace("'", "")
            if shape == ():
                entry = "" if single else f" or have shape ({rows if rows is not None else 'B'},)"
                raise ShapeError(CHECKS["params_entry"].format(arg=arg, name=name, entry=entry, shape=got))
            raise ShapeError(MESSAGES["value_shape"].format(arg=arg, name=name, shape=shape, batch=more, got=got))
        rows, first = lead[0], first or name
        flat.append((col.reshape(rows, size), True))
    lead = () if rows is None else (rows,)
    if torch is None:
        parts = [np.broadcast_to(v, lead + v.shape[-1:]) if not batched else v for v, batched in flat]
        return np.concatenate(parts, axis=-1) if parts else np.zeros(lead + (0,))
    parts = [v.expand(lead + v.shape[-1:]) if not batched else v for v, batched in flat]
    return torch.cat(parts, dim=-1)
