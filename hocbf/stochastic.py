"""Stochastic CBFs for Ito dynamics ``dx = (f(x) + g(x) u) dt + sigma(x) dW`` and their bound on leaving the set.

For a twice differentiable barrier ``h`` the drift of ``h(x_t)`` is the generator

``L h(x, u) = (dh/dx) (f + g u) + 1/2 tr(sigma^T (d^2 h / dx^2) sigma)``,

and the stochastic zeroing CBF condition of Clark ("Control barrier functions for stochastic systems",
Automatica 2021) is the row ``L h + p alpha(h) >= 0``, affine in ``u``. Unlike the deterministic row it does not
make ``{h >= 0}`` invariant: the noise can still carry the state out. With ``alpha(h) = h`` (rate ``lambda = p``)
and ``0 <= h <= h_sup`` on the safe set, :func:`exit_probability_bound` gives

``P(h(x_t) < 0 for some t in [0, T]) <= 1 - (h(x_0) / h_sup) exp(-lambda T)``,

the continuous-time counterpart of the bound of Cosner, Culbertson, Taylor and Ames ("Robust safety under
stochastic uncertainty with discrete-time control barrier functions", RSS 2023), by the supermartingale
argument of Kushner (1967) that Santoyo, Dutreix and Coogan use ("A barrier function approach to finite-time
stochastic system verification and control", Automatica 2021). Proof: up to the exit time ``tau``,
``M_t = 1 - exp(-lambda (T - t)) h(x_t) / h_sup`` has drift ``-exp(-lambda (T - t)) (L h + lambda h) / h_sup <= 0``
and lies in ``[0, 1]``; it equals 1 at an exit, so Ville's inequality bounds the exit probability by ``M_0``.
The bound needs the row to hold at every instant (a fine control period) and only ``u`` enters the row, so the
relative degree of ``h`` must be 1.
"""

from __future__ import annotations

import math
from numbers import Real

import casadi as ca

from hocbf import _symbols as sym
from hocbf.classk import ClassK, linear
from hocbf.errors import NotAffineError, RelativeDegreeError, ShapeError
from hocbf.lie import lie_f, lie_g
from hocbf.row import Row
from hocbf.system import ControlAffineSystem

__all__ = ["StochasticCBF", "exit_probability_bound", "MESSAGES"]

MESSAGES = {
    "barrier": "barrier of {label} must be a scalar expression, got shape {got}",
    "sigma": (
        "sigma of {label} must be an (n, d) matrix with n = {n} rows (one per state, d noise channels), got shape "
        "{got}"
    ),
    "sigma_u": "sigma of {label} depends on the controls; the diffusion of dx = (f + g u) dt + sigma dW may not",
    "class_k": "class_k of {label} must be a ClassK (hocbf.linear(), power(r), custom(fn)), got {got}",
    "degree": (
        "{label}: the controls do not appear in L_g h (relative degree > 1); a stochastic CBF row needs relative "
        "degree 1: use a barrier the controls act on directly"
    ),
    "bound": (
        "exit_probability_bound needs finite 0 <= h0 <= h_sup with h_sup > 0, rate >= 0 and horizon >= 0, got "
        "h0={h0!r}, h_sup={h_sup!r}, rate={rate!r}, horizon={horizon!r}"
    ),
}


