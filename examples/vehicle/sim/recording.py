"""rerun recordings of simulated episodes: a top-down scene and time series, written as one ``.rrd`` file.

For every recorded episode ``e`` the entities are

- ``episode_e/scene/road/*``: road edges, lane bounds and centreline (static line strips, world frame, m);
- ``episode_e/scene/obstacles``, ``episode_e/scene/disks``: obstacle boxes and their 7.9 m off-centre CBF disks;
- ``episode_e/scene/ego``: the ego box at every step (timelines ``step`` and ``time``);
- ``episode_e/controls/<name>``, ``episode_e/state/<name>``, ``episode_e/barriers/<name>`` and, where the
  controller reports them, ``episode_e/penalties/<name>``: scalar time series.

Open the file with ``rerun out/nmpc.rrd`` (viewer of the pinned ``rerun-sdk`` version, 0.41).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from examples.vehicle.constants import DISK_RADIUS
from examples.vehicle.model import disk_centre
from examples.vehicle.sim.metrics import lane_barrier_values, obstacle_barriers

__all__ = ["APPLICATION_ID", "record_episodes"]

APPLICATION_ID = "hocbf_vehicle"
_EGO_COLOUR = (31, 119, 180)
_OBSTACLE_COLOUR = (120, 120, 120)
_DISK_COLOUR = (214, 39, 40)


def record_episodes(traj, path, episodes=(0,), penalties: tuple[float, float] | None = None) -> Path:
    """Write the chosen episodes of a :class:`~examples.vehicle.sim.simulate.Trajectories` to a ``.rrd`` file.

    Parameters
    ----------
    traj : Trajectories
    path : str or Path
        Output ``.rrd`` file.
    episodes : sequence of int
        Episode indices to record.
    penalties : (float, float), optional
        Fixed class-K penalties to log as constant series (dCBF penalties reported by the controller under the
        extras key ``"penalties"`` (B, T, k) are logged as they are).

    Returns
    -------
    Path
    """
    import rerun as rr

    episodes = [int(e) for e in episodes]
    bad = [e for e in episodes if not 0 <= e < traj.n_episodes]
    if bad:
        raise ValueError(f"episodes {bad} out of range: the run has {traj.n_episodes} episodes")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(str(path))
    b_obs, b_lane = obstacle_barriers(traj), lane_barrier_values(traj)
    for e in episodes:
        _scene(rec, rr, traj, e)
        T = int(traj.end_step[e])
        steps = np.arange(T + 1)
        index = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("time", duration=steps * traj.dt)]
        x = traj.states[e, : T + 1]
        state_names = ("s", "d", "mu", "v", "delta", "a", "omega")[: x.shape[1]]
        series = {f"state/{n}": x[:, i] for i, n in enumerate(state_names)}
        series.update({"barriers/lane_left": b_lane[e, : T + 1, 0], "barriers/lane_right": b_lane[e, : T + 1, 1]})
        for j in np.flatnonzero(traj.scenarios.present[e]):
            series[f"barriers/obstacle{j}"] = b_obs[e, : T + 1, j]
        for key, values in series.items():
            rec.send_columns(f"episode_{e}/{key}", indexes=index, columns=rr.Scalars.columns(scalars=values))
        if T > 0:
            index_u = [rr.TimeColumn("step", sequence=steps[:-1]),
                       rr.TimeColumn("time", duration=steps[:-1] * traj.dt)]
            control_names = _control_names(traj)
            for i, n in enumerate(control_names):
                rec.send_columns(f"episode_{e}/controls/{n}", indexes=index_u,
                                 columns=rr.Scalars.columns(scalars=traj.controls[e, :T, i]))
            pen = traj.extras.get("penalties")
            if pen is not None:
                for i in range(pen.shape[-1]):
                    rec.send_columns(f"episode_{e}/penalties/p{i + 1}", indexes=index_u,
                                     columns=rr.Scalars.columns(scalars=pen[e, :T, i]))
            elif penalties is not None:
                for i, p in enumerate(penalties):
                    rec.send_columns(f"episode_{e}/penalties/p{i + 1}", indexes=index_u,
                                     columns=rr.Scalars.columns(scalars=np.full(T, float(p))))
        road = traj.scenarios.roads[e]
        corners = road.car_corners(x[:, 0], x[:, 1], x[:, 2])
        for t in range(T + 1):
            rec.set_time("step", sequence=t)
            rec.set_time("time", duration=t * traj.dt)
            rec.log(f"episode_{e}/scene/ego", rr.LineStrips2D([_closed(corners[t])], colors=[_EGO_COLOUR]))
    rec.flush()
    return path


def _control_names(traj) -> tuple[str, ...]:
    q = traj.controls.shape[-1]
    return ("jerk", "steer_acc") if traj.states.shape[-1] == 7 else ("a", "omega")[:q]


def _closed(points: np.ndarray) -> np.ndarray:
    return np.vstack([points, points[:1]])


def _scene(rec, rr, traj, e: int) -> None:
    """Static road, obstacle boxes and CBF disks of episode ``e``."""
    sc, road = traj.scenarios, traj.scenarios.roads[e]
    x = traj.states[e, : traj.end_step[e] + 1]
    s_lo, s_hi = float(np.nanmin(x[:, 0])) - 10.0, float(np.nanmax(x[:, 0])) + 20.0
    lines = {"edge_left": road.edge_half_width, "edge_right": -road.edge_half_width,
             "lane_left": road.lane_half_width, "lane_right": -road.lane_half_width, "centre": 0.0}
    for name, off in lines.items():
        rec.log(f"episode_{e}/scene/road/{name}", rr.LineStrips2D([road.polyline(off, s_lo, s_hi, 1.0)]), static=True)
    present = np.flatnonzero(sc.present[e])
    if present.size:
        boxes = [_closed(road.car_corners(sc.obstacles[e, j, 0], sc.obstacles[e, j, 1], 0.0)) for j in present]
        rec.log(f"episode_{e}/scene/obstacles", rr.LineStrips2D(boxes, colors=[_OBSTACLE_COLOUR]), static=True)
        angle = np.linspace(0.0, 2 * np.pi, 121)
        disks = []
        for j in present:
            s_c, d_c = sc.obstacles[e, j, 0], float(disk_centre(sc.obstacles[e, j, 1]))
            X, Y = road.to_world(s_c + DISK_RADIUS * np.cos(angle), d_c + DISK_RADIUS * np.sin(angle))
            disks.append(np.column_stack([X, Y]))
        rec.log(f"episode_{e}/scene/disks", rr.LineStrips2D(disks, colors=[_DISK_COLOUR]), static=True)
