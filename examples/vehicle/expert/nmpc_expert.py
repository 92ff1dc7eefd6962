"""The privileged NMPC expert (:mod:`examples.vehicle.expert.nmpc`) as a batched controller for
:func:`examples.vehicle.sim.simulate.simulate`: one warm-started solve per episode and step."""

from __future__ import annotations

import numpy as np

from examples.vehicle.constants import SPEED_REF
from examples.vehicle.expert.nmpc import NMPC, NMPCConfig
from examples.vehicle.sim.simulate import ControlStep, StepContext

__all__ = ["NMPC_STATUS", "NMPCExpert"]

NMPC_STATUS = {0: "solved", 1: "solved_by_fallback", 2: "failed"}


class NMPCExpert:
    """The privileged NMPC expert as a batched controller (controls: jerk, steering acceleration).

    Parameters
    ----------
    config : NMPCConfig, optional
        ``n_disks`` is overridden by the scenarios' disk slots.
    solver, fallback : str
        See :class:`~examples.vehicle.expert.nmpc.NMPC`.
    v_ref : float
        Reference speed (m/s).
    strict : bool
        Raise :class:`hocbf.SolverError` on a failed solve instead of applying the backup control (the previous
        plan's next control) and reporting status ``failed``.
    compiled : bool
        Run the fast path as generated, compiled C (cached on disk; the first build takes ~20 s).
    """

    status_names = NMPC_STATUS

    def __init__(self, config=None, solver: str = "fatrop", fallback: str | None = "ipopt", v_ref: float = SPEED_REF,
                 strict: bool = False, compiled: bool = False, name: str = "nmpc"):
        self._base = config or NMPCConfig()
        self._solver, self._fallback = solver, fallback
        self._v_ref, self._strict, self._compiled, self.name = float(v_ref), bool(strict), bool(compiled), name
        self._mpc = None
        self._warm: dict[int, object] = {}
        self.system = self._make(self._base.n_disks).system

    def _make(self, n_disks: int):
        if self._mpc is None or self._mpc.config.n_disks != n_disks:
            from dataclasses import replace

            self._mpc = NMPC(replace(self._base, n_disks=n_disks), self._solver, self._fallback,
                                   compiled=self._compiled)
        return self._mpc

    @property
    def nmpc(self):
        """The :class:`~examples.vehicle.expert.nmpc.NMPC` in use."""
        return self._mpc

    def reset(self, scenarios) -> None:
        mpc = self._make(scenarios.n_disks)
        self.system = mpc.system
        self._warm = {}

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        from hocbf.errors import SolverError

        mpc, sc = self._mpc, ctx.scenarios
        N, dt = mpc.config.horizon, mpc.config.dt
        disks = sc.disks(x[:, 0], mpc.config.n_disks)
        previous = [self._warm.get(int(e)) for e in active]
        guesses = [None if p is None else mpc.shift(p) for p in previous]
        s_pred = np.stack([                                  # where the curvature of each stage is looked up
            mpc.predicted_s(g) if g is not None else x[i, 0] + x[i, 3] * dt * np.arange(N)
            for i, g in enumerate(guesses)
        ])
        kappa = sc.kappa(s_pred)
        u = np.zeros((len(active), 2))
        status = np.zeros(len(active), dtype=np.int64)
        times = np.zeros(len(active))
        for i, e in enumerate(active):
            rows = np.stack([disks.s[i], disks.d[i], disks.moving[i].astype(float)], axis=-1)
            prev = previous[i]
            sol = mpc.solve(x[i], rows, kappa[i], self._v_ref, guesses[i])
            times[i] = sol.status.time_s
            if sol.status.success:
                u[i] = sol.u
                status[i] = 1 if sol.status.fallback else 0
                self._warm[int(e)] = sol
            else:
                if self._strict:
                    raise SolverError(f"NMPC failed in episode {int(e)} at step {ctx.step}: {sol.status}")
                status[i] = 2
                u[i] = prev.U[1] if prev is not None else np.zeros(2)
                if prev is not None:
                    self._warm[int(e)] = _shifted(prev)
        return ControlStep(u, status, times, {})


def _shifted(sol):
    """The previous plan advanced by one step, as a solution object (for a backup after a failure)."""
    X = np.vstack([sol.X[1:], sol.X[-1:]])
    U = np.vstack([sol.U[1:], sol.U[-1:]])
    return sol._replace(u=U[0], X=X, U=U)
