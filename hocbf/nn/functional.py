"""Stateless BarrierNet QP: ``u* = argmin 1/2 (u - u_ref)^T H (u - u_ref) + F^T u  s.t.  A u + c >= 0,
u_min <= u <= u_max`` (``F = 0`` unless given: then ``u_ref`` may be omitted and the cost is ``1/2 u^T H u + F^T u``).

The bounds speak the vocabulary of :class:`hocbf.SafetyFilter` (``u_min``, ``u_max``; ``lo`` and ``hi`` are
deprecated aliases) and are checked by :mod:`hocbf._validation`, like every other front end's.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import torch

from hocbf import _validation as val
from hocbf.errors import NonFiniteInputError, ShapeError
from hocbf.qp import solve_qp

__all__ = ["BarrierOutput", "barrier_qp", "MESSAGES"]

MESSAGES = {
    "u_ref": "u_ref must be a tensor of shape (q,) or (B, q), got {got}",
    "A_shape": "A must have shape (r, {q}) or (B, r, {q}) to match u_ref, got {shape}",
    "c_shape": "c must have shape ({r},) or (B, {r}) to match A, got {shape}",
    "H_shape": "H must have shape ({q}, {q}) or (B, {q}, {q}), got {shape}",
    "F_shape": "F must have shape ({q},) or (B, {q}), got {shape}",
    "u_ref_required": (
        "u_ref is required: the cost is 1/2 (u - u_ref)^T H (u - u_ref) without a linear term; pass u_ref, or a "
        "linear term F (then the cost says it all and u_ref defaults to 0)"
    ),
    "alias": "{old} is deprecated: pass {new} (the same bound, the name SafetyFilter uses)",
    "alias_both": "pass {new} or its deprecated alias {old}, not both",
    "rows_nonfinite": (
        "the rows A u + c >= 0 evaluate to NaN or inf at instances {where} although x, penalties and params are "
        "finite there: a state or parameter is outside a barrier's domain, and there is no control to return"
    ),
}


class BarrierOutput(NamedTuple):
    """Result of :func:`barrier_qp` / :class:`hocbf.nn.BarrierLayer` (batch ``B``, ``q`` controls, ``r`` rows).

    Attributes
    ----------
    u : torch.Tensor, shape (B, q)
        Safe control, differentiable with respect to everything it was computed from.
    status : torch.Tensor, shape (B,), int64
        :class:`hocbf.qp.Status` per instance.
    active : torch.Tensor, shape (B, r), bool
        Rows in the active set.
    multipliers : torch.Tensor, shape (B, r)
        Lagrange multipliers of the rows (``>= 0``).
    margins : torch.Tensor, shape (B, r)
        ``A u + c`` at the solution (``>= 0`` up to rounding when the instance is feasible); differentiable.
    slack : torch.Tensor, shape (B, r)
        Elastic slack of relaxed instances (zero elsewhere).
    """

    u: torch.Tensor
    status: torch.Tensor
    active: torch.Tensor
    multipliers: torch.Tensor
    margins: torch.Tensor
    slack: torch.Tensor


def barrier_qp(u_ref, A, c, H=None, u_min=None, u_max=None, *, F=None, method: str = "auto",
               infeasible: str = "relax", relax_weight: float = 1e6, solve_dtype: torch.dtype | None = None,
               relax_rows=None, relax_penalty: str = "l2", max_slack=None, relax_side: str = "rows", lo=None,
               hi=None) -> BarrierOutput:
    """Project a reference control onto the safe set of CBF rows ``A u + c >= 0`` (paper eq. 9-10).

    Solves ``min 1/2 u^T H u + (F - H u_ref)^T u`` with ``G = -A``, ``h = c`` via :func:`hocbf.qp.solve_qp`, with
    its implicit KKT gradient (with respect to ``H`` and ``F`` too).

    Parameters
    ----------
    u_ref : torch.Tensor or None, shape (B, q)
        Reference control (e.g. the network's head); None (0) when ``F`` is given.
    A : torch.Tensor, shape (B, r, q)
        Row coefficients ``L_g L_f^{m-1} b`` (or broadcast, shape (r, q)).
    c : torch.Tensor, shape (B, r)
        Row offsets (or shape (r,)).
    H : torch.Tensor, optional, shape (q, q) or (B, q, q)
        Positive definite weight; identity by default.
    u_min, u_max : torch.Tensor, optional, shape (q,) or (B, q)
        Control bounds (units of the controls; ``-inf`` / ``+inf`` entries leave a side open).
    F : torch.Tensor, optional, shape (q,) or (B, q)
        Linear term of the cost (e.g. ``-H u_nominal`` of a state-dependent nominal).
    method, infeasible, relax_weight, solve_dtype
        As in :func:`hocbf.qp.solve_qp`; here ``infeasible`` defaults to ``"relax"`` (training must not stop).
    relax_rows, relax_penalty, max_slack, relax_side
        The relaxation options of :func:`hocbf.qp.solve_qp` (``relax_rows`` indexes the rows of ``A``): which rows
        give way, the L1 or L2 penalty, bounded slack, or the bounds giving way instead; each relaxed instance
        keeps its KKT gradient.
    lo, hi : torch.Tensor, optional
        Deprecated aliases of ``u_min`` and ``u_max`` (a :class:`DeprecationWarning`).

    Returns
    -------
    BarrierOutput

    Raises
    ------
    ShapeError
        ``u_ref``, ``A``, ``c``, ``H``, ``F`` or a bound has the wrong shape.
    ValueError
        ``u_ref`` and ``F`` are both missing.
    NonFiniteInputError
        ``u_ref``, ``A``, ``c`` or ``F`` holds NaN or inf (the message names the argument and the instances), or a
        bound holds NaN.
    NotPositiveDefiniteError
        ``H`` is not positive definite (the message names the instances).
    ValueError
        ``u_min > u_max`` for some control.

    Examples
    --------
    >>> import torch
    >>> out = barrier_qp(torch.tensor([[1.0, 1.0]]), torch.tensor([[[-1.0, -1.0]]]), torch.tensor([[1.0]]))
    >>> out.u
    tensor([[0.5000, 0.5000]])
    """
    u_min, u_max = _deprecated_bounds(u_min, u_max, lo, hi)
    if u_ref is None:
        if F is None:
            raise ValueError(MESSAGES["u_ref_required"])
        F = F if isinstance(F, torch.Tensor) else torch.as_tensor(F, dtype=torch.get_default_dtype())
        u_ref = torch.zeros_like(F)
    if not isinstance(u_ref, torch.Tensor) or u_ref.dim() not in (1, 2):
        raise ShapeError(MESSAGES["u_ref"].format(got=getattr(u_ref, "shape", type(u_ref))))
    q = u_ref.shape[-1]
    A = torch.as_tensor(A, dtype=u_ref.dtype, device=u_ref.device)
    c = torch.as_tensor(c, dtype=u_ref.dtype, device=u_ref.device)
    if A.dim() not in (2, 3) or A.shape[-1] != q:
        raise ShapeError(MESSAGES["A_shape"].format(q=q, shape=tuple(A.shape)))
    r = A.shape[-2]
    if c.shape[-1:] != (r,):
        raise ShapeError(MESSAGES["c_shape"].format(r=r, shape=tuple(c.shape)))
    H, F = _weight(H, q, u_ref), _linear(F, q, u_ref)
    _check_finite({"u_ref": (u_ref.reshape(-1, q), ()), "A": (A.reshape(-1, r, q), ()), "c": (c.reshape(-1, r), ()),
                   **({} if F is None else {"F": (F.reshape(-1, q), ())})})
    u_min, u_max = _checked_bounds(u_min, u_max, tuple(f"u{j}" for j in range(q)))
    return _solve(u_ref, A, c, H, F, u_min, u_max, method=method, infeasible=infeasible, relax_weight=relax_weight,
                  solve_dtype=solve_dtype, relax_rows=relax_rows, relax_penalty=relax_penalty, max_slack=max_slack,
                  relax_side=relax_side)


def _deprecated_bounds(u_min, u_max, lo, hi, stacklevel: int = 3):
    """``(u_min, u_max)``, taking the deprecated aliases ``lo`` / ``hi`` with a :class:`DeprecationWarning`."""
    out = []
    for new, new_name, old, old_name in ((u_min, "u_min", lo, "lo"), (u_max, "u_max", hi, "hi")):
        if old is not None:
            if new is not None:
                raise TypeError(MESSAGES["alias_both"].format(new=new_name, old=old_name))
            warnings.warn(MESSAGES["alias"].format(old=old_name, new=new_name), DeprecationWarning,
                          stacklevel=stacklevel)
            new = old
        out.append(new)
    return tuple(out)


def _weight(H, q: int, like: torch.Tensor) -> torch.Tensor | None:
    """``H`` as a tensor like ``like`` (shape (q, q) or (B, q, q); None stays None: the identity)."""
    if H is None:
        return None
    H = torch.as_tensor(H, dtype=like.dtype, device=like.device)
    if H.dim() not in (2, 3) or H.shape[-2:] != (q, q):
        raise ShapeError(MESSAGES["H_shape"].format(q=q, shape=tuple(H.shape)))
    return H


def _linear(F, q: int, like: torch.Tensor) -> torch.Tensor | None:
    """``F`` as a tensor like ``like`` (shape (q,) or (B, q); None stays None: no linear term)."""
    if F is None:
        return None
    F = torch.as_tensor(F, dtype=like.dtype, device=like.device)
    if F.dim() not in (1, 2) or F.shape[-1] != q:
        raise ShapeError(MESSAGES["F_shape"].format(q=q, shape=tuple(F.shape)))
    return F


def _numpy(t) -> np.ndarray:
    return t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t, dtype=float)


def _checked_bounds(u_min, u_max, controls: Sequence[str]):
    """The bounds after :func:`hocbf._validation.bounds` (on a detached copy), as given; an open side is None.

    Tensors are returned unchanged (they stay differentiable); a side without any finite entry becomes None.
    """
    if u_min is None and u_max is None:
        return None, None
    lo, hi = val.bounds(None if u_min is None else _numpy(u_min), None if u_max is None else _numpy(u_max),
                        controls, batch=True)
    return (None if u_min is None or np.isneginf(lo).all() else u_min,
            None if u_max is None or np.isposinf(hi).all() else u_max)


def _check_finite(inputs: Mapping[str, tuple[torch.Tensor, Sequence[str]]],
                 rows: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
    """Raise :class:`~hocbf.errors.NonFiniteInputError` naming the argument (and instances) that hold NaN or inf.

    Parameters
    ----------
    inputs : mapping
        ``argument name -> (tensor of shape (B, ...), column names)``, checked in order.
    rows : tuple of torch.Tensor, optional
        ``(A, c)`` evaluated from the inputs: NaN or inf there at finite inputs is reported as the rows' own.

    One reduction when everything is finite.
    """
    tensors = [t for t, _ in inputs.values()] + list(rows or ())
    flags = [torch.isfinite(t).all() for t in tensors if t.numel()]
    if not flags or bool(torch.stack(flags).all()):
        return
    for name, (t, names) in inputs.items():
        val.batch_finite(_numpy(t), name, names)
    A, c = (_numpy(t) for t in rows)
    bad = ~(np.isfinite(A.reshape(A.shape[0], -1)).all(1) & np.isfinite(c.reshape(c.shape[0], -1)).all(1))
    raise NonFiniteInputError(MESSAGES["rows_nonfinite"].format(where=np.nonzero(bad)[0][:10].tolist()))


def _solve(u_ref, A, c, H, F, u_min, u_max, **options) -> BarrierOutput:
    """The QP on validated tensors: :func:`hocbf.qp.solve_qp` with ``G = -A``, ``h = c``, and the margins."""
    linear = -u_ref if H is None else -(H @ u_ref.unsqueeze(-1)).squeeze(-1)
    if F is not None:
        linear = linear + F
    res = solve_qp(H, linear, -A, c, lo=u_min, hi=u_max, **options)
    margins = (A @ res.u.unsqueeze(-1)).squeeze(-1) + c
    return BarrierOutput(res.u, res.status, res.active, res.multipliers, margins, res.slack)
