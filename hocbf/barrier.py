"""High-order control barrier functions: the psi chain and the affine constraint row (paper eq. NCBF)."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf.classk import ClassK, linear
from hocbf.errors import RelativeDegreeError, ShapeError
from hocbf.lie import RelativeDegree, check_time, lie_f, lie_f_power, lie_g, relative_degree
from hocbf.row import Row
from hocbf.system import ControlAffineSystem

__all__ = ["HOCBF", "HOCBFTerms", "MESSAGES"]

PenaltyLike = float | str | ca.SX | None

MESSAGES = {
    "orders": "{what} needs {m} entries (one per relative-degree order), got {got}",
    "entry_type": "{what} entries must be {kind}, got {got}",
}


class HOCBFTerms(NamedTuple):
    """The terms of ``L_f^m b + (L_g L_f^{m-1} b) u + O(b) + p_m alpha_m(psi_{m-1}) >= 0``.

    Attributes
    ----------
    lf_m_b : casadi.SX
        ``L_f^m b``.
    lg_lf_b : casadi.SX, shape (1, q)
        ``L_g L_f^{m-1} b``, the coefficients of ``u``.
    lower_order : casadi.SX
        ``O(b)``, the lower-order Lie derivative terms.
    class_k : casadi.SX
        ``p_m alpha_m(psi_{m-1})``.
    """

    lf_m_b: ca.SX       #: ``L_f^m b``, scalar
    lg_lf_b: ca.SX      #: ``L_g L_f^{m-1} b``, row (1, q)
    lower_order: ca.SX  #: ``O(b)``: the Lie derivatives of the lower class-K terms, scalar
    class_k: ca.SX      #: ``p_m alpha_m(psi_{m-1})``, scalar


class HOCBF(Row):
    """A (differentiable) high-order CBF for a control-affine system: a hard :class:`~hocbf.row.Row`.

    Builds ``psi_0 = b`` and ``psi_i = psi_{i-1}' + p_i alpha_i(psi_{i-1})`` for ``i = 1..m``, where
    ``m`` is the structural relative degree of ``b``, and the affine row
    ``psi_m = A(x, theta) u + c(x, theta) >= 0``. Its :attr:`function` returns ``(A, c, psi)`` and
    :meth:`evaluate` ``(A (q,), c, psi (m,))``; :attr:`value` is the barrier ``b``.

    Parameters
    ----------
    system : ControlAffineSystem
    barrier : casadi.SX
        Scalar ``b(x, theta)``; the safe set is ``b >= 0``.
    class_k : ClassK or sequence of ClassK
        ``alpha_1..alpha_m`` (one is repeated). Default: linear.
    penalties : float, str, casadi.SX, None, or a sequence of them
        ``p_1..p_m`` (one is repeated). A float is a fixed penalty (must be > 0); a str names a
        symbolic parameter (dCBF: the value comes at evaluation time, e.g. from a network; one name is one
        parameter, shared by every order and row that names it);
        an SX symbol is used as such; None makes a symbolic parameter named ``{name}_p{i}``.
    params : casadi.SX or sequence of casadi.SX, optional
        Extra symbols used in ``barrier`` that are not system parameters (obstacle position, radius...): scalar
        symbols, or vector and matrix symbols (``casadi.SX.sym("obstacles", 3, 2)``), each one parameter passed
        by its name as an array of its shape (see :attr:`~hocbf.row.Row.param_shapes`). The system's parameters
        (scalars, vectors, matrices) are parameters of the row too, under their own names.
    name : str
        Name of the row and prefix of generated penalty parameters.
    time : casadi.SX, optional
        The clock symbol ``t`` (s) of a time-varying barrier ``b(x, t, theta)`` (a moving obstacle, a time
        window). Every ``psi_i`` then uses the total derivative ``psi' = (dpsi/dx) f + dpsi/dt``, and ``t`` is
        a parameter of the row under its own name (given at evaluation time like any other, e.g.
        ``params={"t": 1.5}`` in :meth:`hocbf.SafetyFilter.filter` and the layer). It may also be a system
        parameter, for dynamics ``f(x, t)``, ``g(x, t)``.

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem
    >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> cbf = HOCBF(di, 1 - p, penalties=[1.0, 2.0], name="wall")
    >>> cbf.degree, cbf.param_names
    (2, ())
    """

    kind = "barrier"

    def __init__(self, system: ControlAffineSystem, barrier, class_k: ClassK | Sequence[ClassK] | None = None,
                 penalties: PenaltyLike | Sequence[PenaltyLike] = 1.0, params=None, name: str = "b", time=None):
        super().__init__(system, name)
        self._time = check_time(time, system)
        self._b = ca.SX(barrier)
        if self._b.shape != (1, 1):
            raise ShapeError(f"barrier {self._name!r} must be a scalar expression, got shape {self._b.shape}")
        what = f"params of barrier {self._name!r}"
        extra, extra_names = sym.declared_params(params, what)
        if self._time is not None and self._time.name() not in system.param_entry_names + extra_names:
            extra, extra_names = extra + sym.as_params(self._time, "time"), extra_names + (self._time.name(),)
        sym.check_no_controls(self._b, system.control_names, f"barrier {self._name!r}")
        sym.check_depends_only_on(
            self._b, system.state_names + system.param_entry_names + extra_names, f"barrier {self._name!r}",
            "pass its symbols as params=[...] or declare them as system parameters",
        )
        try:
            self._rd = relative_degree(system, self._b, params=list(extra), time=self._time)
        except RelativeDegreeError as err:
            raise RelativeDegreeError(f"barrier {self._name!r}: {err}") from None
        m = self._rd.degree
        self._alphas = _broadcast(class_k if class_k is not None else linear(), m, "class_k", ClassK)
        self._penalties = [self._penalty(p, i + 1) for i, p in enumerate(_broadcast(penalties, m, "penalties"))]
        positive: dict[str, tuple[str, str]] = {}
        for i, p in enumerate(self._penalties, start=1):
            if isinstance(p, ca.SX):
                positive.setdefault(p.name(), (self._penalty_label(i), sym.PENALTY_WHY))
        pen_syms = [p for p in self._penalties if isinstance(p, ca.SX)]
        self._set_params(list(system.param_symbols) + list(extra) + pen_syms, positive)
        self._build_chain()

    def _penalty(self, p: PenaltyLike, i: int):
        if p is None:
            return ca.SX.sym(f"{self._name}_p{i}")
        return sym.positive_or_symbol(p, self._penalty_label(i), sym.PENALTY_WHY)

    def _penalty_label(self, i: int) -> str:
        return f"penalty p{i} of barrier {self._name!r}"

    def _build_chain(self) -> None:
        self._psi, lg, lf, self._class_k_term = psi_chain(self._system, self._b, self._penalties, self._alphas,
                                                          self._time)
        self._A, self._c = lg, lf + self._class_k_term
        self._lf_m_b = lie_f_power(self._b, self._system, self._rd.degree, self._time)

    # --- structure ---------------------------------------------------------------------------
    @property
    def barrier(self) -> ca.SX:
        """``b(x, theta)``."""
        return self._b

    @property
    def relative_degree(self) -> RelativeDegree:
        return self._rd

    @property
    def time(self) -> ca.SX | None:
        """The clock symbol ``t`` of a time-varying barrier (a parameter of the row), or None."""
        return self._time

    @property
    def degree(self) -> int:
        """``m``, the relative degree (number of psi functions)."""
        return self._rd.degree

    @property
    def psi(self) -> tuple[ca.SX, ...]:
        """``(psi_0, ..., psi_{m-1})``; the sets ``C_i = {psi_{i-1} >= 0}``."""
        return self._psi

    @property
    def A(self) -> ca.SX:
        """Row ``L_g psi_{m-1} = L_g L_f^{m-1} b``, shape (1, q)."""
        return self._A

    @property
    def c(self) -> ca.SX:
        """``L_f psi_{m-1} + p_m alpha_m(psi_{m-1})``, scalar; the constraint is ``A u + c >= 0``."""
        return self._c

    @property
    def value(self) -> ca.SX:
        """The barrier ``b(x, theta)`` (the row keeps ``b >= 0``)."""
        return self._b

    @property
    def penalties(self) -> tuple[float | ca.SX, ...]:
        """``p_1..p_m``: floats (fixed) or SX symbols (given at evaluation)."""
        return tuple(self._penalties)

    @property
    def class_k(self) -> tuple[ClassK, ...]:
        return tuple(self._alphas)

    @cached_property
    def terms(self) -> HOCBFTerms:
        """The four terms of the paper's eq. (NCBF); ``A == lg_lf_b`` and ``c == lf_m_b + lower_order + class_k``."""
        lg_lf_b = lie_g(lie_f_power(self._b, self._system, self.degree - 1, self._time), self._system)
        lower = ca.simplify(self._c - self._class_k_term - self._lf_m_b)
        return HOCBFTerms(self._lf_m_b, lg_lf_b, lower, self._class_k_term)

    def __repr__(self) -> str:
        pens = ", ".join(p.name() if isinstance(p, ca.SX) else f"{p:g}" for p in self._penalties)
        alphas = ", ".join(a.name for a in self._alphas)
        return f"HOCBF({self._name!r}, b={self._b}, m={self.degree}, class_k=[{alphas}], penalties=[{pens}])"

    # --- numeric -----------------------------------------------------------------------------
    def _outputs(self) -> tuple[tuple[str, ca.SX, str], ...]:
        """:attr:`function` is ``(x, theta) -> (A (1, q), c, psi (m, 1))``."""
        return (("A", self._A, "row"), ("c", self._c, "scalar"), ("psi", ca.vertcat(*self._psi), "vector"))

    def in_safe_sets(self, x, params=None, tol: float = 0.0) -> np.ndarray:
        """For each ``C_i``, whether ``psi_{i-1}(x) >= -tol``; shape (m,) of bool.

        Theorem 1 (forward invariance) needs the initial state in every ``C_i``.

        Parameters
        ----------
        x : array_like, shape (n,)
            One state.
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`.
        tol : float
            Tolerance (units of each ``psi``).
        """
        return self.evaluate(x, params)[2] >= -tol


