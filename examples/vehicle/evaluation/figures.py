"""Figures of the vision-policy evaluation (paper Sec. V-C), written as PNG files with matplotlib (Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from examples.vehicle.camera.geometry import world_to_camera
from examples.vehicle.constants import CAR_LENGTH, CAR_WIDTH, LANE_THRESHOLD

__all__ = ["plot_lane_deviation", "plot_crash_vs_error", "plot_noise_sweep", "plot_trajectory_pairs",
           "plot_penalties", "camera_overlay"]

ERROR_LABELS = ("d (m)", "mu (rad)", "ds (m)", "d_obs (m)")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    _plt().close(fig)
    return path


def plot_lane_deviation(results: dict, path) -> Path:
    """Bar chart of ``P(|d| > 1 m)`` (over all simulated states) per variant, e.g. with / without lane CBFs."""
    plt = _plt()
    names = list(results)
    values = [results[n].summary()["p_lane_deviation"] for n in names]
    labels = [f"{n}\n{results[n].total_steps} states\n{results[n].n_episodes} episodes" for n in names]
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2.5, 3.8))
    bars = ax.bar(labels, values, color=["tab:blue" if "no_lane" not in n else "tab:orange" for n in names])
    ax.bar_label(bars, fmt="%.3f")
    ax.set(ylabel="P(|d| > 1 m)", title="lane deviation: share of all simulated states with |d| > 1 m")
    ax.tick_params(axis="x", labelsize=8)
    return _save(fig, path)


def plot_noise_sweep(summaries: dict, levels: dict, path) -> Path:
    """Crash and contact rates (Wilson 95 % bars) against the noisy estimator's level.

    ``summaries`` maps variant names to :meth:`~examples.vehicle.sim.metrics.Results.summary` dicts and
    ``levels`` the noisy variants among them to their noise level (x NOISE_UNIT).
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    x = np.array([levels[n] for n in levels])
    for key, label in (("crash_rate", "crash (|d| >= 2 or overlap > 5 %)"), ("contact_rate", "contact")):
        y = np.array([summaries[n][key] for n in levels])
        ci = np.array([summaries[n][f"{key}_ci"] for n in levels])
        ax.errorbar(x, y, yerr=[y - ci[:, 0], ci[:, 1] - y], marker="o", capsize=3, label=label)
    ax.set(xlabel="state-estimation noise (x NOISE_UNIT)", ylabel="rate", title="dCBF on noisy states")
    ax.legend()
    return _save(fig, path)


