"""The paper's closed-loop metrics, one results object, tables and files (the plots: :mod:`.plots`).

Per episode: crash (ego/obstacle polygon overlap > 5 % of the ego's area at a sample) or off lane (``|d| >= 2 m``
at a sample), the minimum clearance between the ego and obstacle polygons, the fraction of steps with
``|d| > 1 m``, the minima of the ground-truth barriers (the paper's 7.9 m off-centre disks at the samples; the
footprint barrier and the 2 m lanes in continuous time, i.e. also between samples), controller status counts and
solve times. :class:`Results` aggregates them; the paper's "crash rate" counts both crashes and off-lane ends.

Stricter metrics, every rate with its Wilson 95 % interval (:func:`perception.wilson_interval`):

- contact: any overlap of the 5 x 2 m boxes (``CAR_LENGTH`` x ``CAR_WIDTH``), at a sample or between samples;
- crash rate under both lane rules: ``|d| >= 2`` (the simulator's end condition) and the reference code's
  one-sided ``d >= 2`` (an episode whose first lane exit is on the right ended there and counts only under the
  two-sided rule);
- success: the episode ran all its steps, the ego passed every obstacle (its centre beyond the obstacle's by a
  car length: rear bumper past the front bumper), never touched one, and stayed in the lane in continuous time;
- the fraction of controller steps whose QP was relaxed.

Example
-------
>>> res = Results.from_trajectories(traj)                     # doctest: +SKIP
>>> print(format_table([res]))                                 # doctest: +SKIP
>>> save_json([res], "out/metrics.json"); res.to_csv("out/nmpc.csv")   # doctest: +SKIP
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from examples.vehicle.constants import CAR_LENGTH, DISK_RADIUS, LANE_THRESHOLD
from examples.vehicle.model import disk_centre, footprint_values

__all__ = [
    "LANE_DEVIATION", "CLEARANCE_GRID", "Results", "obstacle_barriers", "footprint_barriers", "lane_barrier_values",
    "passed_obstacles", "format_table", "save_json",
]

LANE_DEVIATION = 1.0                            #: the lane-keeping figure's threshold on |d| (m)
CLEARANCE_GRID = np.linspace(0.0, 2.0, 81)      #: lambda values of the clearance curve (m)


def obstacle_barriers(traj, radius: float = DISK_RADIUS) -> np.ndarray:
    """Ground-truth obstacle barriers ``(s - s_obs)^2 + (d - d_c)^2 - r^2`` (m^2), shape (B, T+1, M).

    ``d_c = d_obs + sign(d_obs) 5 m`` (the off-centre disk); NaN for absent obstacles and ended steps.
    """
    sc = traj.scenarios
    s, d = traj.states[..., 0:1], traj.states[..., 1:2]
    s_obs = sc.obstacles[:, None, :, 0]
    d_c = np.where(sc.present, disk_centre(np.nan_to_num(sc.obstacles[..., 1], nan=1.0)), np.nan)[:, None, :]
    return (s - s_obs) ** 2 + (d - d_c) ** 2 - radius**2


def footprint_barriers(traj) -> np.ndarray:
    """Ground-truth footprint barriers (:func:`~examples.vehicle.model.footprint_values`) at the samples,
    shape (B, T+1, M); NaN for absent obstacles and ended steps."""
    sc = traj.scenarios
    st = traj.states[..., None, :]                                              # (B, T+1, 1, n)
    s_obs = np.where(sc.present, sc.obstacles[..., 0], np.nan)[:, None, :]
    d_obs = np.where(sc.present, sc.obstacles[..., 1], np.nan)[:, None, :]
    return footprint_values(st[..., 0], st[..., 1], st[..., 2], s_obs, d_obs)


def passed_obstacles(traj) -> np.ndarray:
    """Episodes whose last state is beyond every present obstacle by a car length (B,) bool (rear bumper past
    the obstacle's front bumper); True without obstacles."""
    sc = traj.scenarios
    last = traj.states[np.arange(traj.n_episodes), traj.end_step, 0]
    beyond = last[:, None] - sc.obstacles[..., 0] > CAR_LENGTH
    return np.all(beyond | ~sc.present, axis=1)


def lane_barrier_values(traj, threshold: float = LANE_THRESHOLD) -> np.ndarray:
    """Lane barriers ``(threshold - d, threshold + d)`` (m), shape (B, T+1, 2); NaN for ended steps."""
    d = traj.states[..., 1]
    return np.stack([threshold - d, threshold + d], axis=-1)


def _nanmin(a: np.ndarray, axis: tuple[int, ...]) -> np.ndarray:
    """Minimum over ``axis`` ignoring NaN; NaN where every entry is NaN (no warning)."""
    finite = np.isfinite(a)
    return np.where(finite.any(axis=axis), np.min(np.where(finite, a, np.inf), axis=axis), np.nan)


@dataclass
class Results:
    """Metrics of one controller over ``B`` episodes (per-episode arrays of shape (B,) and aggregates).

    Attributes
    ----------
    controller : str
    crashed, off_lane : ndarray of bool
        Episode ended by an obstacle crash / by leaving the lane.
    end_step : ndarray of int
        Steps simulated.
    min_clearance : ndarray
        Smallest polygon distance to any obstacle over the episode (m); NaN without a tested obstacle.
    deviation_fraction : ndarray
        Fraction of the episode's states with ``|d| > 1 m``.
    min_obstacle_barrier, min_lane_barrier : ndarray
        Smallest ground-truth barrier values at the samples (paper disk, m^2; lanes, m); NaN where there is none.
    contact : ndarray of bool
        Any box overlap, at a sample or between samples.
    off_lane_left : ndarray of bool
        Ended off the lane on the left (``d >= 2``): the reference code's one-sided rule.
    success : ndarray of bool
        Ran all steps, passed every obstacle, no contact, in the lane in continuous time.
    min_footprint_barrier, min_lane_barrier_ct : ndarray
        Smallest footprint barrier (dimensionless) and lane barrier (m) in continuous time (samples and
        sub-samples; samples only when the simulator ran without between-samples checks).
    progress : ndarray
        Distance travelled along the road (m).
    n_obstacles : ndarray of int
    status_counts : dict of str -> int
        Controller status counts over all simulated steps.
    solve_time : ndarray
        Controller wall times of all simulated steps (s).
    steps, dt, wall_time : int, float, float
        Step limit, period (s) and run wall time (s).
    """

    controller: str
    crashed: np.ndarray
    off_lane: np.ndarray
    end_step: np.ndarray
    min_clearance: np.ndarray
    deviation_fraction: np.ndarray
    min_obstacle_barrier: np.ndarray
    min_lane_barrier: np.ndarray
    progress: np.ndarray
    n_obstacles: np.ndarray
    status_counts: dict
    solve_time: np.ndarray
    steps: int
    dt: float
    wall_time: float
    deviation_steps: int = 0
    total_steps: int = 0
    meta: dict = field(default_factory=dict)
    contact: np.ndarray | None = None
    off_lane_left: np.ndarray | None = None
    success: np.ndarray | None = None
    min_footprint_barrier: np.ndarray | None = None
    min_lane_barrier_ct: np.ndarray | None = None

    #: per-episode arrays, shape (B,) (concatenated by merging runs)
    PER_EPISODE = ("crashed", "off_lane", "end_step", "min_clearance", "deviation_fraction", "min_obstacle_barrier",
                   "min_lane_barrier", "progress", "n_obstacles", "solve_time", "contact", "off_lane_left",
                   "success", "min_footprint_barrier", "min_lane_barrier_ct")

    @classmethod
    def from_trajectories(cls, traj, meta: dict | None = None) -> Results:
        """Compute every metric from a :class:`~examples.vehicle.sim.simulate.Trajectories`."""
        states = traj.states
        valid = np.isfinite(states[..., 0])
        d = states[..., 1]
        far = (np.abs(np.nan_to_num(d)) > LANE_DEVIATION) & valid
        codes, counts = np.unique(traj.status[traj.status >= 0], return_counts=True)
        names = traj.status_names
        first = states[:, 0, 0]
        last = states[np.arange(traj.n_episodes), traj.end_step, 0]
        overlap = traj.overlap if traj.overlap_between is None else np.concatenate(
            [traj.overlap, traj.overlap_between], axis=1)
        contact = np.any(np.nan_to_num(overlap) > 0.0, axis=(1, 2))
        footprint = footprint_barriers(traj)
        lanes = lane_barrier_values(traj).min(axis=-1)
        if traj.footprint_between is not None:
            footprint = np.concatenate([footprint, traj.footprint_between], axis=1)
            lanes = np.concatenate([lanes, traj.lane_between], axis=1)
        min_lane_ct = _nanmin(lanes, (1,))
        end_d = states[np.arange(traj.n_episodes), traj.end_step, 1]
        completed = traj.end_step == traj.n_steps
        return cls(
            controller=traj.controller,
            crashed=traj.crashed.copy(),
            off_lane=traj.off_lane.copy(),
            end_step=traj.end_step.copy(),
            min_clearance=_nanmin(traj.clearance, (1, 2)),
            deviation_fraction=far.sum(axis=1) / np.maximum(valid.sum(axis=1), 1),
            min_obstacle_barrier=_nanmin(obstacle_barriers(traj), (1, 2)),
            min_lane_barrier=_nanmin(lane_barrier_values(traj), (1, 2)),
            progress=last - first,
            n_obstacles=traj.scenarios.n_obstacles.copy(),
            status_counts={names.get(int(k), str(int(k))): int(v) for k, v in zip(codes, counts)},
            solve_time=traj.solve_time[np.isfinite(traj.solve_time)],
            steps=traj.n_steps,
            dt=traj.dt,
            wall_time=float(traj.wall_time),
            deviation_steps=int(far.sum()),
            total_steps=int(valid.sum()),
            meta=dict(meta or {}),
            contact=contact,
            off_lane_left=traj.off_lane & (end_d > 0),
            success=completed & passed_obstacles(traj) & ~contact & (min_lane_ct > 0),
            min_footprint_barrier=_nanmin(footprint, (1, 2)),
            min_lane_barrier_ct=min_lane_ct,
        )

    # ------------------------------------------------------------------ aggregates
    @property
    def n_episodes(self) -> int:
        return int(self.crashed.size)

    @property
    def failed(self) -> np.ndarray:
        """Crash or off lane: the paper's crash criterion, shape (B,) bool."""
        return self.crashed | self.off_lane

    @property
    def failed_one_sided(self) -> np.ndarray:
        """Crash or off lane on the left (``d >= 2``, the reference code's rule), shape (B,) bool."""
        return self.crashed | self.off_lane_left

    @property
    def relaxed_steps(self) -> int:
        """Controller steps whose QP was relaxed."""
        return int(self.status_counts.get("relaxed", 0))

    def rates(self) -> dict:
        """Every episode rate with its Wilson 95 % interval: ``{name: (rate, lo, hi)}``."""
        from perception import wilson_interval

        flags = {"crash_rate": self.failed, "crash_rate_one_sided": self.failed_one_sided,
                 "collision_rate": self.crashed, "off_lane_rate": self.off_lane,
                 "off_lane_left_rate": self.off_lane_left, "contact_rate": self.contact,
                 "success_rate": self.success}
        out = {k: (float(v.mean()), *wilson_interval(int(v.sum()), int(v.size))) for k, v in flags.items()}
        steps = int(sum(self.status_counts.values()))
        out["relaxed_fraction"] = (self.relaxed_steps / max(steps, 1), *wilson_interval(self.relaxed_steps, steps))
        return out

    def summary(self) -> dict:
        """Aggregates as a JSON-ready dict (rates in [0, 1], distances in m, times in s).

        Rates come with ``{name}_ci``, their Wilson 95 % interval ``[lo, hi]``.
        """
        with_obstacle = np.isfinite(self.min_clearance)
        clear = self.min_clearance[with_obstacle]
        times = self.solve_time
        rates = self.rates()
        return {
            "controller": self.controller,
            "episodes": self.n_episodes,
            "steps": self.steps,
            "dt_s": self.dt,
            "collisions": int(self.crashed.sum()),
            "off_lane": int(self.off_lane.sum()),
            "completed": int((self.end_step == self.steps).sum()),
            "episodes_with_clearance": int(with_obstacle.sum()),
            "min_clearance_mean_m": _float(clear.mean()) if clear.size else None,
            "min_clearance_worst_m": _float(clear.min()) if clear.size else None,
            "p_lane_deviation": float(self.deviation_steps / max(self.total_steps, 1)),
            "min_obstacle_barrier_m2": _float(np.nanmin(self.min_obstacle_barrier))
            if np.isfinite(self.min_obstacle_barrier).any() else None,
            "min_lane_barrier_m": _float(np.nanmin(self.min_lane_barrier)),
            "mean_progress_m": float(np.mean(self.progress)),
            **{k: v for name, (rate, lo, hi) in rates.items() for k, v in ((name, rate), (f"{name}_ci", [lo, hi]))},
            "contacts": int(self.contact.sum()),
            "successes": int(self.success.sum()),
            "min_footprint_barrier_ct": _float(np.nanmin(self.min_footprint_barrier))
            if np.isfinite(self.min_footprint_barrier).any() else None,
            "min_lane_barrier_ct_m": _float(np.nanmin(self.min_lane_barrier_ct)),
            "status_counts": dict(self.status_counts),
            "solve_time_median_ms": _float(np.median(times) * 1e3) if times.size else None,
            "solve_time_p95_ms": _float(np.percentile(times, 95) * 1e3) if times.size else None,
            "solve_time_max_ms": _float(np.max(times) * 1e3) if times.size else None,
            "wall_time_s": self.wall_time,
            **({"meta": self.meta} if self.meta else {}),
        }

    def clearance_curve(self, grid=CLEARANCE_GRID) -> tuple[np.ndarray, np.ndarray]:
        """``(lambda, P(min clearance > lambda))`` over episodes with a tested obstacle (crashes count as 0 m)."""
        grid = np.asarray(grid, dtype=float)
        clear = np.where(self.crashed, 0.0, self.min_clearance)
        clear = clear[np.isfinite(clear)]
        if clear.size == 0:
            return grid, np.full(grid.shape, np.nan)
        return grid, (clear[None, :] > grid[:, None]).mean(axis=1)

    # ------------------------------------------------------------------ files
    def to_csv(self, path) -> Path:
        """One row per episode."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = {
            "episode": np.arange(self.n_episodes), "n_obstacles": self.n_obstacles, "end_step": self.end_step,
            "crashed": self.crashed.astype(int), "off_lane": self.off_lane.astype(int),
            "min_clearance_m": self.min_clearance, "lane_deviation_fraction": self.deviation_fraction,
            "min_obstacle_barrier_m2": self.min_obstacle_barrier, "min_lane_barrier_m": self.min_lane_barrier,
            "progress_m": self.progress,
        }
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(cols)
            for row in zip(*cols.values()):
                writer.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
        return path


def _float(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def format_table(results) -> str:
    """A terminal table of several controllers' summaries."""
    cols = [("controller", "controller", "{}"), ("episodes", "episodes", "{}"), ("crash", "crash_rate", "{:.3f}"),
            ("collide", "collisions", "{}"), ("off-lane", "off_lane", "{}"),
            ("clear mean", "min_clearance_mean_m", "{:.3f}"), ("clear min", "min_clearance_worst_m", "{:.3f}"),
            ("P(|d|>1)", "p_lane_deviation", "{:.3f}"), ("b_obs min", "min_obstacle_barrier_m2", "{:.3g}"),
            ("b_lane min", "min_lane_barrier_m", "{:.3g}"), ("t med ms", "solve_time_median_ms", "{:.3g}"),
            ("t p95 ms", "solve_time_p95_ms", "{:.3g}"), ("wall s", "wall_time_s", "{:.1f}")]
    rows = [[head for head, _, _ in cols]]
    for res in results:
        s = res.summary()
        rows.append(["-" if s[key] is None else fmt.format(s[key]) for _, key, fmt in cols])
    widths = [max(len(r[i]) for r in rows) for i in range(len(cols))]
    lines = ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for res in results:
        lines.append(f"{res.controller}: status {res.status_counts}")
    return "\n".join(lines)


def save_json(results, path, extra: dict | None = None) -> Path:
    """Write ``{controller: summary}`` (plus ``extra`` under ``"run"``) as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {res.controller: res.summary() for res in results}
    if extra:
        payload = {"run": extra, **payload}
    path.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")
    return path