def psi_chain(system: ControlAffineSystem, output: ca.SX, penalties: Sequence, alphas: Sequence[ClassK],
              time: ca.SX | None = None) -> tuple[tuple[ca.SX, ...], ca.SX, ca.SX, ca.SX]:
    """The chain ``psi_0 = output``, ``psi_i = psi_{i-1}' + p_i alpha_i(psi_{i-1})`` up to its last, affine order.

    Parameters
    ----------
    system : ControlAffineSystem
    output : casadi.SX
        Scalar ``psi_0`` (a barrier ``b``, a Lyapunov function ``V``) of relative degree ``m = len(penalties)``.
    penalties : sequence of float or casadi.SX
        ``p_1..p_m``.
    alphas : sequence of ClassK
        ``alpha_1..alpha_m``.
    time : casadi.SX, optional
        The clock symbol: ``'`` is then the total derivative ``(d/dx) f + d/dt``.

    Returns
    -------
    tuple
        ``(psi_0..psi_{m-1}, L_g psi_{m-1} (1, q), L_f psi_{m-1}, p_m alpha_m(psi_{m-1}))``, so that
        ``psi_m = L_f psi_{m-1} + (L_g psi_{m-1}) u + p_m alpha_m(psi_{m-1})``.
    """
    m = len(penalties)
    psi = [output]
    for i in range(1, m):
        psi.append(lie_f(psi[-1], system, time) + penalties[i - 1] * alphas[i - 1](psi[-1]))
    last = psi[-1]
    return tuple(psi), lie_g(last, system), lie_f(last, system, time), penalties[m - 1] * alphas[m - 1](last)


def _broadcast(value, m: int, what: str, kind: type | None = None) -> list:
    """``value`` as ``m`` entries, one per relative-degree order (a single value is repeated)."""
    is_seq = isinstance(value, Sequence) and not isinstance(value, str)
    items = list(value) if is_seq else [value] * m
    if len(items) != m:
        raise ShapeError(MESSAGES["orders"].format(what=what, m=m, got=len(items)))
    if kind is not None:
        for item in items:
            if not isinstance(item, kind):
                raise TypeError(MESSAGES["entry_type"].format(what=what, kind=kind.__name__, got=type(item).__name__))
    return items
