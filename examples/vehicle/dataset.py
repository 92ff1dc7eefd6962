"""Expert dataset of the vehicle case study: NMPC-expert episodes rendered by the front camera, stored in shards.

Each episode is a seeded random scenario (:func:`~examples.vehicle.scenarios.sample_scenarios`): with probability
``obstacle_fraction`` it has ``n_obstacles`` static cars, otherwise it is lane following only. The privileged NMPC
expert (:class:`~examples.vehicle.controllers.NMPCExpert`) drives all episodes of a shard in lockstep
(:func:`~examples.vehicle.simulate.simulate`), then every step is rendered by
:class:`~examples.vehicle.camera.Camera` with domain randomisation seeded per episode.

Per step ``t`` (state at time ``t dt``, labels over ``[t dt, (t + 1) dt]``) the dataset holds, shape (E, T):

====================  ===========  =====================================================================
field                 unit         meaning
====================  ===========  =====================================================================
image                 -            uint8 RGB, shape (E, T, H, W, 3); zeros where ``valid == 0``
s, d, mu, v, delta    m, m, rad,   ego state (arc length, lateral offset left positive, heading relative to
                      m/s, rad     the road, speed, steering angle)
kappa                 1/m          road curvature at ``s``
ds                    m            ``s_obs - s_ego`` of the nearest obstacle car by ``|ds|``; NaN without one
d_obs                 m            that car's lateral offset (the car, not its disk centre); NaN without one
present               -            1 if an obstacle exists and ``ds`` in [-10, 60] m
ds_mask               -            1 if present and ``ds`` in [-5, 40] m (where ``ds``, ``d_obs`` losses count)
a, omega              m/s^2, rad/s layer-model (5-state) controls over the step: the step means of the expert's
                                   ``a``, ``omega``, so ``v(t+dt) = v + a dt`` and ``delta(t+dt) = delta + omega dt``
jerk, steer_acc       m/s^3,       the expert's own (7-state model) controls over the step
                      rad/s^2
expert_status         -            0 solved, 1 solved by the fallback solver, 2 failed (backup control), -1 ended
valid                 -            1 while the episode runs; 0 after it ended early (crash or off lane)
====================  ===========  =====================================================================

Float fields are float32 and NaN where ``valid == 0``. Per episode, shape (E,): ``episode`` (index within the
seed), ``appearance_seed``, ``n_obstacles``, ``end_step``, ``end_reason`` (index into
:data:`examples.vehicle.simulate.END_REASONS`); ``obstacles`` (E, M, 2) holds the cars' ``(s, d)`` (m), NaN where
absent.

Storage: ``DIR/shard-00000.npz`` with ``shard_episodes`` consecutive episodes each, written atomically (temporary
file in ``DIR``, fsync, :func:`os.replace`), and ``DIR/card.json`` (counts, ranges, seeds, camera, field units,
per-shard episode ranges and checksums), rewritten atomically after each shard. A re-run with the same arguments
skips the complete shards and discards partial temporary files; a larger ``episodes`` extends the dataset. A
missing or corrupt (truncated, hand-edited) card is rebuilt by a re-run from the shard files that match the settings.
Episode ``i`` depends only on ``(seed, i)`` and the configuration, never on the number of workers.

Example
-------
>>> cfg = DatasetConfig(episodes=4, steps=10, shard_episodes=2)      # doctest: +SKIP
>>> generate("data/tiny", cfg, workers=2)                              # doctest: +SKIP
>>> data = load_dataset("data/tiny")                                   # doctest: +SKIP
>>> data["image"].shape, data["d"].shape                               # doctest: +SKIP
((4, 10, 80, 200, 3), (4, 10))

Parallelism: ``workers`` local processes (:func:`examples.vehicle.pool.process_pool`: spawn context, workers end
when the generating process dies), or Ray tasks
(``executor="ray"``) on a fresh local instance or on a cluster (``ray_address``; every node must be able to import
this repository, e.g. a checkout at the same path or an installed copy). Workers return shard arrays; only the
calling process writes files, so the card has one writer.

Command line (this module registers ``generate`` and ``train-estimator`` with :mod:`examples.vehicle.cli`):
``python -m examples.vehicle generate --out DIR --episodes N --steps T --seed S --workers W [--executor ray]``
(or ``python -m examples.vehicle.dataset generate ...``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import sys
import tempfile
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hocbf._provenance import run_info, utc_timestamp

__all__ = [
    "FORMAT", "GENERATOR_VERSION", "CARD_NAME", "SIZES", "PRESENT_WINDOW", "MASK_WINDOW", "STEP_FIELDS",
    "EPISODE_FIELDS", "nearest_obstacle",
    "DatasetError", "DatasetNotFoundError", "DatasetConfig", "GenerationReport", "generate",
    "shard_path", "code_version", "read_card", "load_dataset", "load_datasets", "iterate_sequences",
    "add_generate_arguments",
    "run_generate", "register", "main",
]

FORMAT = "hocbf.vehicle.dataset/1"   #: ``format`` entry of the card and of every shard
GENERATOR_VERSION = "1.0"            #: bumped whenever the generated content of a configuration changes
CARD_NAME = "card.json"
PRESENT_WINDOW = (-10.0, 60.0)       #: ``present`` needs ds in this window (m)
MASK_WINDOW = (-5.0, 40.0)           #: ``ds_mask`` needs ds in this window (m), as the reference loss
SIZES = {                            #: ``--size`` presets: (episodes, steps)
    "small": (32, 40),               # CI: 1280 frames, about a minute on one core
    "medium": (300, 80),             # the estimator experiment: 24 000 frames
    "paper": (2000, 200),            # the paper's scale: 400 000 frames (~19 GB of raw pixels)
}
_MIX_STREAM, _APPEARANCE_STREAM, _NOISE_STREAM = 1, 2, 3   # extra seed words of the per-episode generators
NOISE_CORRELATION = 0.9              #: AR(1) coefficient of the expert-action noise per step (about 1 s)


class _NoisyExpert:
    """The expert with AR(1) noise added to its applied controls; records the intended ones (``expert_u``)."""

    def __init__(self, expert, std, seed: int, episodes: np.ndarray):
        self._expert, self._std = expert, np.asarray(std, dtype=float)
        self._rngs = [np.random.default_rng([seed, int(e), _NOISE_STREAM]) for e in episodes]
        self._noise = np.zeros((len(episodes), 2))
        self.name, self.status_names = expert.name, expert.status_names

    @property
    def system(self):
        return self._expert.system

    def reset(self, scenarios) -> None:
        self._expert.reset(scenarios)

    def __call__(self, x, ctx, active):
        out = self._expert(x, ctx, active)
        for e in active:
            eps = self._rngs[e].standard_normal(2)
            self._noise[e] = NOISE_CORRELATION * self._noise[e] + np.sqrt(1 - NOISE_CORRELATION**2) * eps
        return out._replace(u=out.u + self._noise[active] * self._std,
                            extras={**out.extras, "expert_u": out.u.copy()})
_RENDER_CHUNK = 256                      # scenes per render call (bounds the float32 frame buffer)


class _Field(NamedTuple):
    dtype: str
    unit: str
    description: str


STEP_FIELDS: dict[str, _Field] = {
    "image": _Field("uint8", "-", "RGB camera image (H, W, 3); zeros where valid == 0"),
    "s": _Field("float32", "m", "arc length along the road"),
    "d": _Field("float32", "m", "lateral offset from the centreline, left positive"),
    "mu": _Field("float32", "rad", "heading relative to the road tangent, counter-clockwise positive"),
    "v": _Field("float32", "m/s", "speed"),
    "delta": _Field("float32", "rad", "steering angle"),
    "kappa": _Field("float32", "1/m", "road curvature at s"),
    "ds": _Field("float32", "m", "s_obs - s_ego of the nearest obstacle car by |ds|; NaN without obstacles"),
    "d_obs": _Field("float32", "m", "lateral offset of that car (not its disk centre); NaN without obstacles"),
    "present": _Field("uint8", "-", f"1 if an obstacle exists and ds in {list(PRESENT_WINDOW)} m"),
    "ds_mask": _Field("uint8", "-", f"1 if present and ds in {list(MASK_WINDOW)} m: ds, d_obs losses count"),
    "a": _Field("float32", "m/s^2", "layer-model acceleration over the step (mean of the expert's a)"),
    "omega": _Field("float32", "rad/s", "layer-model steering rate over the step (mean of the expert's omega)"),
    "jerk": _Field("float32", "m/s^3", "expert control: jerk over the step"),
    "steer_acc": _Field("float32", "rad/s^2", "expert control: steering acceleration over the step"),
    "expert_status": _Field("int8", "-", "0 solved, 1 solved by fallback, 2 failed (backup control), -1 ended"),
    "valid": _Field("uint8", "-", "1 while the episode runs, 0 after it ended early"),
}
EPISODE_FIELDS: dict[str, _Field] = {
    "episode": _Field("int64", "-", "episode index within the base seed"),
    "appearance_seed": _Field("int64", "-", "camera appearance seed (Scene.seed) of the episode"),
    "n_obstacles": _Field("int64", "-", "number of obstacle cars"),
    "end_step": _Field("int64", "-", "steps the episode ran (valid steps)"),
    "end_reason": _Field("int64", "-", "index into examples.vehicle.simulate.END_REASONS (steps, crash, off_lane)"),
    "obstacles": _Field("float32", "m", "obstacle cars (s, d), shape (M, 2); NaN where absent"),
}


class DatasetError(ValueError):
    """A dataset directory is corrupt, incomplete or was generated with other settings."""


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """There is no dataset (directory or ``card.json``) where one was expected."""


# ---------------------------------------------------------------------- configuration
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
        Road kind (see :class:`~examples.vehicle.scenarios.ScenarioConfig`).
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
        rad/s^2), an AR(1) process with correlation :data:`NOISE_CORRELATION` per 0.1 s step, seeded per
        episode (DART, Laskey et al. 2017). The car then leaves the expert's own path and the expert recovers,
        so the images cover the off-nominal poses a learned policy visits; the labels ``a``, ``omega`` stay the
        expert's *intended* controls. Default no noise.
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
        if isinstance(self.n_obstacles, tuple):
            out["n_obstacles"] = list(self.n_obstacles)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> DatasetConfig:
        data = dict(data)
        if isinstance(data.get("n_obstacles"), list):
            data["n_obstacles"] = tuple(data["n_obstacles"])
        for key in ("image_size", "action_noise"):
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
        body["generator_version"] = GENERATOR_VERSION
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]


class GenerationReport(NamedTuple):
    """What :func:`generate` did: the final card, the shards it wrote and those it found complete."""

    card: dict
    generated: list
    skipped: list
    wall_time: float


def shard_path(directory: str | os.PathLike, index: int) -> Path:
    """``DIR/shard-00000.npz`` for shard ``index``."""
    return Path(directory) / f"shard-{int(index):05d}.npz"


# ---------------------------------------------------------------------- one shard (runs in a worker)
_EXPERTS: dict = {}


def _expert(cfg: DatasetConfig):
    """The NMPC expert of this process for ``cfg`` (built once per process)."""
    key = (cfg.nmpc_solver, cfg.nmpc_compiled)
    if key not in _EXPERTS:
        from examples.vehicle.controllers import NMPCExpert

        _EXPERTS[key] = NMPCExpert(solver=cfg.nmpc_solver, compiled=cfg.nmpc_compiled)
    return _EXPERTS[key]


def _episode_seeds(cfg: DatasetConfig, episode: int) -> tuple[bool, int]:
    """Whether episode ``episode`` has obstacles, and its appearance seed; both from ``(seed, episode)``."""
    has = bool(np.random.default_rng([cfg.seed, episode, _MIX_STREAM]).random() < cfg.obstacle_fraction)
    appearance = int(np.random.SeedSequence([cfg.seed, episode, _APPEARANCE_STREAM]).generate_state(1)[0] >> 1)
    return has, appearance


def _scenarios(cfg: DatasetConfig, start: int, stop: int):
    """Scenarios of episodes ``[start, stop)`` as one batch (lane-only and obstacle episodes mixed)."""
    from examples.vehicle.scenarios import ScenarioBatch, ScenarioConfig, sample_scenarios

    hi = cfg.n_obstacles if isinstance(cfg.n_obstacles, int) else cfg.n_obstacles[1]
    with_obs = ScenarioConfig(n_obstacles=cfg.n_obstacles, n_disks=hi, road=cfg.road)
    lane_only = ScenarioConfig(n_obstacles=0, n_disks=hi, road=cfg.road)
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


def nearest_obstacle(s: np.ndarray, obstacles: np.ndarray, present: np.ndarray):
    """``ds`` (E, T) and ``d_obs`` (E, T) of the nearest present car by ``|s_obs - s|``; NaN without cars."""
    gap = obstacles[:, None, :, 0] - s[:, :, None]                       # (E, T, M)
    dist = np.where(present[:, None, :], np.abs(gap), np.inf)
    dist = np.where(np.isnan(dist), np.inf, dist)
    j = np.argmin(dist, axis=-1)
    ds = np.take_along_axis(gap, j[..., None], -1)[..., 0]
    d_obs = np.broadcast_to(obstacles[:, None, :, 1], gap.shape)
    d_obs = np.take_along_axis(d_obs, j[..., None], -1)[..., 0]
    none = ~np.isfinite(np.take_along_axis(dist, j[..., None], -1)[..., 0])
    return np.where(none, np.nan, ds), np.where(none, np.nan, d_obs)


def _render(cfg: DatasetConfig, scen, states: np.ndarray, valid: np.ndarray, appearance: np.ndarray) -> np.ndarray:
    """Camera images (E, T, H, W, 3) uint8 of the valid steps; zeros elsewhere."""
    from examples.vehicle.camera import Camera, CameraConfig, Scene
    from examples.vehicle.render import Randomization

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


def _generate_shard(cfg: DatasetConfig, index: int) -> tuple[int, dict, dict]:
    """Simulate and render shard ``index``: ``(index, arrays, timings)``; deterministic in ``(cfg, index)``."""
    from examples.vehicle.simulate import DT, simulate

    start, stop = cfg.shard_range(index)
    t0 = time.perf_counter()
    scen, appearance = _scenarios(cfg, start, stop)
    expert = _expert(cfg)
    if any(cfg.action_noise):
        expert = _NoisyExpert(expert, cfg.action_noise, cfg.seed, np.arange(start, stop))
    traj = simulate(scen, expert, steps=cfg.steps)
    t1 = time.perf_counter()
    E, T = len(scen), cfg.steps
    x = traj.states                                                         # (E, T+1, 7), NaN after the end
    valid = np.arange(T)[None, :] < traj.end_step[:, None]
    s = np.where(valid, x[:, :T, 0], 0.0)
    ds, d_obs = nearest_obstacle(s, scen.obstacles, scen.present)
    present = valid & (ds >= PRESENT_WINDOW[0]) & (ds <= PRESENT_WINDOW[1])     # NaN compares False
    out = {
        "s": x[:, :T, 0], "d": x[:, :T, 1], "mu": x[:, :T, 2], "v": x[:, :T, 3], "delta": x[:, :T, 4],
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
    arrays["image"] = _render(cfg, scen, np.nan_to_num(x), valid, appearance)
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


_CODE_MODULES = ("camera", "render", "road", "scenarios", "simulate", "controllers", "nmpc", "model", "dataset")


def code_version() -> str:
    """Hash of the vehicle modules that determine a shard's content (recorded in the card and every shard).

    Shards of one dataset written by different code are reported when generation resumes.
    """
    h = hashlib.sha256()
    for name in _CODE_MODULES:
        h.update((Path(__file__).parent / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def _shard_task(cfg_dict: dict, index: int) -> tuple[int, dict, dict]:
    """Picklable worker entry point (local processes and Ray)."""
    _worker_init()
    return _generate_shard(DatasetConfig.from_dict(cfg_dict), index)


def _worker_init() -> None:
    """Worker processes render on one OpenCV thread (the pool supplies the parallelism)."""
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(1)


# ---------------------------------------------------------------------- executors
def _run_inline(cfg: DatasetConfig, pending: list[int]) -> Iterator:
    for i in pending:
        yield _generate_shard(cfg, i)


def _run_local(cfg: DatasetConfig, pending: list[int], workers: int) -> Iterator:
    from concurrent.futures import as_completed

    from examples.vehicle.pool import process_pool

    if not pending:
        return
    pool = process_pool(min(workers, len(pending)))
    try:
        futures = [pool.submit(_shard_task, cfg.to_dict(), i) for i in pending]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _repo_root() -> str:
    return str(Path(__file__).resolve().parents[2])


def _run_ray(cfg: DatasetConfig, pending: list[int], workers: int, address: str | None) -> Iterator:
    try:
        import ray
    except ImportError:
        raise ImportError("--executor ray needs Ray: pip install 'ray[default]'") from None
    if not pending:
        return
    started = False
    if not ray.is_initialized():
        path = os.pathsep.join(p for p in (_repo_root(), os.environ.get("PYTHONPATH", "")) if p)
        kwargs = {"runtime_env": {"env_vars": {"PYTHONPATH": path}}, "include_dashboard": False,
                  "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=workers, object_store_memory=max(256 << 20, 2 * _shard_bytes(cfg)))
        ray.init(address=address, **kwargs)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(_shard_task)
        refs = [task.remote(cfg.to_dict(), i) for i in pending]
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def _shard_bytes(cfg: DatasetConfig) -> int:
    H, W = cfg.image_size
    return cfg.shard_episodes * cfg.steps * (H * W * 3 + 4 * len(STEP_FIELDS))


# ---------------------------------------------------------------------- files
def _atomic_write(path: Path, write: Callable) -> None:
    """Write ``path`` through ``write(file)`` into a temporary file beside it, fsync, then rename over it."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())                  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):               # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_shard(path: Path, arrays: dict, compress: bool) -> None:
    save = np.savez_compressed if compress else np.savez
    _atomic_write(path, lambda f: save(f, **arrays))