def plot_crash_vs_error(results: dict, diagnostics: dict, path, n_bins: int = 4) -> Path:
    """Crash rate against binned per-episode state-estimation error of d, mu, ds, d_obs (one panel each)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6), sharey=True)
    for name, res in results.items():
        err, failed = diagnostics[name].errors, res.failed
        for j, ax in enumerate(axes):
            e = err[:, j]
            ok = np.isfinite(e)
            if ok.sum() < n_bins:
                continue
            edges = np.unique(np.quantile(e[ok], np.linspace(0, 1, n_bins + 1)))
            which = np.clip(np.digitize(e[ok], edges[1:-1]), 0, len(edges) - 2)
            centres = [(edges[k] + edges[k + 1]) / 2 for k in range(len(edges) - 1)]
            rates = [failed[ok][which == k].mean() if (which == k).any() else np.nan for k in range(len(centres))]
            ax.plot(centres, rates, "o-", label=f"{name} ({int(ok.sum())} episodes)")
    for j, ax in enumerate(axes):
        ax.set(xlabel=f"mean |error| of {ERROR_LABELS[j]}",
               title=f"{ERROR_LABELS[j].split()[0]}: episodes in {n_bins} quantile bins")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("crash rate per bin (crash or off lane)")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7)
    fig.suptitle(f"each point: one bin's crash rate, over about 1/{n_bins} of the variant's episodes (legend); "
                 "ground truth has no estimation error, so no points", fontsize=9)
    return _save(fig, path)


def plot_trajectory_pairs(trajectories: dict, path) -> Path:
    """Ego paths relative to the obstacle for the same initial states under several variants (one panel each).

    Episodes are mirrored so that the obstacle is always on the left (``d_obs > 0``).
    """
    plt = _plt()
    fig, axes = plt.subplots(1, len(trajectories), figsize=(6.5 * len(trajectories), 3.8), sharey=True, squeeze=False)
    for ax, (name, traj) in zip(axes[0], trajectories.items()):
        sc = traj.scenarios
        for e in range(traj.n_episodes):
            x = traj.states[e, : traj.end_step[e] + 1]
            ref = sc.obstacles[e, 0, 0] if sc.present[e, 0] else x[0, 0]
            flip = -1.0 if sc.present[e, 0] and sc.obstacles[e, 0, 1] < 0 else 1.0
            bad = traj.crashed[e] or traj.off_lane[e]
            ax.plot(x[:, 0] - ref, flip * x[:, 1], color="tab:red" if bad else "tab:blue", lw=1)
            ax.plot(x[0, 0] - ref, flip * x[0, 1], "k.", ms=4)
            if sc.present[e, 0]:
                d_obs = flip * sc.obstacles[e, 0, 1]
                ax.add_patch(plt.Rectangle((-CAR_LENGTH / 2, d_obs - CAR_WIDTH / 2), CAR_LENGTH, CAR_WIDTH, fc="0.6",
                                           ec="k", alpha=0.3))
        for y in (-LANE_THRESHOLD, LANE_THRESHOLD):
            ax.axhline(y, color="k", ls="--", lw=0.8)
        failures = int((traj.crashed | traj.off_lane).sum())
        first = int(traj.scenarios.episode_ids.min()), int(traj.scenarios.episode_ids.max())
        ax.set(xlabel="s - s_obstacle (m)", ylim=(-3.5, 4.5), xlim=(-30, 30),
               title=f"{name}: {failures} of {traj.n_episodes} failed (crash or off lane)\n"
                     f"episodes {first[0]}-{first[1]} of seed {traj.scenarios.seed}")
    axes[0, 0].set_ylabel("d, mirrored (m)")
    handles = [plt.Line2D([], [], color="tab:blue", lw=1, label="completed"),
               plt.Line2D([], [], color="tab:red", lw=1, label="crash or off lane (as the table counts)"),
               plt.Line2D([], [], color="k", marker=".", ls="", label="start"),
               plt.Rectangle((0, 0), 1, 1, fc="0.6", ec="k", alpha=0.3, label="obstacle car"),
               plt.Line2D([], [], color="k", ls="--", lw=0.8, label=f"lane limit |d| = {LANE_THRESHOLD:g} m")]
    axes[0, 0].legend(handles=handles, loc="upper left", fontsize=7, ncol=3, framealpha=0.9)
    return _save(fig, path)


def plot_penalties(traj, path, n_episodes: int = 8) -> Path:
    """dCBF penalties p1, p2 against the distance to the obstacle ``ds = s_obs - s_ego``."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharex=True)
    pen, ds = traj.extras["penalties"], traj.extras["truth"][..., 2]
    present = traj.extras["present_true"] > 0.5
    shown = min(n_episodes, traj.n_episodes)
    for e in range(shown):
        m = present[e] & np.isfinite(ds[e])
        outcome = "crash" if traj.crashed[e] else "off lane" if traj.off_lane[e] else "completed"
        for k, ax in enumerate(axes):
            ax.plot(ds[e][m], pen[e, m, k], lw=1, label=f"episode {int(traj.scenarios.episode_ids[e])} ({outcome})")
    for k, ax in enumerate(axes):
        ax.set(xlabel="s_obs - s_ego (m)", ylabel=f"p{k + 1}",
               title=f"{traj.controller}: penalty p{k + 1}(z) near the obstacle, {shown} of {traj.n_episodes} "
                     "episodes")
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
    axes[-1].legend(fontsize=7)
    return _save(fig, path)


def camera_overlay(camera, scene, estimate: np.ndarray, truth: np.ndarray, radius: float, path, scale: int = 4) -> Path:
    """Camera frame with the true (green) and estimated (red) obstacle disks drawn on the ground.

    ``estimate`` and ``truth`` are ``(ds, d_disk_centre)`` relative to the ego (m).
    """
    import cv2

    cfg = camera.config
    image = camera.render([scene])[0]
    big = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    road, (s, d, mu) = scene.road, scene.ego
    X, Y, heading = road.to_world(s, d, mu)
    for (ds, dc), colour in ((truth, (0, 200, 0)), (estimate, (230, 30, 30))):
        ang = np.linspace(0, 2 * np.pi, 180)
        pts_s, pts_d = s + ds + radius * np.cos(ang), dc + radius * np.sin(ang)
        keep = np.abs(pts_d) < road.edge_half_width + 2
        wx, wy = road.to_world(pts_s[keep], pts_d[keep])
        cam = world_to_camera(np.column_stack([wx, wy, np.zeros(keep.sum())]), (X, Y, heading),
                              height=cfg.height, pitch=cfg.pitch, forward=cfg.forward)
        front = cam[:, 2] > cfg.near
        if front.sum() < 2:
            continue
        px = (cfg.project(cam[front]) + 0.5) * scale
        cv2.polylines(big, [px.astype(np.int32).reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    return path
