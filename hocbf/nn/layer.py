"""``BarrierLayer``: the differentiable BarrierNet QP as a ``torch.nn.Module`` (paper eq. 9-10)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch

from hocbf import _validation as val
from hocbf._params import pack
from hocbf.errors import NameMismatchError, PenaltyError, ShapeError
from hocbf.nn.functional import (
    BarrierOutput,
    _check_finite,
    _checked_bounds,
    _deprecated_bounds,
    _linear,
    _solve,
    _weight,
)
from hocbf.qp import INFEASIBLE_MODES, METHODS
from hocbf.qp.solve import MESSAGES as QP_MESSAGES
from hocbf.qp.solve import RELAX_PENALTIES, RELAX_SIDES

__all__ = ["BarrierLayer", "RowEvaluator", "MESSAGES"]

RowEvaluator = Callable[[torch.Tensor, torch.Tensor], Mapping[str, torch.Tensor]]
"""``evaluator(x (B, n), theta (B, k)) -> {"A": (B, r, q), "c": (B, r), ...}`` with rows ``A u + c >= 0``; it may
also return the cost's terms at each state, ``"H"`` (B, q, q) and ``"F"`` (B, q)."""

MESSAGES = {
    "sizes": "n_controls must be >= 1 and n_rows >= 0, got {q}, {r}",
    "method": "method must be one of {choices}, got {got!r}",
    "infeasible": "infeasible must be one of {choices}, got {got!r}",
    "evaluator": "evaluator must be callable (x, theta) -> dict, got {got}",
    "duplicates": "param_names has duplicates: {names}",
    "penalty_names": "penalty_names {unknown} are not in param_names {names}",
    "param_shapes": "param_shapes has {got} shapes for the {k} param_names {names}; give one shape per name",
    "penalty_shape": "penalty_names {names} name vector or matrix parameters; a class-K penalty is a scalar",
    "no_evaluator_params": "param_names need an evaluator to consume them; pass evaluator=...",
    "control_names": "control_names must name the {q} controls once each, got {got}",
    "penalties_nonpositive": ("penalties {names} must be > 0 (a non-positive penalty flips the safety condition); "
                              "build them with hocbf.nn.positive_penalty"),
    "no_penalties": "this layer has no penalty_names, but penalties were given",
    "no_params": "this layer has no parameters besides the penalties, but params were given",
    "no_evaluator": "this layer has no evaluator; pass rows=(A, c) to forward",
    "x_shape": "x must be a tensor of shape (B, n), got {got}",
    "x_states": "x must have {n} columns (states), got {got}",
    "evaluated": "the evaluator returned A {A} and c {c}; expected ({B}, {r}, {q}) and ({B}, {r})",
    "u_ref": "u_ref must have shape (B, {q}), got {got}",
    "x_required": "x is required (or pass rows=(A, c))",
    "batch": "x has batch {x} but u_ref has batch {u}",
    "own_rows": "this layer evaluates its own rows; do not pass rows=",
    "rows_shape": "rows A must have shape (B, {r}, {q}), got {got}",
    "cost_shape": "the evaluator returned {name} of shape {got}; expected {expected}",
    "relax_rows": "relax_rows names {unknown} that are not rows of the constraint set {names}",
    "u_ref_required": (
        "u_ref is required: this layer's cost has no linear term F; pass u_ref, or build the layer with F (then the "
        "cost says it all and u_ref defaults to 0)"
    ),
}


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
    ``param_names``), then solves ``min 1/2 (u - u_ref)^T H (u - u_ref) + F^T u`` subject to the rows and optional
    bounds ``u_min <= u <= u_max`` with :func:`hocbf.nn.barrier_qp` (exact for up to three controls), and
    differentiates through the QP's KKT system with respect to ``x``, ``u_ref``, the penalties, the parameters,
    ``H`` and ``F``. The cost may depend on the state (``H(x, theta)``, ``F(x, theta)``: returned by the
    evaluator, see :meth:`from_constraints`); with a linear term ``u_ref`` may be omitted. Parameters are passed
    by name (or as an array ordered like their names), as to :class:`hocbf.SafetyFilter`; a NaN or inf input is
    refused with a message that names the argument.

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
        Names of the parameters whose entries make the columns of ``theta`` the evaluator expects.
    param_shapes : sequence of tuple of int, optional
        The shape of each parameter's value, ordered like ``param_names`` (default: all scalars); a vector or
        matrix parameter fills its entries of ``theta`` row-major (:attr:`hocbf.ConstraintSet.param_shapes`).
    penalty_names : sequence of str
        The subset of ``param_names`` passed as ``penalties`` (positive by construction, see
        :func:`hocbf.nn.positive_penalty`); the others are passed as ``params``.
    n_states : int, optional
        ``n``; checked against ``x`` when given.
    control_names : sequence of str, optional
        Names of the controls, used in messages (``u0``, ``u1``, ... by default; :meth:`from_constraints` takes
        the system's).
    H : array_like, optional, shape (q, q) or (q,)
        Default QP weight, symmetric positive definite (a diagonal when 1-D; identity by default); a per-call
        ``H`` of shape (B, q, q) overrides it (e.g. ``H(z)`` from a network).
    u_min, u_max : float or array_like, optional, shape (q,)
        Default control bounds (units of the controls; none by default: training usually drops them; ``-inf`` /
        ``+inf`` entries leave a side open); per-call values override.
    method, infeasible, relax_weight
        As in :func:`hocbf.qp.solve_qp`; ``infeasible`` defaults to ``"relax"``.
    relax_rows, relax_penalty, max_slack, relax_side
        The relaxation options of :func:`hocbf.qp.solve_qp`: the rows that give way (indices or a boolean mask of
        the ``n_rows`` rows; names with :meth:`from_constraints`), the ``"l2"`` or ``"l1"`` penalty, a bound of
        each slack, and whether the rows or the bounds give way. Every relaxed instance keeps its KKT gradient.
    solve_dtype : torch.dtype, optional
        Evaluate the rows and solve in this dtype (e.g. ``torch.float64`` for a float32 network); ``u`` is
        returned in the dtype of ``u_ref``.
    check_penalties : bool
        Raise :class:`~hocbf.errors.PenaltyError` when a penalty is not strictly positive. This is the layer's own
        check, for custom evaluators; the evaluators of a :class:`hocbf.ConstraintSet` always check their
        penalties too (a non-positive penalty flips the safety condition), whatever this flag says.
    lo, hi : array_like, optional
        Deprecated aliases of ``u_min`` and ``u_max`` (a :class:`DeprecationWarning`).

    Raises
    ------
    ShapeError, NameMismatchError
        Inconsistent sizes or names.
    NonFiniteInputError, NotPositiveDefiniteError, ValueError
        ``H`` or the bounds are refused by :mod:`hocbf._validation` (NaN, not positive definite,
        ``u_min > u_max``), or an unknown ``method`` / ``infeasible``.

    Shape:
        - x: ``(B, n)``
        - u_ref: ``(B, q)``
        - penalties: ``(B, len(penalty_names))``, or a mapping name -> ``(B,)`` or scalar
        - params: mapping name -> ``(B,)`` or scalar (``(B, *shape)`` or ``shape`` for a vector or matrix
          parameter), or a flat tensor ``(B, k)`` or ``(k,)`` ordered like :attr:`other_names`, each vector and
          matrix row-major
        - output ``u``: ``(B, q)``; diagnostics ``(B,)`` / ``(B, r)`` (see :class:`hocbf.nn.BarrierOutput`)

    Examples
    --------
    >>> layer = BarrierLayer.from_constraints(cs, penalty_names=["obs0_p1", "obs0_p2"])   # doctest: +SKIP
    >>> out = layer(x, u_ref, positive_penalty(head(z)), params={"obs0_s": s, "obs0_d": d})  # doctest: +SKIP
    >>> out.u.shape                                                                     # doctest: +SKIP
    torch.Size([64, 2])
    """

    def __init__(self, n_controls: int, n_rows: int, evaluator: RowEvaluator | None = None, *,
                 param_names: Sequence[str] = (), penalty_names: Sequence[str] = (),
                 param_shapes: Sequence[tuple[int, ...]] | None = None, n_states: int | None = None,
                 control_names: Sequence[str] | None = None, H=None, u_min=None, u_max=None, method: str = "auto",
                 infeasible: str = "relax", relax_weight: float = 1e6, solve_dtype: torch.dtype | None = None,
                 check_penalties: bool = True, relax_rows=None, relax_penalty: str = "l2", max_slack=None,
                 relax_side: str = "rows", lo=None, hi=None):
        super().__init__()
        u_min, u_max = _deprecated_bounds(u_min, u_max, lo, hi)
        if int(n_controls) < 1 or int(n_rows) < 0:
            raise ShapeError(MESSAGES["sizes"].format(q=n_controls, r=n_rows))
        if method not in METHODS:
            raise ValueError(MESSAGES["method"].format(choices=METHODS, got=method))
        if infeasible not in INFEASIBLE_MODES:
            raise ValueError(MESSAGES["infeasible"].format(choices=INFEASIBLE_MODES, got=infeasible))
        if relax_penalty not in RELAX_PENALTIES:
            raise ValueError(QP_MESSAGES["relax_penalty"].format(choices=RELAX_PENALTIES, got=relax_penalty))
        if relax_side not in RELAX_SIDES:
            raise ValueError(QP_MESSAGES["relax_side"].format(choices=RELAX_SIDES, got=relax_side))
        if evaluator is not None and not callable(evaluator):
            raise TypeError(MESSAGES["evaluator"].format(got=type(evaluator).__name__))
        param_names, penalty_names = tuple(param_names), tuple(penalty_names)
        if len(set(param_names)) != len(param_names):
            raise NameMismatchError(MESSAGES["duplicates"].format(names=list(param_names)))
        unknown = [p for p in penalty_names if p not in param_names]
        if unknown:
            raise NameMismatchError(MESSAGES["penalty_names"].format(unknown=unknown, names=list(param_names)))
        if evaluator is None and param_names:
            raise ValueError(MESSAGES["no_evaluator_params"])
        shapes = ((),) * len(param_names) if param_shapes is None else tuple(tuple(s) for s in param_shapes)
        if len(shapes) != len(param_names):
            raise ShapeError(MESSAGES["param_shapes"].format(got=len(shapes), k=len(param_names),
                                                             names=list(param_names)))
        q = int(n_controls)
        controls = tuple(f"u{j}" for j in range(q)) if control_names is None else tuple(control_names)
        if len(controls) != q or len(set(controls)) != q:
            raise NameMismatchError(MESSAGES["control_names"].format(q=q, got=list(controls)))
        self.n_controls, self.n_rows, self.n_states = q, int(n_rows), n_states
        self.control_names = controls
        self.evaluator = evaluator
        self.param_names, self.penalty_names = param_names, penalty_names
        self.other_names = tuple(p for p in param_names if p not in penalty_names)
        self.param_shapes = shapes
        shape_of = dict(zip(param_names, shapes))
        self._penalty_shapes = tuple(shape_of[p] for p in penalty_names)
        if any(self._penalty_shapes):
            raise ShapeError(MESSAGES["penalty_shape"].format(names=[p for p in penalty_names if shape_of[p]]))
        self._other_shapes = tuple(shape_of[p] for p in self.other_names)
        sizes = [int(np.prod(s)) for s in shapes]
        starts = dict(zip(param_names, np.cumsum([0] + sizes[:-1]).tolist()))
        self._k = sum(sizes)

        def columns(names):
            return [j for p in names for j in range(starts[p], starts[p] + sizes[param_names.index(p)])]
        self.method, self.infeasible, self.relax_weight = method, infeasible, float(relax_weight)
        self.relaxation = {"relax_rows": relax_rows, "relax_penalty": relax_penalty, "max_slack": max_slack,
                           "relax_side": relax_side}
        self.solve_dtype, self.check_penalties = solve_dtype, bool(check_penalties)
        # column of theta that each penalty / other parameter fills
        self.register_buffer("_penalty_cols", torch.tensor(columns(penalty_names), dtype=torch.long),
                             persistent=False)
        self.register_buffer("_other_cols", torch.tensor(columns(self.other_names), dtype=torch.long),
                             persistent=False)
        dtype = torch.get_default_dtype()
        self.register_buffer("H", torch.as_tensor(val.weight(H, q), dtype=dtype))
        lo_, hi_ = val.bounds(u_min, u_max, controls)
        self.register_buffer("u_min", None if np.isneginf(lo_).all() else torch.as_tensor(lo_, dtype=dtype))
        self.register_buffer("u_max", None if np.isposinf(hi_).all() else torch.as_tensor(hi_, dtype=dtype))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Read checkpoints written before the bounds were named ``u_min`` / ``u_max`` (buffers ``lo`` / ``hi``)."""
        for old, new in (("lo", "u_min"), ("hi", "u_max")):
            if prefix + old in state_dict and prefix + new not in state_dict:
                state_dict[prefix + new] = state_dict.pop(prefix + old)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @classmethod
    def from_constraints(cls, constraints, penalty_names: Sequence[str] | None = None, *, H=None, F=None,
                         cost_params=None, **kwargs) -> BarrierLayer:
        """Build the layer from a :class:`hocbf.ConstraintSet` (or any object with its interface).

        Parameters
        ----------
        constraints : hocbf.ConstraintSet
            Needs ``n_states``, ``n_controls``, ``n_rows``, ``param_names`` and ``evaluator("torch")``; its
            ``system.control_names``, when it has them, name the controls in messages.
        penalty_names : sequence of str, optional
            Parameters passed as ``penalties``; by default the symbolic penalties of the set's HOCBFs.
        H : array_like or casadi.SX, optional
            The weight, as for :class:`hocbf.SafetyFilter`: a constant, or a CasADi SX expression ``H(x, theta)``
            of the states and parameters (then evaluated with the rows at every call, differentiably; only its
            symmetric part is used, and a value that is not positive definite raises
            :class:`~hocbf.errors.NotPositiveDefiniteError` naming the instances).
        F : array_like or casadi.SX, shape (q,), optional
            Linear term ``F(x, theta)`` of the cost (a constant or an SX expression); with it ``u_ref`` may be
            omitted.
        cost_params : casadi.SX or sequence of casadi.SX, optional
            Scalar symbols of ``H`` and ``F`` besides the states and the set's parameters; appended to
            :attr:`param_names` (passed in ``params`` by name).
        **kwargs
            Other keywords of :class:`BarrierLayer`.

        Returns
        -------
        BarrierLayer
        """
        if penalty_names is None:
            penalty_names = _symbolic_penalty_names(constraints)
        kwargs.setdefault("control_names", getattr(getattr(constraints, "system", None), "control_names", None))
        given = kwargs.get("relax_rows")
        if given is not None and not isinstance(given, str) and all(isinstance(n, str) for n in given):
            rows = tuple(constraints.row_names)
            unknown = [n for n in given if n not in rows]
            if unknown:
                raise NameMismatchError(MESSAGES["relax_rows"].format(unknown=unknown, names=list(rows)))
            kwargs["relax_rows"] = [rows.index(n) for n in given]
        evaluator, names = constraints.evaluator("torch"), tuple(constraints.param_names)
        shapes = getattr(constraints, "param_shapes", None)
        if F is None and cost_params is None and not _is_expression(H):
            return cls(constraints.n_controls, constraints.n_rows, evaluator, param_names=names,
                       penalty_names=penalty_names, param_shapes=shapes, n_states=constraints.n_states, H=H,
                       **kwargs)
        from hocbf.filter import _cost_terms

        cost = _cost_terms(H, F, cost_params, constraints.system, constraints.theta)
        if cost.varies:
            evaluator = _RowsAndCost(evaluator, _cost_evaluator(constraints, cost), constraints.theta.numel())
        shapes = None if shapes is None else tuple(shapes) + ((),) * len(cost.names)
        return cls(constraints.n_controls, constraints.n_rows, evaluator, param_names=names + cost.names,
                   penalty_names=penalty_names, param_shapes=shapes, n_states=constraints.n_states, H=cost.H,
                   **kwargs)

    def _theta(self, B: int, penalties, params, like: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """``theta`` (B, k) ordered like :attr:`param_names`, and the packed inputs by argument name."""
        theta = like.new_zeros(B, self._k)
        inputs = {}
        if self.penalty_names:
            p = pack(penalties, self.penalty_names, "this layer", batch=B, like=like, arg="penalties",
                     shapes=self._penalty_shapes)
            inputs["penalties"] = (p, self.penalty_names)
            if self.check_penalties and not bool((p > 0).all()):
                _check_finite(inputs)
                bad = [self.penalty_names[j] for j in (p <= 0).any(0).nonzero().flatten().tolist()]
                raise PenaltyError(MESSAGES["penalties_nonpositive"].format(names=bad))
            theta = theta.index_copy(1, self._penalty_cols, p)
        elif penalties is not None:
            raise ValueError(MESSAGES["no_penalties"])
        if self.other_names:
            v = pack(params, self.other_names, "this layer", batch=B, like=like, shapes=self._other_shapes)
            inputs["params"] = (v, self.other_names)
            theta = theta.index_copy(1, self._other_cols, v)
        elif params is not None and len(params):
            raise ValueError(MESSAGES["no_params"])
        return theta, inputs

    def _evaluate(self, x, penalties, params, **inputs) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """The rows ``A`` (B, r, q), ``c`` (B, r) at ``x`` and the cost's terms the evaluator returns (``"H"``,
        ``"F"``), after checking that ``x``, the parameters and ``inputs`` (argument name -> (tensor (B, ...), column
        names)) are finite and that the rows and the cost's terms are too."""
        if self.evaluator is None:
            raise ValueError(MESSAGES["no_evaluator"])
        if not isinstance(x, torch.Tensor) or x.dim() != 2:
            raise ShapeError(MESSAGES["x_shape"].format(got=getattr(x, "shape", type(x))))
        if self.n_states is not None and x.shape[1] != self.n_states:
            raise ShapeError(MESSAGES["x_states"].format(n=self.n_states, got=x.shape[1]))
        B = x.shape[0]
        theta, packed = self._theta(B, penalties, params, x)
        _check_finite({"x": (x, ()), **packed, **inputs})
        out = self.evaluator(x, theta)
        A, c = out["A"], out["c"]
        if A.shape != (B, self.n_rows, self.n_controls) or c.shape != (B, self.n_rows):
            raise ShapeError(MESSAGES["evaluated"].format(A=tuple(A.shape), c=tuple(c.shape), B=B, r=self.n_rows,
                                                          q=self.n_controls))
        _check_finite({}, (A, c))
        q = self.n_controls
        cost = {name: out[name] for name in ("H", "F") if name in out}
        for name, shape in (("H", (B, q, q)), ("F", (B, q))):
            if name in cost and tuple(cost[name].shape) != shape:
                raise ShapeError(MESSAGES["cost_shape"].format(name=name, got=tuple(cost[name].shape),
                                                               expected=shape))
        _check_finite({f"{name}(x, theta)": (value, ()) for name, value in cost.items()})
        return A, c, cost

    def rows(self, x: torch.Tensor, penalties=None, params=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Evaluate the rows ``A u + c >= 0`` at a batch of states.

        Parameters
        ----------
        x : torch.Tensor, shape (B, n)
            States.
        penalties : torch.Tensor or mapping, optional, shape (B, len(penalty_names)) or (len(penalty_names),)
            Strictly positive class-K penalties, ordered like :attr:`penalty_names` (or a mapping by name).
        params : mapping or torch.Tensor, optional
            The other parameters (see the class docstring).

        Returns
        -------
        tuple of torch.Tensor
            ``A`` of shape (B, r, q) and ``c`` of shape (B, r).

        Raises
        ------
        NonFiniteInputError
            ``x``, ``penalties`` or ``params`` holds NaN or inf (the message names the argument, the instances and
            the parameters), or the rows do at finite inputs.
        """
        return self._evaluate(x, penalties, params)[:2]

    def forward(self, x: torch.Tensor | None, u_ref: torch.Tensor | None = None, penalties=None, params=None, *,
                rows: tuple[torch.Tensor, torch.Tensor] | None = None, H=None, F=None, u_min=None, u_max=None,
                lo=None, hi=None) -> BarrierOutput:
        """Safe control for each instance.

        Parameters
        ----------
        x : torch.Tensor, shape (B, n)
            State estimate (ignored, may be ``None``, when ``rows`` is given).
        u_ref : torch.Tensor, shape (B, q), optional
            Reference control; required unless the cost has a linear term ``F`` (then 0 by default).
        penalties : torch.Tensor or mapping, optional, shape (B, len(penalty_names)) or (len(penalty_names),)
            Strictly positive class-K penalties, ordered like :attr:`penalty_names` (or a mapping by name).
        params : mapping or torch.Tensor, optional
            The other parameters (see the class docstring).
        rows : tuple of torch.Tensor, optional
            ``(A (B, r, q), c (B, r))`` for a layer without evaluator.
        H : torch.Tensor, optional, shape (q, q) or (B, q, q)
            Overrides the weight (the default one, or the evaluator's ``H(x, theta)``).
        F : torch.Tensor, optional, shape (q,) or (B, q)
            Overrides the linear term (the evaluator's ``F(x, theta)``; none by default).
        u_min, u_max : torch.Tensor, optional, shape (q,) or (B, q)
            Override the default bounds (checked by :mod:`hocbf._validation`; tensors stay differentiable).
        lo, hi : torch.Tensor, optional
            Deprecated aliases of ``u_min`` and ``u_max`` (a :class:`DeprecationWarning`).

        Returns
        -------
        BarrierOutput

        Raises
        ------
        ValueError
            ``u_ref`` is missing and the cost has no linear term.
        NonFiniteInputError
            An input holds NaN or inf (the message names the argument), or the rows or the cost's terms do at
            finite inputs.
        NotPositiveDefiniteError
            The weight is not positive definite at some instances (the message names them).
        """
        u_min, u_max = _deprecated_bounds(u_min, u_max, lo, hi)
        q = self.n_controls
        if u_ref is not None and (not isinstance(u_ref, torch.Tensor) or u_ref.dim() != 2 or u_ref.shape[1] != q):
            raise ShapeError(MESSAGES["u_ref"].format(q=q, got=getattr(u_ref, "shape", None)))
        like = u_ref if u_ref is not None else x if rows is None else rows[0]
        work = self.solve_dtype or like.dtype
        named_u_ref = {} if u_ref is None else {"u_ref": (u_ref.to(work), self.control_names)}
        if rows is None:
            if x is None:
                raise ValueError(MESSAGES["x_required"])
            if u_ref is not None and x.shape[0] != u_ref.shape[0]:
                raise ShapeError(MESSAGES["batch"].format(x=x.shape[0], u=u_ref.shape[0]))
            A, c, cost = self._evaluate(x.to(work), penalties, params, **named_u_ref)
        else:
            if self.evaluator is not None:
                raise ValueError(MESSAGES["own_rows"])
            A, c = rows
            if A.shape[-2:] != (self.n_rows, q):
                raise ShapeError(MESSAGES["rows_shape"].format(r=self.n_rows, q=q, got=tuple(A.shape)))
            _check_finite({"A": (A, ()), "c": (c, ()), **named_u_ref})
            cost = {}
        A, c = A.to(work), c.to(work)
        H = _weight(cost.get("H", self.H) if H is None else H, q, A)
        F = _linear(cost.get("F") if F is None else F, q, A)
        if F is not None:
            _check_finite({"F": (F.reshape(-1, q), ())})
        if u_ref is None:
            if F is None:
                raise ValueError(MESSAGES["u_ref_required"])
            u_ref_w = A.new_zeros(A.shape[0], q)
        else:
            u_ref_w = named_u_ref["u_ref"][0]
        if u_min is None and u_max is None:
            u_min, u_max = self.u_min, self.u_max
        else:
            u_min, u_max = _checked_bounds(self.u_min if u_min is None else u_min,
                                           self.u_max if u_max is None else u_max, self.control_names)
        out = _solve(u_ref_w, A, c, H, F, None if u_min is None else torch.as_tensor(u_min).to(work),
                     None if u_max is None else torch.as_tensor(u_max).to(work), method=self.method,
                     infeasible=self.infeasible, relax_weight=self.relax_weight, **self.relaxation)
        if out.u.dtype != like.dtype:
            out = out._replace(u=out.u.to(like.dtype), margins=out.margins.to(like.dtype))
        return out

    def extra_repr(self) -> str:
        """The sizes, parameter names, solver options and whether bounds are set (printed by ``repr``)."""
        parts = [f"n_controls={self.n_controls}", f"n_rows={self.n_rows}"]
        if self.n_states is not None:
            parts.append(f"n_states={self.n_states}")
        if self.penalty_names:
            parts.append(f"penalties={list(self.penalty_names)}")
        if self.other_names:
            parts.append(f"params={list(self.other_names)}")
        parts.append(f"method={self.method!r}, infeasible={self.infeasible!r}")
        options = {k: v for k, v in self.relaxation.items()
                   if (v is not None if k in ("relax_rows", "max_slack") else v not in ("l2", "rows"))}
        if options:
            parts.append(", ".join(f"{k}={v!r}" for k, v in options.items()))
        if self.u_min is not None or self.u_max is not None:
            parts.append("bounds=on")
        if self.solve_dtype is not None:
            parts.append(f"solve_dtype={self.solve_dtype}")
        return ", ".join(parts)


def _is_expression(value) -> bool:
    """True for a CasADi object (an SX, MX or DM weight), which :func:`hocbf.filter._cost_terms` sorts out."""
    return type(value).__module__.split(".")[0] == "casadi"


def _cost_evaluator(constraints, cost):
    """The torch evaluator ``(x, theta) -> {"H": (B, q, q), "F": (B, q)}`` of the cost's state-dependent terms."""
    import casadi as ca

    from hocbf.backends import evaluator

    q = constraints.n_controls
    terms = {name: expr for name, expr in (("H", cost.H_sx), ("F", cost.F_sx)) if expr is not None}
    fn = ca.Function("barrier_layer_cost", [constraints.system.x, ca.vertcat(constraints.theta, cost.symbols)],
                     list(terms.values()), ["x", "theta"], list(terms))
    return evaluator(fn, "torch", shapes={name: (q, q) if name == "H" else (q,) for name in terms})


class _RowsAndCost:
    """An evaluator of the rows and of the cost: ``(x, theta) -> {"A", "c", ..., "H", "F"}``.

    The rows read the first ``n_theta`` columns of ``theta`` (the constraint set's parameters), the cost all of them
    (the cost's own parameters follow).
    """

    def __init__(self, rows, cost, n_theta: int):
        self._rows, self._cost, self._n_theta = rows, cost, n_theta

    def __call__(self, x, theta):
        out = dict(self._rows(x, theta[..., : self._n_theta]))
        out.update(self._cost(x, theta))
        return out
