"""A layer-model controller followed by the CBF-QP with ground-truth states, batched for
:func:`examples.vehicle.sim.simulate.simulate`.

The lane and sorted-disk HOCBF rows of :func:`~examples.vehicle.model.driving_constraints`, fixed penalties, control
bounds, filtered by one :class:`hocbf.SafetyFilter` per number of disks: all episodes at once
(:meth:`~hocbf.SafetyFilter.filter_batch`) or one episode at a time (:meth:`~hocbf.SafetyFilter.filter`, as deployed).
"""

from __future__ import annotations

import time

import numpy as np

from examples.vehicle.constants import DISK_RADIUS, LANE_THRESHOLD, U_MAX, U_MIN
from examples.vehicle.expert.lqr import LaneLQR
from examples.vehicle.model import lane_barriers, obstacle_barrier
from examples.vehicle.sim.simulate import ControlStep, StepContext

__all__ = ["FILTER_PENALTIES", "SafetyFiltered"]

FILTER_PENALTIES = (1.0, 1.0)   #: fixed class-K penalties (p1, p2) of the filter's obstacle rows (1/s)


class SafetyFiltered:
    """A layer-model controller followed by the CBF-QP safety filter, with ground-truth states.

    ``min 1/2 |u - u_ref|^2  s.t.  A u + c >= 0 (obstacle disks and lanes),  U_MIN <= u <= U_MAX``, solved by the
    exact solver of :class:`hocbf.SafetyFilter`; an infeasible instance gets the filter's elastic relaxation (every
    row, ``relax_weight/2 s^2``, the bounds hard: the relaxation of :func:`hocbf.qp.solve_qp`) and status
    ``relaxed`` (never silently).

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
        ``"batched"``: one :meth:`hocbf.SafetyFilter.filter_batch` call for all active episodes; ``"filter"``: one
        :meth:`hocbf.SafetyFilter.filter` call per episode, as deployed. Both give the same controls.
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
        """The :class:`hocbf.SafetyFilter` for ``n_disks`` disk rows (built once, on first need)."""
        if n_disks not in self._filters:
            from hocbf.filter import SafetyFilter

            self._filters[n_disks] = SafetyFilter(self.constraints(n_disks), U_MIN, U_MAX, infeasible="relax",
                                                  relax_weight=self._relax_weight)
        return self._filters[n_disks]

    def reset(self, scenarios) -> None:
        self.nominal.reset(scenarios)
        self.safety_filter(scenarios.n_disks)

    def __call__(self, x: np.ndarray, ctx: StepContext, active: np.ndarray) -> ControlStep:
        ref = self.nominal(x, ctx, active)
        start = time.perf_counter()
        sc = ctx.scenarios
        sf = self.safety_filter(sc.n_disks)
        disks = sc.disks(x[:, 0])
        values = {"kappa": sc.kappa(x[:, 0])}
        for i in range(sc.n_disks):
            values[f"obs{i}_s"], values[f"obs{i}_d"] = disks.s[:, i], disks.d[:, i]
        if self._engine == "batched":
            u, res = sf.filter_batch(x, ref.u, values)
            status, barrier, margin = res.status.astype(np.int64), res.b, res.margins
        else:
            theta = sf.params_vector(values)
            results = [sf.filter(x[i], ref.u[i], theta[i])[1] for i in range(len(active))]
            u = np.array([r.u for r in results])
            status = np.array([int(r.status) for r in results], dtype=np.int64)
            barrier, margin = np.array([r.b for r in results]), np.array([r.margins for r in results])
        elapsed = (time.perf_counter() - start) / len(active)
        extras = {"u_ref": ref.u, "barrier": barrier, "margin": margin}
        return ControlStep(u, status, ref.solve_time + elapsed, extras)
