"""Batched controllers for :func:`examples.vehicle.simulate.simulate`.

- :class:`NMPCExpert`: the privileged NMPC (:mod:`examples.vehicle.nmpc`), one warm-started solve per episode.
- :class:`LaneLQR`: a nominal lane-following LQR on the layer model (python-control ``lqr`` on the symbolic
  linearisation), with a curvature feed-forward; it ignores obstacles.
- :class:`SafetyFiltered`: any layer-model controller followed by the CBF-QP with ground-truth states: the
  lane and sorted-disk HOCBF rows of :func:`~examples.vehicle.model.driving_constraints`, fixed penalties, control
  bounds, solved for all episodes at once with the exact batched solver :func:`hocbf.qp.solve_qp_numpy`.
"""

from __future__ import annotations

import time

import numpy as np

from examples.vehicle.model import (
    DISK_RADIUS,
    L_F,
    L_R,
    LANE_THRESHOLD,
    U_MAX,
    U_MIN,
    lane_barriers,
    layer_model,
    obstacle_barrier,
)
from examples.vehicle.simulate import ControlStep, StepContext

__all__ = ["SPEED_REF", "NMPC_STATUS", "NMPCExpert", "LaneLQR", "SafetyFiltered", "FILTER_PENALTIES"]

SPEED_REF = 6.0                 #: reference speed of the nominal controllers (m/s)
FILTER_PENALTIES = (1.0, 1.0)   #: fixed class-K penalties (p1, p2) of the filter's obstacle rows (1/s)
NMPC_STATUS = {0: "solved", 1: "solved_by_fallback", 2: "failed"}


