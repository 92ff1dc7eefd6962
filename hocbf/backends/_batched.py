"""Shared machinery of the generated batched evaluators (NumPy, PyTorch)."""

from __future__ import annotations

import casadi as ca

from hocbf.backends._pysource import NUMPY_NAMESPACE, generate_source, output_shapes
from hocbf.errors import ShapeError


class BatchedFunction:
    """Base of generated evaluators: validates shapes, transposes inputs, reshapes outputs.

    Subclasses provide ``_namespace`` (the array functions), ``_convert`` (inputs -> arrays of one
    dtype/device) and ``_transpose`` (a view with the last axis first).
    """

    _namespace: dict = {}

    def __init__(self, fn: ca.Function, shapes: dict[str, tuple[int, ...]] | None = None):
        if not isinstance(fn, ca.Function):
            raise TypeError(f"expected a casadi.Function, got {type(fn).__name__}")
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

    @property
    def function(self) -> ca.Function:
        """The CasADi Function this evaluator was generated from."""
        return self._fn

    def __call__(self, *inputs) -> dict:
        if len(inputs) != len(self._in_sizes):
            raise TypeError(
                f"{self._fn.name()} takes {len(self._in_sizes)} inputs {self.input_names}, got {len(inputs)}"
            )
        arrays = self._convert(inputs)
        batch: tuple[int, ...] = ()
        for name, size, a in zip(self.input_names, self._in_sizes, arrays):
            if a.ndim == 0 and size == 1:
                continue
            if a.ndim not in (1, 2) or a.shape[-1] != size:
                raise ShapeError(f"input {name!r} must have shape (B, {size}) or ({size},), got {tuple(a.shape)}")
            if a.ndim == 2:
                if batch and batch != (a.shape[0],):
                    raise ShapeError(f"input {name!r} has batch size {a.shape[0]}, others have {batch[0]}")
                batch = (a.shape[0],)
        arrays = [a.reshape(1) if a.ndim == 0 else a for a in arrays]
        outs = self._impl(batch, arrays[0], *[self._transpose(a) for a in arrays])
        return {
            name: out.reshape(batch + shape)
            for name, out, shape in zip(self.output_names, outs, self._out_shapes)
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._fn.name()!r}, inputs={self.input_names}, outputs={self.output_names})"


def _eliminate_common_subexpressions(fn: ca.Function) -> ca.Function:
    """The same Function with repeated subexpressions shared (``casadi.cse``): fewer array operations."""
    inputs = fn.sx_in()
    return ca.Function(fn.name(), inputs, ca.cse(fn.call(inputs)), fn.name_in(), fn.name_out())
