"""``BarrierLayer``: the differentiable BarrierNet QP as a ``torch.nn.Module`` (paper eq. 9-10)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import torch

from hocbf.errors import NameMismatchError, PenaltyError, ShapeError
from hocbf.nn.functional import BarrierOutput, barrier_qp
from hocbf.qp import INFEASIBLE_MODES, METHODS

__all__ = ["BarrierLayer", "RowEvaluator"]

RowEvaluator = Callable[[torch.Tensor, torch.Tensor], Mapping[str, torch.Tensor]]
"""``evaluator(x (B, n), theta (B, k)) -> {"A": (B, r, q), "c": (B, r), ...}`` with rows ``A u + c >= 0``."""


def _symbolic_penalty_names(constraints) -> tuple[str, ...]:
    """Names of the symbolic penalties of a ConstraintSet-like object (duck-typed, casadi not imported)."""
    names: list[str] = []
    for row in getattr(constraints, "constraints", ()):
        for p in getattr(row, "penalties", ()):
            name = getattr(p, "name", None)
            if callable(name) and name() not in names:
                names.append(name())
    return tuple(names)


class BarrierLayer(torch.nn.Module):
    """Differentiable CBF-QP layer: a reference control in, the closest safe control out.

    For each instance the layer evaluates the HOCBF rows ``A(x, theta) u + c(x, theta) >= 0`` with
    ``evaluator`` (where ``theta`` stacks the penalties ``p_i`` and the other parameters in the order of
    ``param_names``), then solves ``min 1/2 (u - u_ref)^T H (u - u_ref)`` subject to the rows and optional
    bounds with :func:`hocbf.nn.barrier_qp` (exact for up to three controls), and differentiates through the
    QP's KKT system with respect to ``x``, ``u_ref``, the penalties, the parameters and ``H``.

    Parameters
    ----------
    n_controls : int
        ``q``.
    n_rows : int
        ``r``, the number of rows the evaluator returns.
    evaluator : callable, optional
        ``evaluator(x (B, n), theta (B, k)) -> {"A": (B, r, q), "c": (B, r)}``, e.g.
        ``ConstraintSet.evaluator("torch")``. Without one, :meth:`forward` takes the rows as ``rows=(A, c)``.
    param_names : sequence of str
        Names of the columns of ``theta`` the evaluator expects.
    penalty_names : sequence of str
        The subset of ``param_names`` passed as ``penalties`` (positive by construction, see
        :func:`hocbf.nn.positive_penalty`); the others are passed as ``params``.
    n_states : int, optional
        ``n``; checked against ``x`` when given.
    H : torch.Tensor, optional, shape (q, q)
        Default QP weight (identity); a per-call ``H`` (B, q, q) overrides it (e.g. ``H(z)`` from a network).
    lo, hi : torch.Tensor, optional, shape (q,)
        Default control bounds (none: training usually drops them); per-call values override.
    method, infeasible, relax_weight
        As in :func:`hocbf.qp.solve_qp`; ``infeasible`` defaults to ``"relax"``.
    solve_dtype : torch.dtype, optional
        Evaluate the rows and solve in this dtype (e.g. ``torch.float64`` for a float32 network); ``u`` is
        returned in the dtype of ``u_ref``.
    check_penalties : bool
        Raise :class:`~hocbf.errors.PenaltyError` when a penalty is not strictly positive. This is the layer's own
        check, for custom evaluators; the evaluators of a :class:`hocbf.ConstraintSet` always check their
        penalties too (a non-positive penalty flips the safety condition), whatever this flag says.

    Shape:
        - x: ``(B, n)``
        - u_ref: ``(B, q)``
        - penalties: ``(B, len(penalty_names))``
        - params: mapping name -> ``(B,)`` or scalar, or a tensor ``(B, len(other_names))``
        - output ``u``: ``(B, q)``; diagnostics ``(B,)`` / ``(B, r)`` (see :class:`hocbf.nn.BarrierOutput`)

    Examples
    --------
    >>> layer = BarrierLayer.from_constraints(cs, penalty_names=["obs0_p1", "obs0_p2"])   # doctest: +SKIP
    >>> out = layer(x, u_ref, positive_penalty(head(z)), params={"obs0_s": s, "obs0_d": d})  # doctest: +SKIP
    >>> out.u.shape                                                                     # doctest: +SKIP
    torch.Size([64, 2])
    """

    def __init__(self, n_controls: int, n_rows: int, evaluator: RowEvaluator | None = None, *,
                 param_names: Sequence[str] = (), penalty_names: Sequence[str] = (), n_states: int | None = None,
                 H=None, lo=None, hi=None, method: str = "auto", infeasible: str = "relax",
                 relax_weight: float = 1e6, solve_dtype: torch.dtype | None = None, check_penalties: bool = True):
        super().__init__()
        if int(n_controls) < 1 or int(n_rows) < 0:
            raise ShapeError(f"n_controls must be >= 1 and n_rows >= 0, got {n_controls}, {n_rows}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if infeasible not in INFEASIBLE_MODES:
            raise ValueError(f"infeasible must be one of {INFEASIBLE_MODES}, got {infeasible!r}")
        if evaluator is not None and not callable(evaluator):
            raise TypeError(f"evaluator must be callable (x, theta) -> dict, got {type(evaluator).__name__}")
        param_names, penalty_names = tuple(param_names), tuple(penalty_names)
        if len(set(param_names)) != len(param_names):
            raise NameMismatchError(f"param_names has duplicates: {list(param_names)}")
        unknown = [p for p in penalty_names if p not in param_names]
        if unknown:
            raise NameMismatchError(f"penalty_names {unknown} are not in param_names {list(param_names)}")
        if evaluator is None and param_names:
            raise ValueError("param_names need an evaluator to consume them; pass evaluator=...")
        self.n_controls, self.n_rows, self.n_states = int(n_controls), int(n_rows), n_states
        self.evaluator = evaluator
        self.param_names, self.penalty_names = param_names, penalty_names
        self.other_names = tuple(p for p in param_names if p not in penalty_names)
        self.method, self.infeasible, self.relax_weight = method, infeasible, float(relax_weight)
        self.solve_dtype, self.check_penalties = solve_dtype, bool(check_penalties)
        q = self.n_controls
        # column of theta that each penalty / other parameter fills
        self.register_buffer("_penalty_cols", torch.tensor([param_names.index(p) for p in penalty_names],
                                                           dtype=torch.long), persistent=False)
        self.register_buffer("_other_cols", torch.tensor([param_names.index(p) for p in self.other_names],
                                                         dtype=torch.long), persistent=False)
        self.register_buffer("H", self._vector_or_matrix(H, (q, q), "H", torch.eye(q)))
        self.register_buffer("lo", self._vector_or_matrix(lo, (q,), "lo", None))
        self.register_buffer("hi", self._vector_or_matrix(hi, (q,), "hi", None))

    @staticmethod
    def _vector_or_matrix(value, shape, name, default):
        if value is None:
            return default
        t = torch.as_tensor(value, dtype=torch.get_default_dtype()).clone()
        if t.dim() == 0 and len(shape) == 1:
            t = t.expand(shape).clone()
        if tuple(t.shape) != shape:
            raise ShapeError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
        return t

    @classmethod
    def from_constraints(cls, constraints, penalty_names: Sequence[str] | None = None, **kwargs) -> BarrierLayer:
        """Build the layer from a :class:`hocbf.ConstraintSet` (or any object with its interface).

        Parameters
        ----------
        constraints : hocbf.ConstraintSet
            Needs ``n_states``, ``n_controls``, ``n_rows``, ``param_names`` and ``evaluator("torch")``.
        penalty_names : sequence of str, optional
            Parameters passed as ``penalties``; by default the symbolic penalties of the set's HOCBFs.
        **kwargs
            Other keywords of :class:`BarrierLayer`.
        """
        if penalty_names is None:
            penalty_names = _symbolic_penalty_names(constraints)
        return cls(constraints.n_controls, constraints.n_rows, constraints.evaluator("torch"),
                   param_names=constraints.param_names, penalty_names=penalty_names,
                   n_states=constraints.n_states, **kwargs)

    def _theta(self, B: int, penalties, params, like: torch.Tensor) -> torch.Tensor:
        k = len(self.param_names)
        theta = like.new_zeros(B, k)
        if self.penalty_names:
            if penalties is None:
                raise ValueError(f"penalties are required for {list(self.penalty_names)}")
            p = torch.as_tensor(penalties, dtype=like.dtype, device=like.device)
            p = p.unsqueeze(0).expand(B, -1) if p.dim() == 1 else p
            if p.shape != (B, len(self.penalty_names)):
                raise ShapeError(f"penalties must have shape ({B}, {len(self.penalty_names)}) for "
                                 f"{list(self.penalty_names)}, got {tuple(p.shape)}")
            if self.check_penalties and not bool((p > 0).all()):
                bad = [self.penalty_names[j] for j in (p <= 0).any(0).nonzero().flatten().tolist()]
                raise PenaltyError(f"penalties {bad} must be > 0 (a non-positive penalty flips the safety "
                                   "condition); build them with hocbf.nn.positive_penalty")
            theta = theta.index_copy(1, self._penalty_cols, p)
        elif penalties is not None:
            raise ValueError("this layer has no penalty_names, but penalties were given")
        if self.other_names:
            theta = theta.index_copy(1, self._other_cols, self._params(B, params, like))
        elif params is not None and len(params):
            raise ValueError("this layer has no parameters besides the penalties, but params were given")
        return theta

    def _params(self, B: int, params, like: torch.Tensor) -> torch.Tensor:
        names = self.other_names
        if params is None:
            raise ValueError(f"params are required for {list(names)}")
        if isinstance(params, Mapping):
            missing = [n for n in names if n not in params]
            extra = [n for n in params if n not in names]
            if missing or extra:
                raise NameMismatchError(f"params must name exactly {list(names)}; missing {missing}, unknown {extra}")
            cols = []
            for n in names:
                v = torch.as_tensor(params[n], dtype=like.dtype, device=like.device)
                if v.dim() > 1 or (v.dim() == 1 and v.shape[0] not in (1, B)):
                    raise ShapeError(f"params[{n!r}] must be a scalar or have shape ({B},), got {tuple(v.shape)}")
                cols.append(v.expand(B))
            return torch.stack(cols, 1)
        v = torch.as_tensor(params, dtype=like.dtype, device=like.device)
        v = v.unsqueeze(0).expand(B, -1) if v.dim() == 1 else v
        if v.shape != (B, len(names)):
            raise ShapeError(f"params must have shape ({B}, {len(names)}) for {list(names)}, got {tuple(v.shape)}")
        return v

    def rows(self, x: torch.Tensor, penalties=None, params=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Evaluate the rows ``A`` (B, r, q) and ``c`` (B, r) at ``x`` (B, n)."""
        if self.evaluator is None:
            raise ValueError("this layer has no evaluator; pass rows=(A, c) to forward")
        if not isinstance(x, torch.Tensor) or x.dim() != 2:
            raise ShapeError(f"x must be a tensor of shape (B, n), got {getattr(x, 'shape', type(x))}")
        if self.n_states is not None and x.shape[1] != self.n_states:
            raise ShapeError(f"x must have {self.n_states} columns (states), got {x.shape[1]}")
        B = x.shape[0]
        theta = self._theta(B, penalties, params, x)
        out = self.evaluator(x, theta)
        A, c = out["A"], out["c"]
        if A.shape != (B, self.n_rows, self.n_controls) or c.shape != (B, self.n_rows):
            raise ShapeError(f"the evaluator returned A {tuple(A.shape)} and c {tuple(c.shape)}; expected "
                             f"({B}, {self.n_rows}, {self.n_controls}) and ({B}, {self.n_rows})")
        return A, c

    def forward(self, x: torch.Tensor | None, u_ref: torch.Tensor, penalties=None, params=None, *,
                rows: tuple[torch.Tensor, torch.Tensor] | None = None, H=None, lo=None, hi=None) -> BarrierOutput:
        """Safe control for each instance.

        Parameters
        ----------
        x : torch.Tensor, shape (B, n)
            State estimate (ignored, may be ``None``, when ``rows`` is given).
        u_ref : torch.Tensor, shape (B, q)
            Reference control.
        penalties : torch.Tensor, shape (B, len(penalty_names)), optional
            Strictly positive class-K penalties.
        params : mapping or torch.Tensor, optional
            The other parameters (see the class docstring).
        rows : tuple of torch.Tensor, optional
            ``(A (B, r, q), c (B, r))`` for a layer without evaluator.
        H : torch.Tensor, optional, shape (q, q) or (B, q, q)
            Overrides the default weight.
        lo, hi : torch.Tensor, optional, shape (q,) or (B, q)
            Override the default bounds.

        Returns
        -------
        BarrierOutput
        """
        if not isinstance(u_ref, torch.Tensor) or u_ref.dim() != 2 or u_ref.shape[1] != self.n_controls:
            raise ShapeError(f"u_ref must have shape (B, {self.n_controls}), got {getattr(u_ref, 'shape', None)}")
        work = self.solve_dtype or u_ref.dtype
        if rows is None:
            if x is None:
                raise ValueError("x is required (or pass rows=(A, c))")
            if x.shape[0] != u_ref.shape[0]:
                raise ShapeError(f"x has batch {x.shape[0]} but u_ref has batch {u_ref.shape[0]}")
            A, c = self.rows(x.to(work), penalties, params)
        else:
            if self.evaluator is not None:
                raise ValueError("this layer evaluates its own rows; do not pass rows=")
            A, c = rows
            if A.shape[-2:] != (self.n_rows, self.n_controls):
                raise ShapeError(f"rows A must have shape (B, {self.n_rows}, {self.n_controls}), got {tuple(A.shape)}")
        H = self.H if H is None else H
        lo = self.lo if lo is None else lo
        hi = self.hi if hi is None else hi
        out = barrier_qp(u_ref.to(work), A.to(work), c.to(work), H=torch.as_tensor(H).to(work),
                         lo=None if lo is None else torch.as_tensor(lo).to(work),
                         hi=None if hi is None else torch.as_tensor(hi).to(work),
                         method=self.method, infeasible=self.infeasible, relax_weight=self.relax_weight)
        if out.u.dtype != u_ref.dtype:
            out = out._replace(u=out.u.to(u_ref.dtype), margins=out.margins.to(u_ref.dtype))
        return out

    def extra_repr(self) -> str:
        parts = [f"n_controls={self.n_controls}", f"n_rows={self.n_rows}"]
        if self.n_states is not None:
            parts.append(f"n_states={self.n_states}")
        if self.penalty_names:
            parts.append(f"penalties={list(self.penalty_names)}")
        if self.other_names:
            parts.append(f"params={list(self.other_names)}")
        parts.append(f"method={self.method!r}, infeasible={self.infeasible!r}")
        if self.lo is not None or self.hi is not None:
            parts.append("bounds=on")
        if self.solve_dtype is not None:
            parts.append(f"solve_dtype={self.solve_dtype}")
        return ", ".join(parts)