class StochasticCBF(Row):
    """The stochastic zeroing CBF row ``L h(x, u) + p alpha(h) >= 0`` of Ito dynamics (a hard row).

    ``A = L_g h`` and ``c = L_f h + 1/2 tr(sigma^T Hess(h) sigma) + p alpha(h)``; :attr:`value` is ``h``.

    Parameters
    ----------
    system : ControlAffineSystem
        The drift ``f + g u``.
    barrier : casadi.SX
        Scalar ``h(x, theta)``, twice differentiable; the safe set is ``h >= 0``.
    sigma : casadi.SX or array_like, shape (n, d)
        Diffusion ``sigma(x, theta)`` (units of the states per sqrt(s)); it may not depend on ``u``.
    penalty : float, str or casadi.SX
        ``p`` (1/s): a number > 0, or the name of a symbolic parameter (checked > 0 at evaluation).
    class_k : ClassK, optional
        ``alpha``; linear by default (the case :func:`exit_probability_bound` covers).
    params : casadi.SX or sequence of casadi.SX, optional
        Extra symbols used in ``barrier`` or ``sigma`` that are not system parameters: scalars, or vector and
        matrix symbols, each one parameter (see :attr:`~hocbf.row.Row.param_shapes`).
    name : str
        Row name.

    Raises
    ------
    ShapeError
        ``barrier`` is not scalar or ``sigma`` does not have ``n`` rows.
    NotAffineError
        ``sigma`` depends on the controls.
    RelativeDegreeError
        No control appears in ``L_g h``.

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem
    >>> x, u = ca.SX.sym("x"), ca.SX.sym("u")
    >>> si = ControlAffineSystem.from_dynamics([x], [u], [u])
    >>> row = StochasticCBF(si, 1 - x**2, sigma=0.5, penalty=2.0, name="interval")
    >>> A, c, h = row.evaluate([0.5])        # A = -2 x, c = -sigma^2 + p (1 - x^2)
    >>> float(A[0]), c, h
    (-1.0, 1.25, 0.75)
    """

    kind = "stochastic barrier"

    def __init__(self, system: ControlAffineSystem, barrier, sigma, penalty=1.0, class_k: ClassK | None = None,
                 params=None, name: str = "h"):
        super().__init__(system, name)
        self._h = ca.SX(barrier)
        if self._h.shape != (1, 1):
            raise ShapeError(MESSAGES["barrier"].format(label=self.label, got=self._h.shape))
        sigma = sym.as_matrix(sigma, "sigma")
        if sigma.shape[0] != system.n_states and sigma.shape == (1, 1):
            sigma = sigma * ca.SX.eye(system.n_states)
        if sigma.shape[0] != system.n_states or sigma.shape[1] < 1:
            raise ShapeError(MESSAGES["sigma"].format(label=self.label, n=system.n_states, got=sigma.shape))
        if ca.depends_on(sigma, system.u):
            raise NotAffineError(MESSAGES["sigma_u"].format(label=self.label))
        extra, extra_names = sym.declared_params(params, f"params of {self.label}")
        allowed = system.state_names + system.param_entry_names + extra_names
        hint = "pass its symbols as params=[...] or declare them as system parameters"
        sym.check_depends_only_on(self._h, allowed, self.label, hint)
        sym.check_depends_only_on(sigma, allowed, f"sigma of {self.label}", hint)
        self._sigma = sigma
        self._alpha = class_k if class_k is not None else linear()
        if not isinstance(self._alpha, ClassK):
            raise TypeError(MESSAGES["class_k"].format(label=self.label, got=type(self._alpha).__name__))
        self._p = sym.positive_or_symbol(penalty, f"penalty of {self.label}", sym.PENALTY_WHY)
        self._A = lie_g(self._h, system)
        if sym.is_structural_zero(self._A):
            raise RelativeDegreeError(MESSAGES["degree"].format(label=self.label))
        hess = ca.hessian(self._h, system.x)[0]
        self._generator = 0.5 * ca.trace(ca.mtimes([sigma.T, hess, sigma]))
        self._c = lie_f(self._h, system) + self._generator + self._p * self._alpha(self._h)
        positive = {}
        symbols = list(system.param_symbols) + list(extra)
        if isinstance(self._p, ca.SX):
            positive[self._p.name()] = (f"penalty of {self.label}", sym.PENALTY_WHY)
            symbols.append(self._p)
        self._set_params(symbols, positive)

    @property
    def A(self) -> ca.SX:
        """``L_g h``, shape (1, q)."""
        return self._A

    @property
    def c(self) -> ca.SX:
        """``L_f h + 1/2 tr(sigma^T Hess(h) sigma) + p alpha(h)``, scalar."""
        return self._c

    @property
    def value(self) -> ca.SX:
        """The barrier ``h``."""
        return self._h

    @property
    def sigma(self) -> ca.SX:
        """The diffusion, shape (n, d)."""
        return self._sigma

    @property
    def generator_term(self) -> ca.SX:
        """The Ito correction ``1/2 tr(sigma^T Hess(h) sigma)`` of the generator, scalar."""
        return self._generator

    @property
    def penalties(self) -> tuple:
        """``(p,)``: a float or an SX symbol (given at evaluation)."""
        return (self._p,)

    @property
    def class_k(self) -> ClassK:
        return self._alpha


def exit_probability_bound(h0: float, h_sup: float, rate: float, horizon: float) -> float:
    """``1 - (h0 / h_sup) exp(-rate horizon)``: a bound on the probability of leaving ``{h >= 0}`` within ``horizon``.

    Holds for a :class:`StochasticCBF` with linear ``alpha`` and penalty ``rate`` enforced at every instant, when
    ``h <= h_sup`` wherever ``h >= 0`` (module docstring).

    Parameters
    ----------
    h0 : float
        ``h(x_0)``, in ``[0, h_sup]`` (units of ``h``).
    h_sup : float
        An upper bound of ``h`` on the safe set, > 0 (units of ``h``).
    rate : float
        The penalty ``p`` of the linear class-K term (1/s), >= 0.
    horizon : float
        ``T`` (s), >= 0.

    Returns
    -------
    float
        The bound, in ``[0, 1]``.

    Raises
    ------
    ValueError
        An argument is not finite or out of range.
    """
    values = (h0, h_sup, rate, horizon)
    ok = all(isinstance(v, Real) and math.isfinite(v) for v in values)
    if not (ok and h_sup > 0 and 0 <= h0 <= h_sup and rate >= 0 and horizon >= 0):
        raise ValueError(MESSAGES["bound"].format(h0=h0, h_sup=h_sup, rate=rate, horizon=horizon))
    return 1.0 - (h0 / h_sup) * math.exp(-rate * horizon)