def _write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=1, sort_keys=False, allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text.encode()))


@contextlib.contextmanager
def _lock(directory: Path):
    """An exclusive advisory lock on ``DIR/.lock`` (released when the process ends, even if killed)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(directory / ".lock", "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DatasetError(f"another generator is writing {directory}; wait for it or use another --out") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _shard_meta(path: Path) -> dict:
    """The ``_meta`` entry of a shard file; raises DatasetError if the file is not a readable shard."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["_meta"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise DatasetError(f"{path} is not a readable dataset shard ({type(exc).__name__}: {exc}); delete it "
                           "and re-run generate with the same arguments to regenerate it") from None
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{path} has format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


# ---------------------------------------------------------------------- card
def _finite_range(x: np.ndarray) -> list | None:
    x = x[np.isfinite(x)] if x.dtype.kind == "f" else x.ravel()
    return [x.min().item(), x.max().item()] if x.size else None


def _summary(arrays: dict, path: Path, index: int, episodes: tuple[int, int], timings: dict | None) -> dict:
    """Per-shard card entry: episode range, counts, ranges of every field over the valid steps, checksum."""
    valid = arrays["valid"].astype(bool)
    ranges = {k: _finite_range(np.asarray(arrays[k])[valid]) for k in STEP_FIELDS if k != "image"}
    ranges["image"] = _finite_range(arrays["image"][valid]) if valid.any() else None
    ranges.update({k: _finite_range(np.asarray(arrays[k])) for k in EPISODE_FIELDS})
    status = arrays["expert_status"][valid]
    end = arrays["end_reason"]
    counts = {
        "episodes": int(valid.shape[0]), "images": int(valid.sum()),
        "episodes_with_obstacles": int((arrays["n_obstacles"] > 0).sum()),
        "present_steps": int(arrays["present"].sum()), "ds_mask_steps": int(arrays["ds_mask"].sum()),
        "crashes": int((end == 1).sum()), "off_lane": int((end == 2).sum()),
        "expert_fallback_steps": int((status == 1).sum()), "expert_failed_steps": int((status == 2).sum()),
    }
    entry = {"file": path.name, "index": index, "episodes": list(episodes), "counts": counts, "ranges": ranges,
             "bytes": path.stat().st_size, "sha256": _sha256(path)}
    if timings:
        entry["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
    return entry


def _merge_ranges(entries: list[dict]) -> dict:
    out: dict = {}
    for e in entries:
        for k, r in e["ranges"].items():
            if r is None:
                out.setdefault(k, None)
            elif out.get(k) is None:
                out[k] = list(r)
            else:
                out[k] = [min(out[k][0], r[0]), max(out[k][1], r[1])]
    return out


def _card(cfg: DatasetConfig, entries: dict, runs: list, created: str) -> dict:
    from examples.vehicle.camera import CameraConfig
    from examples.vehicle.render import Randomization
    from examples.vehicle.simulate import DT, END_REASONS

    done = [entries[i] for i in sorted(entries)]
    counts = {k: sum(e["counts"][k] for e in done) for k in (done[0]["counts"] if done else [])}
    counts.update(shards_complete=len(done), shards_total=cfg.n_shards, episodes_total=cfg.episodes,
                  steps_per_episode=cfg.steps, frames_stored=sum(e["counts"]["episodes"] for e in done) * cfg.steps)
    rand = Randomization() if cfg.randomize else Randomization.none()
    return {
        "format": FORMAT,
        "generator_version": GENERATOR_VERSION,
        "complete": len(done) == cfg.n_shards,
        "created": created,
        "updated": utc_timestamp(),
        "config": cfg.to_dict(),
        "config_key": cfg.key,
        "code_version": code_version(),
        "dt_s": DT,
        "end_reasons": list(END_REASONS),
        "seeds": {
            "base": cfg.seed,
            "scenario": "episode i: numpy.random.default_rng([seed, i]) (examples.vehicle.scenarios)",
            "obstacle_mix": f"episode i has obstacles iff default_rng([seed, i, {_MIX_STREAM}]).random() < "
                            "obstacle_fraction",
            "appearance": f"episode i: SeedSequence([seed, i, {_APPEARANCE_STREAM}]).generate_state(1)[0] >> 1",
        },
        "camera": _jsonable(dataclasses.asdict(CameraConfig(image_size=cfg.image_size))),
        "randomization": _jsonable(dataclasses.asdict(rand)),
        "windows_m": {"present": list(PRESENT_WINDOW), "ds_mask": list(MASK_WINDOW)},
        "fields": {
            **{k: {"per": "step", "shape": ["E", "T", "H", "W", 3] if k == "image" else ["E", "T"],
                   "dtype": f.dtype, "unit": f.unit, "description": f.description} for k, f in STEP_FIELDS.items()},
            **{k: {"per": "episode", "shape": ["E", "M", 2] if k == "obstacles" else ["E"], "dtype": f.dtype,
                   "unit": f.unit, "description": f.description} for k, f in EPISODE_FIELDS.items()},
        },
        "counts": counts,
        "ranges": _merge_ranges(done),
        "shards": done,
        "runs": runs,
    }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_jsonable(v) for v in obj]
    return obj


