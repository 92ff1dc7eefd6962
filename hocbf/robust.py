"""Measurement-robust HOCBF rows: conditions at an estimate ``x_hat`` that imply the nominal rows at the true state.

Write row ``k`` of a :class:`~hocbf.ConstraintSet` as ``psi_k(x, u) = c_k(x) + A_k(x) u`` and its state gradient
``grad_x psi_k(x, u) = a_k(x) + B_k(x) u`` with ``a_k = dc_k/dx`` (n,) and ``B_k = dA_k/dx`` (n, q), both
generated from the one symbolic definition with ``casadi.jacobian``. The true state is ``x = x_hat - e``.

**Box** ``|e_i| <= eps_i`` (:class:`~hocbf.uncertainty.BoxError`). By the mean value theorem
``psi_k(x, u) = psi_k(x_hat, u) + grad_x psi_k(xi, u) . (x - x_hat)`` for some ``xi`` in the box ``X``, and an
interval enclosure of ``a_k`` and ``B_k`` over ``X`` (:mod:`hocbf.interval`, outward rounded) gives
``|a_ki(xi) - a_ki(x_hat)| <= rho_ki`` and ``|B_kij(xi) - B_kij(x_hat)| <= rho_kij``. Hence, for every ``x`` in
``X`` and every ``u``,

``psi_k(x, u) >= L_k(u) := psi_k(x_hat, u) - sum_i eps_i |a_ki(x_hat) + B_ki(x_hat) u|
- sum_i eps_i rho_ki - sum_j (sum_i eps_i rho_kij) |u_j|``.

The remainder of the linearisation is not dropped: it is the ``rho`` terms, which vanish as ``eps -> 0``
(``L_k`` is exact to first order). **Theorem (box).** If ``L_k(u) >= 0`` at ``x_hat`` then ``psi_k(x, u) >= 0``
for every state ``x`` of the box, up to floating-point rounding of the point evaluation.

* ``form="tight"`` (the per-state form) keeps ``L_k(u) >= 0`` exactly, as linear rows with auxiliary variables
  ``t_ki >= +-(a_ki + B_ki u)`` and ``s_j >= +-u_j``: a larger QP, solved with :func:`hocbf.qp.solve_qp`
  (``method="general"``). States whose gradient entry does not depend on ``u`` need no auxiliary variable.
* ``form="lipschitz"`` bounds ``|u_j| <= u_bar_j = max(|u_min_j|, |u_max_j|)`` (the control box) and uses the
  per-state Lipschitz constants of ``c`` and ``A`` over the box: the constant margin
  ``m_k = sum_i eps_i (|a_ki| + rho_ki + sum_j (|B_kij| + rho_kij) u_bar_j)``, so the row stays one linear row
  ``A_k u + c_k - m_k >= 0`` (the same QP size; what :class:`hocbf.nn.BarrierLayer` uses, see
  :meth:`RobustRows.lipschitz_rows`). ``m_k >= psi_k(x_hat, u) - L_k(u)`` for every ``u`` in the box, so the
  Lipschitz form is never less conservative than the tight one; the two coincide when ``A`` does not depend on
  the state (``B = 0``, e.g. the ACC).

**Gaussian** ``x - x_hat ~ N(0, Sigma)`` given ``x_hat`` at level ``1 - delta``
(:class:`~hocbf.uncertainty.GaussianError`): the linearised chance constraint
``psi_k(x_hat, u) >= z_{1-delta} ||S (a_k + B_k u)||_2`` (``S = Sigma^{1/2}``; a second-order cone).
**Theorem (Gaussian).** Then ``P(psi_lin_k(x, u) >= 0 | x_hat) >= 1 - delta`` for the row linearised at
``x_hat``, ``psi_lin_k(x, u) = psi_k(x_hat, u) + grad_x psi_k(x_hat, u) . (x - x_hat)``; the true row differs by
the second-order remainder ``1/2 e^T grad^2 psi e`` (not bounded here: use a box of a few standard deviations
for a worst-case statement). The QP stays a QP: ``form="tight"`` uses ``||v||_2 <= ||v||_1`` (auxiliary
variables, exact when one direction dominates), ``form="lipschitz"`` the triangle inequality over the control
box, ``||S a_k||_2 + sum_j u_bar_j ||S B_kj||_2``. Each only strengthens the cone, so the probability holds.

**Initial conditions** (Theorem 1 needs ``x(0)`` in every ``C_i = {psi_i >= 0}``): :meth:`RobustRows.initial_conditions`
bounds each ``psi_i`` over the error box from below (natural interval extension and centred form, the larger)
or, for a Gaussian, by its linearised ``delta``-quantile.

A further margin ``nu_k`` (e.g. the sampled-data margin of :class:`hocbf.sampled.SampledDataMargin`) applies to
the row ``psi_k - nu_k``: the theorems then give ``psi_k(x, u) >= nu_k`` at the true state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf import _validation as val
from hocbf._params import layout, pack
from hocbf.constraints import ConstraintSet
from hocbf.errors import (
    EnclosureError,
    NameMismatchError,
    NonFiniteInputError,
    NotPositiveDefiniteError,
    ShapeError,
    UncertaintyError,
)
from hocbf.interval import IntervalFunction
from hocbf.sampled import HoldBounds
from hocbf.uncertainty import BoxError, ErrorModel, GaussianError

__all__ = ["RobustRows", "RowBounds", "RobustResult", "InitialConditionBounds", "TightenedRows", "FORMS",
           "CHECK_TOL", "MESSAGES"]

FORMS = ("tight", "lipschitz")
#: the final check of a returned control: ``L_k(u) >= -CHECK_TOL * (|A_k| |u| + |c_k| + robust terms)``
CHECK_TOL = 1e-8
_ULPS = 4.0

MESSAGES = {
    "constraints": "constraints must be a ConstraintSet, got {got}",
    "bound_shape": "{name} must be a number or have shape ({q},) (one entry per control {controls}), got {shape}",
    "bound_nan": "{name} contains NaN; use -inf / +inf for an absent bound",
    "bound_order": "u_min must not exceed u_max: control {control!r} has u_min={lo} > u_max={hi}",
    "x_shape": "x_hat must have shape (n,) or (B, n) with n = {n} ({names}), got {shape}",
    "x_nan": "x_hat contains NaN or inf at batch entries {where}",
    "params_shape": "params must have shape ({k},) or (B, {k}) ordered like {names}, got {shape}",
    "params_nan": "params contain NaN or inf at batch entries {where}",
    "error_type": "error must be a BoxError or a GaussianError (hocbf.uncertainty), got {got}",
    "form": "form must be one of {choices}, got {got!r}",
    "margin": "margin must be finite and >= 0 with shape ({r},) or (B, {r}) (one entry per row {rows}), got {why}",
    "u_ref_shape": "u_ref must have shape ({q},) or (B, {q}) ({controls}), got {shape}",
    "u_ref_nan": "u_ref contains NaN or inf",
    "backend": "backend must be 'numpy' or 'torch', got {got!r}",
    "aux_weight": "aux_weight must be a finite number > 0, got {got!r}",
    "ic_margin": "margin must be a finite number >= 0, got {got!r}",
    "infeasible": "infeasible must be one of {choices}, got {got!r}",
    "max_cuts": "max_cuts must be an int >= 1, got {got!r}",
    "infeasible_qp": (
        "{count} of {batch} robust QP instance(s) are infeasible (indices {which}): no control in the box meets "
        "the robust rows; pass infeasible='flag' or 'relax', shrink the error model, or add a feasibility CBF"
    ),
    "hold_type": "hold must be a hocbf.sampled.HoldBounds (SampledDataMargin.bounds), got {got}",
    "hold_shape": "hold must hold bounds for ({B}, {r}) samples and rows, got {got}",
    "hold_box": (
        "the hold bounds were computed for the control box [{lo}, {hi}], which does not contain this filter's "
        "[{own_lo}, {own_hi}]; build the SampledDataMargin with (at least) this box"
    ),
    "qp_norm": "qp() builds the auxiliary-variable form of a box; a Gaussian's cone has none (use filter())",
    "H_shape": "H must be finite with shape ({q}, {q}) or ({q},) (a diagonal), got shape {shape}",
    "H_pd": "H must be symmetric positive definite (smallest eigenvalue {eig:.3g}); the QP must be strictly convex",
    "u_bar": (
        "the Lipschitz form needs a bounded control box: row {row!r} depends on control {control!r} through a "
        "state-dependent A, but its bound is infinite; give finite u_min/u_max or use form='tight'"
    ),
    "enclosure": (
        "the enclosure of the gradient of row {row!r} with respect to state {state!r} over the error box is "
        "unbounded or undefined (batch entries {where}): the box reaches outside the row's domain (a division "
        "by zero, a square root of a negative number); shrink eps"
    ),
    "psi_enclosure": (
        "the enclosure of {label} over the error box is unbounded or undefined (batch entries {where}); "
        "shrink eps"
    ),
    "region_shape": "{name} must have shape ({size},) ({names}), got {shape}",
    "region_order": "{name}: lower end {lo} exceeds upper end {hi} for {entry!r}",
    "region_nan": "{name} contains NaN or inf; a region needs finite ends",
    "region_missing": (
        "the rows have parameters {names}; give their range as param_lo/param_hi (the weights must hold for "
        "every value the layer will see, e.g. penalties in (0, 4) for 4 sigmoid(.))"
    ),
    "eps_name": "the margin parameter name {name!r} is already a parameter of the rows; rename that parameter",
    "outside": (
        "{what} leave the region the Lipschitz weights were computed over (batch entries {where}); the weights "
        "bound nothing there: widen the region (lipschitz_rows) or shrink eps"
    ),
}


class RowBounds(NamedTuple):
    """The rows at the estimates and the terms of their robust lower bound (``B`` estimates, ``r`` rows).

    ``K`` error directions ``d_l``: the box's ``eps_l e_l`` (``K = n``), or the Gaussian's ``z S e_l``. Arrays
    are NumPy, or torch tensors from ``backend="torch"`` (differentiable with respect to ``x_hat`` and ``params``).

    Attributes
    ----------
    A : array, shape (B, r, q)
        ``A(x_hat)``.
    c : array, shape (B, r)
        ``c(x_hat)``.
    proj_c : array, shape (B, r, K)
        ``d_l . a_k(x_hat)`` (units of the row).
    proj_A : array, shape (B, r, K, q)
        ``d_l . B_kj(x_hat)`` (units of the row per unit of control).
    const : array, shape (B, r)
        ``sum_i eps_i rho_ki``: the enclosure radius of ``a`` over the box (0 for a Gaussian).
    beta : array, shape (B, r, q)
        ``sum_i eps_i rho_kij``: the enclosure radius of ``B`` over the box (0 for a Gaussian).
    norm : str
        ``"l1"`` (box: ``sum_l |d_l . g|`` is the exact maximum over the box) or ``"l2"`` (Gaussian cone).
    coverage : float
        Probability of the guarantee: the box's coverage, or the Gaussian's confidence.
    """

    A: object
    c: object
    proj_c: object
    proj_A: object
    const: object
    beta: object
    norm: str
    coverage: float


class RobustResult(NamedTuple):
    """Outcome of :meth:`RobustRows.filter` for ``B`` estimates, ``q`` controls, ``r`` rows.

    Attributes
    ----------
    u : ndarray, shape (B, q)
        Controls.
    status : ndarray of int, shape (B,)
        :class:`hocbf.qp.Status` codes; ``OPTIMAL`` only when the robust rows were verified at ``u``.
    lower : ndarray, shape (B, r)
        Box: a certified lower bound of the nominal row ``psi_k(x, u)`` over every state of the error box
        (``>= margin`` when optimal); Gaussian: the linearised ``delta``-quantile of ``psi_k(x, u)``.
    held : ndarray, shape (B, r), or None
        With ``hold``: the lower bound ``min(L_k, L_k + T m_k(u))`` of the row over the whole hold interval.
    nominal : ndarray, shape (B, r)
        ``psi_k(x_hat, u)``, the nominal row at the estimate.
    form : str
        ``"tight"`` or ``"lipschitz"``.
    """

    u: np.ndarray
    status: np.ndarray
    lower: np.ndarray
    held: np.ndarray | None
    nominal: np.ndarray
    form: str

    @property
    def optimal(self) -> np.ndarray:
        """Boolean mask (B,) of verified optimal instances."""
        return self.status == 0


class InitialConditionBounds(NamedTuple):
    """Robust check of Theorem 1's initial condition, ``psi_i(x) >= 0`` for every order of every row.

    Attributes
    ----------
    labels : tuple of str
        ``"{row}.psi{i}"`` for each row and order ``i = 0..m-1``.
    lower : ndarray, shape (B, len(labels))
        Box: certified lower bound of ``psi_i`` over the error box; Gaussian: linearised ``delta``-quantile.
    holds : ndarray of bool, shape (B, len(labels))
        ``lower >= margin``.
    """

    labels: tuple[str, ...]
    lower: np.ndarray
    holds: np.ndarray

    @property
    def all(self) -> np.ndarray:
        """Boolean (B,): every condition holds."""
        return self.holds.all(axis=1)


def _widen_up(a: np.ndarray) -> np.ndarray:
    """``a >= 0`` rounded outward (up) by a few ulp, to cover the rounding of the subtraction that made it."""
    return a + _ULPS * np.spacing(np.abs(a))


class RobustRows:
    """Measurement-robust forms of the rows of a :class:`~hocbf.ConstraintSet` (see the module docstring).

    Everything symbolic is built once here: the state Jacobians ``dc/dx`` and ``dA/dx`` of the rows, their
    NumPy/torch evaluators (generated from one CasADi Function) and their interval enclosures.

    Parameters
    ----------
    constraints : ConstraintSet
        The nominal rows ``A(x, theta) u + c(x, theta) >= 0``.
    u_min, u_max : float or array_like, shape (q,), optional
        Control box (control units); ``-inf`` / ``+inf`` (or None) leave a side open. The Lipschitz form needs
        finite bounds on the controls whose ``A`` depends on the state.
    H : array_like, shape (q, q) or (q,), optional
        Weight of ``1/2 (u - u_ref)^T H (u - u_ref)`` (default identity).
    aux_weight : float
        Weight of the auxiliary variables of ``form="tight"``, relative to ``mean(diag H)``: the QP must be
        strictly convex. The control is optimal for the objective plus ``aux_weight/2 (|t|^2 + |s|^2)``;
        safety does not depend on it (every feasible point satisfies the robust rows).

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem, HOCBF, ConstraintSet
    >>> from hocbf.uncertainty import BoxError
    >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> rows = ConstraintSet([HOCBF(di, 1 - p, penalties=[1.0, 1.0], name="wall")])   # -a - 2 v + 1 - p >= 0
    >>> rr = RobustRows(rows, u_min=-2.0, u_max=2.0)
    >>> res = rr.filter([0.0, 1.0], [1.0], BoxError([0.1, 0.05]))    # margin 0.1 * 1 + 0.05 * 2 = 0.2
    >>> round(float(res.u[0, 0]), 6), int(res.status[0])
    (-1.2, 0)
    """

    def __init__(self, constraints: ConstraintSet, u_min=None, u_max=None, H=None, aux_weight: float = 1e-6):
        if not isinstance(constraints, ConstraintSet):
            raise TypeError(MESSAGES["constraints"].format(got=type(constraints).__name__))
        if not (isinstance(aux_weight, (int, float)) and math.isfinite(aux_weight) and aux_weight > 0):
            raise ValueError(MESSAGES["aux_weight"].format(got=aux_weight))
        self._cs = constraints
        system = constraints.system
        self._n, self._q, self._r = system.n_states, system.n_controls, constraints.n_rows
        self._lo, self._hi = _bounds(u_min, u_max, system.control_names)
        self._H = _weight(H, self._q)
        self._aux_weight = float(aux_weight)
        x, theta = system.x, constraints.theta
        A, c = ca.densify(constraints.A), ca.densify(constraints.c)
        grad_c = ca.jacobian(c, x)                                          # (r, n)
        grad_A = [ca.jacobian(A[:, j], x) for j in range(self._q)]          # q x (r, n)
        r, n, q = self._r, self._n, self._q
        flat_grad_A = ca.vertcat(*[grad_A[j][k, i] for k in range(r) for i in range(n) for j in range(q)])
        flat_grad_c = ca.vertcat(*[grad_c[k, i] for k in range(r) for i in range(n)])
        flat_A = ca.vertcat(*[A[k, j] for k in range(r) for j in range(q)])
        self._point_fn = ca.Function(
            f"{constraints.name}_robust", [x, theta], [flat_A, c, flat_grad_c, flat_grad_A],
            ["x", "theta"], ["A", "c", "grad_c", "grad_A"],
        )
        self._grad_fn = ca.Function(f"{constraints.name}_gradients", [x, theta], [flat_grad_c, flat_grad_A])
        self._shapes = {"A": (r, q), "c": (r,), "grad_c": (r, n), "grad_A": (r, n, q)}
        self._positive = {"theta": sym.positive_checks(constraints.positive_params, constraints.param_names)}
        self._evaluators: dict = {}

    # --- read-only structure -----------------------------------------------------------------------
    @property
    def constraints(self) -> ConstraintSet:
        return self._cs

    @property
    def u_min(self) -> np.ndarray:
        """Lower control bounds, shape (q,)."""
        return self._lo.copy()

    @property
    def u_max(self) -> np.ndarray:
        """Upper control bounds, shape (q,)."""
        return self._hi.copy()

    @property
    def jacobian_function(self) -> ca.Function:
        """``(x, theta) -> (A, c, grad_c, grad_A)``: the rows and their state Jacobians (row-major, flattened)."""
        return self._point_fn

    def __repr__(self) -> str:
        return f"RobustRows(rows={list(self._cs.row_names)}, u_min={self._lo.tolist()}, u_max={self._hi.tolist()})"

    @cached_property
    def _intervals(self) -> IntervalFunction:
        return IntervalFunction(self._grad_fn)

    def _evaluator(self, backend: str):
        if backend not in self._evaluators:
            self._evaluators[backend] = _row_evaluator(self._point_fn, backend, self._shapes, self._cs.row_names,
                                                       self._positive)
        return self._evaluators[backend]

    # --- inputs ------------------------------------------------------------------------------------
    def _inputs(self, x_hat, params) -> tuple[np.ndarray, np.ndarray]:
        """``x_hat`` (B, n) and ``theta`` (B, k) as validated float64 NumPy arrays."""
        names = self._cs.system.state_names
        x = np.array(_numpy(x_hat), dtype=float)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self._n:
            raise ShapeError(MESSAGES["x_shape"].format(n=self._n, names=list(names), shape=np.shape(x_hat)))
        bad = ~np.isfinite(x).all(axis=1)
        if bad.any():
            raise NonFiniteInputError(MESSAGES["x_nan"].format(where=np.nonzero(bad)[0][:10].tolist()))
        cs = self._cs
        B, pnames, k = x.shape[0], cs.param_names, cs.theta.shape[0]
        theta = np.array(_numpy(pack(params, pnames, "these robust rows", shapes=cs.param_shapes)
                                if isinstance(params, Mapping) or params is None else params), dtype=float)
        theta = np.atleast_1d(theta) if theta.ndim == 0 else theta
        if theta.shape[-1:] != (k,) or theta.ndim > 2 or (theta.ndim == 2 and theta.shape[0] not in (1, B)):
            raise ShapeError(MESSAGES["params_shape"].format(k=k, names=layout(pnames, cs.param_shapes),
                                                             shape=theta.shape))
        theta = np.array(np.broadcast_to(theta, (B, k)))
        bad = ~np.isfinite(theta).all(axis=1)
        if bad.any():
            raise NonFiniteInputError(MESSAGES["params_nan"].format(where=np.nonzero(bad)[0][:10].tolist()))
        val.positive(theta, self._positive["theta"])
        return x, theta

    def _margin(self, margin, B: int) -> np.ndarray:
        """An extra margin (r,) or (B, r), finite and >= 0, as (B, r)."""
        if margin is None:
            return np.zeros((B, self._r))
        m = np.asarray(_numpy(margin), dtype=float)
        rows = list(self._cs.row_names)
        if m.shape not in ((self._r,), (1, self._r), (B, self._r)):
            raise ShapeError(MESSAGES["margin"].format(r=self._r, rows=rows, why=f"shape {m.shape}"))
        if not (np.isfinite(m).all() and (m >= 0).all()):
            raise UncertaintyError(MESSAGES["margin"].format(r=self._r, rows=rows, why="NaN, inf or a negative entry"))
        return np.array(np.broadcast_to(m, (B, self._r)))

    # --- bounds ------------------------------------------------------------------------------------
    def bounds(self, x_hat, error: ErrorModel, params=None, backend: str = "numpy") -> RowBounds:
        """The rows at ``x_hat`` and the terms of their robust lower bound under ``error``.

        Parameters
        ----------
        x_hat : array_like or torch.Tensor, shape (n,) or (B, n)
            Estimated states.
        error : BoxError or GaussianError
            Error model with one set of parameters, or one per estimate.
        params : mapping or array_like, shape (k,) or (B, k), optional
            Values of the rows' parameters (:attr:`ConstraintSet.param_names`).
        backend : {"numpy", "torch"}
            ``"torch"`` returns tensors (float64) differentiable with respect to torch ``x_hat`` and ``params``
            (the enclosure radii ``const`` and ``beta`` are constants).

        Returns
        -------
        RowBounds

        Raises
        ------
        ShapeError, NonFiniteInputError, PenaltyError
            Malformed ``x_hat``, ``params`` or ``error`` (wrong number of states or estimates), a penalty ``<= 0``.
        EnclosureError
            The gradient enclosure over the box is unbounded or undefined (the message names row and state).
        """
        if not isinstance(error, (BoxError, GaussianError)):
            raise TypeError(MESSAGES["error_type"].format(got=type(error).__name__))
        x, theta = self._inputs(x_hat, params)
        B = x.shape[0]
        error.check(self._n, B, self._cs.system.state_names)
        if backend == "torch":
            import torch

            xt = x_hat if isinstance(x_hat, torch.Tensor) else torch.as_tensor(x, dtype=torch.float64)
            xt = xt.reshape(B, self._n).to(torch.float64)
            tt = params if isinstance(params, torch.Tensor) else torch.as_tensor(theta, dtype=torch.float64)
            tt = tt.to(torch.float64).expand(B, self._cs.theta.shape[0])
            point = self._evaluator("torch")(xt, tt)
            einsum = torch.einsum
        elif backend == "numpy":
            point = self._evaluator("numpy")(x, theta)
            einsum = np.einsum
        else:
            raise ValueError(MESSAGES["backend"].format(got=backend))

        def as_array(a):
            return _like(np.ascontiguousarray(a), point["c"])

        grad_c, grad_A = point["grad_c"], point["grad_A"]
        zeros_rq = np.zeros((B, self._r, self._q))
        if isinstance(error, BoxError):
            eps = error.resolve(B)
            dev_c, dev_A = self._deviations(x, eps, theta, _numpy(grad_c), _numpy(grad_A))
            e = as_array(eps)
            proj_c = e[:, None, :] * grad_c
            proj_A = e[:, None, :, None] * grad_A
            const = as_array(np.einsum("bi,bri->br", eps, dev_c))
            beta = as_array(np.einsum("bi,brij->brj", eps, dev_A))
            return RowBounds(point["A"], point["c"], proj_c, proj_A, const, beta, "l1", error.coverage)
        D = as_array(error.quantile * error.resolve(B))                     # (B, n, n), columns d_l
        proj_c = einsum("bil,bri->brl", D, grad_c)
        proj_A = einsum("bil,brij->brlj", D, grad_A)
        return RowBounds(point["A"], point["c"], proj_c, proj_A, as_array(np.zeros((B, self._r))),
                         as_array(zeros_rq), "l2", error.confidence)

    def _deviations(self, x, eps, theta, grad_c, grad_A) -> tuple[np.ndarray, np.ndarray]:
        """``rho``: the largest distance of the gradient enclosure over the box from the value at ``x_hat``."""
        (c_lo, c_hi), (a_lo, a_hi) = self._intervals([x - eps, theta], [x + eps, theta])
        B, r, n, q = x.shape[0], self._r, self._n, self._q
        c_lo, c_hi = c_lo.reshape(B, r, n), c_hi.reshape(B, r, n)
        a_lo, a_hi = a_lo.reshape(B, r, n, q), a_hi.reshape(B, r, n, q)
        with np.errstate(invalid="ignore"):
            dev_c = _widen_up(np.maximum(c_hi - grad_c, grad_c - c_lo))
            dev_A = _widen_up(np.maximum(a_hi - grad_A, grad_A - a_lo))
        bad = ~np.isfinite(dev_c) | ~np.isfinite(dev_A).all(axis=-1)
        bad &= eps[:, None, :] > 0          # a state known exactly contributes eps_i * rho = 0
        if bad.any():
            b, k, i = np.argwhere(bad)[0]
            raise EnclosureError(MESSAGES["enclosure"].format(
                row=self._cs.row_names[k], state=self._cs.system.state_names[i],
                where=np.nonzero(bad.any(axis=(1, 2)))[0][:10].tolist()))
        dev_c = np.where(eps[:, None, :] > 0, dev_c, 0.0)
        dev_A = np.where(eps[:, None, :, None] > 0, dev_A, 0.0)
        return dev_c, dev_A

    # --- margins and lower bounds ------------------------------------------------------------------
    def _u_bar(self, coef) -> np.ndarray:
        """``max(|u_min|, |u_max|)`` where ``coef`` (B, r, q) is nonzero; the message names row and control."""
        u_bar = np.maximum(np.abs(self._lo), np.abs(self._hi))
        need = (np.asarray(_numpy(coef)) > 0) & ~np.isfinite(u_bar)
        if need.any():
            _, k, j = np.argwhere(need)[0]
            raise EnclosureError(MESSAGES["u_bar"].format(row=self._cs.row_names[k],
                                                          control=self._cs.system.control_names[j]))
        return np.where(np.isfinite(u_bar), u_bar, 0.0)

    def lipschitz_margin(self, bounds: RowBounds):
        """The constant margin ``m_k`` of the Lipschitz form, shape (B, r) (see the module docstring).

        ``A_k u + c_k - m_k >= 0`` at ``x_hat`` implies the nominal row at every state of the error box (box) or
        the linearised chance constraint (Gaussian), for every ``u`` in the control box.

        Parameters
        ----------
        bounds : RowBounds
            Bounds of the rows over the error sets (from :meth:`bounds`).
        """
        mod = _module(bounds.proj_c)
        if bounds.norm == "l1":
            coef = mod.abs(bounds.proj_A).sum(2) + bounds.beta                      # (B, r, q)
            base = bounds.const + mod.abs(bounds.proj_c).sum(2)
        else:
            coef = _norm2(bounds.proj_A, 2)
            base = _norm2(bounds.proj_c, 2)
        u_bar = self._u_bar(coef)
        return base + (coef * _like(u_bar, coef)).sum(2)

    def lower_bound(self, bounds: RowBounds, u):
        """``L_k(u)``: the robust lower bound of each row at controls ``u`` (B, q), shape (B, r).

        Box: ``psi_k(x, u) >= L_k(u)`` for every state ``x`` of the error box. Gaussian: the linearised
        ``delta``-quantile ``psi_k(x_hat, u) - z ||S (a_k + B_k u)||_2``.

        Parameters
        ----------
        bounds : RowBounds
            Bounds of the rows over the error sets (from :meth:`bounds`).
        u : array_like, shape (B, q)
            Controls (units of the controls).
        """
        mod = _module(bounds.proj_c)
        u = _like(u, bounds.c)
        nominal = (bounds.A @ u[..., None])[..., 0] + bounds.c
        g = bounds.proj_c + (bounds.proj_A @ u[:, None, :, None])[..., 0]           # (B, r, K)
        if bounds.norm == "l1":
            return nominal - mod.abs(g).sum(2) - bounds.const - (bounds.beta * mod.abs(u)[:, None, :]).sum(2)
        return nominal - _norm2(g, 2)

    # --- QPs ---------------------------------------------------------------------------------------
    def qp(self, bounds: RowBounds, u_ref, form: str = "tight", margin=None):
        """The robust QP as torch tensors for :func:`hocbf.qp.solve_qp` over ``z = (u, t, s)``.

        Parameters
        ----------
        bounds : RowBounds
            From :meth:`bounds` (NumPy or torch; torch entries keep their gradients).
        u_ref : array_like or torch.Tensor, shape (B, q) or (q,)
            Reference controls.
        form : {"tight", "lipschitz"}
            See the module docstring.
        margin : array_like, shape (r,) or (B, r), optional
            Extra margin ``nu_k >= 0`` each row must keep at the true state.

        Returns
        -------
        dict
            ``H`` (nz, nz), ``F`` (B, nz), ``G`` (B, m, nz), ``h`` (B, m), ``lo``/``hi`` (nz,) and
            ``n_controls`` (``q``: ``z[:, :q]`` is ``u``); rows of ``G`` are the robust rows first, then the
            auxiliary rows. ``form="lipschitz"`` has no auxiliary variables (``nz = q``).
        """
        import torch

        if form not in FORMS:
            raise ValueError(MESSAGES["form"].format(choices=FORMS, got=form))
        if form == "tight" and bounds.norm != "l1":
            raise ValueError(MESSAGES["qp_norm"])
        c = _torch(bounds.c)
        B, q, r = c.shape[0], self._q, self._r
        A = _torch(bounds.A)
        u_ref = self._u_ref(u_ref, B)
        nu = torch.as_tensor(self._margin(margin, B), dtype=torch.float64)
        H = torch.as_tensor(self._H, dtype=torch.float64)
        lo = torch.as_tensor(self._lo, dtype=torch.float64)
        hi = torch.as_tensor(self._hi, dtype=torch.float64)
        F = -(u_ref @ H.T)
        if form == "lipschitz":
            m = _torch(self.lipschitz_margin(bounds))
            return {"H": H, "F": F, "G": -A, "h": c - nu - m, "lo": lo, "hi": hi, "n_controls": q}
        proj_c, proj_A = _torch(bounds.proj_c), _torch(bounds.proj_A)
        const, beta = _torch(bounds.const), _torch(bounds.beta)
        pairs = torch.nonzero((proj_A.detach() != 0).any(-1).any(0))               # (T, 2): (row, direction)
        rows_t, dirs_t = pairs[:, 0], pairs[:, 1]
        T = pairs.shape[0]
        fixed = proj_c.abs()
        if T:
            fixed = fixed.index_put((torch.arange(B)[:, None], rows_t[None, :], dirs_t[None, :]),
                                    torch.zeros(B, T, dtype=torch.float64))
        s_idx = torch.nonzero((beta.detach() > 0).any(0).any(0)).flatten()         # controls needing |u_j|
        S = s_idx.numel()
        nz = q + T + S
        pick_t = torch.zeros(r, T, dtype=torch.float64)
        pick_t[rows_t, torch.arange(T)] = 1.0
        robust = torch.cat([-A, pick_t.expand(B, r, T), beta[:, :, s_idx]], 2)
        h_robust = c - nu - const - fixed.sum(2)
        eye_t = torch.eye(T, dtype=torch.float64).expand(B, T, T)
        pa = proj_A[:, rows_t, dirs_t, :]                                          # (B, T, q)
        pc = proj_c[:, rows_t, dirs_t]
        zeros_ts = torch.zeros(B, T, S, dtype=torch.float64)
        plus = torch.cat([pa, -eye_t, zeros_ts], 2)
        minus = torch.cat([-pa, -eye_t, zeros_ts], 2)
        sel = torch.eye(q, dtype=torch.float64)[s_idx]                             # (S, q)
        zeros_st = torch.zeros(S, T, dtype=torch.float64)
        eye_s = torch.eye(S, dtype=torch.float64)
        s_rows = torch.cat([torch.cat([sel, zeros_st, -eye_s], 1), torch.cat([-sel, zeros_st, -eye_s], 1)], 0)
        G = torch.cat([robust, plus, minus, s_rows.expand(B, 2 * S, nz)], 1)
        h = torch.cat([h_robust, -pc, pc, torch.zeros(B, 2 * S, dtype=torch.float64)], 1)
        w = self._aux_weight * float(np.mean(np.diag(self._H)))
        H_aug = torch.block_diag(H, w * torch.eye(T + S, dtype=torch.float64))
        F_aug = torch.cat([F, torch.zeros(B, T + S, dtype=torch.float64)], 1)
        inf = torch.full((T + S,), math.inf, dtype=torch.float64)
        return {"H": H_aug, "F": F_aug, "G": G, "h": h, "lo": torch.cat([lo, -inf]), "hi": torch.cat([hi, inf]),
                "n_controls": q}

    def _u_ref(self, u_ref, B: int):
        import torch

        u = u_ref if isinstance(u_ref, torch.Tensor) else torch.as_tensor(np.asarray(u_ref, dtype=float))
        u = u.to(torch.float64)
        if u.dim() == 1:
            u = u.unsqueeze(0)
        if u.dim() != 2 or u.shape[1] != self._q or u.shape[0] not in (1, B):
            raise ShapeError(MESSAGES["u_ref_shape"].format(q=self._q, controls=list(self._cs.system.control_names),
                                                            shape=tuple(u.shape)))
        if not bool(torch.isfinite(u).all()):
            raise NonFiniteInputError(MESSAGES["u_ref_nan"])
        return u.expand(B, self._q)

    def filter(self, x_hat, u_ref, error: ErrorModel, params=None, form: str = "tight", margin=None,
               hold=None, infeasible: str = "flag", max_cuts: int = 50) -> RobustResult:
        """The control closest to ``u_ref`` that satisfies every robust row and the control box.

        ``form="tight"`` solves the per-state form exactly by cutting planes: each robust row ``L_k(u) >= 0`` is
        the intersection of the linear pieces ``L_k`` takes for the sign patterns of ``a_ki + B_ki u`` and
        ``u_j`` (a Gaussian's cone: its tangent planes); a QP over the pieces met so far is a relaxation, so its
        solution, once it satisfies every ``L_k``, is the optimum of the robust QP. A violated row adds the
        piece active at the current solution (finitely many for a box), and each QP is small (exact method for
        ``q <= 3``). ``form="lipschitz"`` is one QP with the tightened rows.

        Parameters
        ----------
        x_hat : array_like, shape (n,) or (B, n)
            Estimated states.
        u_ref : array_like, shape (q,) or (B, q)
            Reference controls.
        error : BoxError or GaussianError
        params : mapping or array_like, optional
            Row parameters.
        form : {"tight", "lipschitz"}
        margin : array_like, shape (r,) or (B, r), optional
            Extra margin ``nu_k >= 0`` each row keeps at the true state (e.g. the constant sampled-data margin
            :meth:`hocbf.sampled.SampledDataMargin.margin`).
        hold : hocbf.sampled.HoldBounds, optional
            Bounds of ``d psi / dt`` over the states reachable under the held control, computed from the error
            box (:meth:`hocbf.sampled.SampledDataMargin.bounds`). Adds the rows ``L_k(u) - nu_k + T m_k(u) >= 0``
            (Lipschitz form: the constant :meth:`~hocbf.sampled.HoldBounds.worst`), so that the true row stays
            ``>= nu_k`` over the whole hold. Its control box must contain this one's.
        infeasible : {"flag", "relax", "raise"}
            As in :func:`hocbf.qp.solve_qp`; infeasible instances are never ``OPTIMAL`` (``"flag"``/``"relax"``:
            the relaxation of the pieces met so far).
        max_cuts : int
            Cutting-plane rounds; instances not verified by then are ``INACCURATE``.

        Returns
        -------
        RobustResult

        Raises
        ------
        InfeasibleQPError
            ``infeasible="raise"`` and some instance has no control meeting the robust rows within the box.
        """
        import torch

        from hocbf.errors import InfeasibleQPError
        from hocbf.qp import INFEASIBLE_MODES, Status, solve_qp

        if form not in FORMS:
            raise ValueError(MESSAGES["form"].format(choices=FORMS, got=form))
        if infeasible not in INFEASIBLE_MODES:
            raise ValueError(MESSAGES["infeasible"].format(choices=INFEASIBLE_MODES, got=infeasible))
        if not (isinstance(max_cuts, int) and max_cuts >= 1):
            raise ValueError(MESSAGES["max_cuts"].format(got=max_cuts))
        bounds = self.bounds(x_hat, error, params)
        B = bounds.c.shape[0]
        u_ref = self._u_ref(u_ref, B).numpy()
        nu = self._margin(margin, B)
        self._check_hold(hold, B)
        mode = "flag" if infeasible == "raise" else infeasible
        H, lo, hi = (torch.as_tensor(a, dtype=torch.float64) for a in (self._H, self._lo, self._hi))
        method = "auto" if self._q <= 3 else "general"

        def solve(idx, G, h):
            with torch.no_grad():
                res = solve_qp(H, torch.as_tensor(-u_ref[idx] @ self._H), torch.as_tensor(G), torch.as_tensor(h),
                               lo=lo, hi=hi, method=method, infeasible=mode)
            return res.u.numpy(), res.status.numpy()

        u = np.clip(u_ref, self._lo, self._hi)
        status = np.full(B, int(Status.INACCURATE))
        if form == "lipschitz":
            m = self.lipschitz_margin(bounds) + (0.0 if hold is None else hold.worst())
            u, status = solve(np.arange(B), -bounds.A, bounds.c - nu - m)
            status = status.copy()
        else:
            todo, coefs, offs = np.arange(B), [], []
            for _ in range(max_cuts):
                coef, off = self._piece(bounds, u, nu)
                coefs.append(coef)
                offs.append(off)
                if hold is not None:
                    h_coef, h_off = hold.piece(u)
                    coefs.append(coef + hold.period * h_coef)
                    offs.append(off + hold.period * h_off)
                G, h = -np.concatenate(coefs, 1), np.concatenate(offs, 1)
                u_new, st = solve(todo, G[todo], h[todo])
                u[todo] = u_new
                part = None if hold is None else hold.take(todo)
                broken = self._verify(_take(bounds, todo), u_new, nu[todo], part)[2]
                finished = ~broken | (st != int(Status.OPTIMAL))
                status[todo[finished]] = st[finished]
                todo = todo[~finished]
                if not todo.size:
                    break
        lower, held, broken = self._verify(bounds, u, nu, hold)
        status[(status == int(Status.OPTIMAL)) & broken] = int(Status.INACCURATE)
        if infeasible == "raise" and (status == int(Status.INFEASIBLE)).any():
            which = np.nonzero(status == int(Status.INFEASIBLE))[0]
            raise InfeasibleQPError(MESSAGES["infeasible_qp"].format(count=which.size, batch=B,
                                                                     which=which[:10].tolist()))
        nominal = (bounds.A @ u[..., None])[..., 0] + bounds.c
        return RobustResult(u, status, lower, held, nominal, form)

    def _check_hold(self, hold, B: int) -> None:
        if hold is None:
            return
        if not isinstance(hold, HoldBounds):
            raise TypeError(MESSAGES["hold_type"].format(got=type(hold).__name__))
        if hold.d0.shape != (B, self._r) or hold.d1_lo.shape != (B, self._r, self._q):
            raise ShapeError(MESSAGES["hold_shape"].format(B=B, r=self._r, got=hold.d0.shape))
        if (self._lo < hold.u_min).any() or (self._hi > hold.u_max).any():
            raise ValueError(MESSAGES["hold_box"].format(lo=hold.u_min.tolist(), hi=hold.u_max.tolist(),
                                                         own_lo=self._lo.tolist(), own_hi=self._hi.tolist()))

    def _piece(self, bounds: RowBounds, u: np.ndarray, nu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The linear piece of ``L_k - nu_k`` active at ``u``: coefficients (B, r, q), offsets (B, r).

        Every piece majorises ``L_k`` (``sigma . g <= |g|``, ``n . g <= ||g||``) and equals it at ``u``.
        """
        g = bounds.proj_c + (bounds.proj_A @ u[:, None, :, None])[..., 0]           # (B, r, K)
        if bounds.norm == "l1":
            sigma = np.where(g >= 0, 1.0, -1.0)
            tau = np.where(u >= 0, 1.0, -1.0)
            coef = bounds.A - np.einsum("brl,brlj->brj", sigma, bounds.proj_A) - tau[:, None, :] * bounds.beta
            return coef, bounds.c - nu - bounds.const - (sigma * bounds.proj_c).sum(2)
        size = np.linalg.norm(g, axis=2, keepdims=True)
        direction = np.divide(g, size, out=np.zeros_like(g), where=size > 0)
        coef = bounds.A - np.einsum("brl,brlj->brj", direction, bounds.proj_A)
        return coef, bounds.c - nu - (direction * bounds.proj_c).sum(2)

    def _verify(self, bounds: RowBounds, u: np.ndarray, nu: np.ndarray, hold=None):
        """``L(u)`` (B, r), the lower bound over the hold (B, r) or None, and whether a row breaks (B,).

        A row breaks when ``L_k(u) < nu_k`` (or, with ``hold``, ``L_k(u) + T m_k(u) < nu_k``) beyond
        :data:`CHECK_TOL` times the scale of its terms.
        """
        lower = self.lower_bound(bounds, u)
        nominal = (bounds.A @ u[..., None])[..., 0] + bounds.c
        scale = (np.abs(bounds.A) @ np.abs(u)[..., None])[..., 0] + np.abs(bounds.c) + np.abs(nominal - lower) + nu
        broken = (lower - nu < -CHECK_TOL * scale).any(axis=1)
        if hold is None:
            return lower, None, broken
        drift = hold.period * hold.rate(u)
        held = np.minimum(lower, lower + drift)
        broken |= (held - nu < -CHECK_TOL * (scale + np.abs(drift))).any(axis=1)
        return lower, held, broken

    # --- Theorem 1 ---------------------------------------------------------------------------------
    @cached_property
    def _psi(self):
        system = self._cs.system
        labels, exprs = [], []
        for row in self._cs.constraints:
            for i, psi in enumerate(row.psi):
                labels.append(f"{row.name}.psi{i}")
                exprs.append(psi)
        values = ca.vertcat(*exprs)
        grads = ca.jacobian(values, system.x)
        flat = ca.vertcat(*[grads[k, i] for k in range(len(exprs)) for i in range(self._n)])
        fn = ca.Function("psi_chain", [system.x, self._cs.theta], [values, flat], ["x", "theta"], ["psi", "grad"])
        shapes = {"psi": (len(labels),), "grad": (len(labels), self._n)}
        return tuple(labels), _row_evaluator(fn, "numpy", shapes, labels, self._positive), IntervalFunction(fn)

    def initial_conditions(self, x_hat, error: ErrorModel, params=None, margin: float = 0.0) -> InitialConditionBounds:
        """Theorem 1's initial condition, checked robustly: ``psi_i(x) >= margin`` for the true state.

        Parameters
        ----------
        x_hat : array_like, shape (n,) or (B, n)
            Estimated initial states.
        error : BoxError or GaussianError
        params : mapping or array_like, optional
        margin : float
            Required lower bound (``>= 0``).

        Returns
        -------
        InitialConditionBounds
            Box: ``lower`` is the larger of the natural interval enclosure of ``psi_i`` over the box and the
            centred form ``psi_i(x_hat) - sum_j eps_j max_box |d psi_i / d x_j|``, a certified lower bound.
            Gaussian: ``psi_i(x_hat) - z ||S grad psi_i(x_hat)||_2``.
        """
        if not isinstance(error, (BoxError, GaussianError)):
            raise TypeError(MESSAGES["error_type"].format(got=type(error).__name__))
        if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0):
            raise UncertaintyError(MESSAGES["ic_margin"].format(got=margin))
        x, theta = self._inputs(x_hat, params)
        B = x.shape[0]
        error.check(self._n, B, self._cs.system.state_names)
        labels, evaluate, intervals = self._psi
        point = evaluate(x, theta)
        values, grads = point["psi"], point["grad"]
        if isinstance(error, GaussianError):
            D = error.quantile * error.resolve(B)
            lower = values - np.linalg.norm(np.einsum("bil,bki->bkl", D, grads), axis=2)
        else:
            eps = error.resolve(B)
            (p_lo, _), (g_lo, g_hi) = intervals([x - eps, theta], [x + eps, theta])
            g_max = np.maximum(np.abs(g_lo), np.abs(g_hi)).reshape(B, len(labels), self._n)
            with np.errstate(invalid="ignore"):
                centred = values - _widen_up(np.einsum("bi,bki->bk", eps, np.where(eps[:, None, :] > 0, g_max, 0)))
            lower = np.fmax(p_lo, centred)
            bad = ~np.isfinite(lower)
            if bad.any():
                raise EnclosureError(MESSAGES["psi_enclosure"].format(
                    label=labels[np.argwhere(bad)[0][1]], where=np.nonzero(bad.any(1))[0][:10].tolist()))
        return InitialConditionBounds(labels, lower, lower >= margin)

    # --- the Lipschitz form as a row set for BarrierLayer ------------------------------------------
    def lipschitz_rows(self, region_lo, region_hi, param_lo=None, param_hi=None,
                       offset=None) -> TightenedRows:
        """The Lipschitz form over a declared region as a row set :class:`hocbf.nn.BarrierLayer` takes unchanged.

        The weights ``W_ki = max |d c_k / d x_i| + sum_j max |d A_kj / d x_i| u_bar_j`` (maxima of interval
        enclosures over the state region and the parameter box) are computed once; the rows
        ``A u + c - W eps - offset >= 0`` take the error bounds ``eps`` as parameters named ``eps_{state}``
        (differentiable: an uncertainty head may output them). **Guarantee:** for every ``x_hat`` with
        ``[x_hat - eps, x_hat + eps]`` inside the region and parameters inside their box, the rows imply the
        nominal rows minus ``offset`` at every state of the error box; every evaluation checks this and raises
        :class:`~hocbf.errors.EnclosureError` outside.

        Parameters
        ----------
        region_lo, region_hi : array_like, shape (n,)
            The state region (state units).
        param_lo, param_hi : mapping or array_like, shape (k,), optional
            The parameter box; required when the rows have parameters.
        offset : array_like, shape (r,), optional
            A constant margin ``>= 0`` per row (e.g. a sampled-data margin over the same region).

        Returns
        -------
        TightenedRows
        """
        return TightenedRows(self, region_lo, region_hi, param_lo, param_hi, offset)


