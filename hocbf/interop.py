"""python-control interoperability: an LQR nominal controller and the filtered closed loop as an I/O system.

``import hocbf`` does not import python-control; the functions here do, on first use.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hocbf import _symbols as sym
from hocbf._params import unpack
from hocbf.errors import NameMismatchError, ShapeError
from hocbf.system import ControlAffineSystem

__all__ = ["LQRController", "lqr_controller", "closed_loop_iosystem"]


@dataclass(frozen=True)
class LQRController:
    """``u(x) = u_eq - K (x - x_eq)``; call it on a state of shape (n,) to get a control of shape (q,).

    Attributes
    ----------
    K : ndarray, shape (q, n)
        State feedback gain.
    x_eq : ndarray, shape (n,)
        Linearisation state.
    u_eq : ndarray, shape (q,)
        Linearisation control.
    S : ndarray, shape (n, n)
        Solution of the algebraic Riccati equation.
    E : ndarray, shape (n,)
        Closed-loop eigenvalues of the linearisation (1/s).
    """

    K: np.ndarray
    x_eq: np.ndarray
    u_eq: np.ndarray
    S: np.ndarray
    E: np.ndarray

    def __call__(self, x) -> np.ndarray:
        return self.u_eq - self.K @ (np.asarray(x, dtype=float) - self.x_eq)


def lqr_controller(system: ControlAffineSystem, x_eq, u_eq, Q, R, params=None,
                   equilibrium_tol: float | None = 1e-6) -> LQRController:
    """An LQR controller from ``control.lqr`` on the symbolic linearisation ``system.linearize(x_eq, u_eq)``.

    Parameters
    ----------
    system : ControlAffineSystem
    x_eq : array_like, shape (n,)
        Linearisation state (units of the states).
    u_eq : array_like, shape (q,)
        Linearisation control.
    Q : array_like, shape (n, n) or (n,)
        State weight (a vector is a diagonal).
    R : array_like, shape (q, q) or (q,)
        Control weight.
    params : mapping or array_like, optional
        Values of ``system.param_names``, by name (arrays for vector and matrix parameters) or flat
        (:meth:`ControlAffineSystem.params_vector`).
    equilibrium_tol : float or None
        Raise ``ValueError`` when ``|x_dot(x_eq, u_eq)|`` exceeds this (``None`` skips the check, e.g. to
        linearise along a trajectory).

    Returns
    -------
    LQRController

    Examples
    --------
    >>> import casadi as ca
    >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> ctrl = lqr_controller(di, [1.0, 0.0], [0.0], Q=[1.0, 1.0], R=[1.0])
    >>> ctrl.K.round(4)
    array([[1.    , 1.7321]])
    """
    import control

    if not isinstance(system, ControlAffineSystem):
        raise TypeError(f"system must be a ControlAffineSystem, got {type(system).__name__}")
    n, q = system.n_states, system.n_controls
    x_eq = sym.as_numeric(x_eq, n, "x_eq", system.state_names).reshape(n)
    u_eq = sym.as_numeric(u_eq, q, "u_eq", system.control_names).reshape(q)
    Qm, Rm = _square(Q, n, "Q"), _square(R, q, "R")
    if equilibrium_tol is not None:
        residual = system.evaluate(x_eq, u_eq, params)
        if np.max(np.abs(residual)) > equilibrium_tol:
            raise ValueError(
                f"(x_eq, u_eq) is not an equilibrium: x_dot = {residual.tolist()} (states "
                f"{list(system.state_names)}); pick an equilibrium or pass equilibrium_tol=None"
            )
    A, B = system.linearize(x_eq, u_eq, params)
    K, S, E = control.lqr(A, B, Qm, Rm)
    return LQRController(np.asarray(K), x_eq, u_eq, np.asarray(S), np.asarray(E))


def closed_loop_iosystem(system: ControlAffineSystem, controller: Callable | None, safety_filter, params=None,
                         name: str = "closed_loop"):
    """The safety-filtered closed loop as a ``control.NonlinearIOSystem``.

    ``x' = f(x) + g(x) u_safe`` with ``u_safe = safety_filter(x, u_ref, params)`` and ``u_ref = controller(x)``.

    Parameters
    ----------
    system : ControlAffineSystem
        The plant (the filter's rows must be built on it).
    controller : callable or None
        ``controller(x (n,)) -> u_ref (q,)``. ``None`` makes ``u_ref`` the system's inputs (named
        ``<control>_ref``), so the filtered plant can be interconnected with other python-control systems.
    safety_filter : SafetyFilter
    params : mapping or array_like, optional
        Values of ``safety_filter.param_names``; the system's own parameters (scalars, vectors, matrices) are taken
        from them by name.
    name : str
        Name of the I/O system.

    Returns
    -------
    control.NonlinearIOSystem
        States named like ``system.state_names``; outputs the states followed by the safe controls
        (named like ``system.control_names``). Simulate with ``control.input_output_response``; an
        infeasible QP behaves as the filter's ``infeasible`` mode says.
    """
    import control

    from hocbf.filter import SafetyFilter

    if not isinstance(system, ControlAffineSystem):
        raise TypeError(f"system must be a ControlAffineSystem, got {type(system).__name__}")
    if not isinstance(safety_filter, SafetyFilter):
        raise TypeError(f"safety_filter must be a SafetyFilter, got {type(safety_filter).__name__}")
    if safety_filter.constraints.system is not system:
        raise ValueError(
            f"safety_filter's rows belong to system {safety_filter.constraints.system.name!r}, not {system.name!r}"
        )
    if controller is not None and not callable(controller):
        raise TypeError(f"controller must be callable (x -> u_ref) or None, got {type(controller).__name__}")
    theta = safety_filter.params_vector(params) if safety_filter.param_names else np.zeros(0)
    names = safety_filter.param_names
    missing = [p for p in system.param_names if p not in names]
    if missing:
        raise NameMismatchError(f"params: system parameters {missing} are not parameters of the safety filter")
    by_name = unpack(theta, names, safety_filter.param_shapes)
    sys_theta = system.params_vector({p: by_name[p] for p in system.param_names})
    dynamics = system.dynamics_function
    q = system.n_controls

    def safe_control(x, u):
        u_ref = controller(x) if controller is not None else u
        return safety_filter.filter(x, np.asarray(u_ref, dtype=float).reshape(q), theta)[0]

    def update(t, x, u, _params):
        return np.asarray(dynamics(x, safe_control(x, u), sys_theta)[0]).ravel()

    def output(t, x, u, _params):
        return np.concatenate([x, safe_control(x, u)])

    inputs = 0 if controller is not None else [f"{c}_ref" for c in system.control_names]
    return control.nlsys(update, output, states=list(system.state_names), inputs=inputs,
                         outputs=list(system.state_names) + list(system.control_names), name=name)


def _square(value, size: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == (size,) or (arr.ndim == 0 and size == 1):
        arr = np.diag(np.atleast_1d(arr))
    if arr.shape != (size, size):
        raise ShapeError(f"{name} must have shape ({size}, {size}) or ({size},), got {np.shape(value)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr
