"""A simulation monitor: barrier values, QP status, slack and the first infeasible time along a closed loop."""

from __future__ import annotations

import numpy as np

from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import ControlBox, as_box
from feasibility.lp import slack_margin

__all__ = ["SimulationMonitor"]


class SimulationMonitor:
    """Record a closed loop step by step and summarise its safety and feasibility.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
        Rows to monitor (typically the filter's).
    box : ControlBox or (u_min, u_max), optional
        With bounds, the monitor also records each row's own feasibility ``b_F`` and the QP's slack margin.
    name : str

    Examples
    --------
    >>> mon = SimulationMonitor(filter_rows, box)              # doctest: +SKIP
    >>> for k in range(steps):                                  # doctest: +SKIP
    ...     u, res = sf.filter(x, u_ref)
    ...     mon.record(k * dt, x, u, res)
    ...     x = step(x, u)
    >>> mon.first_infeasible_time                               # doctest: +SKIP
    """

    def __init__(self, constraints, box=None, name: str = "run"):
        self._cs = as_constraint_set(constraints, "constraints")
        self._box = None if box is None else as_box(box, names=self._cs.system.control_names,
                                                     n_controls=self._cs.n_controls)
        self._rows = CompiledRows(self._cs)
        self._name = str(name)
        self._t, self._x, self._u, self._status, self._slack, self._z = [], [], [], [], [], []

    @property
    def name(self) -> str:
        return self._name

    @property
    def state_names(self) -> tuple[str, ...]:
        return self._cs.system.state_names

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._cs.row_names

    @property
    def box(self) -> ControlBox | None:
        return self._box

    def record(self, t: float, x, u, result=None, *, status: str | None = None, slack=None, params=None) -> None:
        """Record one step.

        Parameters
        ----------
        t : float
            Time (s).
        x : array_like, shape (n,)
            State before the step.
        u : array_like, shape (q,)
            Control applied.
        result : object, optional
            A filter result with ``status`` and ``slack`` attributes (e.g. :class:`hocbf.filter.FilterResult`).
        status : str, optional
            QP status when no ``result`` is given (``"optimal"`` means solved as posed).
        slack : array_like, optional
            Relaxation slack of the rows (row units).
        params : mapping or array_like, optional
            Parameter values of the rows.
        """
        if result is not None:
            status = getattr(result, "status", status)
            slack = getattr(result, "slack", slack)
        self._t.append(float(t))
        self._x.append(np.asarray(x, dtype=float).reshape(-1).copy())
        self._u.append(np.asarray(u, dtype=float).reshape(-1).copy())
        self._status.append("optimal" if status is None else str(status))
        self._slack.append(np.zeros(self._cs.n_rows) if slack is None else np.asarray(slack, dtype=float).reshape(-1))
        self._z.append(self._rows.stack(x, params))

    def __len__(self) -> int:
        return len(self._t)

    @property
    def times(self) -> np.ndarray:
        return np.array(self._t)

    @property
    def statuses(self) -> tuple[str, ...]:
        return tuple(self._status)

    @property
    def first_infeasible_index(self) -> int | None:
        bad = [k for k, s in enumerate(self._status) if s != "optimal"]
        return bad[0] if bad else None

    @property
    def first_infeasible_time(self) -> float | None:
        """Time (s) of the first step whose QP was not solved as posed; None if every step was."""
        k = self.first_infeasible_index
        return None if k is None else self._t[k]

    @property
    def n_infeasible(self) -> int:
        return sum(s != "optimal" for s in self._status)

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything recorded, as arrays over the ``N`` steps.

        Returns
        -------
        dict
            ``t`` (N,), ``x`` (N, n), ``u`` (N, q), ``status`` (N,) str, ``slack`` (N, R), ``b`` (N, R) barrier
            values, ``psi`` (N, P) every psi of every row (labels in ``psi_labels``), ``row_values`` (N, R)
            ``A u + c`` at the applied control; with a box also ``b_F`` (N, R) per-row feasibility and
            ``margin`` (N,) the QP slack margin.
        """
        if not self._t:
            raise ValueError("the monitor has recorded no step yet")
        z = np.array(self._z)
        ev = self._rows.evaluate(z)
        u = np.array(self._u)
        out = {
            "t": np.array(self._t), "x": np.array(self._x), "u": u, "status": np.array(self._status),
            "slack": np.array(self._slack), "psi": ev["psi"],
            "b": ev["psi"][:, [self._first_psi(r) for r in range(self._cs.n_rows)]],
            "row_values": np.einsum("nrq,nq->nr", ev["A"], u) + ev["c"], "psi_labels": np.array(self._rows.psi_labels),
        }
        if self._box is not None:
            out["b_F"] = ev["c"] + self._box.support(ev["A"])
            out["margin"] = slack_margin(ev["A"], ev["c"], self._box.u_min, self._box.u_max)[0]
        return out

    def _first_psi(self, row: int) -> int:
        return int(np.flatnonzero(self._rows.psi_owner == row)[0])

    def describe(self) -> str:
        """Steps recorded, the first infeasible time, and per row the least ``b``, largest slack and least ``b_F``."""
        if not self._t:
            return f"monitor {self._name!r}: no steps recorded"
        a = self.arrays()
        t_bad = self.first_infeasible_time
        lines = [f"monitor {self._name!r}: {len(self)} steps over [{a['t'][0]:.3g}, {a['t'][-1]:.3g}] s; "
                 + ("QP feasible at every step" if t_bad is None else
                    f"QP infeasible at {self.n_infeasible} steps, first at t = {t_bad:.4g} s")]
        for r, name in enumerate(self._cs.row_names):
            line = f"  {name}: min b {a['b'][:, r].min():.4g}, max slack {a['slack'][:, r].max():.3g}"
            if "b_F" in a:
                line += f", min b_F {a['b_F'][:, r].min():.4g}"
            lines.append(line)
        if "margin" in a:
            lines.append(f"  QP slack margin: min {a['margin'].min():.4g}")
        return "\n".join(lines)