class TightenedRows:
    """The Lipschitz form of :meth:`RobustRows.lipschitz_rows`: rows ``A u + c - W eps - offset >= 0``.

    Duck-types the parts of :class:`~hocbf.ConstraintSet` that :meth:`hocbf.nn.BarrierLayer.from_constraints`
    reads (``n_states``, ``n_controls``, ``n_rows``, ``row_names``, ``param_names``, ``param_shapes``,
    ``constraints``, ``evaluator``), so the layer runs the robust rows unchanged, gradients through ``eps``
    included. ``param_names`` are the rows' parameters followed by ``eps_{state}`` for each state.

    Parameters
    ----------
    robust : RobustRows
        The robust rows being tightened.
    region_lo, region_hi : array_like, shape (n,)
        The state region over which the weights hold.
    param_lo, param_hi : mapping or array_like, shape (k,)
        The parameter box over which the weights hold: by name (arrays of a vector or matrix parameter's shape)
        or flat, ordered like the rows' ``param_names`` with each vector and matrix row-major.
    offset : array_like, shape (r,)
        Constant margin per row.
    """

    def __init__(self, robust: RobustRows, region_lo, region_hi, param_lo, param_hi, offset):
        cs = robust.constraints
        system = cs.system
        self._cs, self._robust = cs, robust
        self._lo = _region(region_lo, system.state_names, "region_lo")
        self._hi = _region(region_hi, system.state_names, "region_hi")
        _order(self._lo, self._hi, system.state_names, "region")
        pnames, labels = cs.param_names, cs.param_entry_labels
        if pnames and (param_lo is None or param_hi is None):
            raise NameMismatchError(MESSAGES["region_missing"].format(names=list(pnames)))
        self._plo, self._phi = (
            _region(pack(value, pnames, "the tightened rows", single=True, arg=arg, shapes=cs.param_shapes)
                    if isinstance(value, Mapping) else (value if pnames else []), labels, arg)
            for arg, value in (("param_lo", param_lo), ("param_hi", param_hi)))
        _order(self._plo, self._phi, labels, "param box")
        r, n, q = cs.n_rows, system.n_states, system.n_controls
        (c_lo, c_hi), (a_lo, a_hi) = robust._intervals([self._lo[None], self._plo[None]],
                                                       [self._hi[None], self._phi[None]])
        gc = np.maximum(np.abs(c_lo), np.abs(c_hi)).reshape(r, n)
        ga = np.maximum(np.abs(a_lo), np.abs(a_hi)).reshape(r, n, q)
        if not (np.isfinite(gc).all() and np.isfinite(ga).all()):
            k, i = np.argwhere(~(np.isfinite(gc) & np.isfinite(ga).all(-1)))[0]
            raise EnclosureError(MESSAGES["enclosure"].format(row=cs.row_names[k], state=system.state_names[i],
                                                              where="[region]"))
        u_bar = robust._u_bar(ga.max(axis=1)[None])
        self._W = gc + (ga * u_bar[None, None, :]).sum(2)
        self._W.flags.writeable = False
        self._offset = robust._margin(offset, 1)[0]
        self._eps_names = tuple(f"eps_{s}" for s in system.state_names)
        for name in self._eps_names:
            if name in pnames + cs.param_entry_names:
                raise NameMismatchError(MESSAGES["eps_name"].format(name=name))
        eps = ca.vertcat(*[ca.SX.sym(nm) for nm in self._eps_names])
        self._theta = ca.vertcat(cs.theta, eps)
        c_tight = cs.c - ca.mtimes(ca.DM(self._W), eps) - ca.DM(self._offset)
        self._function = ca.Function(f"{cs.name}_tightened", [system.x, self._theta], [cs.A, c_tight, cs.b],
                                     ["x", "theta"], ["A", "c", "b"])
        self._param_names = pnames + self._eps_names
        self._positive = {"theta": sym.positive_checks(cs.positive_params, self._param_names)}
        self._evaluators: dict = {}

    @property
    def weights(self) -> np.ndarray:
        """``W`` (r, n): row units per unit of each state's error bound."""
        return self._W

    @property
    def offset(self) -> np.ndarray:
        """The constant margin per row, shape (r,)."""
        return self._offset.copy()

    @property
    def function(self) -> ca.Function:
        """``(x (n,), theta (k + n,)) -> (A (r, q), c (r,), b (r,))``, ``theta`` ending with the ``eps`` values."""
        return self._function

    @property
    def constraints(self):
        """The nominal rows' HOCBFs (their symbolic penalties are the layer's default penalty names)."""
        return self._cs.constraints

    @property
    def n_states(self) -> int:
        return self._cs.n_states

    @property
    def n_controls(self) -> int:
        return self._cs.n_controls

    @property
    def n_rows(self) -> int:
        return self._cs.n_rows

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._cs.row_names

    @property
    def param_names(self) -> tuple[str, ...]:
        """The rows' parameters, then ``eps_{state}`` per state."""
        return self._param_names

    @property
    def param_shapes(self) -> tuple[tuple[int, ...], ...]:
        """The shape of each parameter's value, ordered like :attr:`param_names` (``()`` for a scalar and each eps)."""
        return self._cs.param_shapes + ((),) * len(self._eps_names)

    @property
    def eps_names(self) -> tuple[str, ...]:
        return self._eps_names

    def margin(self, eps) -> np.ndarray:
        """``W eps + offset`` for error bounds ``eps`` (B, n) or (n,): shape (B, r) or (r,).

        Parameters
        ----------
        eps : array_like, shape (B, n) or (n,)
            Error bounds per state (units of the states).
        """
        return np.asarray(eps, dtype=float) @ self._W.T + self._offset

    def evaluator(self, backend: str = "numpy"):
        """A batched evaluator ``ev(x (B, n), theta (B, k + n)) -> {"A", "c", "b"}`` that checks the region.

        Raises :class:`~hocbf.errors.EnclosureError` when an error box ``[x - eps, x + eps]`` leaves the region,
        a parameter leaves its box, or an ``eps`` is negative; otherwise as :meth:`ConstraintSet.evaluator`.

        Parameters
        ----------
        backend : str
            ``"numpy"`` or ``"torch"``.
        """
        if backend not in self._evaluators:
            inner = _row_evaluator(self._function, backend, None, self.row_names, self._positive)
            self._evaluators[backend] = _RegionChecked(inner, self._lo, self._hi, self._plo, self._phi)
        return self._evaluators[backend]

    def __repr__(self) -> str:
        return f"TightenedRows(rows={list(self.row_names)}, eps={list(self._eps_names)})"