def read_card(directory: str | os.PathLike) -> dict:
    """The dataset card ``DIR/card.json``.

    Raises
    ------
    DatasetNotFoundError
        If ``directory`` or its card does not exist.
    DatasetError
        If the card is not valid JSON or not a card of this format.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetNotFoundError(f"no dataset at {directory}: the directory does not exist; create one with "
                                   f"`python -m examples.vehicle generate --out {directory}`")
    path = directory / CARD_NAME
    if not path.is_file():
        raise DatasetNotFoundError(f"{directory} has no {CARD_NAME}: it is not a dataset (or generation never "
                                   f"finished a shard); run `python -m examples.vehicle generate --out {directory}`")
    card, problem = _parse_card(path)
    if problem is not None:
        raise DatasetError(f"{path} is corrupt ({problem}); re-run generate with the same arguments: it rebuilds "
                           f"{CARD_NAME} from the shard files")
    if card.get("format") != FORMAT:
        raise DatasetError(f"{path} has format {card.get('format')!r}, expected {FORMAT!r}")
    return card


def _parse_card(path: Path) -> tuple[dict | None, str | None]:
    """``(card, None)``, or ``(None, what is wrong)`` if ``path`` is not a JSON object with well-formed shard
    entries (a truncated or hand-edited card)."""
    try:
        card = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"not valid JSON: {exc}"
    if not isinstance(card, dict):
        return None, f"a JSON {type(card).__name__}, not an object"
    shards = card.get("shards", [])
    entry = ("index", "episodes", "file", "counts", "ranges", "sha256")
    if not isinstance(shards, list) or not all(isinstance(e, dict) and all(k in e for k in entry) for e in shards):
        return None, f"'shards' is not a list of entries with {list(entry)}"
    return card, None


# ---------------------------------------------------------------------- generation
def generate(out: str | os.PathLike, config: DatasetConfig | None = None, *, workers: int = 1,
             executor: str = "local", ray_address: str | None = None, progress: bool = False,
             on_shard: Callable[[int, Path], None] | None = None, command: str | None = None) -> GenerationReport:
    """Generate (or resume, or extend) the dataset ``config`` in directory ``out``.

    Parameters
    ----------
    out : path
        Dataset directory (created if needed).
    config : DatasetConfig, optional
        What to generate; default :class:`DatasetConfig()` (the ``small`` size).
    workers : int
        Parallel shard generators (>= 1); ``1`` with the local executor runs in this process. The content does
        not depend on it.
    executor : {"local", "ray"}
        ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` (spawn context); ``ray``: Ray tasks, on a
        fresh local Ray instance with ``workers`` CPUs, or on the cluster at ``ray_address`` (which must import
        this repository: install it there or keep it at the same path).
    ray_address : str, optional
        ``ray.init`` address (e.g. ``"auto"``); default start a local instance.
    progress : bool
        tqdm progress bar over episodes.
    on_shard : callable(index, path), optional
        Called after each shard and the card are written.
    command : str, optional
        Command line recorded in the card's ``runs`` with the machine, code and versions (default this
        process's command line).

    Returns
    -------
    GenerationReport

    Raises
    ------
    DatasetError
        If ``out`` holds a dataset generated with other settings (any setting but ``episodes``).
    """
    config = DatasetConfig() if config is None else config
    if not isinstance(config, DatasetConfig):
        raise TypeError(f"config must be a DatasetConfig, got {type(config).__name__}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if executor not in ("local", "ray"):
        raise ValueError(f"executor must be 'local' or 'ray', got {executor!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with _lock(out):
        for tmp in out.glob(".*.tmp"):                              # partial writes of an interrupted run
            tmp.unlink()
        old = _previous_card(out, config)
        entries = {e["index"]: e for e in (old or {}).get("shards", []) if e["index"] < config.n_shards}
        entries = {i: e for i, e in entries.items() if e["episodes"] == list(config.shard_range(i))}
        skipped = []
        for i in range(config.n_shards):
            if _shard_complete(out, config, i):
                if i not in entries:                                  # written, but the card never saw it
                    with np.load(shard_path(out, i), allow_pickle=False) as z:
                        arrays = {k: z[k] for k in z.files}
                    entries[i] = _summary(arrays, shard_path(out, i), i, config.shard_range(i), None)
                skipped.append(i)
            else:
                entries.pop(i, None)
        pending = [i for i in range(config.n_shards) if i not in entries]
        created = (old or {}).get("created", utc_timestamp())
        runs = list((old or {}).get("runs", []))
        info = run_info(command, packages=("casadi", "numpy", "cv2"))
        run = {"started": utc_timestamp(), **{k: info[k] for k in ("command", "machine", "git", "versions")},
               "executor": executor, "workers": int(workers),
               "shards_generated": 0, "images_generated": 0, "wall_s": 0.0, "images_per_s": None}
        runs.append(run)
        _write_json(out / CARD_NAME, _card(config, entries, runs, created))
        if executor == "ray":
            results = _run_ray(config, pending, int(workers), ray_address)
        elif workers == 1:
            results = _run_inline(config, pending)
        else:
            results = _run_local(config, pending, int(workers))
        bar = None
        if progress and pending:
            from tqdm.auto import tqdm

            bar = tqdm(total=sum(np.diff(config.shard_range(i))[0] for i in pending), desc="generate", unit="ep")
        generated = []
        try:
            for index, arrays, timings in results:
                path = shard_path(out, index)
                _write_shard(path, arrays, config.compress)
                entries[index] = _summary(arrays, path, index, config.shard_range(index), timings)
                generated.append(index)
                wall = time.perf_counter() - start
                run.update(shards_generated=len(generated), wall_s=round(wall, 2),
                           images_generated=run["images_generated"] + entries[index]["counts"]["images"])
                run["images_per_s"] = round(run["images_generated"] / max(wall, 1e-9), 2)
                card = _card(config, entries, runs, created)
                _write_json(out / CARD_NAME, card)
                if bar is not None:
                    bar.update(entries[index]["counts"]["episodes"])
                    bar.set_postfix(images_per_s=run["images_per_s"])
                if on_shard is not None:
                    on_shard(index, path)
        finally:
            if bar is not None:
                bar.close()
            close = getattr(results, "close", None)
            if close is not None:
                close()
        run["finished"] = utc_timestamp()
        card = _card(config, entries, runs, created)
        _write_json(out / CARD_NAME, card)
    return GenerationReport(card, generated, skipped, time.perf_counter() - start)


def _previous_card(out: Path, config: DatasetConfig) -> dict | None:
    """The card already in ``out`` (None if there is none or it is corrupt: it is then rebuilt from the shards);
    raises if it was made with other settings."""
    path = out / CARD_NAME
    if not path.exists():
        if any(out.glob("shard-*.npz")):
            warnings.warn(f"{out} has shards but no {CARD_NAME}; shards that match the settings are reused",
                          RuntimeWarning, stacklevel=3)
        return None
    problem = _parse_card(path)[1]
    if problem is not None:
        warnings.warn(f"{path} is corrupt ({problem}); rebuilding it from the shard files (shards that match the "
                      "settings are reused; the record of earlier runs is lost)", RuntimeWarning, stacklevel=3)
        return None
    card = read_card(out)
    if card.get("config_key") != config.key:
        theirs = card.get("config", {})
        mine = config.to_dict()
        diff = {k: (theirs.get(k), mine[k]) for k in mine if k not in ("episodes", "compress")
                and theirs.get(k) != mine[k]}
        if not diff and card.get("generator_version") != GENERATOR_VERSION:
            diff = {"generator_version": (card.get("generator_version"), GENERATOR_VERSION)}
        text = ", ".join(f"{k}={a!r} there but {b!r} asked" for k, a, b in ((k, *v) for k, v in diff.items()))
        raise DatasetError(f"{out} holds a dataset generated with other settings ({text}); re-run with the same "
                           "settings to resume or extend it, or choose another --out")
    return card


def _shard_complete(out: Path, config: DatasetConfig, index: int) -> bool:
    path = shard_path(out, index)
    if not path.exists():
        return False
    try:
        meta = _shard_meta(path)
    except DatasetError as exc:
        warnings.warn(f"regenerating shard {index}: {exc}", RuntimeWarning, stacklevel=3)
        return False
    ok = meta.get("key") == config.key and meta.get("episodes") == list(config.shard_range(index))
    if ok and meta.get("code_version") != code_version():
        warnings.warn(f"{path.name} was written by other code (code_version {meta.get('code_version')} vs "
                      f"{code_version()}): reused, but its images or labels may differ from new shards; delete the "
                      "shards to regenerate them all with this code", RuntimeWarning, stacklevel=3)
    return ok


# ---------------------------------------------------------------------- loading
def load_dataset(directory: str | os.PathLike, fields: Sequence[str] | None = None, *,
                 shards: Sequence[int] | None = None, verify: bool = False) -> dict[str, np.ndarray]:
    """Read a dataset (its complete shards) into memory.

    Parameters
    ----------
    directory : path
        A directory written by :func:`generate`.
    fields : sequence of str, optional
        Fields to read (see :data:`STEP_FIELDS`, :data:`EPISODE_FIELDS`); default all. Leaving out ``"image"``
        reads a few kB per episode instead of ``T H W 3`` bytes.
    shards : sequence of int, optional
        Shard indices to read; default every complete shard in the card.
    verify : bool
        Check each shard's SHA-256 against the card.

    Returns
    -------
    dict of str -> ndarray
        Step fields (E, T) (``image`` (E, T, H, W, 3)), episode fields (E,) (``obstacles`` (E, M, 2)); the units
        and dtypes of the module table.

    Raises
    ------
    DatasetNotFoundError
        No directory or no card.
    DatasetError
        No complete shard, a listed shard missing or corrupt, a checksum or shape mismatch, an unknown field.
    """
    card = read_card(directory)
    directory = Path(directory)
    known = {**STEP_FIELDS, **EPISODE_FIELDS}
    names = list(known) if fields is None else list(fields)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise DatasetError(f"fields has unknown name(s) {unknown}; known: {list(known)}")
    entries = {e["index"]: e for e in card.get("shards", [])}
    if not entries:
        raise DatasetError(f"{directory} has no complete shard yet; run generate (it resumes) first")
    if shards is None:
        chosen = sorted(entries)
    else:
        chosen = [int(i) for i in shards]
        missing = [i for i in chosen if i not in entries]
        if missing:
            raise DatasetError(f"shards {missing} are not complete shards of {directory} (have {sorted(entries)})")
    T = int(card["config"]["steps"])
    parts: dict[str, list] = {n: [] for n in names}
    for i in chosen:
        entry = entries[i]
        path = directory / entry["file"]
        if not path.is_file():
            raise DatasetError(f"{path} is listed in {CARD_NAME} but missing; re-run generate with the same "
                               "arguments to regenerate it")
        if verify and _sha256(path) != entry["sha256"]:
            raise DatasetError(f"{path} does not match its checksum in {CARD_NAME} (corrupt or replaced); delete "
                               "it and re-run generate to regenerate it")
        E = entry["episodes"][1] - entry["episodes"][0]
        try:
            with np.load(path, allow_pickle=False) as z:
                for n in names:
                    arr = z[n]
                    lead = (E, T) if n in STEP_FIELDS else (E,)
                    if arr.shape[: len(lead)] != lead:
                        raise DatasetError(f"{path}: field {n!r} has shape {arr.shape}, expected leading {lead}")
                    parts[n].append(arr)
        except DatasetError:
            raise
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{path} is corrupt ({type(exc).__name__}: {exc}); delete it and re-run generate "
                               "with the same arguments to regenerate it") from None
    return {n: np.concatenate(v) for n, v in parts.items()}


def load_datasets(directories: Sequence[str | os.PathLike], fields: Sequence[str] | None = None) -> dict:
    """Several datasets (e.g. a clean and a noise-injected one) as one: episodes concatenated in order.

    Every dataset must have the same steps per episode, image size and obstacle slots (the shapes of each field
    past the episode axis); raises :class:`DatasetError` naming the first that differs.
    """
    parts = [load_dataset(d, fields) for d in directories]
    if not parts:
        raise ValueError("directories is empty")
    first = parts[0]
    for d, part in zip(directories[1:], parts[1:]):
        for k in first:
            if k not in part or part[k].shape[1:] != first[k].shape[1:]:
                got = part[k].shape[1:] if k in part else "missing"
                raise DatasetError(f"{d}: field {k!r} has per-episode shape {got}, the first dataset "
                                   f"{directories[0]} has {first[k].shape[1:]}")
    return {k: np.concatenate([p[k] for p in parts]) for k in first}


def iterate_sequences(data: dict | str | os.PathLike, batch_size: int = 8, seq_len: int | None = None, *,
                      fields: Sequence[str] | None = None, episodes: Sequence[int] | np.ndarray | None = None,
                      shuffle: bool = True, seed: int = 0, drop_last: bool = False, fill_nan: float | None = 0.0,
                      as_torch: bool = True) -> Iterator[tuple]:
    """Batches of episode sequences for a recurrent model: one pass over ``episodes``.

    Parameters
    ----------
    data : dict or path
        Output of :func:`load_dataset`, or a dataset directory (then loaded).
    batch_size : int
        Sequences per batch ``B``.
    seq_len : int, optional
        Length ``T'`` of a random crop from each episode (start uniform so that the crop lies within the valid
        steps where the episode is long enough); default the whole episode.
    fields : sequence of str, optional
        Step fields to return besides the images; default all scalar step fields.
    episodes : sequence of int, optional
        Rows of ``data`` to draw from (e.g. the training split); default all.
    shuffle, seed : bool, int
        Shuffle episode order and crops with ``numpy.random.default_rng(seed)``; use a new seed per epoch.
    drop_last : bool
        Drop a last batch smaller than ``batch_size``.
    fill_nan : float or None
        Replace NaN (steps after the end, ``ds``/``d_obs`` without obstacles) by this value; ``None`` keeps NaN.
        Mask losses with ``valid`` and ``ds_mask``.
    as_torch : bool
        Yield torch tensors (images uint8 (B, T', H, W, 3), fields float32 (B, T')) instead of NumPy arrays.

    Yields
    ------
    images : (B, T', H, W, 3) uint8
    fields : dict of str -> (B, T') float32
    """
    if not isinstance(data, dict):
        data = load_dataset(data)
    if "image" not in data or "valid" not in data:
        raise DatasetError("data must contain 'image' and 'valid' (load them with load_dataset)")
    names = [k for k in STEP_FIELDS if k != "image" and k in data] if fields is None else list(fields)
    missing = [n for n in names if n not in data or n == "image"]
    if missing:
        raise DatasetError(f"fields {missing} are not scalar step fields of data (have {sorted(data)})")
    E, T = data["valid"].shape
    rows = np.arange(E) if episodes is None else np.asarray(episodes, dtype=np.int64)
    if rows.size and (rows.min() < 0 or rows.max() >= E):
        raise IndexError(f"episodes must lie in [0, {E}), got range [{rows.min()}, {rows.max()}]")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    L = T if seq_len is None else int(seq_len)
    if not 1 <= L <= T:
        raise ValueError(f"seq_len must lie in [1, {T}] (the episode length), got {seq_len}")
    rng = np.random.default_rng(seed)
    order = rng.permutation(rows) if shuffle else rows
    n_valid = data["valid"].sum(axis=1)
    for k in range(0, order.size, int(batch_size)):
        idx = order[k: k + int(batch_size)]
        if drop_last and idx.size < batch_size:
            return
        top = np.maximum(np.minimum(n_valid[idx], T) - L, 0)
        starts = rng.integers(0, top + 1) if shuffle else np.zeros(idx.size, dtype=np.int64)
        steps = starts[:, None] + np.arange(L)[None, :]
        images = data["image"][idx[:, None], steps]
        out = {}
        for n in names:
            v = data[n][idx[:, None], steps].astype(np.float32)
            out[n] = v if fill_nan is None else np.nan_to_num(v, nan=fill_nan)
        if as_torch:
            import torch

            images = torch.from_numpy(np.ascontiguousarray(images))
            out = {n: torch.from_numpy(v) for n, v in out.items()}
        yield images, out


# ---------------------------------------------------------------------- command line
GENERATE_HELP = "Generate the NMPC-expert camera dataset (sharded, resumable)."


def add_generate_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of the ``generate`` command."""
    from examples.vehicle.cli import integer, obstacle_range, output_dir, real

    p.add_argument("--out", type=output_dir, required=True, help="dataset directory (resumes if it exists)")
    p.add_argument("--size", choices=sorted(SIZES), default="small",
                   help="preset episodes x steps: " + ", ".join(f"{k} {e}x{t}" for k, (e, t) in SIZES.items()))
    p.add_argument("--episodes", type=integer(1), default=None, help="number of episodes (overrides --size)")
    p.add_argument("--steps", type=integer(1), default=None, help="steps per episode, 0.1 s each (overrides --size)")
    p.add_argument("--seed", type=integer(0), default=0, help="base seed (default 0)")
    p.add_argument("--workers", type=integer(1), default=1, help="parallel shard generators (default 1)")
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local instance)")
    p.add_argument("--shard-episodes", type=integer(1), default=16, help="episodes per shard (default 16)")
    p.add_argument("--obstacle-fraction", type=real(0.0, 1.0, open_high=False), default=0.75,
                   help="fraction of episodes with obstacles; the rest are lane following only (default 0.75)")
    p.add_argument("--obstacles", type=obstacle_range(1), default=1, help="cars per obstacle episode: N or LOW-HIGH")
    p.add_argument("--road", choices=("random", "straight", "s_bend", "mixed"), default="mixed")
    p.add_argument("--image-size", type=integer(4), nargs=2, default=(80, 200), metavar=("H", "W"))
    p.add_argument("--no-randomization", action="store_true", help="nominal images (no domain randomisation)")
    p.add_argument("--nmpc-solver", choices=("fatrop", "ipopt"), default="fatrop")
    p.add_argument("--nmpc-compiled", action="store_true", help="run the NMPC as compiled C (needs a C compiler)")
    p.add_argument("--no-compress", action="store_true", help="store shards uncompressed")
    p.add_argument("--action-noise", type=real(0.0), nargs=2, default=(0.0, 0.0), metavar=("JERK", "STEER_ACC"),
                   help="std of AR(1) noise on the expert's applied controls (DART; labels stay the expert's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_generate(args: argparse.Namespace) -> int:
    """Run the ``generate`` command; prints a summary line, returns 0."""
    episodes, steps = SIZES[args.size]
    cfg = DatasetConfig(
        episodes=args.episodes if args.episodes is not None else episodes,
        steps=args.steps if args.steps is not None else steps, seed=args.seed,
        shard_episodes=args.shard_episodes, obstacle_fraction=args.obstacle_fraction,
        n_obstacles=args.obstacles, road=args.road, image_size=tuple(args.image_size),
        randomize=not args.no_randomization, nmpc_solver=args.nmpc_solver, nmpc_compiled=args.nmpc_compiled,
        compress=not args.no_compress, action_noise=tuple(args.action_noise))
    report = generate(args.out, cfg, workers=args.workers, executor=args.executor, ray_address=args.ray_address,
                      progress=not args.no_progress, command=getattr(args, "_command", None))
    c = report.card["counts"]
    run = report.card["runs"][-1]
    print(f"{args.out}: {c['shards_complete']}/{c['shards_total']} shards, {c['episodes']} episodes, "
          f"{c['images']} images; this run wrote {len(report.generated)} shards ({run['images_generated']} images, "
          f"{run['images_per_s']} images/s) and skipped {len(report.skipped)}", file=sys.stderr)
    return 0


def register(command: Callable) -> None:
    """Register ``generate`` and ``train-estimator`` with the vehicle CLI's ``command(name, help, add, run, check)``."""
    from examples.vehicle import estimator_training as et

    command("generate", GENERATE_HELP, add_generate_arguments, run_generate)
    command("train-estimator", et.TRAIN_HELP, et.add_train_arguments, et.run_train, et.check_train_arguments)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m examples.vehicle.dataset {generate,train-estimator} ...`` (same as the vehicle CLI commands)."""
    from examples.vehicle import cli

    return cli.main(argv, names=("generate", "train-estimator"), prog="python -m examples.vehicle.dataset")


def _register_with_vehicle_cli() -> None:
    """``python -m examples.vehicle`` imports this module as a plugin (``cli.PLUGINS``): add our commands."""
    from examples.vehicle import cli

    if "generate" not in cli.COMMANDS:
        register(cli.command)


_register_with_vehicle_cli()

if __name__ == "__main__":
    raise SystemExit(main())
