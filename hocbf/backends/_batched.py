"""Shared machinery of the batched evaluators: input shapes, and the checks of evaluators of constraint rows."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from hocbf import _validation as val
from hocbf.backends._pysource import NUMPY_NAMESPACE, generate_source, output_shapes
from hocbf.errors import NonFiniteInputError, ShapeError

MESSAGES = {
    "function": "expected a casadi.Function, got {got}",
    "n_inputs": "{fn} takes {count} inputs {names}, got {got}",
    "input_shape": "input {name!r} must have shape (B, {size}) or ({size},), got {shape}",
    "batch": "input {name!r} has batch size {got}, others have {expected}",
    "input_nonfinite": "input {name!r} of {fn!r} contains NaN or inf ({where})",
    "rows_nonfinite": (
        "rows {rows} of {fn!r} evaluate to NaN or inf ({where}) although every input is finite: the state or a "
        "parameter is outside a barrier's domain (a square root of a negative number, a division by zero, ...)"
    ),
    "row_names": "row_names has {got} names but output {name!r} of {fn!r} has {rows} rows per instance",
    "positive_input": "positive names input {name!r}, which {fn!r} does not have (inputs {names})",
}

PositiveChecks = Mapping[str, Sequence[tuple[int, str, str, str]]]


def check_count(fn: ca.Function, inputs: Sequence) -> None:
    """Raise ``TypeError`` unless ``inputs`` has one entry per input of ``fn``."""
    if len(inputs) != fn.n_in():
        raise TypeError(MESSAGES["n_inputs"].format(fn=fn.name(), count=fn.n_in(), names=tuple(fn.name_in()),
                                                    got=len(inputs)))


def batch_shape(names: Sequence[str], sizes: Sequence[int], arrays: Sequence) -> tuple[int, ...]:
    """The common batch shape ``()`` or ``(B,)`` of ``arrays``, each (B, size) or (size,) (or 0-d for size 1)."""
    batch: tuple[int, ...] = ()
    for name, size, a in zip(names, sizes, arrays):
        if a.ndim == 0 and size == 1:
            continue
        if a.ndim not in (1, 2) or a.shape[-1] != size:
            raise ShapeError(MESSAGES["input_shape"].format(name=name, size=size, shape=tuple(a.shape)))
        if a.ndim == 2:
            if batch and batch != (a.shape[0],):
                raise ShapeError(MESSAGES["batch"].format(name=name, got=a.shape[0], expected=batch[0]))
            batch = (a.shape[0],)
    return batch


class RowGuard:
    """Fail-closed checks of an evaluator whose outputs are constraint rows (first per-instance axis).

    After an evaluation, one reduction decides whether every output is finite and every positive input
    entry (a class-K penalty) is ``> 0``; only when not does it find the culprit and raise:
    :class:`~hocbf.errors.NonFiniteInputError` naming a non-finite input, :class:`~hocbf.errors.PenaltyError`
    naming a non-positive penalty, or :class:`~hocbf.errors.NonFiniteInputError` naming the rows that came out
    NaN or inf from finite inputs.

    Parameters
    ----------
    fn : casadi.Function
        The evaluated Function.
    row_names : sequence of str
        Names of the rows: the first per-instance axis of every output.
    out_shapes : sequence of tuple of int
        Per-instance output shapes.
    positive : mapping, optional
        Input name -> ``(index, name, what, why)`` entries that must be ``> 0`` (see ``_symbols.positive_checks``).
    """

    def __init__(self, fn: ca.Function, row_names: Sequence[str], out_shapes: Sequence[tuple[int, ...]],
                 positive: PositiveChecks | None = None):
        self._fn_name, self._rows = fn.name(), tuple(row_names)
        self._input_names = tuple(fn.name_in())
        for k, shape in enumerate(out_shapes):
            if not shape or shape[0] != len(self._rows):
                raise ShapeError(MESSAGES["row_names"].format(got=len(self._rows), name=fn.name_out(k), fn=fn.name(),
                                                              rows=shape[0] if shape else 1))
        self._positive = []
        for name, checks in (positive or {}).items():
            if name not in self._input_names:
                raise ShapeError(MESSAGES["positive_input"].format(name=name, fn=fn.name(), names=self._input_names))
            if checks:
                self._positive.append((self._input_names.index(name), tuple(checks), [c[0] for c in checks]))

    def __call__(self, inputs: Sequence, outputs: Sequence, isfinite: Callable, batched: bool) -> None:
        """Raise unless every output is finite and every positive entry of ``inputs`` is ``> 0``."""
        ok = None
        for out in outputs:
            flag = isfinite(out).all()
            ok = flag if ok is None else ok & flag
        for j, _, idx in self._positive:
            flag = (inputs[j][..., idx] > 0).all()
            ok = flag if ok is None else ok & flag
        if ok is None or bool(ok):
            return
        self._diagnose([_numpy(a) for a in inputs], [_numpy(o) for o in outputs], batched)

    def _diagnose(self, inputs: list[np.ndarray], outputs: list[np.ndarray], batched: bool) -> None:
        for name, a in zip(self._input_names, inputs):
            bad = ~np.isfinite(a)
            if bad.any():
                raise NonFiniteInputError(MESSAGES["input_nonfinite"].format(name=name, fn=self._fn_name,
                                                                             where=_where(bad, batched)))
        for j, checks, _ in self._positive:
            val.positive(inputs[j], checks)
        bad_rows, where = np.zeros(len(self._rows), dtype=bool), None
        for out in outputs:
            bad = ~np.isfinite(out)
            per_row = bad.reshape(bad.shape[: int(batched) + 1] + (-1,)).any(-1)     # (B, rows) or (rows,)
            bad_rows |= per_row.any(0) if batched else per_row
            if where is None and bad.any():
                where = _where(per_row.any(-1), batched) if batched else "at " + ", ".join(
                    f"{n}={np.array2string(a, precision=6)}" for n, a in zip(self._input_names, inputs))
        names = [n for n, b in zip(self._rows, bad_rows) if b]
        raise NonFiniteInputError(MESSAGES["rows_nonfinite"].format(rows=names, fn=self._fn_name, where=where))


def _numpy(a) -> np.ndarray:
    if isinstance(a, np.ndarray):
        return a
    if hasattr(a, "detach"):                     # a torch tensor: only reached on the error path
        return a.detach().cpu().double().numpy()
    return np.asarray(a, dtype=float)


def _where(bad: np.ndarray, batched: bool) -> str:
    if batched:
        rows = np.nonzero(bad.reshape(bad.shape[0], -1).any(-1))[0]
        return f"batch entries {rows[:10].tolist()}{' ...' if rows.size > 10 else ''}"
    return f"entries {np.nonzero(bad.ravel())[0].tolist()}"


class BatchedFunction:
    """Base of generated evaluators: validates shapes, transposes inputs, reshapes outputs.

    Subclasses provide ``_namespace`` (the array functions), ``_convert`` (inputs -> arrays of one
    dtype/device), ``_transpose`` (a view with the last axis first) and ``_isfinite``.
    """

    _namespace: dict = {}

    def __init__(self, fn: ca.Function, shapes: dict[str, tuple[int, ...]] | None = None,
                 row_names: Sequence[str] | None = None, positive: PositiveChecks | None = None):
        if not isinstance(fn, ca.Function):
            raise TypeError(MESSAGES["function"].format(got=type(fn).__name__))
        if not fn.is_a("SXFunction"):
            fn = fn.expand()
        self._fn = fn
        self.source = generate_source(_eliminate_common_subexpressions(fn), NUMPY_NAMESPACE)
        scope = dict(self._namespace)
        exec(compile(self.source, f"<hocbf generated {fn.name()}>", "exec"), scope)  # noqa: S102
        self._impl = scope["generated"]
        self._in_sizes = [fn.numel_in(k) for k in range(fn.n_in())]
        self.input_names = tuple(fn.name_in())
        self.output_names = tuple(fn.name_out())
        self._out_shapes = output_shapes(fn, shapes)
        self._guard = None if row_names is None else RowGuard(fn, row_names, self._out_shapes, positive)

    @property
    def function(self) -> ca.Function:
        """The CasADi Function this evaluator was generated from."""
        return self._fn

    def __call__(self, *inputs) -> dict:
        check_count(self._fn, inputs)
        arrays = self._convert(inputs)
        batch = batch_shape(self.input_names, self._in_sizes, arrays)
        arrays = [a.reshape(1) if a.ndim == 0 else a for a in arrays]
        outs = self._impl(batch, arrays[0], *[self._transpose(a) for a in arrays])
        outs = [out.reshape(batch + shape) for out, shape in zip(outs, self._out_shapes)]
        if self._guard is not None:
            self._guard(arrays, outs, self._isfinite, bool(batch))
        return dict(zip(self.output_names, outs))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._fn.name()!r}, inputs={self.input_names}, outputs={self.output_names})"


def _eliminate_common_subexpressions(fn: ca.Function) -> ca.Function:
    """The same Function with repeated subexpressions shared (``casadi.cse``): fewer array operations."""
    inputs = fn.sx_in()
    return ca.Function(fn.name(), inputs, ca.cse(fn.call(inputs)), fn.name_in(), fn.name_out())
