"""A small BarrierNet: a unicycle learns to reach its goal around a disk obstacle, safe by construction.

Robot ``x = (px, py, theta, v)`` (m, m, rad, m/s), controls ``(omega, a)`` (rad/s, m/s^2); obstacle
``b = (px - ox)^2 + (py - oy)^2 - R^2 >= 0`` (relative degree 2 in both controls) with dCBF penalties
``p1, p2`` that a network outputs. The policy is ``state -> MLP -> (u_ref, p1, p2) -> HOCBF-QP -> u``.

Expert: a goal-seeking controller that heads for the tangent of the disk, filtered by a CBF-QP with
hand-tuned penalties (``hocbf.filter.SafetyFilter``). The BarrierNet is trained on CPU in well under a
minute to imitate it, then driven in closed loop from new initial states: it reaches the goal and ``b``
stays >= 0 (the QP layer enforces the HOCBF row for any positive penalties the network outputs).
Run ``python -m examples.robot_barriernet [--seconds 40] [--out out/robot_barriernet.png]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import casadi as ca
import numpy as np

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.filter import SafetyFilter

__all__ = ["GOAL", "OBSTACLE", "RADIUS", "DT", "U_MIN", "U_MAX", "unicycle", "obstacle_constraints",
           "nominal", "make_expert", "collect", "BarrierNetPolicy", "train", "relabel", "rollout", "main"]

GOAL = np.array([8.0, 8.0])      #: goal position (m)
OBSTACLE = np.array([4.5, 3.8])  #: obstacle centre (m)
RADIUS = 1.5                     #: obstacle radius (m)
DT = 0.05                        #: control period (s)
U_MIN = np.array([-3.0, -2.0])   #: (omega rad/s, a m/s^2)
U_MAX = np.array([3.0, 2.0])
EXPERT_PENALTIES = np.array([1.0, 2.0])  #: hand-tuned p1, p2 of the expert's CBF-QP
MAX_STEPS = 300
GOAL_TOL = 0.25                  #: "reached" radius (m)


def unicycle() -> ControlAffineSystem:
    """``px' = v cos(theta)``, ``py' = v sin(theta)``, ``theta' = omega``, ``v' = a``."""
    px, py, th, v = (ca.SX.sym(n) for n in ("px", "py", "theta", "v"))
    omega, a = ca.SX.sym("omega"), ca.SX.sym("a")
    return ControlAffineSystem.from_dynamics([px, py, th, v], [omega, a],
                                             [v * ca.cos(th), v * ca.sin(th), omega, a], name="unicycle")


def obstacle_constraints(system: ControlAffineSystem) -> ConstraintSet:
    """The disk HOCBF with symbolic penalties ``obstacle_p1``, ``obstacle_p2`` (dCBF)."""
    px, py = system.state("px"), system.state("py")
    b = (px - OBSTACLE[0]) ** 2 + (py - OBSTACLE[1]) ** 2 - RADIUS**2
    return ConstraintSet([HOCBF(system, b, penalties=None, name="obstacle")], name="robot")


def nominal(x: np.ndarray) -> np.ndarray:
    """Head for the goal, or for the tangent of the disk when the straight line would cross it; track a speed."""
    p, d = x[:2], GOAL - x[:2]
    heading = np.arctan2(d[1], d[0])
    to_obs = OBSTACLE - p
    dist_obs = np.hypot(*to_obs)
    t = np.clip(to_obs @ d / max(d @ d, 1e-9), 0.0, 1.0)
    if np.hypot(*(to_obs - t * d)) < RADIUS and dist_obs > RADIUS:
        side = np.sign(d[0] * to_obs[1] - d[1] * to_obs[0]) or 1.0
        heading = np.arctan2(to_obs[1], to_obs[0]) - side * np.arcsin(RADIUS / dist_obs)
    err = (heading - x[2] + np.pi) % (2 * np.pi) - np.pi
    v_des = min(1.5, 0.8 * np.hypot(*d))
    return np.array([3.0 * err, 2.0 * (v_des - x[3])])


def make_expert(cs: ConstraintSet) -> SafetyFilter:
    return SafetyFilter(cs, U_MIN, U_MAX, infeasible="relax")


def _random_start(rng) -> np.ndarray:
    return np.array([rng.uniform(-0.5, 1.5), rng.uniform(-0.5, 1.5), rng.uniform(0.0, np.pi / 2), 0.0])


def collect(system, cs, episodes: int = 30, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Expert rollouts from random starts: states (N, 4) and expert controls (N, 2)."""
    expert, step = make_expert(cs), system.rk4_step(DT)
    rng = np.random.default_rng(seed)
    xs, us = [], []
    for _ in range(episodes):
        x = _random_start(rng)
        for _ in range(MAX_STEPS):
            u = expert(x, nominal(x), EXPERT_PENALTIES)
            xs.append(x)
            us.append(u)
            x = np.asarray(step(x, u, [])).ravel()
            if np.hypot(*(GOAL - x[:2])) < GOAL_TOL:
                break
    return np.array(xs), np.array(us)


def _features(x):
    """Network input: positions relative to goal and obstacle (scaled), heading as cos/sin, speed."""
    import torch

    return torch.stack([(x[:, 0] - GOAL[0]) / 8, (x[:, 1] - GOAL[1]) / 8, (x[:, 0] - OBSTACLE[0]) / 4,
                        (x[:, 1] - OBSTACLE[1]) / 4, torch.cos(x[:, 2]), torch.sin(x[:, 2]), x[:, 3] / 1.5], -1)


