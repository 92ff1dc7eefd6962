"""Control Lyapunov functions as relaxed QP rows (the "CLF" of the classic CLF-CBF-QP, Ames et al. 2014)."""

from __future__ import annotations

import casadi as ca

from hocbf import _symbols as sym
from hocbf.errors import RelativeDegreeError, ShapeError
from hocbf.lie import lie_f, lie_g
from hocbf.row import Row
from hocbf.system import ControlAffineSystem

__all__ = ["CLF"]


class CLF(Row):
    """A relaxed control Lyapunov function row ``L_f V + (L_g V) u + rate * V <= delta``.

    A relaxed :class:`~hocbf.row.Row`: in the QP of :class:`hocbf.filter.SafetyFilter` (and of any row set it is
    stacked in) it adds one free slack variable ``delta`` (units of V per second) with the objective term
    ``1/2 * slack_weight * delta^2``, so the row can always be met and the hard rows keep priority. It is
    stored like an HOCBF row, ``A u + c + delta >= 0`` with ``A = -L_g V`` and ``c = -(L_f V + rate * V)``.

    Parameters
    ----------
    system : ControlAffineSystem
    V : casadi.SX
        Scalar Lyapunov candidate ``V(x, theta) >= 0`` (e.g. ``(v - v_d)^2``). ``L_g V`` must not be
        identically zero (relative degree 1).
    rate : float or str or casadi.SX
        Exponential decay rate (1/s), ``> 0``; a str names a symbolic parameter given at evaluation.
    slack_weight : float
        Weight of ``delta^2`` in the QP objective (``> 0``). Small values let the CLF yield readily.
    params : sequence of casadi.SX, optional
        Extra symbols used in ``V`` (e.g. a desired speed) that are not system parameters.
    name : str
        Row name.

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
    """

    kind = "CLF"

    def __init__(self, system: ControlAffineSystem, V, rate: float | str | ca.SX = 1.0, slack_weight: float = 1.0,
                 params=None, name: str = "clf"):
        super().__init__(system, name)
        self._V = ca.SX(V)
        if self._V.shape != (1, 1):
            raise ShapeError(f"V of CLF {self._name!r} must be a scalar expression, got shape {self._V.shape}")
        self._extra, extra_names = sym.as_symbols(params, f"params of CLF {self._name!r}")
        sym.check_no_controls(self._V, system.control_names, f"CLF {self._name!r}")
        sym.check_depends_only_on(
            self._V, system.state_names + system.param_names + extra_names, f"CLF {self._name!r}",
            "pass its symbols as params=[...] or declare them as system parameters",
        )
        self._rate = sym.positive_or_symbol(rate, f"rate of CLF {self._name!r}")
        self._set_slack_weight(slack_weight)
        self._lgV = lie_g(self._V, system)
        if sym.is_structural_zero(self._lgV):
            raise RelativeDegreeError(
                f"CLF {self._name!r}: L_g V is identically zero, so no control can decrease V directly; "
                "a CLF row needs relative degree 1 (choose V depending on a state the controls drive)"
            )
        self._lfV = lie_f(self._V, system)
        theta = [system.theta[i] for i in range(system.n_params)]
        theta += [self._extra[i] for i in range(self._extra.shape[0])]
        positive = {}
        if isinstance(self._rate, ca.SX):
            theta.append(self._rate)
            positive[self._rate.name()] = (f"rate of CLF {self._name!r}", "")
        self._set_params(theta, positive)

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
    def rate(self) -> float | ca.SX:
        """Decay rate (1/s): a float, or the SX symbol given at evaluation."""
        return self._rate

    @property
    def A(self) -> ca.SX:
        """``-L_g V``, shape (1, q)."""
        return -self._lgV

    @property
    def c(self) -> ca.SX:
        """``-(L_f V + rate V)``; the row is ``A u + c + delta >= 0``."""
        return -(self._lfV + self._rate * self._V)

    def __repr__(self) -> str:
        rate = self._rate.name() if isinstance(self._rate, ca.SX) else f"{self._rate:g}"
        return f"CLF({self._name!r}, V={self._V}, rate={rate}, slack_weight={self.slack_weight:g})"

    # --- numeric -----------------------------------------------------------------------------
    def _outputs(self) -> tuple[tuple[str, ca.SX, str], ...]:
        """:attr:`function` is ``(x, theta) -> (A (1, q), c, V)``; :meth:`evaluate` gives ``(A (q,), c, V)``."""
        return (("A", self.A, "row"), ("c", self.c, "scalar"), ("V", self._V, "scalar"))
