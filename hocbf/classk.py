"""Class-K (and extended class-K) functions ``alpha(psi)`` used in the HOCBF chain.

Each function is multiplied by a penalty ``p_i`` in :class:`hocbf.HOCBF`
(``psi_i = psi_{i-1}' + p_i alpha_i(psi_{i-1})``), so the functions here carry no gain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["ClassK", "linear", "power", "custom"]

_PROBE = np.linspace(0.0, 2.0, 41)


@dataclass(frozen=True)
class ClassK:
    """An extended class-K function: continuous, strictly increasing, ``alpha(0) = 0``.

    Attributes
    ----------
    name : str
        Human-readable form, e.g. ``"psi"`` or ``"psi^3"``.
    fn : callable
        ``fn(psi)`` on a casadi.SX scalar.
    """

    name: str
    fn: Callable[[ca.SX], ca.SX]

    def __call__(self, psi):
        return self.fn(psi)


def linear() -> ClassK:
    """``alpha(psi) = psi`` (the usual choice; with penalty p: ``p psi``)."""
    return ClassK("psi", lambda psi: psi)


def power(exponent: float) -> ClassK:
    """``alpha(psi) = sign(psi) |psi|^r``; for odd integer ``r`` simply ``psi^r`` (smooth).

    ``r > 0``. Both are extended class-K (defined for negative ``psi`` too, so the chain also
    pulls a state that starts outside the safe set back in).
    """
    r = float(exponent)
    if not r > 0:
        raise ValueError(f"power class-K needs a positive exponent, got {exponent}")
    if r.is_integer() and int(r) % 2 == 1:
        k = int(r)
        return ClassK(f"psi^{k}", lambda psi: psi**k)
    return ClassK(f"sign(psi)|psi|^{r:g}", lambda psi: ca.sign(psi) * ca.fabs(psi) ** r)


def custom(fn: Callable[[ca.SX], ca.SX], name: str = "custom") -> ClassK:
    """Wrap a user callable (on casadi.SX scalars), checked to be 0 at 0 and increasing on [0, 2]."""
    if not callable(fn):
        raise TypeError(f"class-K function must be callable, got {type(fn).__name__}")
    s = ca.SX.sym("s")
    probe = ca.Function("alpha", [s], [ca.SX(fn(s))])
    values = np.array([float(probe(v)) for v in _PROBE])
    if abs(float(probe(0.0))) > 1e-12:
        raise ValueError(f"class-K function {name!r} must satisfy alpha(0) = 0, got {float(probe(0.0))}")
    if not np.all(np.diff(values) > 0):
        raise ValueError(f"class-K function {name!r} must be strictly increasing (checked on [0, 2])")
    return ClassK(name, fn)
