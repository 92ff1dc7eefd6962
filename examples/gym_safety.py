"""Safety filter as a Gymnasium wrapper: a random and an LQR agent on the vehicle scenarios, with and without it.

Nothing is trained. Each agent drives the same seeded episodes of :class:`examples.vehicle.gym_env.VehicleEnv`
twice: as it is, and through :class:`hocbf.gym.SafetyFilterWrapper` with the environment's CBF rows (obstacle
disks and lane keeping). The crash rate (collisions and off-lane ends over all episodes) is printed with its
Wilson 95 % interval::

    python -m examples.gym_safety                 # 100 episodes x 60 steps per run, about 40 s on 2 cores
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

from examples.vehicle.expert.lqr import LaneLQR
from examples.vehicle.gym_env import VehicleEnv
from hocbf.gym import SafetyFilterWrapper
from perception import wilson_interval

EPISODES = 100          # episodes per agent and setting (the same scenarios for every run)
STEPS = 60              # steps of 0.1 s: the obstacle stands 15-25 m ahead, about 3 s at 6 m/s
SEED = 0                # scenario family and action seed


def lqr_agent():
    """The nominal lane-following LQR; it ignores obstacles. Observation -> action ``(a, omega)``."""
    lqr = LaneLQR()
    return lambda obs: lqr.control(obs[None, :5], obs[None, 5])[0]


def random_agent(env):
    """Uniform random actions within the actuator bounds."""
    env.action_space.seed(SEED)
    return lambda obs: env.action_space.sample()


def run(env, agent, episodes: int) -> dict:
    """Drive ``episodes`` episodes (episode ``k`` is scenario ``k``); counts of their ends and filter statuses."""
    ends, statuses = Counter(), Counter()
    for k in range(episodes):
        obs, info = env.reset(seed=SEED, options={"episode": k})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(agent(obs))
            done = terminated or truncated
            if "safety" in info:
                statuses[info["safety"]["status"]] += 1
        ends[info["metrics"]["end"]] += 1
    return {"ends": ends, "statuses": statuses}


def main(argv=None) -> None:
    """Run the four settings and print one table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--episodes", type=int, default=EPISODES, help="episodes per agent and setting")
    parser.add_argument("--steps", type=int, default=STEPS, help="step limit per episode (0.1 s each)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    print(f"{'agent':<8} {'filter':<7} {'crash rate':>10} {'95 % interval':>16} {'collisions':>10} {'off lane':>8}"
          f"  filter statuses")
    for name in ("random", "lqr"):
        for filtered in (False, True):
            env = VehicleEnv(max_steps=args.steps, scenario_seed=SEED)
            if filtered:
                env = SafetyFilterWrapper(env, env.unwrapped.constraints)
            agent = random_agent(env) if name == "random" else lqr_agent()
            out = run(env, agent, args.episodes)
            crashes = out["ends"]["crash"] + out["ends"]["off_lane"]
            lo, hi = wilson_interval(crashes, args.episodes)
            statuses = ", ".join(f"{s}: {n}" for s, n in sorted(out["statuses"].items())) or "-"
            print(f"{name:<8} {'yes' if filtered else 'no':<7} {crashes / args.episodes:>10.3f} "
                  f"{f'[{lo:.3f}, {hi:.3f}]':>16} {out['ends']['crash']:>10} {out['ends']['off_lane']:>8}  {statuses}")
    print(f"{args.episodes} episodes x {args.steps} steps per row; wall time {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
