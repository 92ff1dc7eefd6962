"""Stacks of rows (HOCBFs, CLFs, feasibility constraints): ``A(x, theta) u + c(x, theta) >= 0``, ``A`` (rows, q)."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache, cached_property

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf import _validation as val
from hocbf._params import pack
from hocbf.errors import ShapeError
from hocbf.row import Row
from hocbf.system import ControlAffineSystem

__all__ = ["ConstraintSet", "MESSAGES"]

MESSAGES = {
    "empty": "a ConstraintSet needs at least one constraint",
    "type": "constraints must be rows (HOCBF, CLF, feasibility constraint: hocbf.row.Row), got {got}",
    "system": (
        "constraint {name!r} belongs to system {got!r}, not {expected!r}: all rows must be built on the same "
        "ControlAffineSystem object"
    ),
    "same_name": (
        "constraint {name!r} belongs to another system object also named {got!r}: all rows must be built on the same "
        "ControlAffineSystem object (give systems distinct names with name=... to tell them apart)"
    ),
}


class ConstraintSet(sym.Parametrised):
    """Rows of one system stacked into ``A u + c >= 0``.

    Parameters
    ----------
    constraints : sequence of Row
        Rows, in order (:class:`~hocbf.row.Row`: HOCBFs, CLFs, feasibility constraints). All must belong to the
        same system; parameters with the same name must be the same CasADi symbol (they are shared across rows).
    name : str

    Notes
    -----
    The generated Function ``constraints(x, theta) -> (A, c, b)`` is the one source for every
    backend (:meth:`evaluator`): ``A`` (rows, q), ``c`` (rows,), ``b`` (rows,) the rows' :attr:`~hocbf.row.Row.value`
    (barrier values for HOCBFs, ``V`` for CLFs). A relaxed row (a CLF) is stacked as it reads without its slack,
    ``A u + c``; :attr:`slack_weights` says which rows a QP relaxes.

    Examples
    --------
    >>> cs = ConstraintSet([lane_left, lane_right, obstacle])     # doctest: +SKIP
    >>> ev = cs.evaluator("torch")                                # doctest: +SKIP
    >>> out = ev(x, theta)   # x: (B, n), theta: (B, k) -> out["A"]: (B, 3, q)  # doctest: +SKIP
    """

    def __init__(self, constraints: Sequence[Row], name: str = "constraints"):
        rows = list(constraints)
        if not rows:
            raise ShapeError(MESSAGES["empty"])
        for r in rows:
            if not isinstance(r, Row):
                raise TypeError(MESSAGES["type"].format(got=type(r).__name__))
        system = rows[0].system
        for r in rows[1:]:
            if r.system is not system:
                key = "same_name" if r.system.name == system.name else "system"
                raise ValueError(MESSAGES[key].format(name=r.name, got=r.system.name, expected=system.name))
        sym.check_unique([r.name for r in rows], "constraint names")
        self._layout = sym.merge_params([p for r in rows for p in sym.as_params(list(r.param_symbols), r.label)],
                                        f"parameters of {name!r}")
        self._rows, self._system, self._name = tuple(rows), system, str(name)
        positive: dict[str, tuple[str, str]] = {}
        for r in rows:
            for key, label in r.positive_params.items():
                positive.setdefault(key, label)
        self._positive = positive

    @property
    def name(self) -> str:
        return self._name

    @property
    def system(self) -> ControlAffineSystem:
        return self._system

    @property
    def constraints(self) -> tuple[Row, ...]:
        return self._rows

    @property
    def slack_weights(self) -> tuple[float | None, ...]:
        """Per row, the weight of its QP slack (relaxed rows, CLFs) or None (hard rows)."""
        return tuple(r.slack_weight for r in self._rows)

    @property
    def row_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self._rows)

    @property
    def n_states(self) -> int:
        return self._system.n_states

    @property
    def n_controls(self) -> int:
        return self._system.n_controls

    @property
    def n_rows(self) -> int:
        return len(self._rows)

    @property
    def positive_params(self) -> dict[str, tuple[str, str]]:
        """Parameters that must be > 0 when evaluated (symbolic penalties, CLF rates): ``{name: (what, why)}``."""
        return dict(self._positive)

    @property
    def A(self) -> ca.SX:
        return ca.vertcat(*[r.A for r in self._rows])

    @property
    def c(self) -> ca.SX:
        return ca.vertcat(*[r.c for r in self._rows])

    @property
    def b(self) -> ca.SX:
        """The rows' values (barriers ``b``, CLF ``V``), shape (rows, 1)."""
        return ca.vertcat(*[r.value for r in self._rows])

    def __len__(self) -> int:
        return len(self._rows)

    def __repr__(self) -> str:
        return f"ConstraintSet({self._name!r}, rows={list(self.row_names)}, params={list(self.param_names)})"

    @cached_property
    def function(self) -> ca.Function:
        """CasADi Function ``(x (n,), theta (k,)) -> (A (rows, q), c (rows,), b (rows,))``."""
        return ca.Function(
            self._name, [self._system.x, self.theta], [self.A, self.c, self.b],
            ["x", "theta"], ["A", "c", "b"],
        )

    def params_vector(self, values) -> np.ndarray:
        """Parameter values as the flat ``theta`` of :attr:`function` and the evaluators: shape (k,) or (B, k).

        A mapping of torch tensors gives a tensor, differentiable with respect to them (the input of
        ``evaluator("torch")``).

        Parameters
        ----------
        values : None, mapping or array_like, shape (k,) or (B, k)
            By name (a value of the parameter's shape each, :attr:`param_shapes`, or a batch of them with a leading
            axis), or already flat, ordered like :attr:`param_names` with each vector and matrix row-major.
        """
        return pack(values, self._layout.names, f"constraint set {self._name!r}", shapes=self._layout.shapes)

    @cached_property
    def _out_shapes(self) -> dict[str, tuple[int, ...]]:
        rows = self.n_rows
        return {"A": (rows, self.n_controls), "c": (rows,), "b": (rows,)}

    @cached_property
    def _positive_checks(self) -> dict[str, tuple[tuple[int, str, str, str], ...]]:
        return {"theta": sym.positive_checks(self._positive, self._layout.names)}

    @cache  # noqa: B019 - one evaluator per backend, tied to this immutable set
    def evaluator(self, backend: str = "numpy"):
        """A batched evaluator of :attr:`function` for ``backend`` in {"numpy", "torch", "casadi"}.

        Call it as ``ev(x, theta)`` with ``x`` (B, n) or (n,) and ``theta`` (B, k) or (k,);
        it returns a dict with ``A`` (B, rows, q), ``c`` (B, rows), ``b`` (B, rows).

        Every call fails closed (one reduction over the outputs, one device synchronisation on a GPU):
        :class:`~hocbf.errors.NonFiniteInputError` when ``x`` or ``theta`` holds NaN or inf, or when a row
        comes out NaN or inf at finite inputs (the message names the rows and batch entries), and
        :class:`~hocbf.errors.PenaltyError` when an entry of :attr:`positive_params` is not ``> 0``.
        """
        from hocbf.backends import evaluator

        return evaluator(self.function, backend, self._out_shapes, self.row_names, self._positive_checks)

    @cached_property
    def _guard(self):
        from hocbf.backends._batched import RowGuard

        return RowGuard(self.function, self.row_names, list(self._out_shapes.values()), self._positive_checks)

    def evaluate(self, x, params=None) -> dict[str, np.ndarray]:
        """The rows at one state (CasADi).

        Parameters
        ----------
        x : array_like, shape (n,)
            One state; a batch (B, n) is refused (use :meth:`evaluator`).
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`.

        Returns
        -------
        dict
            ``A`` (rows, q), ``c`` (rows,), ``b`` (rows,).

        Raises
        ------
        ShapeError
            ``x`` or ``params`` is not one vector of the right length.
        NonFiniteInputError
            ``x`` or ``params`` holds NaN or inf, or a row evaluates to NaN or inf (the message names it).
        PenaltyError
            A symbolic penalty (:attr:`positive_params`) is not ``> 0``.
        """
        hint = val.MESSAGES["batch_hint"]
        x = val.one_vector(x, self.n_states, "x", self._system.state_names, hint)
        theta = val.one_vector(self.params_vector(params), self.theta.shape[0], "params",
                               self.param_entry_labels, hint)
        A, c, b = (np.asarray(v) for v in self.function(x, theta))
        out = {"A": A.reshape(self._out_shapes["A"]), "c": c.ravel(), "b": b.ravel()}
        self._guard([x, theta], list(out.values()), np.isfinite, batched=False)
        return out
