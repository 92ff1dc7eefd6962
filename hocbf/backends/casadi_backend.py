"""Batched evaluation through CasADi's own ``Function.map`` (the reference backend)."""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from hocbf.backends._batched import PositiveChecks, RowGuard, batch_shape, check_count
from hocbf.backends._pysource import output_shapes

__all__ = ["CasadiMapFunction"]


class CasadiMapFunction:
    """Evaluate ``fn`` over a batch with ``fn.map(B)``; same call, checks and output shapes as the generated backends.

    Parameters
    ----------
    fn : casadi.Function
    shapes : dict, optional
        Per-instance output shapes by output name.
    parallelization : str
        ``Function.map`` parallelization (``"serial"``, ``"openmp"``, ``"thread"``).
    row_names, positive : optional
        Checks of an evaluator of constraint rows (see :class:`hocbf.backends._batched.RowGuard`).
    """

    def __init__(self, fn: ca.Function, shapes: dict[str, tuple[int, ...]] | None = None,
                 parallelization: str = "serial", row_names: Sequence[str] | None = None,
                 positive: PositiveChecks | None = None):
        self._fn, self._par = fn, parallelization
        self._maps: dict[int, ca.Function] = {}
        self.input_names, self.output_names = tuple(fn.name_in()), tuple(fn.name_out())
        self._in_sizes = [fn.numel_in(k) for k in range(fn.n_in())]
        self._out_shapes = output_shapes(fn, shapes)
        self._guard = None if row_names is None else RowGuard(fn, row_names, self._out_shapes, positive)

    @property
    def function(self) -> ca.Function:
        return self._fn

    def __call__(self, *inputs) -> dict:
        check_count(self._fn, inputs)
        arrays = [np.asarray(a, dtype=float) for a in inputs]
        batch = batch_shape(self.input_names, self._in_sizes, arrays)
        arrays = [a.reshape(1) if a.ndim == 0 else a for a in arrays]
        if not batch:
            outs = self._fn(*arrays)
            outs = outs if isinstance(outs, tuple) else (outs,)
            outs = [np.asarray(o).reshape(s) for o, s in zip(outs, self._out_shapes)]
        else:
            B = batch[0]
            if B not in self._maps:
                self._maps[B] = self._fn.map(B, self._par)
            cols = [a.T if a.ndim == 2 else np.repeat(a.reshape(-1, 1), B, axis=1) for a in arrays]
            outs = self._maps[B](*cols)
            outs = outs if isinstance(outs, tuple) else (outs,)
            outs = [_unstack(np.asarray(o), B, shape) for o, shape in zip(outs, self._out_shapes)]
        if self._guard is not None:
            self._guard(arrays, outs, np.isfinite, bool(batch))
        return dict(zip(self.output_names, outs))


def _unstack(arr: np.ndarray, B: int, shape: tuple[int, ...]) -> np.ndarray:
    """``(r, c * B)`` (the map's horizontal concatenation) -> ``(B,) + shape``."""
    r = arr.shape[0]
    return arr.reshape(r, B, arr.shape[1] // B).transpose(1, 0, 2).reshape((B,) + shape)
