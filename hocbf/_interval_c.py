"""Private: the interval evaluator of :mod:`hocbf.interval` compiled from ``interval_kernel.c`` (ctypes).

The kernel replays a program box by box with the operations, order and outward widening of the NumPy
evaluator, so both give the same enclosures (bit for bit on ``+ - * /``, ``sqrt``, ``x^2`` and the exact
operations; the elementary functions come from the C library instead of NumPy, both within the documented
:data:`hocbf.interval.ELEMENTARY_ULPS`). Programs with an operation the kernel lacks (powers, comparisons and
logic, ``if_else``, ``floor``/``ceil``, ``atan2``, ``hypot``, ``asin``/``acos``, ``cosh``, ``acosh``,
``atanh``) use the NumPy evaluator. The library is built on first use with the project's verified cached builder
(:func:`hocbf._compiled.build_library`); when it cannot be built, one :class:`~hocbf.errors.CompileWarning` says
so and the NumPy evaluator runs. ``HOCBF_INTERVAL_KERNEL=numpy`` in the environment switches the kernel off.

The same library sums intervals times numbers (:func:`scaled_total`, behind :func:`hocbf.interval.scaled_total`)
with the NumPy version's terms, order and widening.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["Program", "compile_program", "available", "scaled_total", "MESSAGES"]

MESSAGES = {"status": "the compiled interval evaluator failed with status {status} (1: out of memory, 2: an opcode "
                      "it does not know); set HOCBF_INTERVAL_KERNEL=numpy to use the NumPy evaluator"}

_SOURCE = Path(__file__).with_name("interval_kernel.c")
_P = ctypes.c_void_p
_I = ctypes.c_int64
#: CasADi operation -> kernel opcode (the enum of interval_kernel.c, in order)
_CODES = {op: k for k, op in enumerate([
    ca.OP_CONST, ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_NEG, ca.OP_TWICE, ca.OP_SQ, ca.OP_SQRT, ca.OP_EXP, ca.OP_LOG,
    ca.OP_LOG1P, ca.OP_SIN, ca.OP_COS, ca.OP_TAN, ca.OP_ATAN, ca.OP_TANH, ca.OP_SINH, ca.OP_ASINH, ca.OP_EXPM1,
    ca.OP_FABS, ca.OP_SIGN, ca.OP_INV, ca.OP_ASSIGN, ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_FMIN,
    ca.OP_FMAX])}


@lru_cache(maxsize=1)
def _functions():
    """``(run, scaled_total)`` of the loaded kernel, or None (one warning) when it cannot be built, or switched
    off."""
    from hocbf._compiled import load_kernel

    return load_kernel(_SOURCE, "hocbf_interval", "HOCBF_INTERVAL_KERNEL",
                       {"hocbf_interval_run": [_I, _I, _P, _P, _I, _I, _P, _P, _I, _P, _P, ctypes.c_int, ctypes.c_int,
                                               _P, _I, _P, _P, _P],
                        "hocbf_interval_scaled_total": [_I, _P, _P, _P, _P, _P, _P, _P, _P, _P]},
                       purpose="the compiled interval evaluator", fallback="the NumPy interval evaluator")


def _kernel():
    """The loaded program evaluator, or None (see :func:`_functions`)."""
    functions = _functions()
    return None if functions is None else functions[0]


def _ptr(array: np.ndarray) -> int:
    """The address of a C-contiguous array's data."""
    return array.ctypes.data


def available() -> bool:
    """Whether the compiled kernel is loaded (building it on the first call)."""
    return _kernel() is not None


class Program:
    """An :class:`hocbf.interval.IntervalFunction` program in the kernel's encoding.

    Parameters
    ----------
    code : numpy.ndarray, shape (n_instructions, 4), int32
    consts : numpy.ndarray, float64
    switching : numpy.ndarray, shape (n_instructions,), uint8
        1 where the instruction is a discontinuous operation (tracked in ``with_branches`` mode).
    n_work, n_in, n_out : int
        Work slots, flattened input and output columns.
    """

    def __init__(self, code, consts, switching, n_work, n_in, n_out):
        self.code, self.consts, self.switching = code, consts, switching
        self.n_work, self.n_in, self.n_out = n_work, n_in, n_out
        self.n_switching = int(switching.sum())

    def run(self, lo: np.ndarray, hi: np.ndarray, strict: bool, track: bool):
        """Enclosures of the flattened outputs over boxes.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n_in)
            The boxes of the flattened inputs.
        strict : bool
            The ``"strict"`` domain mode (else ``"clip"``).
        track : bool
            Also record the discontinuous operations (``with_branches``).

        Returns
        -------
        out_lo, out_hi : numpy.ndarray, shape (B, n_out)
        smooth : numpy.ndarray, shape (B,), bool
            No discontinuous operation may switch in the box (all True unless ``track``).
        switches : (numpy.ndarray, numpy.ndarray), each of shape (B, S)
            Enclosures of the discontinuous operations' outputs (S = 0 unless ``track``).

        Raises
        ------
        RuntimeError
            If the kernel refuses the program (an unknown opcode) or cannot allocate its work arrays.
        """
        run = _kernel()
        batch = lo.shape[0]
        lo, hi = np.ascontiguousarray(lo, dtype=np.float64), np.ascontiguousarray(hi, dtype=np.float64)
        out_lo, out_hi = np.zeros((batch, self.n_out)), np.zeros((batch, self.n_out))
        S = self.n_switching if track else 0
        sw_lo, sw_hi = np.zeros((batch, S)), np.zeros((batch, S))
        smooth = np.ones(batch, np.uint8)
        status = run(batch, self.code.shape[0], _ptr(self.code), _ptr(self.consts), self.n_work, self.n_in,
                     _ptr(lo), _ptr(hi), self.n_out, _ptr(out_lo), _ptr(out_hi), int(strict), int(track),
                     _ptr(self.switching), S, _ptr(sw_lo), _ptr(sw_hi), _ptr(smooth))
        if status != 0:
            raise RuntimeError(MESSAGES["status"].format(status=status))
        return out_lo, out_hi, smooth.astype(bool), (sw_lo, sw_hi)


