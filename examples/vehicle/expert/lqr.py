"""A nominal lane-following LQR on the layer model for :func:`examples.vehicle.sim.simulate.simulate`
(python-control ``lqr`` on the symbolic linearisation, with a curvature feed-forward); it ignores obstacles."""

from __future__ import annotations

import time

import numpy as np

from examples.vehicle.constants import L_F, L_R, SPEED_REF, U_MAX, U_MIN
from examples.vehicle.model import layer_model
from examples.vehicle.sim.simulate import ControlStep, StepContext

__all__ = ["LaneLQR"]



class LaneLQR:
    """Nominal lane-following LQR on the layer model; ignores obstacles.

    Linearises :func:`~examples.vehicle.model.layer_model` about straight driving at ``v_ref`` on a straight road
    and computes ``K`` with ``control.lqr`` on the states ``(d, mu, v, delta)``. The control is
    ``u = -K (d, mu - mu_ff, v - v_ref, delta - delta_ff)``, clipped to the bounds, where the feed-forward
    ``(mu_ff, delta_ff)`` is the steady state that follows curvature ``kappa``.

    Parameters
    ----------
    v_ref : float
        Reference speed (m/s).
    Q : array_like, shape (4,), optional
        State weights of (d, mu, v, delta).
    R : array_like, shape (2,), optional
        Control weights of (a, omega).
    """

    status_names = {0: "nominal"}

    def __init__(self, v_ref: float = SPEED_REF, Q=(1.0, 4.0, 1.0, 1.0), R=(1.0, 4.0), name: str = "nominal"):
        import control

        if not v_ref > 0:
            raise ValueError(f"v_ref must be > 0 m/s, got {v_ref}")
        self.system = layer_model()
        self.name, self._v_ref = name, float(v_ref)
        A, B = self.system.linearize([0.0, 0.0, 0.0, v_ref, 0.0], [0.0, 0.0], {"kappa": 0.0})
        keep = [1, 2, 3, 4]
        K, _, _ = control.lqr(A[np.ix_(keep, keep)], B[keep], np.diag(np.asarray(Q, float)),
                              np.diag(np.asarray(R, float)))
        self.K = np.asarray(K)

    def reset(self, scenarios) -> None:
        pass

    def control(self, x: np.ndarray, kappa: np.ndarray) -> np.ndarray:
        """Nominal controls (A, 2) at layer-model states ``x`` (A, 5) on curvature ``kappa`` (A,)."""
        lrf = L_R / (L_R + L_F)
        beta_ff = np.arcsin(np.clip(L_R * kappa, -1.0, 1.0))
        delta_ff = np.arctan(np.tan(beta_ff) / lrf)
        err = np.stack([x[:, 1], x[:, 2] + beta_ff, x[:, 3] - self._v_ref, x[:, 4] - delta_ff], axis=-1)
        return np.clip(-err @ self.K.T, U_MIN, U_MAX)

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        start = time.perf_counter()
        u = self.control(x, ctx.scenarios.kappa(x[:, 0]))
        n = len(active)
        return ControlStep(u, np.zeros(n, dtype=np.int64), np.full(n, (time.perf_counter() - start) / n), {})