class _RegionChecked:
    """Wraps a row evaluator: refuses states, error boxes and parameters outside the declared region."""

    def __init__(self, inner, lo, hi, plo, phi):
        self._inner, self._lo, self._hi, self._plo, self._phi = inner, lo, hi, plo, phi
        self._k = plo.size

    def __call__(self, x, theta):
        theta = _like(theta, x)
        eps = theta[..., self._k:]
        boxes = (x - eps >= _like(self._lo, x)) & (x + eps <= _like(self._hi, x)) & (eps >= 0)
        params = (theta[..., : self._k] >= _like(self._plo, x)) & (theta[..., : self._k] <= _like(self._phi, x))
        if not bool(boxes.all() & params.all()):            # one reduction (one device synchronisation)
            for flags, what in ((boxes, "error boxes [x - eps, x + eps] (or negative eps)"), (params, "parameters")):
                bad = ~np.asarray(_numpy(flags)).reshape(-1, flags.shape[-1]).all(axis=1)
                if bad.any():
                    raise EnclosureError(MESSAGES["outside"].format(what=what, where=np.nonzero(bad)[0][:10].tolist()))
        return self._inner(x, theta)


# --- helpers ---------------------------------------------------------------------------------------
def _row_evaluator(fn, backend, shapes, row_names, positive):
    from hocbf.backends import evaluator

    return evaluator(fn, backend, shapes, row_names, positive)