def BarrierNetPolicy(cs: ConstraintSet, hidden: int = 64):  # noqa: N802 - a factory of a torch Module class
    """``x (B, 4) -> u (B, 2)``: an MLP gives ``u_ref`` and penalties ``p = 4 sigmoid(.)``, then the HOCBF-QP."""
    import torch

    from hocbf.nn import BarrierLayer, positive_penalty

    class _Policy(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body = torch.nn.Sequential(torch.nn.Linear(7, hidden), torch.nn.Tanh(),
                                            torch.nn.Linear(hidden, hidden), torch.nn.Tanh())
            self.u_head = torch.nn.Linear(hidden, 2)
            self.p_head = torch.nn.Linear(hidden, 2)
            self.layer = BarrierLayer.from_constraints(cs)      # H = I, elastic relaxation if infeasible

        def forward(self, x):
            z = self.body(_features(x))
            u_ref = self.u_head(z) * torch.tensor([3.0, 2.0], dtype=x.dtype)
            penalties = positive_penalty(self.p_head(z))          # 4 sigmoid(.): positive by construction
            return self.layer(x, u_ref, penalties).u, u_ref, penalties

    return _Policy().double()


def train(policy, xs: np.ndarray, us: np.ndarray, seconds: float = 40.0, batch: int = 256, seed: int = 0) -> list:
    """Adam (1e-3) on the MSE between the layer's output and the expert control, for at most ``seconds``."""
    import torch

    torch.manual_seed(seed)
    X, U = torch.as_tensor(xs), torch.as_tensor(us)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    losses, start = [], time.perf_counter()
    gen = torch.Generator().manual_seed(seed)
    while time.perf_counter() - start < seconds:
        for idx in torch.randperm(len(X), generator=gen).split(batch):
            u, _, _ = policy(X[idx])
            loss = torch.mean((u - U[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        if time.perf_counter() - start >= seconds:
            break
    return losses


def relabel(policy, system, cs, episodes: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """DAgger: states visited by the current policy from new random starts, labelled by the expert."""
    rng = np.random.default_rng(seed)
    run = rollout(policy, system, np.array([_random_start(rng) for _ in range(episodes)]))
    expert = make_expert(cs)
    xs = run["traj"].reshape(-1, 4)
    xs = xs[np.hypot(*(GOAL - xs[:, :2]).T) > GOAL_TOL][::2]     # drop the parked, arrived robots
    us = np.array([expert(x, nominal(x), EXPERT_PENALTIES) for x in xs])
    return xs, us


def rollout(policy, system, starts: np.ndarray) -> dict:
    """Closed loop of the trained BarrierNet from several starts at once (batched network, lockstep)."""
    import torch

    step = system.rk4_step(DT).map(len(starts))
    x = np.array(starts, dtype=float)
    traj, b_min = [x.copy()], np.full(len(starts), np.inf)
    done = np.zeros(len(starts), bool)
    with torch.no_grad():
        for _ in range(MAX_STEPS):
            u = policy(torch.as_tensor(x))[0].numpy()
            u[done] = 0.0
            x_new = np.asarray(step(x.T, u.T, np.zeros((0, len(starts))))).T
            x = np.where(done[:, None], x, x_new)
            b_min = np.minimum(b_min, np.sum((x[:, :2] - OBSTACLE) ** 2, 1) - RADIUS**2)
            traj.append(x.copy())
            done |= np.hypot(*(GOAL - x[:, :2]).T) < GOAL_TOL
            if done.all():
                break
    return {"traj": np.array(traj), "b_min": b_min, "reached": done,
            "final_dist": np.hypot(*(GOAL - x[:, :2]).T)}


def _plot(run: dict, path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    ax.add_patch(plt.Circle(OBSTACLE, RADIUS, color="C3", alpha=0.4, label="obstacle"))
    for k in range(run["traj"].shape[1]):
        ax.plot(run["traj"][:, k, 0], run["traj"][:, k, 1], lw=1.2)
    ax.plot(*GOAL, "g*", ms=16, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("px (m)")
    ax.set_ylabel("py (m)")
    ax.legend(loc="upper left")
    ax.set_title("BarrierNet unicycle: closed loop from new starts")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="training time budget (s)")
    parser.add_argument("--episodes", type=int, default=30, help="expert episodes for the data set")
    parser.add_argument("--out", default="out/robot_barriernet.png")
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    system = unicycle()
    cs = obstacle_constraints(system)
    t0 = time.perf_counter()
    xs, us = collect(system, cs, args.episodes)
    print(f"expert data: {len(xs)} samples from {args.episodes} episodes in {time.perf_counter() - t0:.1f} s")
    policy = BarrierNetPolicy(cs)
    t0 = time.perf_counter()
    losses = train(policy, xs, us, args.seconds / 2)
    # one DAgger round: label the states the policy itself visits with the expert, then train on all
    dx, du = relabel(policy, system, cs, args.episodes)
    xs, us = np.concatenate([xs, dx]), np.concatenate([us, du])
    losses += train(policy, xs, us, args.seconds / 2, seed=1)
    print(f"trained {len(losses)} steps in {time.perf_counter() - t0:.1f} s ({len(dx)} DAgger samples): "
          f"loss {losses[0]:.3g} -> {np.mean(losses[-20:]):.3g}")
    starts = np.array([_random_start(np.random.default_rng(100 + k)) for k in range(8)])
    run = rollout(policy, system, starts)
    print(f"closed loop from {len(starts)} new starts: reached {int(run['reached'].sum())}/{len(starts)}, "
          f"final distance max {run['final_dist'].max():.3f} m, min b = {run['b_min'].min():.3f} m^2 (>= 0: safe)")
    assert run["b_min"].min() >= 0.0
    if not args.no_plot:
        print(f"plot saved to {_plot(run, args.out)}")
    run["losses"] = losses
    return run


if __name__ == "__main__":
    main()
