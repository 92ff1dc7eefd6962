"""The BarrierNet layer: HOCBF rows from a ConstraintSet, solved as a batched differentiable QP."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import casadi as ca
import torch
from torch import nn

from hocbf.constraints import ConstraintSet
from hocbf.errors import NameMismatchError, NonFiniteInputError, PenaltyError, ShapeError
from hocbf.qp import solve_qp

__all__ = ["BarrierLayer", "LayerOutput", "barrier_qp", "positive_penalty"]


class LayerOutput(NamedTuple):
    """Output of :class:`BarrierLayer` for a batch of ``B`` states, ``r`` rows, ``q`` controls."""

    u: torch.Tensor        #: (B, q) safe control, differentiable
    status: torch.Tensor   #: (B,) :class:`hocbf.qp.Status` codes
    active: torch.Tensor   #: (B, r) rows in the active set
    margins: torch.Tensor  #: (B, r) ``A u + c`` (>= 0 where feasible)
    barriers: torch.Tensor  #: (B, r) barrier values ``b``


def positive_penalty(raw: torch.Tensor, low: float = 0.0, high: float = 4.0) -> torch.Tensor:
    """``low + (high - low) sigmoid(raw)``: penalties in ``(low, high)``, positive by construction (``low >= 0``)."""
    if not (0.0 <= low < high):
        raise ValueError(f"need 0 <= low < high, got low={low}, high={high}")
    return low + (high - low) * torch.sigmoid(raw)


def barrier_qp(rows, x: torch.Tensor, u_ref: torch.Tensor, theta: torch.Tensor, H=None, u_min=None, u_max=None,
               infeasible: str = "relax", solve_dtype: torch.dtype | None = torch.float64) -> LayerOutput:
    """Stateless BarrierNet QP: ``rows(x, theta)`` gives ``A`` (B, r, q), ``c``, ``b``; ``F = -H u_ref``.

    Parameters
    ----------
    rows : callable
        A torch evaluator, e.g. ``ConstraintSet.evaluator("torch")``.
    x : (B, n), u_ref : (B, q), theta : (B, k) tensors
    H : (q, q) or (B, q, q), optional
        Cost metric (default identity).
    u_min, u_max : (q,) or (B, q), optional
    infeasible : {"raise", "flag", "relax"}
        See :func:`hocbf.qp.solve_qp`.
    solve_dtype : torch.dtype, optional
        Internal solve precision (float64 by default, also for float32 networks).
    """
    out = rows(x, theta)
    A, c = out["A"], out["c"]
    F = -u_ref if H is None else -torch.einsum("...ij,...j->...i", H, u_ref)
    sol = solve_qp(H, F, -A, c, lo=u_min, hi=u_max, infeasible=infeasible, solve_dtype=solve_dtype)
    u = sol.u.to(u_ref.dtype)
    margins = torch.einsum("...ij,...j->...i", A, u) + c
    return LayerOutput(u, sol.status, sol.active[..., : A.shape[-2]], margins, out["b"])


class BarrierLayer(nn.Module):
    """BarrierNet layer built once from a :class:`~hocbf.ConstraintSet` (paper eq. 9-10).

    Parameters
    ----------
    constraints : ConstraintSet
        HOCBF rows; their symbolic penalties (dCBF) become the ``penalties`` input.
    u_min, u_max : sequence of float, optional
        Control bounds (deployment); leave out for training without bounds.
    H : (q, q) array, optional
        Cost metric (default identity).
    infeasible : {"raise", "flag", "relax"}
    solve_dtype : torch.dtype, optional

    Shape
    -----
    - x: ``(B, n)`` state estimate; u_ref: ``(B, q)``; penalties: ``(B, k_p)`` in the order of
      :attr:`penalty_names`, > 0; params: ``(B, k_o)`` in the order of :attr:`other_param_names` (or ``(k_o,)``).
    - output: :class:`LayerOutput` with ``u`` of shape ``(B, q)``.

    Examples
    --------
    >>> layer = BarrierLayer(driving_constraints(), u_min=[-7, -1], u_max=[7, 1])   # doctest: +SKIP
    >>> out = layer(x, u_ref, positive_penalty(net(z)), params)                     # doctest: +SKIP
    """

    def __init__(self, constraints: ConstraintSet, u_min=None, u_max=None, H=None, infeasible: str = "relax",
                 solve_dtype: torch.dtype | None = torch.float64):
        super().__init__()
        if not isinstance(constraints, ConstraintSet):
            raise TypeError(f"constraints must be a ConstraintSet, got {type(constraints).__name__}")
        self.constraints = constraints
        symbolic = {p.name() for row in constraints.constraints for p in row.penalties if isinstance(p, ca.SX)}
        self.penalty_names = tuple(n for n in constraints.param_names if n in symbolic)
        self.other_param_names = tuple(n for n in constraints.param_names if n not in symbolic)
        self._order = [(self.penalty_names + self.other_param_names).index(n) for n in constraints.param_names]
        self._rows = constraints.evaluator("torch")
        self.infeasible, self.solve_dtype = infeasible, solve_dtype
        q = constraints.n_controls
        for name, value in (("u_min", u_min), ("u_max", u_max)):
            self.register_buffer(name, None if value is None else _vector(value, q, name))
        if self.u_min is not None and self.u_max is not None and bool((self.u_min > self.u_max).any()):
            raise ValueError(f"u_min must not exceed u_max, got {self.u_min.tolist()} > {self.u_max.tolist()}")
        self.register_buffer("H", None if H is None else torch.as_tensor(H, dtype=torch.float64).reshape(q, q))

    def extra_repr(self) -> str:
        return (f"rows={list(self.constraints.row_names)}, penalties={list(self.penalty_names)}, "
                f"params={list(self.other_param_names)}, bounds={self.u_min is not None or self.u_max is not None}")

    def forward(self, x: torch.Tensor, u_ref: torch.Tensor, penalties: torch.Tensor | None = None,
                params: torch.Tensor | None = None) -> LayerOutput:
        n, q = self.constraints.n_states, self.constraints.n_controls
        if x.ndim != 2 or x.shape[1] != n:
            raise ShapeError(f"x must have shape (B, {n}) (states {list(self.constraints.system.state_names)}), "
                             f"got {tuple(x.shape)}")
        B = x.shape[0]
        if u_ref.shape != (B, q):
            raise ShapeError(f"u_ref must have shape ({B}, {q}), got {tuple(u_ref.shape)}")
        parts = [self._batched(penalties, self.penalty_names, "penalties", B, x)]
        parts.append(self._batched(params, self.other_param_names, "params", B, x))
        if parts[0].numel() and bool((parts[0] <= 0).any()):
            raise PenaltyError("penalties must be > 0 (a non-positive penalty flips the safety condition); "
                               "map network outputs through hocbf.nn.positive_penalty")
        for name, t in (("x", x), ("u_ref", u_ref), ("penalties", parts[0]), ("params", parts[1])):
            if not bool(torch.isfinite(t).all()):
                raise NonFiniteInputError(f"{name} contains NaN or infinity")
        theta = torch.cat(parts, -1)[:, self._order]
        H = None if self.H is None else self.H.to(u_ref)
        return barrier_qp(self._rows, x, u_ref, theta, H, self.u_min, self.u_max, self.infeasible, self.solve_dtype)

    @staticmethod
    def _batched(values, names: Sequence[str], what: str, B: int, like: torch.Tensor) -> torch.Tensor:
        if not names:
            if values is not None and values.numel():
                raise NameMismatchError(f"{what} given, but the constraints have none")
            return like.new_zeros(B, 0)
        if values is None:
            raise NameMismatchError(f"{what} required: {list(names)}")
        values = torch.as_tensor(values, dtype=like.dtype, device=like.device)
        if values.ndim == 1:
            values = values.expand(B, -1)
        if values.shape != (B, len(names)):
            raise ShapeError(f"{what} must have shape ({B}, {len(names)}) for {list(names)}, got {tuple(values.shape)}")
        return values


def _vector(value, q: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float64).reshape(-1)
    if t.numel() == 1:
        t = t.expand(q).clone()
    if t.shape != (q,):
        raise ShapeError(f"{name} must have {q} entries, got {t.numel()}")
    return t
