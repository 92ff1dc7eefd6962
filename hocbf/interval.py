"""Interval evaluation of CasADi SX Functions: rigorous enclosures of an expression over boxes.

The SX algorithm of a ``casadi.Function`` is replayed operation by operation on intervals ``[lo, hi]``
(natural interval extension), vectorised over a batch of boxes. Every operation returns an interval that
contains all values of the operation on its input intervals; results are widened outward by 4 ulp per
operation to cover floating-point rounding (IEEE rounding of ``+ - * / sqrt`` is 0.5 ulp; numpy's
transcendental functions are accurate to a few ulp). A division by an interval containing 0, a pole of
``tan`` or a logarithm reaching 0 give infinite bounds; a domain error (``sqrt`` of a negative interval) gives
NaN, which callers must read as "no enclosure".

The enclosure over-estimates the true range (dependency effect) but shrinks with the box, so bisection
sharpens it. This is what makes the measurement-robust and sampled-data margins of :mod:`hocbf` and the sign
analysis and cell certificates of :mod:`feasibility` proofs rather than samples.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from hocbf.errors import IntervalUnsupportedError, ShapeError

__all__ = ["IntervalFunction", "interval_eval"]

_PI = np.pi
_TWO_PI = 2.0 * np.pi
_ULPS = 4.0
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def _widen(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore", over="ignore"):
        lo = np.where(np.isfinite(lo), lo - _ULPS * np.spacing(np.abs(lo)), lo)
        hi = np.where(np.isfinite(hi), hi + _ULPS * np.spacing(np.abs(hi)), hi)
    return lo, hi


def _mul(a, b):
    alo, ahi = a
    blo, bhi = b
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.stack([alo * blo, alo * bhi, ahi * blo, ahi * bhi])
    p = np.where(np.isnan(p), 0.0, p)  # 0 * inf = 0 for intervals
    undefined = np.isnan(alo) | np.isnan(ahi) | np.isnan(blo) | np.isnan(bhi)
    return np.where(undefined, np.nan, p.min(axis=0)), np.where(undefined, np.nan, p.max(axis=0))


def _inv(a):
    lo, hi = a
    contains_zero = (lo <= 0) & (hi >= 0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rlo, rhi = 1.0 / hi, 1.0 / lo
    return np.where(contains_zero, -np.inf, rlo), np.where(contains_zero, np.inf, rhi)


def _even(a, fn):
    """Enclosure of an even function increasing in |x| (x^2, cosh)."""
    lo, hi = a
    with np.errstate(over="ignore"):
        flo, fhi = fn(lo), fn(hi)
        top = np.maximum(flo, fhi)
        bottom = np.where((lo <= 0) & (hi >= 0), fn(np.zeros_like(lo)), np.minimum(flo, fhi))
    return bottom, top


def _increasing(fn):
    def op(a):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return fn(a[0]), fn(a[1])
    return op


def _contains_point(lo, hi, phase):
    """Whether [lo, hi] contains phase + 2 k pi for some integer k."""
    return np.ceil((lo - phase) / _TWO_PI) <= np.floor((hi - phase) / _TWO_PI)


def _sin(a):
    lo, hi = a
    flo, fhi = np.sin(lo), np.sin(hi)
    out_lo, out_hi = np.minimum(flo, fhi), np.maximum(flo, fhi)
    wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= _TWO_PI)
    out_hi = np.where(wide | _contains_point(lo, hi, 0.5 * _PI), 1.0, out_hi)
    out_lo = np.where(wide | _contains_point(lo, hi, -0.5 * _PI), -1.0, out_lo)
    return out_lo, out_hi


def _cos(a):
    return _sin((a[0] + 0.5 * _PI, a[1] + 0.5 * _PI))


def _tan(a):
    lo, hi = a
    pole = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= _PI) | _contains_point(lo, hi, 0.5 * _PI) \
        | _contains_point(lo, hi, -0.5 * _PI)
    return np.where(pole, -np.inf, np.tan(lo)), np.where(pole, np.inf, np.tan(hi))


def _sqrt(a):
    lo, hi = a
    with np.errstate(invalid="ignore"):
        out_lo = np.where(hi < 0, np.nan, np.sqrt(np.maximum(lo, 0.0)))
        out_hi = np.where(hi < 0, np.nan, np.sqrt(np.maximum(hi, 0.0)))
    return out_lo, out_hi


def _log(a):
    lo, hi = a
    with np.errstate(divide="ignore", invalid="ignore"):
        out_lo = np.where(lo <= 0, -np.inf, np.log(np.maximum(lo, 1e-320)))
        out_hi = np.where(hi < 0, np.nan, np.log(np.maximum(hi, 0.0)))
    return out_lo, out_hi


def _clip_unit(a):
    return np.clip(a[0], -1.0, 1.0), np.clip(a[1], -1.0, 1.0)


def _fabs(a):
    return _even(a, np.abs)


def _pow(a, b):
    """x^y; exact shape for a point integer exponent, exp(y log x) for x > 0, NaN otherwise."""
    blo, bhi = b
    lo, hi = a
    out_lo = np.full_like(lo, np.nan)
    out_hi = np.full_like(lo, np.nan)
    point = blo == bhi
    is_int = point & (np.round(blo) == blo)
    n = np.where(is_int, blo, 0.0)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # even non-negative integer powers
        even = is_int & (np.mod(n, 2) == 0) & (n >= 0)
        e_lo, e_hi = _even(a, lambda t: np.abs(t) ** np.where(even, n, 2.0))
        out_lo, out_hi = np.where(even, e_lo, out_lo), np.where(even, e_hi, out_hi)
        # odd non-negative integer powers: increasing
        odd = is_int & (np.mod(n, 2) == 1) & (n >= 0)
        out_lo = np.where(odd, np.sign(lo) * np.abs(lo) ** np.where(odd, n, 1.0), out_lo)
        out_hi = np.where(odd, np.sign(hi) * np.abs(hi) ** np.where(odd, n, 1.0), out_hi)
        # negative integer powers: 1 / x^|n|
        neg = is_int & (n < 0)
        if np.any(neg):
            m = np.where(neg, -n, 1.0)
            base = _pow(a, (m, m))
            i_lo, i_hi = _inv(base)
            out_lo, out_hi = np.where(neg, i_lo, out_lo), np.where(neg, i_hi, out_hi)
        # general: positive base
        gen = ~is_int & (lo >= 0)
        if np.any(gen):
            l_lo, l_hi = _log((np.where(gen, lo, 1.0), np.where(gen, hi, 1.0)))
            p_lo, p_hi = _mul((l_lo, l_hi), b)
            g_lo, g_hi = np.exp(p_lo), np.exp(p_hi)
            out_lo, out_hi = np.where(gen, g_lo, out_lo), np.where(gen, g_hi, out_hi)
    return out_lo, out_hi


def _compare(kind):
    def op(a, b):
        alo, ahi = a
        blo, bhi = b
        if kind == "lt":
            true, false = ahi < blo, alo >= bhi
        elif kind == "le":
            true, false = ahi <= blo, alo > bhi
        elif kind == "eq":
            true, false = (alo == ahi) & (blo == bhi) & (alo == blo), (ahi < blo) | (bhi < alo)
        else:  # ne
            true, false = (ahi < blo) | (bhi < alo), (alo == ahi) & (blo == bhi) & (alo == blo)
        return np.where(false, 0.0, np.where(true, 1.0, 0.0)), np.where(true, 1.0, np.where(false, 0.0, 1.0))
    return op


def _truth(a):
    """(surely true, surely false) of an interval read as a condition (nonzero = true)."""
    lo, hi = a
    return (lo > 0) | (hi < 0), (lo == 0) & (hi == 0)


def _logic(kind):
    def op(a, b=None):
        ta, fa = _truth(a)
        if kind == "not":
            t, f = fa, ta
        else:
            tb, fb = _truth(b)
            t, f = ((ta & tb), (fa | fb)) if kind == "and" else ((ta | tb), (fa & fb))
        return np.where(t, 1.0, 0.0), np.where(f, 0.0, 1.0)
    return op


def _if_else_zero(c, x):
    t, f = _truth(c)
    lo = np.where(t, x[0], np.where(f, 0.0, np.minimum(x[0], 0.0)))
    hi = np.where(t, x[1], np.where(f, 0.0, np.maximum(x[1], 0.0)))
    return lo, hi


def _atan2(y, x):
    ylo, yhi = y
    xlo, xhi = x
    vals = np.stack([np.arctan2(a, b) for a in (ylo, yhi) for b in (xlo, xhi)])
    right = xlo > 0
    return np.where(right, vals.min(axis=0), -_PI), np.where(right, vals.max(axis=0), _PI)


_UNARY = {
    ca.OP_NEG: lambda a: (-a[1], -a[0]),
    ca.OP_TWICE: lambda a: (2.0 * a[0], 2.0 * a[1]),
    ca.OP_SQ: lambda a: _even(a, np.square),
    ca.OP_SQRT: _sqrt,
    ca.OP_EXP: _increasing(np.exp),
    ca.OP_LOG: _log,
    ca.OP_SIN: _sin,
    ca.OP_COS: _cos,
    ca.OP_TAN: _tan,
    ca.OP_ATAN: _increasing(np.arctan),
    ca.OP_ASIN: lambda a: _increasing(np.arcsin)(_clip_unit(a)),
    ca.OP_ACOS: lambda a: (np.arccos(_clip_unit(a)[1]), np.arccos(_clip_unit(a)[0])),
    ca.OP_TANH: _increasing(np.tanh),
    ca.OP_SINH: _increasing(np.sinh),
    ca.OP_COSH: lambda a: _even(a, np.cosh),
    ca.OP_ASINH: _increasing(np.arcsinh),
    ca.OP_FABS: _fabs,
    ca.OP_SIGN: _increasing(np.sign),
    ca.OP_INV: _inv,
    ca.OP_FLOOR: _increasing(np.floor),
    ca.OP_CEIL: _increasing(np.ceil),
    ca.OP_LOG1P: lambda a: _log((1.0 + a[0], 1.0 + a[1])),
    ca.OP_EXPM1: _increasing(np.expm1),
    ca.OP_NOT: _logic("not"),
    ca.OP_ASSIGN: lambda a: (a[0], a[1]),
}

_BINARY = {
    ca.OP_ADD: lambda a, b: (a[0] + b[0], a[1] + b[1]),
    ca.OP_SUB: lambda a, b: (a[0] - b[1], a[1] - b[0]),
    ca.OP_MUL: _mul,
    ca.OP_DIV: lambda a, b: _mul(a, _inv(b)),
    ca.OP_POW: _pow,
    ca.OP_CONSTPOW: _pow,
    ca.OP_FMIN: lambda a, b: (np.minimum(a[0], b[0]), np.minimum(a[1], b[1])),
    ca.OP_FMAX: lambda a, b: (np.maximum(a[0], b[0]), np.maximum(a[1], b[1])),
    ca.OP_LT: _compare("lt"),
    ca.OP_LE: _compare("le"),
    ca.OP_EQ: _compare("eq"),
    ca.OP_NE: _compare("ne"),
    ca.OP_AND: _logic("and"),
    ca.OP_OR: _logic("or"),
    ca.OP_IF_ELSE_ZERO: _if_else_zero,
    ca.OP_ATAN2: _atan2,
    ca.OP_HYPOT: lambda a, b: _sqrt(((_even(a, np.square)[0] + _even(b, np.square)[0]),
                                     (_even(a, np.square)[1] + _even(b, np.square)[1]))),
}


#: operations computed exactly in floating point (no outward widening needed)
_EXACT = {ca.OP_ASSIGN, ca.OP_NEG, ca.OP_FABS, ca.OP_SIGN, ca.OP_FLOOR, ca.OP_CEIL, ca.OP_NOT, ca.OP_FMIN,
          ca.OP_FMAX, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO, ca.OP_TWICE}


class IntervalFunction:
    """Interval enclosure of a CasADi SX ``Function`` with dense vector inputs.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (``fn.is_a("SXFunction")``); inputs must be dense column vectors.

    Raises
    ------
    IntervalUnsupportedError
        If the function uses an operation with no enclosure here (the message names it).

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> f = IntervalFunction(ca.Function("f", [x], [x * x - x]))
    >>> lo, hi = f([np.array([[0.0]])], [np.array([[1.0]])])[0]
    >>> bool(lo[0, 0] <= -0.25 and hi[0, 0] >= 0.0)
    True
    """

    def __init__(self, fn: ca.Function):
        if not isinstance(fn, ca.Function):
            raise TypeError(f"fn must be a casadi.Function, got {type(fn).__name__}")
        if not fn.is_a("SXFunction"):
            raise TypeError(f"fn must be an SX function (build it from casadi.SX expressions), got {fn.class_name()}")
        for i in range(fn.n_in()):
            sp = fn.sparsity_in(i)
            if not (sp.is_dense() and (sp.size2() == 1 or sp.numel() == 0)):
                raise ShapeError(f"input {i} of {fn.name()!r} must be a dense column vector, got {sp.size()}")
        self._fn = fn
        self._in_sizes = [fn.sparsity_in(i).numel() for i in range(fn.n_in())]
        self._out_shapes = [fn.sparsity_out(i).size() for i in range(fn.n_out())]
        self._out_nz = [np.asarray(fn.sparsity_out(i).find(), dtype=int) for i in range(fn.n_out())]
        program = []
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            ins, outs = fn.instruction_input(k), fn.instruction_output(k)
            if op == ca.OP_CONST:
                program.append((op, outs[0], float(fn.instruction_constant(k))))
            elif op == ca.OP_INPUT:
                program.append((op, outs[0], (ins[0], ins[1])))
            elif op == ca.OP_OUTPUT:
                program.append((op, ins[0], (outs[0], outs[1])))
            elif op in _UNARY:
                program.append((op, outs[0], (ins[0],)))
            elif op in _BINARY:
                program.append((op, outs[0], (ins[0], ins[1])))
            else:
                raise IntervalUnsupportedError(
                    f"{fn.name()!r} uses the CasADi operation {_OP_NAMES.get(op, op)} which has no interval "
                    "enclosure here; rewrite the expression with supported operations or use sampled analysis"
                )
        self._program = program
        self._work = fn.sz_w()

    @property
    def function(self) -> ca.Function:
        return self._fn

    def __call__(self, lo: Sequence[np.ndarray], hi: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Enclose every output over the boxes ``[lo[i], hi[i]]`` of the inputs.

        Parameters
        ----------
        lo, hi : sequence of numpy.ndarray, each of shape (B, n_i)
            Lower and upper ends of each input's box, for a batch of ``B`` boxes.

        Returns
        -------
        list of (lo, hi)
            One pair per output, each of shape (B, rows * cols) in column-major order (the output's dense
            entries; structural zeros are exactly 0).
        """
        if len(lo) != self._fn.n_in() or len(hi) != self._fn.n_in():
            raise ShapeError(f"{self._fn.name()!r} has {self._fn.n_in()} inputs, got {len(lo)} and {len(hi)} arrays")
        lo = [np.atleast_2d(np.asarray(a, dtype=float)) for a in lo]
        hi = [np.atleast_2d(np.asarray(a, dtype=float)) for a in hi]
        batch = lo[0].shape[0] if lo else 1
        for i, (a, b) in enumerate(zip(lo, hi)):
            if a.shape != (batch, self._in_sizes[i]) or b.shape != a.shape:
                raise ShapeError(f"input {i} needs shape ({batch}, {self._in_sizes[i]}), got {a.shape} and {b.shape}")
            if np.any(a > b):
                raise ValueError(f"input {i}: lo > hi in some box")
        w_lo = [None] * self._work
        w_hi = [None] * self._work
        outs = [(np.zeros((batch, r * c)), np.zeros((batch, r * c))) for r, c in self._out_shapes]
        for op, dst, args in self._program:
            if op == ca.OP_CONST:
                w_lo[dst] = np.full(batch, args)
                w_hi[dst] = w_lo[dst]
            elif op == ca.OP_INPUT:
                w_lo[dst], w_hi[dst] = lo[args[0]][:, args[1]], hi[args[0]][:, args[1]]
            elif op == ca.OP_OUTPUT:
                o, nz = args
                pos = self._out_nz[o][nz]
                outs[o][0][:, pos], outs[o][1][:, pos] = w_lo[dst], w_hi[dst]
            elif op in _UNARY:
                r = _UNARY[op]((w_lo[args[0]], w_hi[args[0]]))
                w_lo[dst], w_hi[dst] = r if op in _EXACT else _widen(*r)
            else:
                r = _BINARY[op]((w_lo[args[0]], w_hi[args[0]]), (w_lo[args[1]], w_hi[args[1]]))
                w_lo[dst], w_hi[dst] = r if op in _EXACT else _widen(*r)
        return outs


def interval_eval(fn: ca.Function, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Enclosures of the outputs of a one-input SX Function over boxes ``[lo, hi]`` of shape (B, n)."""
    return IntervalFunction(fn)([lo], [hi])
