"""Control Lyapunov functions of any relative degree as relaxed QP rows (the CLF of the CLF-CBF-QP).

Relative degree 1 is the exponentially stabilising CLF of the CLF-CBF-QP (Ames, Grizzle, Tabuada, "Control barrier
function based quadratic programs with application to adaptive cruise control", CDC 2014):
``L_f V + (L_g V) u + rate V <= delta``. A ``V`` of relative degree ``m > 1`` (the position error of a double
integrator) gets the HOCBF's chain (Xiao and Belta, "High-order control barrier functions", IEEE TAC 2022) with
``psi_0 = V`` and the inequality reversed: the high-order CLF (HOCLF), which Xiao, Belta and Cassandras combine with
barriers in "High order control Lyapunov-barrier functions for temporal logic specifications" (ACC 2021,
arXiv:2102.06787)::

    psi_0 = V,    psi_i = psi_{i-1}' + p_i alpha_i(psi_{i-1})   (i = 1..m),    psi_m <= delta,

where ``psi_m = L_f psi_{m-1} + (L_g psi_{m-1}) u + p_m alpha_m(psi_{m-1})`` is the first order affine in ``u``
(``L_g psi_{m-1} = L_g L_f^{m-1} V``) and ``delta`` is the row's QP slack.

What it guarantees: with ``delta = 0`` along a solution, ``psi_{m-1}' <= -p_m alpha_m(psi_{m-1})``, so
``limsup psi_{m-1} <= 0``, and order by order ``limsup V <= 0``: ``V -> 0``. With linear class-K functions the
bound is explicit: ``V(t) <= y(t)``, where ``prod_i (d/dt + p_i) y = 0`` with ``psi_i(y)(0) = psi_i(V)(0)``
(the comparison lemma at each order, the kernels ``exp(-p_i t)`` being positive), a sum of decaying exponentials;
a bounded slack ``0 <= delta <= delta_max`` leaves ``limsup V <= delta_max / (p_1 ... p_m)``. The slack is needed
where the control loses authority: for a ``V`` with its minimum at the target, ``L_g L_f^{m-1} V`` vanishes there
when ``m > 1``, so close to the target the row holds only with ``delta > 0`` and ``V`` settles in a neighbourhood
of 0 whose size the slack weight sets.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from hocbf import _symbols as sym
from hocbf.barrier import PenaltyLike, _broadcast, psi_chain
from hocbf.classk import ClassK, linear
from hocbf.errors import RelativeDegreeError, ShapeError
from hocbf.lie import RelativeDegree, relative_degree
from hocbf.row import Row
from hocbf.system import ControlAffineSystem

__all__ = ["CLF", "MESSAGES"]

MESSAGES = {
    "scalar": "V of CLF {name!r} must be a scalar expression, got shape {shape}",
    "undefined": (
        "CLF {name!r}: no control of {controls} appears in the first {n} time derivatives of V = {V}, so its "
        "relative degree is undefined and no control can decrease V; choose V depending on states the controls "
        "reach"
    ),
    "rate_order": (
        "CLF {name!r} has relative degree {m}: it has one rate per order, p_1..p_{m}; read rates[0] (or rates) "
        "instead of rate"
    ),
}


class CLF(Row):
    """A relaxed control Lyapunov function row of relative degree ``m >= 1``: ``psi_m(x, u) <= delta``.

    A relaxed :class:`~hocbf.row.Row`: in the QP of :class:`hocbf.filter.SafetyFilter` (and of any row set it is
    stacked in) it adds one free slack variable ``delta`` (units of ``psi_m``: V per second^m) with the objective
    term ``1/2 * slack_weight * delta^2``, so the row can always be met and the hard rows keep priority. The chain
    is the HOCBF's with ``psi_0 = V`` (see the module docstring for the convention, its sources and its
    guarantee); the relative degree ``m`` is structural (:func:`hocbf.lie.relative_degree`). The row is stored
    like an HOCBF row, ``A u + c + delta >= 0`` with ``A = -L_g psi_{m-1}`` and
    ``c = -(L_f psi_{m-1} + p_m alpha_m(psi_{m-1}))``; for ``m = 1`` and the default linear class-K that is
    ``A = -L_g V``, ``c = -(L_f V + rate V)``.

    Parameters
    ----------
    system : ControlAffineSystem
    V : casadi.SX
        Scalar Lyapunov candidate ``V(x, theta) >= 0`` (e.g. ``(v - v_d)^2``, relative degree 1, or ``(p - p_d)^2``
        for a double integrator, relative degree 2). Some control must appear in one of its first ``n`` time
        derivatives.
    rate : float, str, casadi.SX or a sequence of them
        The rates ``p_1..p_m`` (1/s), ``> 0``, one per order (one value is repeated): a float is fixed, a str
        names a symbolic parameter given at evaluation (one name is one parameter), an SX symbol is used as such.
    slack_weight : float
        Weight of ``delta^2`` in the QP objective (``> 0``). Small values let the CLF yield readily.
    params : casadi.SX or sequence of casadi.SX, optional
        Extra symbols used in ``V`` (a desired speed, a goal position) that are not system parameters: scalars,
        or vector and matrix symbols, each one parameter (see :attr:`~hocbf.row.Row.param_shapes`).
    name : str
        Row name.
    class_k : ClassK or sequence of ClassK, optional
        ``alpha_1..alpha_m`` (one is repeated; default linear, the exponential CLF). Extended class-K: the chain's
        ``psi_i`` take both signs.

    Raises
    ------
    ShapeError
        ``V`` is not scalar, or ``rate`` / ``class_k`` has not ``m`` entries.
    RelativeDegreeError
        No control appears in the first ``n`` time derivatives of ``V``.
    NameMismatchError
        ``V`` uses a control or an undeclared symbol.
    PenaltyError
        A fixed rate is not a finite number ``> 0``.

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem
    >>> v, a = ca.SX.sym("v"), ca.SX.sym("a")
    >>> sys1 = ControlAffineSystem.from_dynamics([v], [a], [a])
    >>> clf = CLF(sys1, (v - 3) ** 2, rate=2.0, slack_weight=10.0, name="speed")
    >>> A, c, V = clf.evaluate([1.0])
    >>> A, c, V      # A = -2 (v - 3), c = -rate * V
    (array([4.]), -8.0, 4.0)

    A double integrator's position error has relative degree 2 (``psi_1 = V' + p_1 V = 2 p v + p_1 p^2``):

    >>> p = ca.SX.sym("p")
    >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> goal = CLF(di, p**2, rate=[1.0, 2.0], name="goal")
    >>> A, c, V = goal.evaluate([1.0, 0.5])   # A = -2 p, c = -(2 v^2 + 2 p_1 p v + p_2 psi_1)
    >>> goal.degree, A, c
    (2, array([-2.]), -5.5)
    """

    kind = "CLF"

    def __init__(self, system: ControlAffineSystem, V, rate: PenaltyLike | Sequence[PenaltyLike] = 1.0,
                 slack_weight: float = 1.0, params=None, name: str = "clf",
                 class_k: ClassK | Sequence[ClassK] | None = None):
        super().__init__(system, name)
        self._V = ca.SX(V)
        if self._V.shape != (1, 1):
            raise ShapeError(MESSAGES["scalar"].format(name=self._name, shape=self._V.shape))
        what = f"params of CLF {self._name!r}"
        extra, extra_names = sym.declared_params(params, what)
        sym.check_no_controls(self._V, system.control_names, f"CLF {self._name!r}")
        sym.check_depends_only_on(
            self._V, system.state_names + system.param_entry_names + extra_names, f"CLF {self._name!r}",
            "pass its symbols as params=[...] or declare them as system parameters",
        )
        try:
            self._rd = relative_degree(system, self._V, params=list(extra))
        except RelativeDegreeError:
            raise RelativeDegreeError(MESSAGES["undefined"].format(
                name=self._name, controls=list(system.control_names), n=system.n_states, V=self._V)) from None
        m = self._rd.degree
        self._alphas = _broadcast(class_k if class_k is not None else linear(), m, f"class_k of CLF {self._name!r}",
                                  ClassK)
        rates = _broadcast(rate, m, f"rate of CLF {self._name!r}")
        self._rates = tuple(sym.positive_or_symbol(r, self._rate_label(i, m)) for i, r in enumerate(rates, start=1))
        self._set_slack_weight(slack_weight)
        self._psi, self._lg, self._lf, self._class_k_term = psi_chain(system, self._V, self._rates, self._alphas)
        positive: dict[str, tuple[str, str]] = {}
        for i, r in enumerate(self._rates, start=1):
            if isinstance(r, ca.SX):
                positive.setdefault(r.name(), (self._rate_label(i, m), ""))
        symbolic = [r for r in self._rates if isinstance(r, ca.SX)]
        self._set_params(list(system.param_symbols) + list(extra) + symbolic, positive)

    def _rate_label(self, i: int, m: int) -> str:
        return f"rate of CLF {self._name!r}" if m == 1 else f"rate p{i} of CLF {self._name!r}"

    # --- structure ---------------------------------------------------------------------------
    @property
    def V(self) -> ca.SX:
        """``V(x, theta)``."""
        return self._V

    @property
    def value(self) -> ca.SX:
        """The Lyapunov function ``V(x, theta)`` (the row drives it down)."""
        return self._V

    @property
    def relative_degree(self) -> RelativeDegree:
        """The structural relative degree of ``V``."""
        return self._rd

    @property
    def degree(self) -> int:
        """``m``, the relative degree (number of psi functions)."""
        return self._rd.degree

    @property
    def psi(self) -> tuple[ca.SX, ...]:
        """``(psi_0, ..., psi_{m-1})`` with ``psi_0 = V``."""
        return self._psi

    @property
    def rates(self) -> tuple[float | ca.SX, ...]:
        """``p_1..p_m`` (1/s): floats (fixed) or SX symbols (given at evaluation)."""
        return self._rates

    @property
    def rate(self) -> float | ca.SX:
        """The decay rate (1/s) of a relative-degree-1 CLF: a float, or the SX symbol given at evaluation.

        Raises
        ------
        AttributeError
            For ``m > 1`` (read :attr:`rates`).
        """
        if len(self._rates) != 1:
            raise AttributeError(MESSAGES["rate_order"].format(name=self._name, m=len(self._rates)))
        return self._rates[0]

    @property
    def class_k(self) -> tuple[ClassK, ...]:
        """``alpha_1..alpha_m``."""
        return tuple(self._alphas)

    @property
    def A(self) -> ca.SX:
        """``-L_g psi_{m-1}`` (``-L_g V`` for ``m = 1``), shape (1, q)."""
        return -self._lg

    @property
    def c(self) -> ca.SX:
        """``-(L_f psi_{m-1} + p_m alpha_m(psi_{m-1}))``; the row is ``A u + c + delta >= 0``."""
        return -(self._lf + self._class_k_term)

    def __repr__(self) -> str:
        rates = ", ".join(r.name() if isinstance(r, ca.SX) else f"{r:g}" for r in self._rates)
        rates = rates if len(self._rates) == 1 else f"[{rates}]"
        alphas = "" if all(a.name == "psi" for a in self._alphas) else \
            f", class_k=[{', '.join(a.name for a in self._alphas)}]"
        return f"CLF({self._name!r}, V={self._V}, rate={rates}{alphas}, slack_weight={self.slack_weight:g})"

    # --- numeric -----------------------------------------------------------------------------
    def _outputs(self) -> tuple[tuple[str, ca.SX, str], ...]:
        """:attr:`function` is ``(x, theta) -> (A (1, q), c, V)``; :meth:`evaluate` gives ``(A (q,), c, V)``."""
        return (("A", self.A, "row"), ("c", self.c, "scalar"), ("V", self._V, "scalar"))
