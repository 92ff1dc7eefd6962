"""What to generate: :class:`DatasetConfig`, the ``--size`` presets and the seed words of each episode."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from examples.vehicle.data.schema import GENERATOR_VERSION
from examples.vehicle.sim.scenarios import EGO_SPEED

__all__ = ["SIZES", "MIX_STREAM", "APPEARANCE_STREAM", "NOISE_STREAM", "POSE_STREAM", "DatasetConfig"]

SIZES = {                            #: ``--size`` presets: (episodes, steps)
    "small": (32, 40),               # CI: 1280 frames, about a minute on one core
    "medium": (300, 80),             # the estimator experiment: 24 000 frames
    "paper": (2000, 200),            # the paper's scale: 400 000 frames (~19 GB of raw pixels)
}

MIX_STREAM, APPEARANCE_STREAM, NOISE_STREAM, POSE_STREAM = 1, 2, 3, 4   # extra seed words of per-episode generators


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate.

    Parameters
    ----------
    episodes : int
        Number of episodes ``E`` (>= 1).
    steps : int
        Steps per episode ``T`` (>= 1) of ``dt = 0.1 s``.
    seed : int
        Base seed (>= 0); episode ``i`` uses generators seeded with ``(seed, i, ...)``.
    shard_episodes : int
        Episodes per shard (the last shard may hold fewer); each shard is one lockstep simulation batch.
    obstacle_fraction : float
        Probability in [0, 1] that an episode has obstacles; the others are lane following only.
    n_obstacles : int or (int, int)
        Obstacle cars in an obstacle episode, or an inclusive range (>= 1).
    road : {"random", "straight", "s_bend", "mixed"}
        Road kind (see :class:`~examples.vehicle.sim.scenarios.ScenarioConfig`).
    image_size : (int, int)
        Camera ``(H, W)`` in pixels; default the camera's default size.
    randomize : bool
        Domain randomisation of the camera (colour jitter, weather, mounting jitter...), seeded per episode.
    nmpc_solver : {"fatrop", "ipopt"}
        Fast path of the expert NMPC.
    nmpc_compiled : bool
        Run the NMPC as compiled C (needs a C compiler; falls back to CasADi's virtual machine without one).
    compress : bool
        zlib-compress the shards (``numpy.savez_compressed``).
    action_noise : (float, float)
        Standard deviations of noise added to the expert's applied controls (jerk m/s^3, steering acceleration
        rad/s^2), an AR(1) process with correlation :data:`~examples.vehicle.data.dart.NOISE_CORRELATION` per
        0.1 s step, seeded per episode (DART, Laskey et al. 2017). The car then leaves the expert's own path and
        the expert recovers, so the images cover the off-nominal poses a learned policy visits; the labels ``a``,
        ``omega`` stay the expert's *intended* controls. Default no noise.
    ego_speed : (float, float)
        Range of the ego's initial speed (m/s), default :data:`~examples.vehicle.sim.scenarios.EGO_SPEED` (about
        the expert's reference speed). A wider range shows the expert accelerating back to that speed from below
        (and braking to it from above).
    pose_jitter : (float, float)
        Half-widths of uniform offsets added to the ego's lateral position ``d`` (m) and heading ``mu`` (rad)
        where each frame is *rendered* (drawn independently per step, seeded per episode; ``|d|`` kept within
        2.2 m; ``mu``'s half-width below 0.5 rad); the labels
        ``d`` and ``mu`` are those of the rendered pose, ``ds`` and ``d_obs`` do not change. The expert's
        controls are labels of the driven pose, not of the rendered one, so such a dataset trains the state
        estimator only (``train`` refuses it, and a recurrent estimator). It breaks the expert's correlation
        between where the ego drives and where the obstacle is (the expert passes on the side away from it),
        which a CNN may learn in place of the geometry. Default none.
    """

    episodes: int = SIZES["small"][0]
    steps: int = SIZES["small"][1]
    seed: int = 0
    shard_episodes: int = 16
    obstacle_fraction: float = 0.75
    n_obstacles: int | tuple[int, int] = 1
    road: str = "mixed"
    image_size: tuple[int, int] = (80, 200)
    randomize: bool = True
    nmpc_solver: str = "fatrop"
    nmpc_compiled: bool = False
    compress: bool = True
    action_noise: tuple[float, float] = (0.0, 0.0)
    ego_speed: tuple[float, float] = EGO_SPEED
    pose_jitter: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        for name, low in (("episodes", 1), ("steps", 1), ("seed", 0), ("shard_episodes", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))
        if not 0.0 <= float(self.obstacle_fraction) <= 1.0:
            raise ValueError(f"obstacle_fraction must lie in [0, 1], got {self.obstacle_fraction!r}")
        n = self.n_obstacles
        lo, hi = (int(n), int(n)) if np.isscalar(n) else (int(n[0]), int(n[1]))
        if not 1 <= lo <= hi:
            raise ValueError(f"n_obstacles must be >= 1 or a range 1 <= low <= high, got {n!r}")
        object.__setattr__(self, "n_obstacles", lo if lo == hi else (lo, hi))
        if self.road not in ("random", "straight", "s_bend", "mixed"):
            raise ValueError(f"road must be 'random', 'straight', 's_bend' or 'mixed', got {self.road!r}")
        size = tuple(int(v) for v in self.image_size)
        if len(size) != 2 or min(size) < 4:
            raise ValueError(f"image_size must be (H, W) with both >= 4, got {self.image_size!r}")
        object.__setattr__(self, "image_size", size)
        if self.nmpc_solver not in ("fatrop", "ipopt"):
            raise ValueError(f"nmpc_solver must be 'fatrop' or 'ipopt', got {self.nmpc_solver!r}")
        noise = tuple(float(v) for v in self.action_noise)
        if len(noise) != 2 or not all(np.isfinite(v) and v >= 0 for v in noise):
            raise ValueError(f"action_noise must be two standard deviations >= 0, got {self.action_noise!r}")
        object.__setattr__(self, "action_noise", noise)
        speed = tuple(float(v) for v in self.ego_speed)
        if len(speed) != 2 or not all(np.isfinite(v) for v in speed) or not 0.0 <= speed[0] <= speed[1]:
            raise ValueError(f"ego_speed must be a range (low, high) with 0 <= low <= high, got {self.ego_speed!r}")
        object.__setattr__(self, "ego_speed", speed)
        jitter = tuple(float(v) for v in self.pose_jitter)
        if len(jitter) != 2 or not all(np.isfinite(v) and v >= 0 for v in jitter) or jitter[1] >= 0.5:
            raise ValueError(f"pose_jitter must be two half-widths >= 0 (m, and rad below 0.5), got "
                             f"{self.pose_jitter!r}")
        object.__setattr__(self, "pose_jitter", jitter)

    @property
    def renders_off_path(self) -> bool:
        """Whether frames are rendered off the driven pose (``pose_jitter``): a dataset for the estimator only."""
        return any(self.pose_jitter)

    @property
    def n_shards(self) -> int:
        """Number of shards."""
        return math.ceil(self.episodes / self.shard_episodes)

    def shard_range(self, index: int) -> tuple[int, int]:
        """Episodes ``[start, stop)`` of shard ``index``."""
        if not 0 <= index < self.n_shards:
            raise IndexError(f"shard index must lie in [0, {self.n_shards}), got {index}")
        start = index * self.shard_episodes
        return start, min(start + self.shard_episodes, self.episodes)

    def to_dict(self) -> dict:
        """JSON-friendly dict (inverse: :meth:`from_dict`)."""
        out = dataclasses.asdict(self)
        out["image_size"] = list(self.image_size)
        out["action_noise"] = list(self.action_noise)
        out["ego_speed"] = list(self.ego_speed)
        out["pose_jitter"] = list(self.pose_jitter)
        if isinstance(self.n_obstacles, tuple):
            out["n_obstacles"] = list(self.n_obstacles)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> DatasetConfig:
        data = dict(data)
        if isinstance(data.get("n_obstacles"), list):
            data["n_obstacles"] = tuple(data["n_obstacles"])
        for key in ("image_size", "action_noise", "ego_speed", "pose_jitter"):
            if key in data:
                data[key] = tuple(data[key])
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise TypeError(f"unknown DatasetConfig keys {sorted(unknown)}")
        return cls(**data)

    @property
    def key(self) -> str:
        """Hash of everything that determines an episode's content (all settings but ``episodes``)."""
        body = {k: v for k, v in self.to_dict().items() if k not in ("episodes", "compress")}
        if not any(self.action_noise):
            del body["action_noise"]  # datasets written before the option existed keep their key
        if self.ego_speed == EGO_SPEED:
            del body["ego_speed"]     # likewise
        if not self.renders_off_path:
            del body["pose_jitter"]   # likewise
        body["generator_version"] = GENERATOR_VERSION
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]
