"""Lie derivatives and the structural relative degree of an output of a control-affine system.

Every function takes an optional ``time`` symbol ``t``: an expression may then depend on ``t`` explicitly
(a moving obstacle, a time window) and the derivative along the flow is the total one,
``dh/dt = (dh/dx) f + dh/dt|_x`` (the partial time derivative joins the drift term; ``g`` is unchanged).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from hocbf import _symbols as sym
from hocbf.errors import NameMismatchError, RelativeDegreeError, ShapeError
from hocbf.system import ControlAffineSystem

__all__ = ["lie_f", "lie_g", "lie_f_power", "RelativeDegree", "relative_degree", "check_time", "MESSAGES"]

MESSAGES = {
    "max_order": (
        "max_order must be an integer >= 1 (the highest time derivative searched for a control), got {got!r}; "
        "leave it None to search up to the number of states"
    ),
    "time": (
        "time must be one scalar casadi.SX.sym symbol (the clock t, s), got {got}; pass the symbol itself, "
        "not an expression of it"
    ),
    "time_state": "time symbol {name!r} is a state or a control of the system; give the clock its own symbol",
}


def _scalar(expr, what: str) -> ca.SX:
    expr = ca.SX(expr)
    if expr.shape != (1, 1):
        raise ShapeError(f"{what} must be a scalar expression, got shape {expr.shape}")
    return expr


def check_time(time, system: ControlAffineSystem) -> ca.SX | None:
    """``time`` as a scalar SX symbol (or None), refused when it is not one or is a state or control.

    Parameters
    ----------
    time : casadi.SX or None
        The clock symbol ``t`` (s).
    system : ControlAffineSystem
        The system whose states and controls it must not be.

    Raises
    ------
    TypeError
        ``time`` is not one scalar symbol.
    NameMismatchError
        ``time`` is named like a state or a control.
    """
    if time is None:
        return None
    if not (isinstance(time, ca.SX) and time.shape == (1, 1) and time.is_symbolic()):
        raise TypeError(MESSAGES["time"].format(got=time))
    if time.name() in system.state_names + system.control_names:
        raise NameMismatchError(MESSAGES["time_state"].format(name=time.name()))
    return time


def lie_f(expr, system: ControlAffineSystem, time=None) -> ca.SX:
    """``L_f h = (dh/dx) f`` (plus ``dh/dt`` with ``time``), a scalar SX (parameters have zero time derivative).

    Parameters
    ----------
    expr : casadi.SX
        A scalar function ``h(x, theta)`` (or ``h(x, t, theta)``) of the system's states and parameters.
    system : ControlAffineSystem
        The system whose drift ``f`` is used.
    time : casadi.SX, optional
        The clock symbol ``t`` (s); its partial derivative ``dh/dt`` is added.
    """
    expr = _scalar(expr, "expr")
    out = ca.mtimes(ca.jacobian(expr, system.x), system.f)
    time = check_time(time, system)
    return out if time is None else out + ca.jacobian(expr, time)


def lie_g(expr, system: ControlAffineSystem) -> ca.SX:
    """``L_g h = (dh/dx) g``, an SX row of shape (1, q).

    Parameters
    ----------
    expr : casadi.SX
        A scalar function ``h(x, theta)`` of the system's states and parameters.
    system : ControlAffineSystem
        The system whose input matrix ``g`` is used.
    """
    expr = _scalar(expr, "expr")
    return ca.mtimes(ca.jacobian(expr, system.x), system.g)


def lie_f_power(expr, system: ControlAffineSystem, order: int, time=None) -> ca.SX:
    """``L_f^order h`` (``order >= 0``; with ``time``, the total derivative ``order`` times).

    Parameters
    ----------
    expr : casadi.SX
        A scalar function ``h(x, theta)`` of the system's states and parameters.
    system : ControlAffineSystem
        The system whose drift ``f`` is used.
    order : int
        How many times to differentiate along ``f`` (``>= 0``).
    time : casadi.SX, optional
        The clock symbol ``t`` (s).
    """
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    out = _scalar(expr, "expr")
    for _ in range(order):
        out = lie_f(out, system, time)
    return out


@dataclass(frozen=True)
class RelativeDegree:
    """Structural relative degree of a scalar output.

    Attributes
    ----------
    degree : int
        ``m``: the first order at which some control appears (``L_g L_f^{m-1} h`` not identically 0).
    per_input : tuple of (int or None)
        For each control, the order at which it first appears; None if it never does within ``n`` orders.
    control_names : tuple of str
    """

    degree: int
    per_input: tuple[int | None, ...]
    control_names: tuple[str, ...]

    @property
    def is_uniform(self) -> bool:
        """True when every control appears at the same order ``m``."""
        return all(k == self.degree for k in self.per_input)

    def describe(self) -> str:
        """One line: the degree, and per input where it differs."""
        parts = [f"{c}: {'never' if k is None else k}" for c, k in zip(self.control_names, self.per_input)]
        kind = "uniform" if self.is_uniform else "mixed"
        return f"relative degree {self.degree} ({kind}; {', '.join(parts)})"


def relative_degree(system: ControlAffineSystem, output, max_order: int | None = None,
                    params=None, time=None) -> RelativeDegree:
    """Decide the relative degree of ``output`` structurally, from the symbolic expressions.

    A control ``u_j`` appears at order ``k`` when ``L_{g_j} L_f^{k-1} h`` is not identically zero
    (checked on the simplified SX graph, never by sampling states); with ``time``, ``L_f`` is the total
    derivative ``(d/dx) f + d/dt``.

    Parameters
    ----------
    system : ControlAffineSystem
    output : casadi.SX
        Scalar expression in the states and parameters.
    max_order : int, optional
        Highest order searched, ``>= 1``; defaults to the number of states ``n``.
    params : casadi.SX or sequence of casadi.SX, optional
        Extra time-invariant symbols the output may use besides the system parameters: scalars, vectors and
        matrices (``casadi.SX.sym("c", 2)``).
    time : casadi.SX, optional
        The clock symbol ``t`` (s) the output may depend on.

    Raises
    ------
    ValueError
        If ``max_order`` is not an integer ``>= 1``.
    RelativeDegreeError
        If no control appears within ``max_order`` derivatives.
    """
    output = _scalar(output, "output")
    _, extra = sym.declared_params(params, "params")
    time = check_time(time, system)
    clock = () if time is None else (time.name(),)
    read = [n for j, n in enumerate(system.control_names) if ca.depends_on(output, system.u[j])]
    if read:
        raise RelativeDegreeError(f"the output depends on the controls {read} directly (relative degree 0)")
    sym.check_depends_only_on(
        output, system.state_names + system.param_entry_names + extra + clock, "the output",
        "an output may only use the system's states and parameters (pass others as params=[...])",
    )
    if max_order is None:
        max_order = system.n_states
    elif isinstance(max_order, bool) or int(max_order) != max_order or max_order < 1:
        raise ValueError(MESSAGES["max_order"].format(got=max_order))
    max_order = int(max_order)
    per_input: list[int | None] = [None] * system.n_controls
    lf_k = output
    for k in range(1, max_order + 1):
        lg = lie_g(lf_k, system)
        for j in range(system.n_controls):
            if per_input[j] is None and not sym.is_structural_zero(lg[0, j]):
                per_input[j] = k
        if all(p is not None for p in per_input):
            break
        lf_k = lie_f(lf_k, system, time)
    found = [k for k in per_input if k is not None]
    if not found:
        raise RelativeDegreeError(
            f"no control of {list(system.control_names)} appears in the first {max_order} time derivatives "
            f"of {output}: the relative degree is undefined (is the barrier uncontrollable, e.g. constant "
            "or a function of states the controls cannot reach?)"
        )
    return RelativeDegree(min(found), tuple(per_input), system.control_names)