def compile_program(program, n_work: int, in_sizes, out_sizes, out_nz, switching_ops) -> Program | None:
    """The kernel encoding of an evaluator program, or None when an operation is not in the kernel.

    Parameters
    ----------
    program : list of (op, dst, args)
        As built by :class:`hocbf.interval.IntervalFunction`.
    n_work : int
    in_sizes : sequence of int
        Sizes of the inputs (flattened side by side).
    out_sizes : sequence of int
        Dense sizes of the outputs (flattened side by side).
    out_nz : list of numpy.ndarray
        For each output, the position of each of its nonzeros in its dense block.
    switching_ops : frozenset
        The discontinuous operations (:data:`hocbf.interval.SWITCHING`).
    """
    if any(op not in _CODES for op, _, _ in program):
        return None
    in_offset = np.concatenate([[0], np.cumsum(in_sizes)]).astype(np.int64)
    out_offset = np.concatenate([[0], np.cumsum(out_sizes)]).astype(np.int64)
    code, consts, switching = [], [], []
    for op, dst, args in program:
        a = b = 0
        if op == ca.OP_CONST:
            a = len(consts)
            consts.append(float(args))
        elif op == ca.OP_INPUT:
            a = int(in_offset[args[0]] + args[1])
        elif op == ca.OP_OUTPUT:
            o, nz = args
            a = int(out_offset[o] + out_nz[o][nz])
        else:
            a = int(args[0])
            b = int(args[1]) if len(args) > 1 else 0
        code.append((_CODES[op], int(dst), a, b))
        switching.append(op in switching_ops)
    return Program(np.array(code, dtype=np.int32).reshape(-1, 4), np.array(consts + [0.0]),
                   np.array(switching, dtype=np.uint8), max(int(n_work), 1), int(in_offset[-1]), int(out_offset[-1]))


#: fewer terms than this stay with NumPy (the call's own cost would dominate)
_SCALED_MIN = 64


def scaled_total(a: tuple[np.ndarray, np.ndarray], x: np.ndarray, axis: int
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`hocbf.interval.scaled_total` from the kernel (the same terms, order and widening, so the same
    enclosure bit for bit), or None where it does not apply (not built, float inputs that are not float64, more
    than 8 axes, fewer than :data:`_SCALED_MIN` terms).

    Parameters
    ----------
    a : (numpy.ndarray, numpy.ndarray)
    x : numpy.ndarray
        Broadcasting against ``a``'s ends.
    axis : int
    """
    functions = _functions()
    if functions is None:
        return None
    try:
        lo, hi, xs = np.broadcast_arrays(*a, x)
    except ValueError:
        return None
    if lo.size < _SCALED_MIN or lo.ndim > 8 or not all(v.dtype == np.float64 for v in (lo, hi, xs)):
        return None
    lo, hi, xs = (np.moveaxis(v, axis, -1) for v in (lo, hi, xs))
    shape = np.array(lo.shape, dtype=np.int64)
    strides = [np.array(v.strides, dtype=np.int64) // 8 for v in (lo, hi, xs)]
    if any(np.any(np.array(v.strides) % 8) for v in (lo, hi, xs)):
        return None
    out_lo, out_hi = np.empty(lo.shape[:-1]), np.empty(lo.shape[:-1])
    status = functions[1](lo.ndim, _ptr(shape), lo.ctypes.data, _ptr(strides[0]), hi.ctypes.data, _ptr(strides[1]),
                          xs.ctypes.data, _ptr(strides[2]), _ptr(out_lo), _ptr(out_hi))
    return (out_lo, out_hi) if status == 0 else None
