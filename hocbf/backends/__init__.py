"""Evaluators generated from one CasADi Function: NumPy, PyTorch (autograd), CasADi map, and C.

``import hocbf.backends`` never imports torch; ``evaluator(fn, "torch")`` does, on first use.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import casadi as ca

from hocbf.backends.c_backend import compile_c, generate_c

__all__ = ["evaluator", "generate_c", "compile_c", "BACKENDS", "MESSAGES"]

BACKENDS = ("numpy", "torch", "casadi")

MESSAGES = {
    "backend": "unknown backend {got!r}; choose one of {choices}",
    "positive": "positive checks need row_names: pass the names of the rows the outputs hold",
}


def evaluator(fn: ca.Function, backend: str = "numpy", shapes: dict[str, tuple[int, ...]] | None = None,
              row_names: Sequence[str] | None = None,
              positive: Mapping[str, Sequence[tuple[int, str, str, str]]] | None = None):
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
    row_names : sequence of str, optional
        For an evaluator of constraint rows: the names of the rows, the first per-instance axis of every
        output. Then every call checks its outputs with one reduction and fails closed: a NaN or inf output
        raises :class:`~hocbf.errors.NonFiniteInputError` naming the non-finite input, or, when every input
        is finite, the rows (and batch entries) that came out NaN or inf. Without it, outputs are returned
        as computed.
    positive : mapping, optional
        Input name -> ``(index, name, what, why)`` entries that must be ``> 0`` (class-K penalties); a call
        with a non-positive one raises :class:`~hocbf.errors.PenaltyError` naming it. Used with ``row_names``.

    Returns
    -------
    callable
        Returns a dict ``{output name: array (B, ...)}``.

    Notes
    -----
    The checks cost one reduction per output per call; on a GPU that is one device synchronisation.
    """
    if positive and row_names is None:
        raise ValueError(MESSAGES["positive"])
    if backend == "numpy":
        from hocbf.backends.numpy_backend import NumpyFunction

        return NumpyFunction(fn, shapes, row_names, positive)
    if backend == "torch":
        from hocbf._extras import require

        require("torch", feature='evaluator("torch")')
        from hocbf.backends.torch_backend import TorchFunction

        return TorchFunction(fn, shapes, row_names, positive)
    if backend == "casadi":
        from hocbf.backends.casadi_backend import CasadiMapFunction

        return CasadiMapFunction(fn, shapes, row_names=row_names, positive=positive)
    raise ValueError(MESSAGES["backend"].format(got=backend, choices=BACKENDS))