class NMPCExpert:
    """The privileged NMPC expert as a batched controller (controls: jerk, steering acceleration).

    Parameters
    ----------
    config : NMPCConfig, optional
        ``n_disks`` is overridden by the scenarios' disk slots.
    solver, fallback : str
        See :class:`~examples.vehicle.nmpc.NMPC`.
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
        from examples.vehicle.nmpc import NMPC, NMPCConfig

        self._base = config or NMPCConfig()
        self._NMPC, self._NMPCConfig = NMPC, NMPCConfig
        self._solver, self._fallback = solver, fallback
        self._v_ref, self._strict, self._compiled, self.name = float(v_ref), bool(strict), bool(compiled), name
        self._mpc = None
        self._warm: dict[int, object] = {}
        self.system = self._make(self._base.n_disks).system

    def _make(self, n_disks: int):
        if self._mpc is None or self._mpc.config.n_disks != n_disks:
            from dataclasses import replace

            self._mpc = self._NMPC(replace(self._base, n_disks=n_disks), self._solver, self._fallback,
                                   compiled=self._compiled)
        return self._mpc

    @property
    def nmpc(self):
        """The :class:`~examples.vehicle.nmpc.NMPC` in use."""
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


class SafetyFiltered:
    """A layer-model controller followed by the CBF-QP safety filter, with ground-truth states.

    ``min 1/2 |u - u_ref|^2  s.t.  A u + c >= 0 (obstacle disks and lanes),  U_MIN <= u <= U_MAX``, solved for all
    active episodes at once (exact active-set enumeration, :func:`hocbf.qp.solve_qp_numpy`); an infeasible instance
    gets the documented elastic relaxation and status ``relaxed`` (never silently).

    Parameters
    ----------
    nominal : controller on the layer model (e.g. :class:`LaneLQR`)
    penalties : (float, float)
        Fixed class-K penalties ``(p1, p2)`` of the obstacle rows (1/s).
    radius : float
        Disk radius of the filter's obstacle rows (m); a margin above 7.9 m counters sampling effects.
    lane_threshold : float
        Lane-keeping threshold of the filter's lane rows (m).
    relax_weight : float
        Weight of the elastic relaxation of infeasible QPs.
    engine : {"batched", "filter"}
        ``"batched"``: one :func:`hocbf.qp.solve_qp_numpy` call for all episodes; ``"filter"``: a
        :class:`hocbf.filter.SafetyFilter` (compiled exact solver) called one episode at a time, as deployed.
    """

    def __init__(self, nominal=None, penalties=FILTER_PENALTIES, radius: float = DISK_RADIUS,
                 lane_threshold: float = LANE_THRESHOLD, relax_weight: float = 1e6, engine: str = "batched",
                 name: str = "filtered"):
        from hocbf.qp import Status

        if engine not in ("batched", "filter"):
            raise ValueError(f"engine must be 'batched' or 'filter', got {engine!r}")
        self._engine = engine
        self._filters: dict[int, object] = {}

        self.nominal = nominal or LaneLQR()
        self.system = self.nominal.system
        self.name = name
        self._penalties = tuple(float(p) for p in penalties)
        if len(self._penalties) != 2 or min(self._penalties) <= 0:
            raise ValueError(f"penalties must be two numbers > 0 (p1, p2), got {penalties}")
        if not radius > 0 or not lane_threshold > 0:
            raise ValueError(f"radius and lane_threshold must be > 0 m, got {radius}, {lane_threshold}")
        self._radius, self._lane = float(radius), float(lane_threshold)
        self._relax_weight = float(relax_weight)
        self.status_names = {int(s): s.name.lower() for s in Status}
        self._sets: dict[int, object] = {}

    def constraints(self, n_disks: int):
        """The filter's :class:`~hocbf.ConstraintSet`: ``n_disks`` obstacle rows then the two lane rows."""
        if n_disks not in self._sets:
            from hocbf import ConstraintSet

            rows = [obstacle_barrier(self.system, i, self._radius, penalties=self._penalties) for i in range(n_disks)]
            rows += list(lane_barriers(self.system, self._lane))
            self._sets[n_disks] = ConstraintSet(rows, name="driving_filter")
        return self._sets[n_disks]

    def safety_filter(self, n_disks: int):
        """The :class:`hocbf.filter.SafetyFilter` of engine ``"filter"`` for ``n_disks`` disk rows."""
        if n_disks not in self._filters:
            from hocbf.filter import SafetyFilter

            self._filters[n_disks] = SafetyFilter(self.constraints(n_disks), U_MIN, U_MAX, infeasible="relax",
                                                  relax_weight=self._relax_weight)
        return self._filters[n_disks]

    def reset(self, scenarios) -> None:
        self.nominal.reset(scenarios)
        self.constraints(scenarios.n_disks).evaluator("numpy")
        if self._engine == "filter":
            self.safety_filter(scenarios.n_disks)

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        ref = self.nominal(x, ctx, active)
        start = time.perf_counter()
        sc = ctx.scenarios
        cs = self.constraints(sc.n_disks)
        disks = sc.disks(x[:, 0])
        values = {"kappa": sc.kappa(x[:, 0])}
        for i in range(sc.n_disks):
            values[f"obs{i}_s"], values[f"obs{i}_d"] = disks.s[:, i], disks.d[:, i]
        theta = cs.params_vector(values)
        rows = cs.evaluator("numpy")(x, theta)
        A, c = rows["A"], rows["c"]
        if self._engine == "batched":
            from hocbf.qp import solve_qp_numpy

            res = solve_qp_numpy(None, -ref.u, -A, c, lo=U_MIN, hi=U_MAX, infeasible="relax",
                                 relax_weight=self._relax_weight)
            u, status = res.u, res.status.astype(np.int64)
        else:
            sf, codes = self.safety_filter(sc.n_disks), {v: k for k, v in self.status_names.items()}
            u, status = np.empty_like(ref.u), np.empty(len(active), dtype=np.int64)
            for i in range(len(active)):
                u[i], out = sf.filter(x[i], ref.u[i], theta[i])
                status[i] = codes[out.status]
        n = len(active)
        elapsed = (time.perf_counter() - start) / n
        extras = {"u_ref": ref.u, "barrier": rows["b"], "margin": np.einsum("bij,bj->bi", A, u) + c}
        return ControlStep(u, status, ref.solve_time + elapsed, extras)
