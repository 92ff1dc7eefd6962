"""Evaluators generated from one CasADi Function: NumPy, PyTorch (autograd), CasADi map, and C.

``import hocbf.backends`` never imports torch; ``evaluator(fn, "torch")`` does, on first use.
"""

from __future__ import annotations

import casadi as ca

from hocbf.backends.c_backend import compile_c, generate_c

__all__ = ["evaluator", "generate_c", "compile_c", "BACKENDS"]

BACKENDS = ("numpy", "torch", "casadi")


def evaluator(fn: ca.Function, backend: str = "numpy", shapes: dict[str, tuple[int, ...]] | None = None):
    """A batched evaluator of ``fn``: call ``ev(*inputs)`` with (B, numel) or (numel,) arrays.

    Parameters
    ----------
    fn : casadi.Function
        SX Function (an MX one is expanded) with dense inputs.
    backend : {"numpy", "torch", "casadi"}
        ``numpy`` and ``torch`` run Python code generated from ``fn``'s expression graph;
        ``casadi`` runs ``fn.map(B)``.
    shapes : dict, optional
        Per-instance output shapes by output name (default: () scalars, (r,) columns, (r, c) matrices).

    Returns
    -------
    callable
        Returns a dict ``{output name: array (B, ...)}``.
    """
    if backend == "numpy":
        from hocbf.backends.numpy_backend import NumpyFunction

        return NumpyFunction(fn, shapes)
    if backend == "torch":
        from hocbf.backends.torch_backend import TorchFunction

        return TorchFunction(fn, shapes)
    if backend == "casadi":
        from hocbf.backends.casadi_backend import CasadiMapFunction

        return CasadiMapFunction(fn, shapes)
    raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