def _take(bounds: RowBounds, idx: np.ndarray) -> RowBounds:
    """The instances ``idx`` of NumPy bounds."""
    return bounds._replace(**{f: getattr(bounds, f)[idx] for f in ("A", "c", "proj_c", "proj_A", "const", "beta")})


def _numpy(a):
    if hasattr(a, "detach"):
        return a.detach().cpu().numpy()
    return a


def _module(a):
    if isinstance(a, np.ndarray):
        return np
    import torch

    return torch


def _torch(a):
    import torch

    return a.to(torch.float64) if isinstance(a, torch.Tensor) else torch.as_tensor(np.asarray(a, dtype=float))


def _like(a, ref):
    """``a`` as an array of ``ref``'s kind (NumPy array or torch tensor of its dtype)."""
    if isinstance(ref, np.ndarray):
        return np.asarray(_numpy(a), dtype=float)
    import torch

    return a.to(ref.dtype) if isinstance(a, torch.Tensor) else torch.as_tensor(np.array(a, dtype=float),
                                                                              dtype=ref.dtype)


def _norm2(a, axis: int):
    if isinstance(a, np.ndarray):
        return np.linalg.norm(a, axis=axis)
    import torch

    # sqrt(sum a^2 + tiny) would bias the value; the norm is differentiable wherever it is not 0
    return torch.linalg.vector_norm(a, dim=axis)


