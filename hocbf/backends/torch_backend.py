"""Batched PyTorch evaluation (with autograd) of a CasADi SX Function, generated from its graph.

The generated code follows the dtype and device of the first input, so the same evaluator runs in
float32/float64 on CPU or GPU, and differentiates with ``torch.autograd``.
"""

from __future__ import annotations

import torch

from hocbf.backends._batched import BatchedFunction

__all__ = ["TorchFunction"]


def _as_tensor(a, like):
    return a if isinstance(a, torch.Tensor) else torch.as_tensor(a, dtype=like.dtype, device=like.device)


def _binary(op):
    def fn(a, b):
        like = a if isinstance(a, torch.Tensor) else b
        return op(_as_tensor(a, like), _as_tensor(b, like))

    return fn


def _stack(items, shape):
    if len(items) == 1:
        return items[0].expand(shape).unsqueeze(-1)
    return torch.stack([item.expand(shape) for item in items], dim=-1)


def _full(value, shape, like):
    return torch.full(shape, value, dtype=like.dtype, device=like.device)


_NAMESPACE = {
    "sqrt": torch.sqrt, "exp": torch.exp, "log": torch.log, "sin": torch.sin, "cos": torch.cos,
    "tan": torch.tan, "asin": torch.asin, "acos": torch.acos, "atan": torch.atan, "sinh": torch.sinh,
    "cosh": torch.cosh, "tanh": torch.tanh, "asinh": torch.asinh, "acosh": torch.acosh,
    "atanh": torch.atanh, "fabs": torch.abs, "sign": torch.sign, "floor": torch.floor, "ceil": torch.ceil,
    "erf": torch.erf, "expm1": torch.expm1, "log1p": torch.log1p,
    "pow": torch.pow, "atan2": _binary(torch.atan2), "fmin": _binary(torch.minimum),
    "fmax": _binary(torch.maximum), "hypot": _binary(torch.hypot), "copysign": _binary(torch.copysign),
    "fmod": _binary(torch.fmod),
    "lt": lambda a, b: (a < b) * 1.0, "le": lambda a, b: (a <= b) * 1.0,
    "eq": lambda a, b: (a == b) * 1.0, "ne": lambda a, b: (a != b) * 1.0,
    "logical_not": lambda a: (a == 0) * 1.0,
    "logical_and": lambda a, b: ((a != 0) & (b != 0)) * 1.0,
    "logical_or": lambda a, b: ((a != 0) | (b != 0)) * 1.0,
    "if_else_zero": lambda c, a: torch.where(c != 0, a, torch.zeros_like(a) if isinstance(a, torch.Tensor) else 0.0),
    "stack": _stack, "full": _full,
}


class TorchFunction(BatchedFunction):
    """Evaluate ``fn`` on torch tensors with a leading batch dimension, differentiably.

    ``TorchFunction(fn)(x, theta)`` with ``x`` (B, n) or (n,), ``theta`` (B, k) or (k,) returns a dict
    of tensors shaped (B, ...). Every input is cast to the dtype and device of the first one.

    Parameters
    ----------
    fn : casadi.Function
        The Function to translate to torch operations.
    shapes : dict of str to tuple of int, optional
        Output name -> per-instance shape of that output (flat outputs reshaped to it).
    row_names : sequence of str, optional
        Names of the rows, used in the message when an output is NaN or inf.
    positive : dict, optional
        Input name -> ``(index, name, what, why)`` entries that must be ``> 0``
        (see ``hocbf._symbols.positive_checks``).
    """

    _namespace = _NAMESPACE

    def _convert(self, inputs):
        first = inputs[0]
        like = first if isinstance(first, torch.Tensor) else torch.as_tensor(first, dtype=torch.float64)
        if not like.is_floating_point():
            like = like.to(torch.get_default_dtype())
        return [like] + [
            torch.as_tensor(a).to(dtype=like.dtype, device=like.device) for a in inputs[1:]
        ]

    @staticmethod
    def _transpose(a):
        return a.movedim(-1, 0)

    _isfinite = staticmethod(torch.isfinite)
