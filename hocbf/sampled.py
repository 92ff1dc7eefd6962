"""Sampled-data HOCBF rows: a margin that keeps the continuous-time barrier safe under a zero-order hold.

A digital controller measures ``x_k = x(t_k)`` and holds ``u_k`` on ``[t_k, t_k + T)``. Enforcing the row
``psi(x_k, u_k) = A(x_k) u_k + c(x_k) >= 0`` at the samples does not keep ``psi(x(t), u_k) >= 0`` in between,
and the HOCBF guarantee needs it at every time.

**Theorem (sampled-data rows).** Let ``f``, ``g`` be locally Lipschitz, ``U = [u_min, u_max]`` a bounded
control box, ``X_k`` a box known to contain ``x(t_k)`` (a point, or the error box of an estimate), and ``R_k``
a box with ``X_k + [0, T] F(R_k, U) ⊂ interior(R_k)``, where ``F`` is an interval enclosure of ``f + g u``
(:mod:`hocbf.interval`). Then every solution from ``X_k`` under any control in ``U`` stays in ``R_k`` on
``[t_k, t_k + T]`` (a priori enclosure: the solution cannot reach the boundary of ``R_k`` first). With ``u``
held, ``psi_dot(x, u) = grad_x psi(x, u) . (f(x) + g(x) u) = d0(x) + d1(x) . u + u^T D2(x) u`` exactly (``psi``
is affine and ``f``, ``g`` do not depend on ``u``); enclosing ``d0``, ``d1``, ``D2`` over ``R_k`` gives, for every
``xi`` in ``R_k`` and every ``u`` in ``U``,

``psi_dot(xi, u) >= m_k(u) := d0_lo + sum_j min(d1_lo_j u_j, d1_hi_j u_j) - sum_j w_j |u_j|``,

with ``w_j = max(0, -D2_lo_jj) u_bar_j + sum_{l != j} max|D2_jl| u_bar_l`` (``u_bar = max(|u_min|, |u_max|)``)
bounding the quadratic term. Since ``psi(x(t), u_k) >= psi(x_k, u_k) + (t - t_k) m_k(u_k)``, the two rows

``psi(x_k, u_k) >= 0``  and  ``psi(x_k, u_k) + T m_k(u_k) >= 0``

give ``psi(x(t), u_k) >= 0`` for all ``t`` in ``[t_k, t_k + T]``. If they hold at every sample and ``x(0)``
lies in every ``C_i = {psi_i >= 0}``, then ``b(x(t)) >= 0`` for all ``t >= 0`` (the HOCBF theorem applied to the
piecewise-constant control). ``m_k`` is concave and piecewise linear in ``u``, so the second row is linear pieces
that the cutting planes of :meth:`hocbf.robust.RobustRows.filter` (``hold=``) enforce exactly; the constant
margin ``nu_k = T max(0, -min_U m_k)`` (:meth:`SampledDataMargin.margin`) enforces it for any held control,
as one tightened row.

This is the margin of Breeden, Garg and Panagou (2022) with the product of Lipschitz constants and the drift
bound replaced by enclosures over the reachable box, and its dependence on the held control kept (braking
is rewarded). It is computed per sample over the a priori enclosure of the reachable set, or once over a
declared region (``region=``: then each call only checks that the reachable box stays inside it). With an
estimate, pass the error box as ``X_k`` and the bounds to the measurement-robust rows: they then give
``psi(x, u_k) >= 0`` at the true state over the whole hold.

A discrete-time HOCBF on the integrator step (``h(x_{k+1}) >= (1 - gamma) h(x_k)``, Agrawal and Sreenath 2017)
is the alternative; it constrains the samples only, so it needs the same kind of bound between them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import cached_property
from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf import _validation as val
from hocbf._params import layout, pack
from hocbf.constraints import ConstraintSet
from hocbf.errors import EnclosureError, NonFiniteInputError, ShapeError
from hocbf.interval import IntervalFunction

__all__ = ["SampledDataMargin", "HoldBounds", "MESSAGES"]

_GROWTH = 0.1      #: relative inflation of a candidate enclosure between a priori iterations
_PAD = 1e-9        #: absolute inflation (state units, relative to 1 + |x|) so the inclusion can be strict

MESSAGES = {
    "constraints": "constraints must be a ConstraintSet, got {got}",
    "period": "period must be a finite number of seconds > 0, got {got!r}",
    "box": (
        "the sampled-data margin needs a bounded control box: control {control!r} has bounds [{lo}, {hi}]; the "
        "held control could be anything, so nothing bounds psi between samples"
    ),
    "box_nan": "u_min and u_max must not contain NaN",
    "box_shape": "{name} must be a number or have shape ({q},) ({controls}), got shape {shape}",
    "box_order": "u_min must not exceed u_max: control {control!r} has u_min={lo} > u_max={hi}",
    "max_iter": "max_iter must be an int >= 1, got {got!r}",
    "x_shape": "{name} must have shape (n,) or (B, n) with n = {n} ({names}), got shape {shape}",
    "x_nan": "{name} contains NaN or inf at batch entries {where}",
    "x_order": "x_lo exceeds x_hi at batch entries {where}",
    "params_shape": "params must have shape ({k},) or (B, {k}) ordered like {names}, got shape {shape}",
    "params_nan": "params contain NaN or inf",
    "region_shape": "region must be a pair (lo, hi) of arrays of shape ({n},) ({names})",
    "region_order": "region: lower end exceeds upper end for state {state!r}",
    "reach": (
        "no a priori enclosure of the states reachable within T = {period} s (batch entries {where}) after "
        "{iters} rounds: the dynamics leave every candidate box (fast growth, or the state leaves the domain of "
        "f and g); shorten the period or shrink the control box"
    ),
    "outside": (
        "the states reachable within T = {period} s from batch entries {where} leave the declared region (state "
        "{state!r}); the region's margin bounds nothing there: widen the region or use region=None"
    ),
    "region_params": "params differ from those the region's margin was computed for; build one per parameter value",
    "psi_dot": (
        "the enclosure of d psi / dt of row {row!r} over the reachable set is unbounded or undefined (batch "
        "entries {where}); shorten the period or shrink the region"
    ),
}


class SampledDataMargin:
    """Sampled-data rows under a zero-order hold: bounds of ``d psi / dt`` over the reachable set, and ``nu_k``.

    See the module docstring for the theorem. :meth:`bounds` gives the :class:`HoldBounds` that
    :meth:`hocbf.robust.RobustRows.filter` turns into rows (``hold=``); :meth:`margin` the constant margin.

    Parameters
    ----------
    constraints : ConstraintSet
        The rows ``psi = A(x, theta) u + c(x, theta) >= 0``.
    period : float
        Hold period ``T`` (s).
    u_min, u_max : float or array_like, shape (q,)
        The control box; every entry finite.
    region : tuple of array_like, shape (n,) each, optional
        ``(lo, hi)`` of a declared state box. Given, the enclosures over ``region x U`` are computed once and
        every call checks that the reachable box from the sample stays strictly inside it; omitted, each call
        encloses the reachable set of its own sample.
    params : mapping or array_like, shape (k,), optional
        Parameter values for the region's one-off enclosure (required with ``region`` when the rows have
        parameters); per-call ``params`` must then equal them.
    max_iter : int
        Rounds of the a priori enclosure before giving up (:class:`~hocbf.errors.EnclosureError`).

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem, HOCBF, ConstraintSet
    >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> rows = ConstraintSet([HOCBF(di, 1 - p, penalties=[1.0, 1.0], name="wall")])   # psi = -a - 2 v + 1 - p
    >>> zoh = SampledDataMargin(rows, period=0.1, u_min=-2.0, u_max=2.0)
    >>> nu = zoh.margin([0.0, 1.0])       # psi_dot = -v - 2 a >= -1.2 - 4 over the reachable box
    >>> round(float(nu[0, 0]), 3)         # T * 5.2
    0.52
    >>> hold = zoh.bounds([0.0, 1.0])     # m(u) = -1.2 - 2 u: braking (u < 0) needs no margin at all
    >>> round(float(hold.rate([[-2.0]])[0, 0]), 6)
    2.8
    """

    def __init__(self, constraints: ConstraintSet, period: float, u_min, u_max, region=None, params=None,
                 max_iter: int = 30):
        if not isinstance(constraints, ConstraintSet):
            raise TypeError(MESSAGES["constraints"].format(got=type(constraints).__name__))
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise ValueError(MESSAGES["period"].format(got=period))
        if not (isinstance(max_iter, int) and max_iter >= 1):
            raise ValueError(MESSAGES["max_iter"].format(got=max_iter))
        self._cs, self._T, self._max_iter = constraints, float(period), max_iter
        system = constraints.system
        self._n, self._q = system.n_states, system.n_controls
        self._lo, self._hi = self._box(u_min, u_max)
        x, u, theta = system.x, system.u, constraints.theta
        psi = ca.densify(ca.mtimes(constraints.A, u) + constraints.c)
        psi_dot = ca.mtimes(ca.jacobian(psi, x), system.x_dot)                 # quadratic in u
        zero = ca.DM.zeros(self._q)
        d0 = ca.substitute(psi_dot, u, zero)
        d1 = ca.substitute(ca.jacobian(psi_dot, u), u, zero)                     # (r, q)
        r, q = constraints.n_rows, self._q
        d2 = [ca.hessian(psi_dot[k], u)[0] / 2 for k in range(r)]                # q x q each, constant in u
        flat = ca.vertcat(d0, *[d1[k, j] for k in range(r) for j in range(q)],
                          *[d2[k][j, m] for k in range(r) for j in range(q) for m in range(q)])
        self._xdot = IntervalFunction(ca.Function("x_dot", [x, u, theta], [ca.densify(system.x_dot)]))
        self._rate = IntervalFunction(ca.Function("psi_dot_terms", [x, theta], [ca.densify(flat)]))
        self._u_bar = np.maximum(np.abs(self._lo), np.abs(self._hi))
        self._region = None
        if region is not None:
            self._region = self._declared(region, params)

    def _box(self, u_min, u_max) -> tuple[np.ndarray, np.ndarray]:
        names = self._cs.system.control_names
        out = []
        for name, value in (("u_min", u_min), ("u_max", u_max)):
            arr = np.asarray(value, dtype=float)
            if arr.shape not in ((), (self._q,)):
                raise ShapeError(MESSAGES["box_shape"].format(name=name, q=self._q, controls=list(names),
                                                              shape=arr.shape))
            out.append(np.array(np.broadcast_to(arr, (self._q,))))
        lo, hi = out
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise NonFiniteInputError(MESSAGES["box_nan"])
        for j in range(self._q):
            if not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
                raise EnclosureError(MESSAGES["box"].format(control=names[j], lo=lo[j], hi=hi[j]))
            if lo[j] > hi[j]:
                raise ValueError(MESSAGES["box_order"].format(control=names[j], lo=lo[j], hi=hi[j]))
        return lo, hi

    @property
    def period(self) -> float:
        """``T`` (s)."""
        return self._T

    @property
    def constraints(self) -> ConstraintSet:
        return self._cs

    @cached_property
    def _u_box(self):
        return self._lo[None], self._hi[None]

    # --- inputs ------------------------------------------------------------------------------------
    def _states(self, x, name: str) -> np.ndarray:
        arr = np.array(x, dtype=float)
        arr = arr[None] if arr.ndim == 1 else arr
        names = self._cs.system.state_names
        if arr.ndim != 2 or arr.shape[1] != self._n:
            raise ShapeError(MESSAGES["x_shape"].format(name=name, n=self._n, names=list(names), shape=np.shape(x)))
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            raise NonFiniteInputError(MESSAGES["x_nan"].format(name=name, where=np.nonzero(bad)[0][:10].tolist()))
        return arr

    def _params(self, params, B: int) -> np.ndarray:
        cs = self._cs
        names, k = cs.param_names, cs.theta.shape[0]
        theta = pack(params, names, "this sampled-data margin", shapes=cs.param_shapes) \
            if isinstance(params, Mapping) or params is None else np.asarray(params, dtype=float)
        theta = np.atleast_1d(theta)
        if theta.shape[-1:] != (k,) or theta.ndim > 2 or (theta.ndim == 2 and theta.shape[0] not in (1, B)):
            raise ShapeError(MESSAGES["params_shape"].format(k=k, names=layout(names, cs.param_shapes),
                                                             shape=theta.shape))
        if not np.isfinite(theta).all():
            raise NonFiniteInputError(MESSAGES["params_nan"])
        theta = np.array(np.broadcast_to(theta, (B, k)))
        val.positive(theta, sym.positive_checks(self._cs.positive_params, names))
        return theta

    def _declared(self, region, params):
        names = self._cs.system.state_names
        try:
            lo, hi = (np.asarray(a, dtype=float).reshape(self._n) for a in region)
        except (TypeError, ValueError):
            raise ShapeError(MESSAGES["region_shape"].format(n=self._n, names=list(names))) from None
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise NonFiniteInputError(MESSAGES["x_nan"].format(name="region", where=[0]))
        if (lo > hi).any():
            raise ValueError(MESSAGES["region_order"].format(state=names[int(np.argmax(lo > hi))]))
        theta = self._params(params, 1)
        (f_lo, f_hi), = self._xdot([lo[None], self._u_box[0], theta], [hi[None], self._u_box[1], theta])
        return lo, hi, theta, f_lo[0], f_hi[0], self._terms(lo[None], hi[None], theta)

    # --- enclosures --------------------------------------------------------------------------------
    def reach(self, x_lo, x_hi=None, params=None) -> tuple[np.ndarray, np.ndarray]:
        """An a priori enclosure of the states reachable within ``T`` from the box ``[x_lo, x_hi]``.

        Parameters
        ----------
        x_lo, x_hi : array_like, shape (n,) or (B, n)
            The box of initial states (``x_hi`` omitted: the point ``x_lo``).
        params : mapping or array_like, optional
            Row parameters (system parameters among them).

        Returns
        -------
        lo, hi : ndarray, shape (B, n)
            Every solution from the box under any control in ``U`` stays in ``[lo, hi]`` on ``[0, T]``.

        Raises
        ------
        EnclosureError
            No enclosure within ``max_iter`` rounds.
        """
        x_lo, x_hi, theta = self._sample(x_lo, x_hi, params)
        return self._reach(x_lo, x_hi, theta)

    def _sample(self, x_lo, x_hi, params):
        x_lo = self._states(x_lo, "x_lo")
        x_hi = x_lo if x_hi is None else self._states(x_hi, "x_hi")
        if x_hi.shape != x_lo.shape:
            raise ShapeError(MESSAGES["x_shape"].format(name="x_hi", n=self._n, names=list(self._cs.system.state_names),
                                                        shape=x_hi.shape))
        if (x_lo > x_hi).any():
            raise ValueError(MESSAGES["x_order"].format(where=np.nonzero((x_lo > x_hi).any(1))[0][:10].tolist()))
        return x_lo, x_hi, self._params(params, x_lo.shape[0])

    def _step(self, x_lo, x_hi, f_lo, f_hi) -> tuple[np.ndarray, np.ndarray]:
        """``X + [0, T] F``: the Euler hull of one period, rounded outward."""
        with np.errstate(invalid="ignore"):
            lo = x_lo + self._T * np.minimum(f_lo, 0.0)
            hi = x_hi + self._T * np.maximum(f_hi, 0.0)
        return lo - 4 * np.spacing(np.abs(lo)), hi + 4 * np.spacing(np.abs(hi))

    def _reach(self, x_lo, x_hi, theta) -> tuple[np.ndarray, np.ndarray]:
        B = x_lo.shape[0]
        u_lo, u_hi = (np.broadcast_to(a, (B, self._q)) for a in self._u_box)
        r_lo, r_hi = x_lo.copy(), x_hi.copy()
        out_lo, out_hi = np.empty_like(x_lo), np.empty_like(x_hi)
        todo = np.arange(B)
        for _ in range(self._max_iter):
            # candidate R: the last Euler hull, inflated so that the next hull can fit strictly inside
            pad = _GROWTH * (r_hi - r_lo) + _PAD * (1.0 + np.abs(r_lo) + np.abs(r_hi))
            r_lo, r_hi = r_lo - pad, r_hi + pad
            (f_lo, f_hi), = self._xdot([r_lo, u_lo[todo], theta[todo]], [r_hi, u_hi[todo], theta[todo]])
            n_lo, n_hi = self._step(x_lo[todo], x_hi[todo], f_lo, f_hi)
            inside = ((n_lo > r_lo) & (n_hi < r_hi)).all(axis=1)        # NaN or inf: never inside
            out_lo[todo[inside]], out_hi[todo[inside]] = n_lo[inside], n_hi[inside]
            keep = ~inside
            todo = todo[keep]
            if not todo.size:
                return out_lo, out_hi
            r_lo, r_hi = n_lo[keep], n_hi[keep]                      # the next candidate: this hull, inflated
            if not (np.isfinite(r_lo).all() and np.isfinite(r_hi).all()):
                break
        raise EnclosureError(MESSAGES["reach"].format(period=self._T, where=todo[:10].tolist(), iters=self._max_iter))

    def _terms(self, r_lo, r_hi, theta) -> HoldBounds:
        """Enclose ``d0``, ``d1``, ``D2`` of ``psi_dot`` over the boxes ``[r_lo, r_hi]``."""
        B, r, q = r_lo.shape[0], self._cs.n_rows, self._q
        (lo, hi), = self._rate([r_lo, theta], [r_hi, theta])
        bad = ~(np.isfinite(lo) & np.isfinite(hi))
        if bad.any():
            entry = int(np.argwhere(bad)[0][1])
            k = entry if entry < r else (entry - r) // q if entry < r + r * q else (entry - r - r * q) // (q * q)
            raise EnclosureError(MESSAGES["psi_dot"].format(row=self._cs.row_names[k],
                                                            where=np.nonzero(bad.any(1))[0][:10].tolist()))
        d0 = lo[:, :r]
        d1_lo, d1_hi = lo[:, r: r + r * q].reshape(B, r, q), hi[:, r: r + r * q].reshape(B, r, q)
        d2_lo, d2_hi = lo[:, r + r * q:].reshape(B, r, q, q), hi[:, r + r * q:].reshape(B, r, q, q)
        size = np.maximum(np.abs(d2_lo), np.abs(d2_hi))
        diag = np.arange(q)
        size[:, :, diag, diag] = np.maximum(-d2_lo[:, :, diag, diag], 0.0)
        weight = size @ self._u_bar                                               # (B, r, q)
        return HoldBounds(d0, d1_lo, d1_hi, weight, self._T, self._lo.copy(), self._hi.copy())

    def bounds(self, x_lo, x_hi=None, params=None) -> HoldBounds:
        """The bounds ``m_k(u)`` of ``psi_dot`` over the states reachable within ``T`` from ``[x_lo, x_hi]``.

        Parameters
        ----------
        x_lo, x_hi : array_like, shape (n,) or (B, n)
            A box known to contain the sampled state (an estimate's error box), or the state itself
            (``x_hi`` omitted).
        params : mapping or array_like, optional
            Row parameters.

        Returns
        -------
        HoldBounds
            Pass it to :meth:`hocbf.robust.RobustRows.filter` (``hold=``), or take :meth:`HoldBounds.worst`.

        Raises
        ------
        EnclosureError
            No enclosure of the reachable set, an unbounded enclosure of ``psi_dot``, or (``region`` given) a
            reachable box that leaves the region.
        """
        x_lo, x_hi, theta = self._sample(x_lo, x_hi, params)
        if self._region is None:
            r_lo, r_hi = self._reach(x_lo, x_hi, theta)
            return self._terms(r_lo, r_hi, theta)
        lo, hi, theta0, f_lo, f_hi, terms = self._region
        if not np.array_equal(theta, np.broadcast_to(theta0, theta.shape)):
            raise ValueError(MESSAGES["region_params"])
        n_lo, n_hi = self._step(x_lo, x_hi, f_lo[None], f_hi[None])
        bad = (n_lo <= lo) | (n_hi >= hi)
        if bad.any():
            where = np.nonzero(bad.any(1))[0][:10].tolist()
            state = self._cs.system.state_names[int(np.argwhere(bad)[0][1])]
            raise EnclosureError(MESSAGES["outside"].format(period=self._T, where=where, state=state))
        B = x_lo.shape[0]
        return terms._replace(**{f: np.repeat(getattr(terms, f), B, axis=0)
                                 for f in ("d0", "d1_lo", "d1_hi", "weight")})

    def margin(self, x_lo, x_hi=None, params=None) -> np.ndarray:
        """The constant margin ``nu_k = T max(0, -min_U m_k)`` for any held control, shape (B, r).

        ``psi_k(x_k, u) >= nu_k`` at the true state keeps ``psi_k >= 0`` until the next sample, whatever ``u`` in
        the box is held. Arguments and errors as :meth:`bounds`.

        Parameters
        ----------
        x_lo : array_like, shape (B, n)
            Lower corners of the state boxes (or the sampled states when ``x_hi`` is None).
        x_hi : array_like, shape (B, n), optional
            Upper corners of the state boxes.
        params : mapping or array_like, shape (k,) or (B, k), optional
            Values of the constraint set's ``param_names``.
        """
        return self.bounds(x_lo, x_hi, params).worst()


class HoldBounds(NamedTuple):
    """``m_k(u) = d0_k + sum_j min(d1_lo_kj u_j, d1_hi_kj u_j) - sum_j weight_kj |u_j|``: a lower bound of
    ``d psi_k / dt`` under a held ``u`` over the reachable set (``B`` samples, ``r`` rows, ``q`` controls).

    Attributes
    ----------
    d0 : ndarray, shape (B, r)
        Lower end of the drift part ``grad psi . f`` (row units per second).
    d1_lo, d1_hi : ndarray, shape (B, r, q)
        Ends of the linear coefficient of ``u``.
    weight : ndarray, shape (B, r, q)
        Bound of the quadratic term per ``|u_j|``.
    period : float
        ``T`` (s).
    u_min, u_max : ndarray, shape (q,)
        The control box the bounds hold for.
    """

    d0: np.ndarray
    d1_lo: np.ndarray
    d1_hi: np.ndarray
    weight: np.ndarray
    period: float
    u_min: np.ndarray
    u_max: np.ndarray

    def rate(self, u) -> np.ndarray:
        """``m_k(u)`` for controls ``u`` (B, q) in the box: shape (B, r).

        Parameters
        ----------
        u : array_like, shape (B, q)
            Held controls in the box.
        """
        u = np.asarray(u, dtype=float)[:, None, :]
        linear = np.minimum(self.d1_lo * u, self.d1_hi * u).sum(2)
        return self.d0 + linear - (self.weight * np.abs(u)).sum(2)

    def piece(self, u) -> tuple[np.ndarray, np.ndarray]:
        """The linear piece of ``m_k`` active at ``u`` (B, q): coefficients (B, r, q) and offsets (B, r).

        The piece majorises ``m_k`` and equals it at ``u``.

        Parameters
        ----------
        u : array_like, shape (B, q)
            Held controls in the box.
        """
        u = np.asarray(u, dtype=float)[:, None, :]
        coef = np.where(u >= 0, self.d1_lo, self.d1_hi) - self.weight * np.where(u >= 0, 1.0, -1.0)
        return coef, self.d0.copy()

    def worst(self) -> np.ndarray:
        """``T max(0, -min_{u in U} m_k(u))`` (B, r): the margin for any held control in the box."""
        terms = [np.minimum(self.d1_lo * v, self.d1_hi * v) - self.weight * np.abs(v)
                 for v in (self.u_min, self.u_max)]             # concave in each u_j: the minimum is at an end
        low = self.d0 + np.minimum(*terms).sum(2)
        nu = self.period * np.maximum(-low, 0.0)
        return nu + 4 * np.spacing(nu)

    def take(self, idx) -> HoldBounds:
        """The samples ``idx``.

        Parameters
        ----------
        idx : array_like of int
            Indices of the samples to keep.
        """
        return self._replace(d0=self.d0[idx], d1_lo=self.d1_lo[idx], d1_hi=self.d1_hi[idx], weight=self.weight[idx])