def _bounds(u_min, u_max, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    q = len(names)
    out = []
    for name, value, default in (("u_min", u_min, -np.inf), ("u_max", u_max, np.inf)):
        arr = np.full(q, default) if value is None else np.array(np.broadcast_to(
            np.asarray(value, dtype=float), (q,))) if np.ndim(value) == 0 or np.shape(value) == (q,) else None
        if arr is None:
            raise ShapeError(MESSAGES["bound_shape"].format(name=name, q=q, controls=list(names),
                                                            shape=np.shape(value)))
        if np.isnan(arr).any():
            raise NonFiniteInputError(MESSAGES["bound_nan"].format(name=name))
        out.append(arr)
    lo, hi = out
    bad = np.nonzero(lo > hi)[0]
    if bad.size:
        j = bad[0]
        raise ValueError(MESSAGES["bound_order"].format(control=names[j], lo=lo[j], hi=hi[j]))
    return lo, hi


def _weight(H, q: int) -> np.ndarray:
    if H is None:
        return np.eye(q)
    H = np.asarray(H, dtype=float)
    if H.shape == (q,):
        H = np.diag(H)
    if H.shape != (q, q) or not np.isfinite(H).all():
        raise ShapeError(MESSAGES["H_shape"].format(q=q, shape=H.shape))
    eig = float(np.linalg.eigvalsh(0.5 * (H + H.T)).min())
    if eig <= 0:
        raise NotPositiveDefiniteError(MESSAGES["H_pd"].format(eig=eig))
    return 0.5 * (H + H.T)


def _region(values, names: Sequence[str], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1) if np.ndim(values) else np.asarray([values], dtype=float)
    if arr.shape != (len(names),):
        raise ShapeError(MESSAGES["region_shape"].format(name=what, size=len(names), names=list(names),
                                                         shape=np.shape(values)))
    if not np.isfinite(arr).all():
        raise NonFiniteInputError(MESSAGES["region_nan"].format(name=what))
    return arr


def _order(lo: np.ndarray, hi: np.ndarray, names: Sequence[str], what: str) -> None:
    bad = np.nonzero(lo > hi)[0]
    if bad.size:
        j = bad[0]
        raise ValueError(MESSAGES["region_order"].format(name=what, lo=lo[j], hi=hi[j], entry=names[j]))
