"""Batched evaluation through CasADi's own ``Function.map`` (the reference backend)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from hocbf.backends._pysource import output_shapes

__all__ = ["CasadiMapFunction"]


class CasadiMapFunction:
    """Evaluate ``fn`` over a batch with ``fn.map(B)``; same call and output shapes as the generated backends."""

    def __init__(self, fn: ca.Function, shapes: dict[str, tuple[int, ...]] | None = None,
                 parallelization: str = "serial"):
        self._fn, self._par = fn, parallelization
        self._maps: dict[int, ca.Function] = {}
        self.input_names, self.output_names = tuple(fn.name_in()), tuple(fn.name_out())
        self._out_shapes = output_shapes(fn, shapes)

    @property
    def function(self) -> ca.Function:
        return self._fn

    def __call__(self, *inputs) -> dict:
        arrays = [np.asarray(a, dtype=float) for a in inputs]
        batched = [a.shape[0] for a in arrays if a.ndim == 2]
        B = batched[0] if batched else None
        if B is None:
            outs = self._fn(*arrays)
            outs = outs if isinstance(outs, tuple) else (outs,)
            return {n: np.asarray(o).reshape(s) for n, o, s in zip(self.output_names, outs, self._out_shapes)}
        if B not in self._maps:
            self._maps[B] = self._fn.map(B, self._par)
        cols = [a.T if a.ndim == 2 else np.repeat(a.reshape(-1, 1), B, axis=1) for a in arrays]
        outs = self._maps[B](*cols)
        outs = outs if isinstance(outs, tuple) else (outs,)
        result = {}
        for name, out, shape in zip(self.output_names, outs, self._out_shapes):
            arr = np.asarray(out)                                   # (r, c * B)
            r = arr.shape[0]
            c = arr.shape[1] // B
            result[name] = arr.reshape(r, B, c).transpose(1, 0, 2).reshape((B,) + shape)
        return result
