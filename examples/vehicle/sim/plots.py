"""Plots of closed-loop runs: ego paths around the obstacles and the paper's clearance curve (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from examples.vehicle.constants import CAR_LENGTH, CAR_WIDTH, LANE_THRESHOLD

__all__ = ["plot_trajectories", "plot_clearance_curve"]


def plot_trajectories(traj, path, n_episodes: int = 10) -> Path:
    """Ego paths relative to the first obstacle, and one episode top-down over its road (world frame).

    The left panel mirrors each episode so that its first obstacle lies on the positive-``d`` side (the side the
    off-centre disk is pushed to); red paths ended in a crash or off the lane.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = traj.scenarios
    fig, (ax_c, ax_w) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1.3, 1.0]})
    shown = np.arange(min(n_episodes, traj.n_episodes))
    for e in shown:
        x = traj.states[e, : traj.end_step[e] + 1]
        ref = sc.obstacles[e, 0, 0] if sc.present[e, 0] else x[0, 0]
        side = np.sign(sc.obstacles[e, 0, 1]) if sc.present[e, 0] else 1.0
        colour = "tab:red" if traj.crashed[e] or traj.off_lane[e] else "tab:blue"
        ax_c.plot(x[:, 0] - ref, side * x[:, 1], color=colour, lw=1, alpha=0.8)
        for j in np.flatnonzero(sc.present[e]):
            ds, dd = sc.obstacles[e, j, 0] - ref, side * sc.obstacles[e, j, 1]
            ax_c.add_patch(plt.Rectangle((ds - CAR_LENGTH / 2, dd - CAR_WIDTH / 2), CAR_LENGTH, CAR_WIDTH, fc="0.6",
                                          ec="k", alpha=0.3))
    for y in (-LANE_THRESHOLD, LANE_THRESHOLD):
        ax_c.axhline(y, color="k", ls="--", lw=0.8)
    ax_c.set(xlabel="s - s_obstacle (m)", ylabel="d, obstacle side positive (m)", ylim=(-3.5, 3.5),
             title=f"{traj.controller}: {len(shown)} episodes")
    e = 0
    road = sc.roads[e]
    x = traj.states[e, : traj.end_step[e] + 1]
    centre = sc.obstacles[e, 0, 0] if sc.present[e, 0] else x[0, 0] + 20.0
    s_lo, s_hi = centre - 30.0, centre + 30.0
    for off, style in ((-road.edge_half_width, "k-"), (road.edge_half_width, "k-"), (-road.lane_half_width, "k--"),
                       (road.lane_half_width, "k--"), (0.0, "k:")):
        pl = road.polyline(off, s_lo, s_hi, 1.0)
        ax_w.plot(pl[:, 0], pl[:, 1], style, lw=0.8)
    for j in np.flatnonzero(sc.present[e]):
        corners = road.car_corners(sc.obstacles[e, j, 0], sc.obstacles[e, j, 1], 0.0)
        ax_w.fill(corners[:, 0], corners[:, 1], fc="0.5", ec="k")
    for t in range(0, traj.end_step[e] + 1, 3):
        if s_lo <= x[t, 0] <= s_hi:
            corners = road.car_corners(x[t, 0], x[t, 1], x[t, 2])
            ax_w.fill(corners[:, 0], corners[:, 1], fc="none", ec="tab:blue", lw=0.6)
    ax_w.set(aspect="equal", xlabel="X (m)", ylabel="Y (m)", title=f"episode {e}, every 0.3 s")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_clearance_curve(results, path) -> Path:
    """``P(min clearance > lambda)`` against ``lambda`` for each controller (the paper's clearance figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for res in results:
        lam, p = res.clearance_curve()
        tested = int(np.isfinite(np.where(res.crashed, 0.0, res.min_clearance)).sum())
        ax.plot(lam, p, label=f"{res.controller} ({tested} episodes)")
    ax.set(xlabel="lambda (m)", ylabel="P(min clearance > lambda)", ylim=(-0.02, 1.02),
           title="clearance: episodes with a tested obstacle\n(a crash counts as 0 m)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
