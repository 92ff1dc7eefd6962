"""One shard of the expert dataset, computed in a worker: the scenarios of its episodes, the NMPC expert driving
them in lockstep, the labels of every step and the camera images.

Episode ``i`` depends only on ``(seed, i)`` and the configuration, never on the number of workers.
"""

from __future__ import annotations

import contextlib
import json
import time

import numpy as np

from examples.vehicle.camera.appearance import Randomization
from examples.vehicle.camera.geometry import CameraConfig
from examples.vehicle.camera.renderer import Camera
from examples.vehicle.camera.scene import Scene
from examples.vehicle.constants import DT
from examples.vehicle.data.config import APPEARANCE_STREAM, MIX_STREAM, POSE_STREAM, DatasetConfig
from examples.vehicle.data.dart import NoisyExpert
from examples.vehicle.data.labels import MASK_WINDOW, PRESENT_WINDOW, nearest_obstacle
from examples.vehicle.data.schema import FORMAT, GENERATOR_VERSION, code_version
from examples.vehicle.expert.nmpc_expert import NMPCExpert
from examples.vehicle.sim.scenarios import ScenarioBatch, ScenarioConfig, sample_scenarios
from examples.vehicle.sim.simulate import simulate

__all__ = ["generate_shard", "shard_task"]

_RENDER_CHUNK = 256                      # scenes per render call (bounds the float32 frame buffer)
_EXPERTS: dict = {}


def _expert(cfg: DatasetConfig):
    """The NMPC expert of this process for ``cfg`` (built once per process)."""
    key = (cfg.nmpc_solver, cfg.nmpc_compiled)
    if key not in _EXPERTS:
        _EXPERTS[key] = NMPCExpert(solver=cfg.nmpc_solver, compiled=cfg.nmpc_compiled)
    return _EXPERTS[key]


def _episode_seeds(cfg: DatasetConfig, episode: int) -> tuple[bool, int]:
    """Whether episode ``episode`` has obstacles, and its appearance seed; both from ``(seed, episode)``."""
    has = bool(np.random.default_rng([cfg.seed, episode, MIX_STREAM]).random() < cfg.obstacle_fraction)
    appearance = int(np.random.SeedSequence([cfg.seed, episode, APPEARANCE_STREAM]).generate_state(1)[0] >> 1)
    return has, appearance


def _scenarios(cfg: DatasetConfig, start: int, stop: int):
    """Scenarios of episodes ``[start, stop)`` as one batch (lane-only and obstacle episodes mixed)."""
    hi = cfg.n_obstacles if isinstance(cfg.n_obstacles, int) else cfg.n_obstacles[1]
    with_obs = ScenarioConfig(n_obstacles=cfg.n_obstacles, n_disks=hi, road=cfg.road, speed=cfg.ego_speed)
    lane_only = ScenarioConfig(n_obstacles=0, n_disks=hi, road=cfg.road, speed=cfg.ego_speed)
    parts, appearance = [], []
    for ep in range(start, stop):
        has, seed = _episode_seeds(cfg, ep)
        parts.append(sample_scenarios(1, cfg.seed, with_obs if has else lane_only, start=ep))
        appearance.append(seed)
    obstacles = np.full((len(parts), hi, 2), np.nan)
    present = np.zeros((len(parts), hi), dtype=bool)
    for i, p in enumerate(parts):
        m = p.max_obstacles
        obstacles[i, :m], present[i, :m] = p.obstacles[0], p.present[0]
    batch = ScenarioBatch(tuple(p.roads[0] for p in parts), np.concatenate([p.x0 for p in parts]), obstacles,
                          present, hi, cfg.seed, np.arange(start, stop))
    return batch, np.array(appearance, dtype=np.int64)


def _render(cfg: DatasetConfig, scen, states: np.ndarray, valid: np.ndarray, appearance: np.ndarray) -> np.ndarray:
    """Camera images (E, T, H, W, 3) uint8 of the valid steps; zeros elsewhere."""
    camera = Camera(CameraConfig(image_size=cfg.image_size), None if cfg.randomize else Randomization.none())
    E, T = valid.shape
    H, W = cfg.image_size
    images = np.zeros((E, T, H, W, 3), np.uint8)
    where = np.argwhere(valid)
    cars = [scen.obstacles[e, scen.present[e]] for e in range(E)]
    for k in range(0, len(where), _RENDER_CHUNK):
        chunk = where[k: k + _RENDER_CHUNK]
        scenes = [Scene(scen.roads[e], tuple(states[e, t, :3]), cars[e], seed=int(appearance[e]), frame=int(t))
                  for e, t in chunk]
        images[chunk[:, 0], chunk[:, 1]] = camera.render(scenes)
    return images


