"""Class-K (and extended class-K) functions ``alpha(psi)`` used in the HOCBF chain.

Each function is multiplied by a penalty ``p_i`` in :class:`hocbf.HOCBF`
(``psi_i = psi_{i-1}' + p_i alpha_i(psi_{i-1})``), so the functions here carry no gain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["ClassK", "linear", "power", "custom", "MESSAGES", "PROBE"]

_MAGNITUDES = np.logspace(-6, 6, 49)
#: where :func:`custom` checks a user function: 0 and +-1e-6 .. +-1e6 (four points per decade), increasing
PROBE = np.concatenate([-_MAGNITUDES[::-1], [0.0], _MAGNITUDES])

MESSAGES = {
    "callable": "class-K function must be callable, got {got}",
    "exponent": "power class-K needs a positive exponent, got {got}",
    "offset": "class-K function {name!r} must satisfy alpha(0) = 0, got {value}",
    "nonfinite": "class-K function {name!r} must be finite on +-1e6, got alpha({s:.3g}) = {value}",
    "sign": (
        "class-K function {name!r} must have the sign of its argument (extended class-K: it also pulls a state "
        "outside the safe set back), got alpha({s:.3g}) = {value:.3g}; a decreasing function, or an even power such as "
        "s**2, flips the condition (for b < 0): use power(r) (sign(s) |s|^r)"
    ),
    "increasing": (
        "class-K function {name!r} must be strictly increasing through 0 (checked at 0 and +-1e-6 .. +-1e6), got "
        "alpha({s0:.3g}) = {v0:.6g} >= alpha({s1:.3g}) = {v1:.6g} (flat or saturating to a constant)"
    ),
}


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

    Parameters
    ----------
    exponent : float
        ``r > 0``.
    """
    r = float(exponent)
    if not r > 0:
        raise ValueError(MESSAGES["exponent"].format(got=exponent))
    if r.is_integer() and int(r) % 2 == 1:
        k = int(r)
        return ClassK(f"psi^{k}", lambda psi: psi**k)
    return ClassK(f"sign(psi)|psi|^{r:g}", lambda psi: ca.sign(psi) * ca.fabs(psi) ** r)


def custom(fn: Callable[[ca.SX], ca.SX], name: str = "custom") -> ClassK:
    """Wrap a user callable (on casadi.SX scalars) as an extended class-K function, after checking it.

    On the grid :data:`PROBE` (0 and +-1e-6 .. +-1e6, both signs) the function must be finite, vanish at 0,
    have the sign of its argument and increase strictly. That rejects an offset (``s + 1``), an even power
    (``s**2``, which flips the condition for ``b < 0``), a decreasing, flat or saturating function (``tanh``
    is constant in float64 beyond ~20) and one that overflows (``sinh``).

    Parameters
    ----------
    fn : callable
        ``fn(psi) -> SX`` on a casadi.SX scalar: strictly increasing with ``fn(0) = 0``.
    name : str
        Name shown in ``repr`` and messages.

    Raises
    ------
    TypeError
        ``fn`` is not callable.
    ValueError
        A check fails; the message names the check and the offending point.
    """
    if not callable(fn):
        raise TypeError(MESSAGES["callable"].format(got=type(fn).__name__))
    s = ca.SX.sym("s")
    probe = ca.Function("alpha", [s], [ca.SX(fn(s))])
    values = np.asarray(probe.map(PROBE.size)(PROBE.reshape(1, -1))).ravel()
    zero = PROBE.size // 2
    bad = np.nonzero(~np.isfinite(values))[0]
    if bad.size:
        raise ValueError(MESSAGES["nonfinite"].format(name=name, s=PROBE[bad[0]], value=values[bad[0]]))
    if abs(values[zero]) > 1e-12:
        raise ValueError(MESSAGES["offset"].format(name=name, value=values[zero]))
    bad = np.nonzero(values * PROBE < 0)[0]
    if bad.size:
        raise ValueError(MESSAGES["sign"].format(name=name, s=PROBE[bad[0]], value=values[bad[0]]))
    bad = np.nonzero(~(np.diff(values) > 0))[0]
    if bad.size:
        i = bad[0]
        raise ValueError(MESSAGES["increasing"].format(name=name, s0=PROBE[i], v0=values[i], s1=PROBE[i + 1],
                                                       v1=values[i + 1]))
    return ClassK(name, fn)
