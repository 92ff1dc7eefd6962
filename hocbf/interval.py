"""Interval evaluation of CasADi SX Functions: rigorous enclosures of an expression over boxes.

The SX algorithm of a ``casadi.Function`` is replayed operation by operation on intervals ``[lo, hi]``
(natural interval extension), vectorised over a batch of boxes. Every operation returns an interval that
contains all values of the operation on its input intervals, **rounded outward**:

* operations whose floating-point result is exact (``-x``, ``|x|``, ``fmin``, ``fmax``, ``sign``, ``floor``,
  ``ceil``, comparisons, logic, ``if_else``) are not widened;
* the IEEE-754 operations ``+ - * / sqrt`` and ``x^2`` are correctly rounded (round to nearest), so their exact
  result lies within half an ulp of the computed one: each lower end moves down and each upper end moves up by at
  least :data:`IEEE_ULPS` ulp (a directed error bound ``|x| 2^-51 + 2^-1073``, whose product is exact);
* NumPy's float64 elementary functions (``exp``, ``log``, ``sin``, ``atan``, ``pow``, ...) are not correctly
  rounded; on glibc/NumPy they err by less than 1.5 ulp (measured against mpmath in the tests). Their ends move
  by at least :data:`ELEMENTARY_ULPS` ulp, then are clipped to the function's range (``|sin| <= 1``, ``exp >= 0``,
  ...). Periodic functions of arguments beyond :data:`MAX_PERIODIC_ARGUMENT` get their whole range, and the tests
  for an extremum inside the box err towards "inside".

A division by an interval containing 0, a pole of ``tan`` or a logarithm reaching 0 give infinite bounds. A box
that leaves an operation's domain (``sqrt``/``log`` of negative numbers, ``asin`` beyond 1, a non-integer power
of a negative base) gives the enclosure of the part of the box inside the domain with ``domain="clip"`` (the
default) and NaN with ``domain="strict"``; NaN always means "no enclosure". NaN in an input box raises
:class:`hocbf.errors.NonFiniteInputError`.

Assumptions: IEEE-754 binary64 arithmetic in round-to-nearest mode (the default of every NumPy build), and
elementary functions accurate to fewer than :data:`ELEMENTARY_ULPS` ulp. Under them every enclosure is
guaranteed; it over-estimates the true range (dependency effect) but shrinks with the box, so bisection sharpens
it. This is what makes the measurement-robust and sampled-data margins of :mod:`hocbf` and the sign analysis and
region certificates of :mod:`feasibility` proofs rather than samples.

Where a C compiler is available, programs made only of the arithmetic, ``sqrt``, ``exp``/``log``/``log1p``/
``expm1``, trigonometric (``sin``, ``cos``, ``tan``, ``atan``), ``tanh``/``sinh``/``asinh``, ``fabs``, ``sign``,
``fmin``/``fmax`` operations are replayed by a compiled kernel (``hocbf/interval_kernel.c``, box by box in chunks)
with the same operations, order and widening, so the enclosures are the same: bit for bit on the IEEE-754
operations, and within the same ulp bound on the elementary functions, which come from the C library. Other
programs, and every program when ``HOCBF_INTERVAL_KERNEL=numpy`` is set or the kernel cannot be built (one
:class:`~hocbf.errors.CompileWarning`), run on NumPy.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from hocbf import _interval_c
from hocbf.errors import IntervalUnsupportedError, NonFiniteInputError, ShapeError

__all__ = ["IntervalFunction", "interval_eval", "add", "sub", "mul", "scale", "total", "scaled_total", "sum_in_order",
           "IEEE_ULPS",
           "ELEMENTARY_ULPS", "MAX_PERIODIC_ARGUMENT", "DOMAINS", "SWITCHING", "MESSAGES"]

#: least outward widening (ulp) after a correctly rounded operation (``+ - * / sqrt``)
IEEE_ULPS = 1
#: least outward widening (ulp) after an elementary function (measured error < 1.5 ulp: a margin above 2x)
ELEMENTARY_ULPS = 4
#: ``|x|`` beyond which ``sin``, ``cos`` and ``tan`` get their whole range (no reliance on argument reduction)
MAX_PERIODIC_ARGUMENT = 2.0**20
#: how a box leaving an operation's domain is treated
DOMAINS = ("clip", "strict")

MESSAGES = {
    "fn_type": "fn must be a casadi.Function, got {got}",
    "fn_sx": "fn must be an SX function (build it from casadi.SX expressions), got {got}",
    "input_shape": "input {i} of {name!r} must be a dense column vector, got {shape}",
    "unsupported": ("{name!r} uses the CasADi operation {op} which has no interval enclosure here; rewrite the "
                    "expression with supported operations or use sampled analysis"),
    "domain": "domain must be one of {choices}, got {got!r}",
    "n_inputs": "{name!r} has {n} inputs, got {lo} and {hi} arrays",
    "box_shape": "input {i} needs shape ({batch}, {n}), got {lo} and {hi}",
    "box_nan": "input {i} of {name!r} contains NaN in the boxes {where}; give finite (or infinite) box ends",
    "box_order": "input {i}: lo > hi in some box (boxes {where}); each lower end must not exceed its upper end",
}

_PI_LO = np.nextafter(np.pi, 0.0)          # pi lies in [_PI_LO, _PI_HI]
_PI_HI = np.nextafter(np.pi, 4.0)
_HALF_PI_HI = np.nextafter(0.5 * np.pi, 4.0)
_TWO_PI = 2.0 * np.pi
_PHASE_SLACK = 1e-9                        # in periods: far above the rounding of (x - phase) / (2 pi) for |x| <= 2^20
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
_STEP = 2.0**-52                           # ulp(x) <= |x| * _STEP for every normal x
_TINY = 2.0**-1074                         # the smallest subnormal
_REL = {k: 2.0 * k * _STEP for k in (IEEE_ULPS, ELEMENTARY_ULPS)}   # powers of two: |x| * _REL[k] is exact
_ABS = {k: 2.0 * k * _TINY for k in (IEEE_ULPS, ELEMENTARY_ULPS)}


def _down(x, steps):
    """``x`` moved down by at least ``steps`` ulp (and off 0 by at least ``steps`` subnormal ulp).

    ``ulp(x) <= |x| 2^-52``, so subtracting ``2 steps |x| 2^-52 + 2 steps 2^-1074`` (the product is exact, by a
    power of two) moves ``x`` by at least ``2 steps`` ulp before the subtraction's own rounding, which costs at most
    one ulp of a result up to twice as large: at least ``steps`` ulp remain. ``-inf`` stays; ``+inf`` gives NaN.
    """
    d = _step(x, steps)
    return np.subtract(x, d, out=d) if isinstance(d, np.ndarray) else x - d


def _up(x, steps):
    """``x`` moved up by at least ``steps`` ulp (see :func:`_down`)."""
    d = _step(x, steps)
    return np.add(x, d, out=d) if isinstance(d, np.ndarray) else x + d


def _step(x, steps):
    """``|x| 2 steps 2^-52 + 2 steps 2^-1074``, in a fresh array (in place, for speed)."""
    d = np.abs(x)
    if not isinstance(d, np.ndarray):
        return d * _REL[steps] + _ABS[steps]
    d *= _REL[steps]
    d += _ABS[steps]
    return d


def _out(r, steps):
    """Widen an interval outward by ``steps`` ulp at each end."""
    return _down(r[0], steps), _up(r[1], steps)


def _clip(r, lo, hi):
    """Intersect with the range ``[lo, hi]`` of a function (keeps NaN)."""
    return np.maximum(r[0], lo), np.minimum(r[1], hi)


def _undefined(*ends) -> np.ndarray:
    """Where any of the interval ends is NaN (not ``isnan`` of their sum: ``-inf + inf`` is NaN too)."""
    return np.logical_or.reduce([np.isnan(e) for e in ends])


def _nan_like(mask, r):
    return np.where(mask, np.nan, r[0]), np.where(mask, np.nan, r[1])


def _mul(a, b):
    """Interval product before rounding; ``0 * inf = 0`` (fmin/fmax skip the NaN of such a corner)."""
    alo, ahi = a
    blo, bhi = b
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))      # NaN if any corner is NaN
    if not np.isnan(lo).any():                                   # then no operand is NaN and no corner is 0 * inf
        return lo, np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    lo, hi = np.fmin(np.fmin(p1, p2), np.fmin(p3, p4)), np.fmax(np.fmax(p1, p2), np.fmax(p3, p4))
    undefined = np.isnan(alo) | np.isnan(ahi) | np.isnan(blo) | np.isnan(bhi)
    zero = np.isnan(lo) & ~undefined  # every corner 0 * inf ([0, 0] times an unbounded interval): the product is 0
    lo, hi = np.where(zero, 0.0, lo), np.where(zero, 0.0, hi)
    return np.where(undefined, np.nan, lo), np.where(undefined, np.nan, hi)


def _div(a, b):
    alo, ahi = a
    blo, bhi = b
    zero = (blo <= 0) & (bhi >= 0)
    safe_lo, safe_hi = np.where(zero, 1.0, blo), np.where(zero, 1.0, bhi)
    q1, q2, q3, q4 = alo / safe_lo, alo / safe_hi, ahi / safe_lo, ahi / safe_hi
    lo = np.minimum(np.minimum(q1, q2), np.minimum(q3, q4))       # NaN (inf / inf, or a NaN operand) propagates
    hi = np.maximum(np.maximum(q1, q2), np.maximum(q3, q4))
    undefined = np.isnan(alo) | np.isnan(ahi) | np.isnan(blo) | np.isnan(bhi)
    unbounded = (zero | np.isnan(lo) | np.isnan(hi)) & ~undefined   # 0 in the divisor, or inf / inf
    return np.where(unbounded, -np.inf, lo), np.where(unbounded, np.inf, hi)


def _inv(a):
    one = np.ones_like(a[0])
    return _div((one, one), a)


def _even(a, fn):
    """Enclosure of an even function increasing in |x| (x^2, cosh, |x|^n), before rounding."""
    lo, hi = a
    flo, fhi = fn(lo), fn(hi)
    top = np.maximum(flo, fhi)
    bottom = np.where((lo <= 0) & (hi >= 0), fn(np.zeros_like(lo)), np.minimum(flo, fhi))
    return bottom, top


def _monotone(fn, lo_range=-np.inf, hi_range=np.inf, steps=ELEMENTARY_ULPS):
    """An increasing function: ends mapped, widened by ``steps`` ulp, clipped to its range."""
    def op(a):
        r = fn(a[0]), fn(a[1])
        return _clip(_out(r, steps), lo_range, hi_range)
    return op


def _may_contain(lo, hi, phase, period):
    """Whether ``[lo, hi]`` may contain ``phase + k period`` for an integer ``k`` (errs towards True)."""
    return np.ceil((lo - phase) / period - _PHASE_SLACK) <= np.floor((hi - phase) / period + _PHASE_SLACK)


def _periodic_wide(lo, hi, period):
    big = ~(np.abs(lo) <= MAX_PERIODIC_ARGUMENT) | ~(np.abs(hi) <= MAX_PERIODIC_ARGUMENT)
    return big | ~(hi - lo < period)


def _sin(a):
    lo, hi = a
    flo, fhi = np.sin(lo), np.sin(hi)
    r = _out((np.minimum(flo, fhi), np.maximum(flo, fhi)), ELEMENTARY_ULPS)
    wide = _periodic_wide(lo, hi, _TWO_PI)
    out_hi = np.where(wide | _may_contain(lo, hi, 0.5 * np.pi, _TWO_PI), 1.0, r[1])
    out_lo = np.where(wide | _may_contain(lo, hi, -0.5 * np.pi, _TWO_PI), -1.0, r[0])
    return _nan_like(np.isnan(lo) | np.isnan(hi), _clip((out_lo, out_hi), -1.0, 1.0))


def _cos(a):
    lo, hi = a
    flo, fhi = np.cos(lo), np.cos(hi)
    r = _out((np.minimum(flo, fhi), np.maximum(flo, fhi)), ELEMENTARY_ULPS)
    wide = _periodic_wide(lo, hi, _TWO_PI)
    out_hi = np.where(wide | _may_contain(lo, hi, 0.0, _TWO_PI), 1.0, r[1])
    out_lo = np.where(wide | _may_contain(lo, hi, np.pi, _TWO_PI), -1.0, r[0])
    return _nan_like(np.isnan(lo) | np.isnan(hi), _clip((out_lo, out_hi), -1.0, 1.0))


def _tan(a):
    lo, hi = a
    pole = _periodic_wide(lo, hi, np.pi) | _may_contain(lo, hi, 0.5 * np.pi, np.pi)
    r = _out((np.tan(lo), np.tan(hi)), ELEMENTARY_ULPS)
    out = np.where(pole, -np.inf, r[0]), np.where(pole, np.inf, r[1])
    return _nan_like(np.isnan(lo) | np.isnan(hi), out)


def _domain(lo, hi, lower, upper, strict, open_lower=False):
    """``(outside, partly outside)`` masks of boxes against the domain ``[lower, upper]``."""
    below = (lo <= lower) if open_lower else (lo < lower)
    outside = (hi < lower) | (lo > upper) | ((hi <= lower) if open_lower else False)
    partial = below | (hi > upper)
    return outside | (strict & partial)


def _sqrt(a, strict):
    lo, hi = a
    bad = _domain(lo, hi, 0.0, np.inf, strict)
    r = _out((np.sqrt(np.maximum(lo, 0.0)), np.sqrt(np.maximum(hi, 0.0))), IEEE_ULPS)
    return _nan_like(bad, _clip(r, 0.0, np.inf))


def _log_like(fn, pole):
    """``log`` (pole 0) or ``log1p`` (pole -1): increasing, ``-inf`` at the pole, undefined below it."""
    def op(a, strict):
        lo, hi = a
        bad = _domain(lo, hi, pole, np.inf, strict, open_lower=True)
        r = _out((fn(np.maximum(lo, pole)), fn(np.maximum(hi, pole))), ELEMENTARY_ULPS)
        return _nan_like(bad, (np.where(lo <= pole, -np.inf, r[0]), r[1]))
    return op


def _bounded_domain(fn, lower, upper, decreasing=False, lo_range=-np.inf, hi_range=np.inf):
    """asin, acos, atanh, acosh: monotone on ``[lower, upper]``; the box is clipped (or refused when strict)."""
    def op(a, strict):
        lo, hi = a
        bad = _domain(lo, hi, lower, upper, strict)
        c_lo, c_hi = np.clip(lo, lower, upper), np.clip(hi, lower, upper)
        r = (fn(c_hi), fn(c_lo)) if decreasing else (fn(c_lo), fn(c_hi))
        return _nan_like(bad, _clip(_out(r, ELEMENTARY_ULPS), lo_range, hi_range))
    return op


def _fabs(a):
    return _even(a, np.abs)


def _pow(a, b, strict):
    """x^y; exact shape for a point integer exponent, exp(y log x) for x >= 0, NaN for a negative base."""
    blo, bhi = b
    lo, hi = a
    out_lo = np.full_like(lo, np.nan)
    out_hi = np.full_like(lo, np.nan)
    is_int = (blo == bhi) & (np.round(blo) == blo) & np.isfinite(blo)
    n = np.where(is_int, blo, 0.0)
    # even non-negative integer powers
    even = is_int & (np.mod(n, 2) == 0) & (n >= 0)
    e_lo, e_hi = _out(_even(a, lambda t: np.abs(t) ** np.where(even, n, 2.0)), ELEMENTARY_ULPS)
    out_lo, out_hi = np.where(even, np.maximum(e_lo, 0.0), out_lo), np.where(even, e_hi, out_hi)
    # odd non-negative integer powers: increasing
    odd = is_int & (np.mod(n, 2) == 1) & (n >= 0)
    o_lo = np.sign(lo) * np.abs(lo) ** np.where(odd, n, 1.0)
    o_hi = np.sign(hi) * np.abs(hi) ** np.where(odd, n, 1.0)
    o_lo, o_hi = _out((o_lo, o_hi), ELEMENTARY_ULPS)
    out_lo, out_hi = np.where(odd, o_lo, out_lo), np.where(odd, o_hi, out_hi)
    # negative integer powers: 1 / x^|n|
    neg = is_int & (n < 0)
    if np.any(neg):
        m = np.where(neg, -n, 1.0)
        i_lo, i_hi = _out(_inv(_pow(a, (m, m), strict)), IEEE_ULPS)
        out_lo, out_hi = np.where(neg, i_lo, out_lo), np.where(neg, i_hi, out_hi)
    # general: non-negative base (a box reaching below 0 is clipped, or refused when strict)
    gen = ~is_int & (hi >= 0) & ~(strict & (lo < 0))
    if np.any(gen):
        base = (np.where(gen, np.maximum(lo, 0.0), 1.0), np.where(gen, hi, 1.0))
        l_lo, l_hi = _log_like(np.log, 0.0)(base, False)
        p_lo, p_hi = _out(_mul((l_lo, l_hi), b), IEEE_ULPS)
        g_lo, g_hi = _out((np.exp(p_lo), np.exp(p_hi)), ELEMENTARY_ULPS)
        out_lo, out_hi = np.where(gen, np.maximum(g_lo, 0.0), out_lo), np.where(gen, g_hi, out_hi)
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
        out = np.where(false, 0.0, np.where(true, 1.0, 0.0)), np.where(true, 1.0, np.where(false, 0.0, 1.0))
        return _nan_like(_undefined(alo, ahi, blo, bhi), out)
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
            undefined = _undefined(a[0], a[1])
        else:
            tb, fb = _truth(b)
            t, f = ((ta & tb), (fa | fb)) if kind == "and" else ((ta | tb), (fa & fb))
            undefined = _undefined(a[0], a[1], b[0], b[1])
        return _nan_like(undefined, (np.where(t, 1.0, 0.0), np.where(f, 0.0, 1.0)))
    return op


def _if_else_zero(c, x):
    t, f = _truth(c)
    lo = np.where(t, x[0], np.where(f, 0.0, np.minimum(x[0], 0.0)))
    hi = np.where(t, x[1], np.where(f, 0.0, np.maximum(x[1], 0.0)))
    return _nan_like(_undefined(c[0], c[1]), (lo, hi))


def _atan2(y, x):
    ylo, yhi = y
    xlo, xhi = x
    vals = np.stack([np.arctan2(a, b) for a in (ylo, yhi) for b in (xlo, xhi)])
    r = _out((vals.min(axis=0), vals.max(axis=0)), ELEMENTARY_ULPS)
    right = xlo > 0                       # atan2 is monotone in each argument on the right half-plane
    out = np.where(right, r[0], -_PI_HI), np.where(right, r[1], _PI_HI)
    return _nan_like(_undefined(ylo, yhi, xlo, xhi), _clip(out, -_PI_HI, _PI_HI))


def _hypot(a, b):
    (alo, ahi), (blo, bhi) = _fabs(a), _fabs(b)
    return _clip(_out((np.hypot(alo, blo), np.hypot(ahi, bhi)), ELEMENTARY_ULPS), 0.0, np.inf)


def _ieee(fn):
    """A correctly rounded binary operation: widened by one ulp at each end."""
    return lambda a, b: _out(fn(a, b), IEEE_ULPS)


#: unary operations: ``op(a)`` or, when marked in :data:`_DOMAIN_OPS`, ``op(a, strict)``
_UNARY = {
    ca.OP_NEG: lambda a: (-a[1], -a[0]),
    ca.OP_TWICE: lambda a: _out((2.0 * a[0], 2.0 * a[1]), IEEE_ULPS),   # exact unless it overflows
    ca.OP_SQ: lambda a: _clip(_out(_even(a, np.square), IEEE_ULPS), 0.0, np.inf),
    ca.OP_SQRT: _sqrt,
    ca.OP_EXP: _monotone(np.exp, 0.0),
    ca.OP_LOG: _log_like(np.log, 0.0),
    ca.OP_SIN: _sin,
    ca.OP_COS: _cos,
    ca.OP_TAN: _tan,
    ca.OP_ATAN: _monotone(np.arctan, -_HALF_PI_HI, _HALF_PI_HI),
    ca.OP_ASIN: _bounded_domain(np.arcsin, -1.0, 1.0, lo_range=-_HALF_PI_HI, hi_range=_HALF_PI_HI),
    ca.OP_ACOS: _bounded_domain(np.arccos, -1.0, 1.0, decreasing=True, lo_range=0.0, hi_range=_PI_HI),
    ca.OP_TANH: _monotone(np.tanh, -1.0, 1.0),
    ca.OP_SINH: _monotone(np.sinh),
    ca.OP_COSH: lambda a: _clip(_out(_even(a, np.cosh), ELEMENTARY_ULPS), 1.0, np.inf),
    ca.OP_ASINH: _monotone(np.arcsinh),
    ca.OP_ACOSH: _bounded_domain(np.arccosh, 1.0, np.inf, lo_range=0.0),
    ca.OP_ATANH: _bounded_domain(np.arctanh, -1.0, 1.0),
    ca.OP_FABS: _fabs,
    ca.OP_SIGN: lambda a: (np.sign(a[0]), np.sign(a[1])),
    ca.OP_INV: lambda a: _out(_inv(a), IEEE_ULPS),
    ca.OP_FLOOR: lambda a: (np.floor(a[0]), np.floor(a[1])),
    ca.OP_CEIL: lambda a: (np.ceil(a[0]), np.ceil(a[1])),
    ca.OP_LOG1P: _log_like(np.log1p, -1.0),
    ca.OP_EXPM1: _monotone(np.expm1, -1.0),
    ca.OP_NOT: _logic("not"),
    ca.OP_ASSIGN: lambda a: (a[0], a[1]),
}

_BINARY = {
    ca.OP_ADD: _ieee(lambda a, b: (a[0] + b[0], a[1] + b[1])),
    ca.OP_SUB: _ieee(lambda a, b: (a[0] - b[1], a[1] - b[0])),
    ca.OP_MUL: _ieee(_mul),
    ca.OP_DIV: _ieee(_div),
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
    ca.OP_HYPOT: _hypot,
}

#: discontinuous operations: :meth:`IntervalFunction.with_branches` reports boxes where one may switch
SWITCHING = frozenset({ca.OP_SIGN, ca.OP_FLOOR, ca.OP_CEIL, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_NOT,
                       ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO})


def _switches(op, operands) -> np.ndarray:
    """Boxes where the discontinuous operation ``op`` may take two branches (or an operand is undefined)."""
    lo, hi = operands[0]
    if op == ca.OP_SIGN:
        return ~((lo > 0) | (hi < 0) | ((lo == 0) & (hi == 0)))
    if op in (ca.OP_FLOOR, ca.OP_CEIL):
        fn = np.floor if op == ca.OP_FLOOR else np.ceil
        return ~(fn(lo) == fn(hi))
    if op == ca.OP_IF_ELSE_ZERO:
        t, f = _truth(operands[0])
        return ~(t | f)
    r = (_UNARY if len(operands) == 1 else _BINARY)[op](*operands)
    return ~(r[0] == r[1])


#: operations whose enclosure depends on the ``domain`` mode
_DOMAIN_OPS = {ca.OP_SQRT, ca.OP_LOG, ca.OP_LOG1P, ca.OP_ASIN, ca.OP_ACOS, ca.OP_ACOSH, ca.OP_ATANH, ca.OP_POW,
               ca.OP_CONSTPOW}


class IntervalFunction:
    """Outward-rounded interval enclosure of a CasADi SX ``Function`` with dense vector inputs.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (``fn.is_a("SXFunction")``); inputs must be dense column vectors.
    domain : {"clip", "strict"}
        ``"clip"``: a box partly outside an operation's domain gives the enclosure over the part inside it;
        ``"strict"``: it gives NaN (no enclosure), so a finite enclosure also proves the expression defined on the
        whole box.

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
    >>> bool(lo[0, 0] <= -1.0 and hi[0, 0] >= 1.0)      # natural extension: [0, 1] - [0, 1]
    True
    """

    def __init__(self, fn: ca.Function, domain: str = "clip"):
        if not isinstance(fn, ca.Function):
            raise TypeError(MESSAGES["fn_type"].format(got=type(fn).__name__))
        if not fn.is_a("SXFunction"):
            raise TypeError(MESSAGES["fn_sx"].format(got=fn.class_name()))
        if domain not in DOMAINS:
            raise ValueError(MESSAGES["domain"].format(choices=DOMAINS, got=domain))
        for i in range(fn.n_in()):
            sp = fn.sparsity_in(i)
            if not (sp.is_dense() and (sp.size2() == 1 or sp.numel() == 0)):
                raise ShapeError(MESSAGES["input_shape"].format(i=i, name=fn.name(), shape=sp.size()))
        self._fn = fn
        self._strict = domain == "strict"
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
                raise IntervalUnsupportedError(MESSAGES["unsupported"].format(name=fn.name(),
                                                                               op=_OP_NAMES.get(op, op)))
        self._program = program
        self._work = fn.sz_w()
        self._compiled = False            # the kernel encoding (hocbf._interval_c), built on the first evaluation

    def _kernel_program(self):
        """The program in the compiled kernel's encoding, or None (an operation it lacks, or no kernel)."""
        if self._compiled is False:
            self._compiled = None
            if _interval_c.available():
                self._compiled = _interval_c.compile_program(
                    self._program, self._work, self._in_sizes, [r * c for r, c in self._out_shapes], self._out_nz,
                    SWITCHING)
        return self._compiled

    @property
    def function(self) -> ca.Function:
        return self._fn

    @property
    def domain(self) -> str:
        """``"clip"`` or ``"strict"`` (see the class docstring)."""
        return "strict" if self._strict else "clip"

    @property
    def operations(self) -> frozenset[str]:
        """Names of the CasADi operations of the function (``"OP_MUL"``, ...), inputs and outputs excluded."""
        return frozenset(_OP_NAMES[op] for op, _, _ in self._program if op not in (ca.OP_INPUT, ca.OP_OUTPUT))

    def __call__(self, lo: Sequence[np.ndarray], hi: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Enclose every output over the boxes ``[lo[i], hi[i]]`` of the inputs.

        Parameters
        ----------
        lo, hi : sequence of numpy.ndarray, each of shape (B, n_i)
            Lower and upper ends of each input's box, for a batch of ``B`` boxes (infinite ends allowed).

        Returns
        -------
        list of (lo, hi)
            One pair per output, each of shape (B, rows * cols) in column-major order (the output's dense
            entries; structural zeros are exactly 0). NaN marks an entry with no enclosure.

        Raises
        ------
        ShapeError
            Wrong number of inputs or shapes.
        NonFiniteInputError
            NaN in a box.
        ValueError
            ``lo > hi`` somewhere.
        """
        lo, hi, batch = self._boxes(lo, hi)
        return self._run(lo, hi, batch, False)[0]

    def with_branches(self, lo: Sequence[np.ndarray], hi: Sequence[np.ndarray]
                      ) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Enclosures as :meth:`__call__`, and what the discontinuous operations do on each box.

        A box is *branch-free* when no operation of :data:`SWITCHING` can switch inside it: the argument of
        ``sign`` excludes 0 (or is exactly 0), ``floor``/``ceil`` keep one integer, every comparison, logical
        operation and ``if_else`` condition is decided. On such a box the function is a composition of smooth
        operations and the Lipschitz ``fabs``, ``fmin``, ``fmax``.

        Parameters
        ----------
        lo, hi : sequence of numpy.ndarray, each of shape (B, n_i)
            As for :meth:`__call__`.

        Returns
        -------
        outputs : list of (lo, hi)
        branch_free : numpy.ndarray, shape (B,), bool
        switches : (lo, hi), each of shape (B, S)
            Enclosures of the outputs of the :attr:`n_switching` discontinuous operations, in program order.
        """
        lo, hi, batch = self._boxes(lo, hi)
        return self._run(lo, hi, batch, True)

    @property
    def n_switching(self) -> int:
        """Number of discontinuous operations (:data:`SWITCHING`) in the program."""
        return sum(op in SWITCHING for op, _, _ in self._program)

    def _boxes(self, lo, hi):
        name = self._fn.name()
        if len(lo) != self._fn.n_in() or len(hi) != self._fn.n_in():
            raise ShapeError(MESSAGES["n_inputs"].format(name=name, n=self._fn.n_in(), lo=len(lo), hi=len(hi)))
        lo = [np.atleast_2d(np.asarray(a, dtype=float)) for a in lo]
        hi = [np.atleast_2d(np.asarray(a, dtype=float)) for a in hi]
        batch = lo[0].shape[0] if lo else 1
        for i, (a, b) in enumerate(zip(lo, hi)):
            if a.shape != (batch, self._in_sizes[i]) or b.shape != a.shape:
                raise ShapeError(MESSAGES["box_shape"].format(i=i, batch=batch, n=self._in_sizes[i], lo=a.shape,
                                                              hi=b.shape))
            nan = np.isnan(a).any(axis=1) | np.isnan(b).any(axis=1)
            if nan.any():
                raise NonFiniteInputError(MESSAGES["box_nan"].format(i=i, name=name,
                                                                     where=np.flatnonzero(nan)[:10].tolist()))
            bad = (a > b).any(axis=1)
            if bad.any():
                raise ValueError(MESSAGES["box_order"].format(i=i, where=np.flatnonzero(bad)[:10].tolist()))
        return lo, hi, batch

    def _run(self, lo, hi, batch, track):
        kernel = self._kernel_program()
        if kernel is not None and _interval_c.available():          # (it may have been switched off since)
            return self._run_compiled(kernel, lo, hi, batch, track)
        with np.errstate(all="ignore"):
            w_lo = [None] * self._work
            w_hi = [None] * self._work
            outs = [(np.zeros((batch, r * c)), np.zeros((batch, r * c))) for r, c in self._out_shapes]
            strict = self._strict
            smooth = np.ones(batch, bool)
            sw_lo, sw_hi = [], []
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
                else:
                    operands = [(w_lo[i], w_hi[i]) for i in args]
                    switching = track and op in SWITCHING
                    if switching:
                        smooth &= ~_switches(op, operands)
                    if op in _DOMAIN_OPS:
                        operands.append(strict)
                    table = _UNARY if len(args) == 1 else _BINARY
                    w_lo[dst], w_hi[dst] = table[op](*operands)
                    if switching:
                        sw_lo.append(np.broadcast_to(w_lo[dst], (batch,)))
                        sw_hi.append(np.broadcast_to(w_hi[dst], (batch,)))
        if not track:
            return outs, None, None
        switches = (np.stack(sw_lo, axis=1) if sw_lo else np.zeros((batch, 0)),
                    np.stack(sw_hi, axis=1) if sw_hi else np.zeros((batch, 0)))
        return outs, smooth, switches

    def _run_compiled(self, kernel, lo, hi, batch, track):
        """:meth:`_run` on the compiled kernel (the same enclosures, box by box in C)."""
        flat_lo = np.concatenate(lo, axis=1) if lo else np.zeros((batch, 0))
        flat_hi = np.concatenate(hi, axis=1) if hi else np.zeros((batch, 0))
        out_lo, out_hi, smooth, switches = kernel.run(flat_lo, flat_hi, self._strict, track)
        outs, start = [], 0
        for r, c in self._out_shapes:
            stop = start + r * c
            outs.append((np.ascontiguousarray(out_lo[:, start:stop]), np.ascontiguousarray(out_hi[:, start:stop])))
            start = stop
        if not track:
            return outs, None, None
        return outs, smooth, switches


def add(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded ``a + b`` of intervals ``(lo, hi)`` (arrays broadcast).

    Parameters
    ----------
    a, b : (numpy.ndarray, numpy.ndarray)
    """
    with np.errstate(all="ignore"):
        return _BINARY[ca.OP_ADD](a, b)


def sub(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded ``a - b`` of intervals ``(lo, hi)`` (arrays broadcast).

    Parameters
    ----------
    a, b : (numpy.ndarray, numpy.ndarray)
    """
    with np.errstate(all="ignore"):
        return _BINARY[ca.OP_SUB](a, b)


def mul(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded ``a * b`` of intervals ``(lo, hi)`` (arrays broadcast; ``0 * inf = 0``).

    Parameters
    ----------
    a, b : (numpy.ndarray, numpy.ndarray)
    """
    with np.errstate(all="ignore"):
        return _BINARY[ca.OP_MUL](a, b)


def scale(a: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded ``a * x`` of intervals ``a = (lo, hi)`` and exact numbers ``x`` (arrays broadcast).

    Two products instead of four; a NaN (``0 * inf`` included) gives no enclosure.

    Parameters
    ----------
    a : (numpy.ndarray, numpy.ndarray)
    x : numpy.ndarray
    """
    with np.errstate(all="ignore"):
        p, q = a[0] * x, a[1] * x
        return _out((np.minimum(p, q), np.maximum(p, q)), IEEE_ULPS)


def total(a: tuple[np.ndarray, np.ndarray], axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded sum of intervals along ``axis``, widened once.

    Any order of ``k`` floating-point additions errs by at most ``(k - 1) 2^-53 sum |x_i|`` (additions with a
    subnormal result are exact), so each end moves by ``k 2^-52 sum |x_i|``.

    Parameters
    ----------
    a : (numpy.ndarray, numpy.ndarray)
    axis : int
    """
    k = a[0].shape[axis]
    gamma = k * _STEP
    with np.errstate(all="ignore"):
        lo = np.sum(a[0], axis=axis) - gamma * np.sum(np.abs(a[0]), axis=axis)
        hi = np.sum(a[1], axis=axis) + gamma * np.sum(np.abs(a[1]), axis=axis)
    return lo, hi


def scaled_total(a: tuple[np.ndarray, np.ndarray], x: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded ``sum(a * x)`` along ``axis`` of intervals ``a = (lo, hi)`` times exact numbers ``x``: an
    enclosure of the same quantity as ``total(scale(a, x), axis)``, in one pass and widened once.

    Each of the ``k`` products errs by at most ``2^-53 |p| + 2^-1075`` and the additions by ``(k - 1) 2^-53
    sum |p_i|``, so a widening of ``k 2^-53 sum |p_i| + k 2^-1075`` suffices; each end moves by
    ``(k + 1) 2^-52 sum |p_i| + k 2^-1072``, more than twice that, which also covers the rounding of the widening
    itself. A NaN product (``0 * inf``) gives no enclosure, as in :func:`scale`.

    Parameters
    ----------
    a : (numpy.ndarray, numpy.ndarray)
    x : numpy.ndarray
        Broadcasting against ``a``'s ends.
    axis : int
    """
    done = _interval_c.scaled_total(a, x, axis)
    if done is not None:
        return done
    with np.errstate(all="ignore"):
        p, q = a[0] * x, a[1] * x
        lo_terms, hi_terms = np.minimum(p, q), np.maximum(p, q)
        k = lo_terms.shape[axis]
        gamma, floor = (k + 1) * _STEP, 4 * k * _TINY                 # k 2^-1072
        lo = sum_in_order(lo_terms, axis) - (gamma * sum_in_order(np.abs(lo_terms), axis) + floor)
        hi = sum_in_order(hi_terms, axis) + (gamma * sum_in_order(np.abs(hi_terms), axis) + floor)
    return lo, hi


def sum_in_order(terms: np.ndarray, axis: int = -1) -> np.ndarray:
    """The sum along ``axis`` of plain numbers, added left to right: the order of the compiled kernels
    (``numpy.sum``, ``einsum`` and ``matmul`` may pair the terms differently), so NumPy and C give the same bits.

    Parameters
    ----------
    terms : numpy.ndarray
    axis : int
    """
    terms = np.moveaxis(terms, axis, -1)
    if terms.shape[-1] == 0:
        return np.zeros(terms.shape[:-1])
    out = terms[..., 0].copy()
    for j in range(1, terms.shape[-1]):
        out += terms[..., j]
    return out


def interval_eval(fn: ca.Function, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Enclosures of the outputs of a one-input SX Function over boxes ``[lo, hi]``.

    Parameters
    ----------
    fn : casadi.Function
    lo, hi : numpy.ndarray, shape (B, n)
    """
    return IntervalFunction(fn)([lo], [hi])