#: the rendered pose of a jittered frame keeps ``|d|`` within this (m): beside the lane, not in the field
_JITTER_LATERAL_LIMIT = 2.2


def _rendered_poses(cfg: DatasetConfig, states: np.ndarray, start: int) -> np.ndarray:
    """Where each frame is rendered, ``(s, d, mu)`` (E, T, 3) in m, m, rad: the driven pose plus uniform offsets
    within ``cfg.pose_jitter`` (``default_rng([seed, episode, POSE_STREAM])``); zeros where ended."""
    poses = np.nan_to_num(states[:, :cfg.steps, :3]).copy()
    half = np.asarray(cfg.pose_jitter)
    if not half.any():
        return poses
    for e in range(len(poses)):
        rng = np.random.default_rng([cfg.seed, start + e, POSE_STREAM])
        offsets = rng.uniform(-1.0, 1.0, size=(cfg.steps, 2)) * half
        poses[e, :, 1] = np.clip(poses[e, :, 1] + offsets[:, 0], -_JITTER_LATERAL_LIMIT, _JITTER_LATERAL_LIMIT)
        poses[e, :, 2] += offsets[:, 1]
    return poses


def generate_shard(cfg: DatasetConfig, index: int) -> tuple[int, dict, dict]:
    """Simulate and render shard ``index``: ``(index, arrays, timings)``; deterministic in ``(cfg, index)``."""
    start, stop = cfg.shard_range(index)
    t0 = time.perf_counter()
    scen, appearance = _scenarios(cfg, start, stop)
    expert = _expert(cfg)
    if any(cfg.action_noise):
        expert = NoisyExpert(expert, cfg.action_noise, cfg.seed, np.arange(start, stop))
    traj = simulate(scen, expert, steps=cfg.steps)
    t1 = time.perf_counter()
    E, T = len(scen), cfg.steps
    x = traj.states                                                         # (E, T+1, 7), NaN after the end
    valid = np.arange(T)[None, :] < traj.end_step[:, None]
    pose = _rendered_poses(cfg, x, start)
    s = np.where(valid, x[:, :T, 0], 0.0)
    ds, d_obs = nearest_obstacle(s, scen.obstacles, scen.present)
    present = valid & (ds >= PRESENT_WINDOW[0]) & (ds <= PRESENT_WINDOW[1])     # NaN compares False
    out = {
        "s": x[:, :T, 0], "d": pose[..., 1], "mu": pose[..., 2], "v": x[:, :T, 3], "delta": x[:, :T, 4],
        "kappa": scen.kappa(s),
        "ds": ds, "d_obs": d_obs,
        "a": 0.5 * (x[:, :T, 5] + x[:, 1:, 5]), "omega": 0.5 * (x[:, :T, 6] + x[:, 1:, 6]),
        "jerk": traj.controls[..., 0], "steer_acc": traj.controls[..., 1],
    }
    if "expert_u" in traj.extras:  # labels: what the expert meant to do, not the noise it was given
        intended = traj.extras["expert_u"]
        out.update(jerk=intended[..., 0], steer_acc=intended[..., 1],
                   a=x[:, :T, 5] + 0.5 * DT * intended[..., 0], omega=x[:, :T, 6] + 0.5 * DT * intended[..., 1])
    arrays = {k: np.where(valid, v, np.nan).astype(np.float32) for k, v in out.items()}
    arrays["present"] = present.astype(np.uint8)
    arrays["ds_mask"] = (present & (ds >= MASK_WINDOW[0]) & (ds <= MASK_WINDOW[1])).astype(np.uint8)
    arrays["expert_status"] = np.where(valid, traj.status, -1).astype(np.int8)
    arrays["valid"] = valid.astype(np.uint8)
    arrays["image"] = _render(cfg, scen, pose, valid, appearance)
    arrays.update(
        episode=np.arange(start, stop, dtype=np.int64), appearance_seed=appearance,
        n_obstacles=scen.n_obstacles.astype(np.int64), end_step=traj.end_step.astype(np.int64),
        end_reason=traj.end_reason.astype(np.int64), obstacles=scen.obstacles.astype(np.float32),
    )
    arrays["_meta"] = np.array(json.dumps({"format": FORMAT, "index": index, "episodes": [start, stop],
                                           "key": cfg.key, "generator_version": GENERATOR_VERSION,
                                           "code_version": code_version()}))
    assert E == stop - start
    return index, arrays, {"simulate_s": t1 - t0, "render_s": time.perf_counter() - t1}


def shard_task(cfg_dict: dict, index: int) -> tuple[int, dict, dict]:
    """Picklable worker entry point (local processes and Ray)."""
    _worker_init()
    return generate_shard(DatasetConfig.from_dict(cfg_dict), index)


def _worker_init() -> None:
    """Worker processes render on one OpenCV thread (the pool supplies the parallelism)."""
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(1)
