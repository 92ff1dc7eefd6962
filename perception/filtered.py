"""An extended Kalman filter over any control-affine system: per-frame measurements fused with the applied controls.

Between calls the filter predicts with the system's zero-order-hold RK4 step over ``dt`` under the control applied
during that period; its state Jacobian comes from the symbolic definition (``casadi.jacobian`` of the one RK4
expression), so no hand derivative can drift from the model. Each call then updates with the measured states
(a selection of the system's states read from Observation columns, e.g. a CNN's per-frame estimates). A
measurement may be unavailable at some steps (its availability column is 0); when it comes back after an absence
the state it measures is re-initialised from it (a new obstacle in view is a new object, not a continuation).

``hocbf`` is imported when a filter is built, never at ``import perception``.

Example
-------
>>> import casadi as ca, numpy as np
>>> from hocbf import ControlAffineSystem
>>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
>>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
>>> kf = FilteredEstimator(di, 0.1, measured={"p": "p_meas"}, controls=["a"], process_std=[0.01, 0.1],
...                        measurement_std=[0.5], initial={"v": "v0"}, initial_std=[0.5, 1.0])
>>> obs = Observation(state=np.array([[1.0, 0.0, 2.0]]), state_names=("p_meas", "a", "v0"))
>>> kf(obs).values.tolist()                # first call: initialised from the columns
[[1.0, 2.0]]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from perception.base import Estimate, Observation
from perception.errors import ObservationError

__all__ = ["FilteredEstimator", "MESSAGES"]

MESSAGES = {
    "measured": "measured must map state names of the system to Observation columns; {why}",
    "std": "{arg} must have {k} finite entries > 0 (units of the states it names), got {got}",
    "initial": "initial must give a column for every state that is not measured; missing {missing}",
    "dt": "dt must be a finite period > 0 (s), got {got}",
    "batch": "batch size changed from {old} to {new} without reset(); call reset() first",
    "columns": "{arg} must list {k} Observation columns (one per {what}), got {got!r}",
}


def _std(arg: str, value, k: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape not in ((), (k,)) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(MESSAGES["std"].format(arg=arg, k=k, got=np.asarray(value).tolist()))
    return np.broadcast_to(arr, (k,)).copy()


class FilteredEstimator:
    """Extended Kalman filter of a :class:`hocbf.ControlAffineSystem`, behind the :class:`Estimator` protocol.

    Parameters
    ----------
    system : hocbf.ControlAffineSystem
        The model (``n`` states, ``q`` controls, parameters ``theta``).
    dt : float
        Period between calls (s): the filter predicts one RK4 step of ``dt`` per call.
    measured : mapping of str -> str
        System state name -> Observation column holding its measurement (``m`` entries).
    controls : sequence of str
        Observation columns of the ``q`` controls applied over the last period (in the system's order).
    process_std : array_like, shape (n,)
        Standard deviation of the process noise per state and step (state units), > 0.
    measurement_std : array_like, shape (m,)
        Standard deviation of each measurement (state units), > 0: the measuring estimator's calibrated error.
    initial : mapping of str -> str, optional
        Columns initialising the states that are not measured (measured states start at their measurement).
    initial_std : array_like, shape (n,), optional
        Standard deviation of the initial state; default ``measurement_std`` for measured states, 1 otherwise.
    params : sequence of str, optional
        Observation columns of the system parameters ``theta`` (in the system's order).
    available : mapping of str -> str, optional
        Measured state name -> Observation column that is > 0.5 where the measurement is valid.

    Notes
    -----
    :attr:`names` are the system's state names; each :class:`Estimate` carries the posterior mean, its
    covariance ``(B, n, n)`` and ``std``. The batch size is fixed between resets. NaN or infinite inputs raise
    :class:`perception.ObservationError`; a non-finite prediction (a state the model cannot integrate) too.
    """

    def __init__(self, system, dt: float, measured: Mapping[str, str], controls: Sequence[str], process_std,
                 measurement_std, initial: Mapping[str, str] | None = None, initial_std=None,
                 params: Sequence[str] = (), available: Mapping[str, str] | None = None):
        import casadi as ca

        from hocbf.backends import evaluator

        if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
            raise ValueError(MESSAGES["dt"].format(got=dt))
        states = tuple(system.state_names)
        if not isinstance(measured, Mapping) or not measured:
            raise ValueError(MESSAGES["measured"].format(why=f"got {measured!r}"))
        unknown = [k for k in measured if k not in states]
        if unknown:
            raise ValueError(MESSAGES["measured"].format(why=f"{unknown} are not states of {states}"))
        initial = dict(initial or {})
        missing = [s for s in states if s not in measured and s not in initial]
        if missing:
            raise ValueError(MESSAGES["initial"].format(missing=missing))
        for arg, cols, k, what in (("controls", controls, system.n_controls, "control"),
                                   ("params", params, system.n_params, "system parameter")):
            if isinstance(cols, str) or len(tuple(cols)) != k:
                raise ValueError(MESSAGES["columns"].format(arg=arg, k=k, what=what, got=cols))
        n, m = len(states), len(measured)
        self._states = states
        self._dt = float(dt)
        self._measured = tuple(measured)
        self._z_cols = tuple(measured.values())
        self._z_idx = np.array([states.index(s) for s in self._measured])
        self._u_cols, self._p_cols = tuple(controls), tuple(params)
        self._init_cols = {states.index(s): c for s, c in initial.items() if s not in measured}
        self._avail = {self._measured.index(s): c for s, c in dict(available or {}).items()}
        self._Q = np.diag(_std("process_std", process_std, n) ** 2)
        self._R = _std("measurement_std", measurement_std, m) ** 2
        if initial_std is None:
            p0 = np.ones(n)
            p0[self._z_idx] = np.sqrt(self._R)
        else:
            p0 = _std("initial_std", initial_std, n)
        self._P0 = np.diag(p0**2)
        step = system.rk4_step(self._dt)
        x_next = step(system.x, system.u, system.theta)
        fn = ca.Function("ekf_predict", [system.x, system.u, system.theta], [x_next, ca.jacobian(x_next, system.x)],
                         ["x", "u", "theta"], ["x_next", "F"])
        self._predict = evaluator(fn, "numpy", shapes={"x_next": (n,), "F": (n, n)})
        self.reset()

    @property
    def names(self) -> tuple[str, ...]:
        """The system's state names: the columns of every estimate."""
        return self._states

    def __repr__(self) -> str:
        return f"FilteredEstimator(states={list(self._states)!r}, measured={list(self._measured)!r}, dt={self._dt})"

    def reset(self) -> None:
        """Forget the posterior: the next call initialises from its observation."""
        self._x = self._P = self._seen = None

    def __call__(self, observation: Observation) -> Estimate:
        """Predict over the last period (after the first call), update with the available measurements."""
        if not isinstance(observation, Observation):
            raise ObservationError(f"observation must be a perception.Observation; got {type(observation).__name__}")
        z = observation.columns(self._z_cols)
        B, m = z.shape
        valid = np.ones((B, m), dtype=bool)
        for j, col in self._avail.items():
            valid[:, j] = observation.columns([col])[:, 0] > 0.5
        if self._x is None:
            x = np.zeros((B, len(self._states)))
            for i, col in self._init_cols.items():
                x[:, i] = observation.columns([col])[:, 0]
            x[:, self._z_idx] = z
            self._x, self._P, self._seen = x, np.broadcast_to(self._P0, (B,) + self._P0.shape).copy(), valid
        else:
            if B != self._x.shape[0]:
                raise ObservationError(MESSAGES["batch"].format(old=self._x.shape[0], new=B))
            u = observation.columns(self._u_cols)
            theta = observation.columns(self._p_cols) if self._p_cols else np.zeros((B, 0))
            out = self._predict(self._x, u, theta)
            x, F = np.asarray(out["x_next"]), np.asarray(out["F"])
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(F))):
                raise ObservationError("the model's prediction is not finite at the filtered state; reset() the filter")
            self._x, self._P = x, F @ self._P @ np.swapaxes(F, 1, 2) + self._Q
            self._reacquire(z, valid)
        self._update(z, valid)
        return Estimate(self._states, self._x.copy(), cov=self._P.copy())

    def _reacquire(self, z, valid) -> None:
        """A measurement back after an absence restarts its state at the measurement (variance ``R``)."""
        back = valid & ~self._seen
        for b, j in zip(*np.nonzero(back)):
            i = self._z_idx[j]
            self._x[b, i] = z[b, j]
            self._P[b, i, :] = 0.0
            self._P[b, :, i] = 0.0
            self._P[b, i, i] = self._R[j]
        self._seen = valid

    def _update(self, z, valid) -> None:
        """Kalman update with the valid measurements of each episode (Joseph form, symmetric)."""
        n = len(self._states)
        eye = np.eye(n)
        for b in range(z.shape[0]):
            j = np.flatnonzero(valid[b])
            if not j.size:
                continue
            H = eye[self._z_idx[j]]
            P = self._P[b]
            S = H @ P @ H.T + np.diag(self._R[j])
            K = np.linalg.solve(S, H @ P).T
            self._x[b] = self._x[b] + K @ (z[b, j] - H @ self._x[b])
            IKH = eye - K @ H
            P = IKH @ P @ IKH.T + K @ np.diag(self._R[j]) @ K.T
            self._P[b] = 0.5 * (P + P.T)
