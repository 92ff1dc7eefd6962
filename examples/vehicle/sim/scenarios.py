"""Seeded random driving scenarios (paper Sec. V-C protocol) and the disks the CBFs see.

A scenario is a road, an ego start ``(s, d, mu, v, delta)`` and 0..M static obstacle cars. The paper's protocol:
the ego starts at about 6 m/s at a random pose on the road; an obstacle car stands 15-25 m ahead with a lateral
offset of +-[1, 1.5] m. Further obstacles (``n_obstacles > 1``) follow at random spacings.

The unknown number of obstacles (paper Sec. IV-B, the "cover" figure) is handled by a fixed number ``N`` of disk
HOCBFs: at every step the present obstacles are sorted by their distance along the road, the nearest ``N`` fill the
slots, and every empty slot gets a *parked* disk off the road that moves along with the ego (its ``s`` is the ego's
``s``), so it only acts as a (far, inactive) lane-keeping constraint.

Episode ``i`` of ``sample_scenarios(n, seed)`` depends only on ``(seed, i)``, never on ``n``.

Example
-------
>>> batch = sample_scenarios(8, seed=0)
>>> disks = batch.disks(batch.x0[:, 0])           # (8, N) disk centres for the CBF rows
>>> disks.s.shape, batch.kappa(batch.x0[:, 0]).shape
((8, 1), (8,))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from examples.vehicle.constants import DISK_RADIUS, DISK_SHIFT, PARK_GAP
from examples.vehicle.model import disk_centre
from examples.vehicle.sim import road as rd

__all__ = [
    "EGO_SPEED", "AHEAD", "LATERAL", "SPACING", "ROAD_LENGTH", "KAPPA_MAX",
    "ScenarioConfig", "ScenarioBatch", "Disks", "sample_scenarios", "make_road",
]

EGO_SPEED = (5.5, 6.5)        #: initial ego speed range (m/s), "about 6 m/s"
EGO_LATERAL = (-1.0, 1.0)     #: initial lateral offset d range (m)
EGO_HEADING = (-0.1, 0.1)     #: initial heading relative to the road mu range (rad)
EGO_START = (5.0, 40.0)       #: initial arc length s range (m)
AHEAD = (15.0, 25.0)          #: first obstacle this far ahead of the ego (m)
LATERAL = (1.0, 1.5)          #: obstacle |d| range (m); the side (left/right) is random
SPACING = (35.0, 50.0)        #: arc-length gap between consecutive obstacles (m)
ROAD_LENGTH = 300.0           #: generated road length (m); roads continue as their end arcs beyond
KAPPA_MAX = 0.02              #: peak curvature of random roads (1/m), i.e. radius >= 50 m
_KAPPA_GRID = 0.5             #: grid step of the batched curvature table (m)

ROAD_KINDS = ("random", "straight", "s_bend", "mixed")


@dataclass(frozen=True)
class ScenarioConfig:
    """How scenarios are drawn.

    Parameters
    ----------
    n_obstacles : int or (int, int)
        Number of obstacle cars, or an inclusive range drawn uniformly per episode (paper: exactly 1).
    n_disks : int or None
        Number of disk HOCBF slots ``N``; default the maximum number of obstacles (at least 1).
    road : {"random", "straight", "s_bend", "mixed"} or callable
        Road per episode; a callable gets a ``numpy.random.Generator`` and returns a :class:`~road.Road`.
        ``"mixed"`` draws straight, S-bend or random roads with equal probability.
    kappa_max : float
        Peak curvature of random and S-bend roads (1/m).
    ahead, lateral, spacing : (float, float)
        Obstacle placement ranges (m), see the module constants.
    speed, ego_lateral, ego_heading, ego_start : (float, float)
        Ego start ranges (m/s, m, rad, m).
    """

    n_obstacles: int | tuple[int, int] = 1
    n_disks: int | None = None
    road: str | Callable = "random"
    kappa_max: float = KAPPA_MAX
    ahead: tuple[float, float] = AHEAD
    lateral: tuple[float, float] = LATERAL
    spacing: tuple[float, float] = SPACING
    speed: tuple[float, float] = EGO_SPEED
    ego_lateral: tuple[float, float] = EGO_LATERAL
    ego_heading: tuple[float, float] = EGO_HEADING
    ego_start: tuple[float, float] = EGO_START

    def __post_init__(self):
        lo, hi = self.obstacle_range
        if not 0 <= lo <= hi:
            raise ValueError(f"n_obstacles must be >= 0 (or a range 0 <= low <= high), got {self.n_obstacles}")
        if self.n_disks is not None and int(self.n_disks) < 1:
            raise ValueError(f"n_disks must be >= 1, got {self.n_disks}")
        if not callable(self.road) and self.road not in ROAD_KINDS:
            raise ValueError(f"road must be one of {ROAD_KINDS} or a callable(rng) -> Road, got {self.road!r}")
        for name in ("ahead", "lateral", "spacing", "speed", "ego_lateral", "ego_heading", "ego_start"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name} must be a range (low, high) with low <= high, got {(low, high)}")
        if self.lateral[0] < 0:
            raise ValueError(f"lateral is a range of |d| and must be >= 0, got {self.lateral}")

    @property
    def obstacle_range(self) -> tuple[int, int]:
        """Inclusive ``(min, max)`` number of obstacles."""
        n = self.n_obstacles
        return (int(n), int(n)) if np.isscalar(n) else (int(n[0]), int(n[1]))

    @property
    def slots(self) -> int:
        """Number of disk HOCBF slots ``N``."""
        return int(self.n_disks) if self.n_disks is not None else max(1, self.obstacle_range[1])


class Disks(NamedTuple):
    """The ``N`` disk slots the obstacle HOCBFs see, each array of shape (B, N).

    ``s``, ``d`` are disk centres (m) after the off-centre shift; ``moving`` marks parked disks (their ``s`` follows
    the ego); ``index`` is the obstacle behind each slot (-1 for parked ones).
    """

    s: np.ndarray
    d: np.ndarray
    moving: np.ndarray
    index: np.ndarray


@dataclass(frozen=True, eq=False)
class ScenarioBatch:
    """``B`` scenarios, stacked for lockstep simulation.

    Attributes
    ----------
    roads : tuple of Road, length B
    x0 : ndarray, shape (B, 5)
        Ego start ``(s, d, mu, v, delta)`` (m, m, rad, m/s, rad) for the layer model.
    obstacles : ndarray, shape (B, M, 2)
        Obstacle car centres ``(s, d)`` (m), sorted by ``s``; NaN where absent.
    present : ndarray of bool, shape (B, M)
    n_disks : int
        Disk slots ``N``.
    seed : int
    episode_ids : ndarray of int, shape (B,)
        Episode numbers within the seed (episode ``i`` depends only on ``(seed, i)``).
    """

    roads: tuple
    x0: np.ndarray
    obstacles: np.ndarray
    present: np.ndarray
    n_disks: int
    seed: int
    episode_ids: np.ndarray
    radius: float = DISK_RADIUS
    _table: tuple = field(default=(), repr=False)

    def __post_init__(self):
        B = len(self.roads)
        if self.x0.shape != (B, 5):
            raise ValueError(f"x0 must have shape ({B}, 5), got {self.x0.shape}")
        if self.obstacles.shape[:2] != self.present.shape or self.obstacles.shape[0] != B:
            raise ValueError(f"obstacles (B, M, 2) and present (B, M) disagree: {self.obstacles.shape}, "
                             f"{self.present.shape}")
        if not self._table:
            object.__setattr__(self, "_table", _kappa_table(self.roads))

    def __len__(self) -> int:
        return len(self.roads)

    @property
    def n_obstacles(self) -> np.ndarray:
        """Obstacles per episode, shape (B,)."""
        return self.present.sum(axis=1)

    @property
    def max_obstacles(self) -> int:
        """``M``, the obstacle array width."""
        return self.present.shape[1]

    def subset(self, index) -> ScenarioBatch:
        """The scenarios at ``index`` (int array or slice) as a new batch."""
        idx = np.arange(len(self))[index]
        grid, table, exact = self._table
        return ScenarioBatch(
            tuple(self.roads[i] for i in idx), self.x0[idx], self.obstacles[idx], self.present[idx],
            self.n_disks, self.seed, self.episode_ids[idx], self.radius, (grid, table[idx], exact),
        )

    # ------------------------------------------------------------------ road lookups
    def kappa(self, s) -> np.ndarray:
        """Curvature of each episode's road at arc length ``s`` (B,) or (B, K) (m) -> same shape (1/m)."""
        s = np.asarray(s, dtype=float)
        if s.shape[:1] != (len(self),):
            raise ValueError(f"s must have a leading batch dimension {len(self)}, got shape {s.shape}")
        grid, table, exact = self._table
        if not exact:
            return np.stack([road.kappa(si) for road, si in zip(self.roads, s)])
        flat = s.reshape(len(self), -1)
        pos = np.clip(flat / _KAPPA_GRID, 0.0, grid.size - 1.0)
        j = np.minimum(np.floor(pos).astype(np.int64), grid.size - 2)
        w = pos - j
        rows = np.arange(len(self))[:, None]
        out = (1.0 - w) * table[rows, j] + w * table[rows, j + 1]
        return out.reshape(s.shape)

    def obstacle_corners(self) -> np.ndarray:
        """World corners of the obstacle cars, shape (B, M, 4, 2) (m); NaN where absent."""
        out = np.full(self.obstacles.shape[:2] + (4, 2), np.nan)
        for b, road in enumerate(self.roads):
            m = self.present[b]
            if m.any():
                out[b, m] = road.car_corners(self.obstacles[b, m, 0], self.obstacles[b, m, 1], 0.0)
        return out

    # ------------------------------------------------------------------ disk slots
    def disks(self, s_ego, n_disks: int | None = None) -> Disks:
        """The ``N`` disk slots at ego arc lengths ``s_ego`` (B,) (m).

        Present obstacles are sorted by ``|s_obs - s_ego|`` (nearest first) and fill the first slots with their
        off-centre disks (centre ``d_obs + sign(d_obs) * 5 m``); the remaining slots hold parked disks at
        ``s = s_ego`` and ``d = +-(lane + PARK_GAP + r)`` (left for even slots, right for odd ones).
        """
        n = self.n_disks if n_disks is None else int(n_disks)
        s_ego = np.asarray(s_ego, dtype=float)
        if s_ego.shape != (len(self),):
            raise ValueError(f"s_ego must have shape ({len(self)},), got {s_ego.shape}")
        B, M = self.present.shape
        dist = np.where(self.present, np.abs(self.obstacles[..., 0] - s_ego[:, None]), np.inf)
        order = np.argsort(dist, axis=1, kind="stable")
        pad = max(0, n - M)
        order = np.concatenate([order, np.full((B, pad), -1)], axis=1)[:, :n]
        rows = np.arange(B)[:, None]
        safe = np.maximum(order, 0)
        real = (order >= 0) & np.where(order >= 0, self.present[rows, safe], False)
        obs = self.obstacles[rows, safe]
        lane = np.array([road.lane_half_width for road in self.roads])[:, None]
        park = lane + PARK_GAP + self.radius
        side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[None, :]
        s_c = np.where(real, obs[..., 0], s_ego[:, None])
        d_c = np.where(real, disk_centre(np.where(real, obs[..., 1], 1.0), DISK_SHIFT), side * park)
        return Disks(s_c, d_c, ~real, np.where(real, order, -1))


# ---------------------------------------------------------------------- sampling
def make_road(kind: str | Callable, rng: np.random.Generator, kappa_max: float = KAPPA_MAX) -> rd.Road:
    """One road of ``kind`` (see :class:`ScenarioConfig`), drawn with ``rng``."""
    if callable(kind):
        road = kind(rng)
        if not isinstance(road, rd.Road):
            raise TypeError(f"road callable must return a Road, got {type(road).__name__}")
        return road
    if kind == "mixed":
        kind = ROAD_KINDS[int(rng.integers(3))]
    if kind == "straight":
        return rd.straight(ROAD_LENGTH)
    if kind == "s_bend":
        sign = 1.0 if rng.random() < 0.5 else -1.0
        return rd.s_bend(sign * kappa_max * rng.uniform(0.5, 1.0), lead_in=40.0, arc_length=40.0,
                         transition=15.0, lead_out=ROAD_LENGTH - 180.0)
    if kind == "random":
        return rd.random_road(rng, length=ROAD_LENGTH, kappa_max=kappa_max)
    raise ValueError(f"unknown road kind {kind!r}; choose one of {ROAD_KINDS}")


def sample_scenarios(n: int, seed: int = 0, config: ScenarioConfig | None = None, start: int = 0) -> ScenarioBatch:
    """Draw ``n`` scenarios; episode ``start + i`` uses the generator ``default_rng([seed, start + i])``.

    Parameters
    ----------
    n : int
        Number of episodes, >= 1.
    seed : int
        Base seed, >= 0.
    config : ScenarioConfig, optional
    start : int
        First episode number (to extend or shard a run without changing earlier episodes).
    """
    config = config or ScenarioConfig()
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if int(seed) < 0 or int(start) < 0:
        raise ValueError(f"seed and start must be >= 0, got seed={seed}, start={start}")
    lo, hi = config.obstacle_range
    M = max(hi, 1)
    roads, x0 = [], np.zeros((n, 5))
    obstacles, present = np.full((n, M, 2), np.nan), np.zeros((n, M), dtype=bool)
    ids = np.arange(start, start + n)
    for i, ep in enumerate(ids):
        rng = np.random.default_rng([int(seed), int(ep)])
        roads.append(make_road(config.road, rng, config.kappa_max))
        s0 = rng.uniform(*config.ego_start)
        x0[i] = (s0, rng.uniform(*config.ego_lateral), rng.uniform(*config.ego_heading), rng.uniform(*config.speed),
                 0.0)
        k = int(rng.integers(lo, hi + 1))
        s_next = s0 + rng.uniform(*config.ahead)
        for j in range(k):
            side = 1.0 if rng.random() < 0.5 else -1.0
            obstacles[i, j] = (s_next, side * rng.uniform(*config.lateral))
            present[i, j] = True
            s_next += rng.uniform(*config.spacing)
    return ScenarioBatch(tuple(roads), x0, obstacles, present, config.slots, int(seed), ids)


def _kappa_table(roads) -> tuple[np.ndarray, np.ndarray, bool]:
    """Curvature of every road on one grid, and whether linear interpolation on it is exact."""
    length = max(road.length for road in roads)
    grid = np.arange(0.0, length + _KAPPA_GRID, _KAPPA_GRID)
    table = np.stack([road.kappa(grid) for road in roads])
    exact = True
    for road in roads:
        knots = road.profile.knots
        on_grid = np.abs(knots / _KAPPA_GRID - np.round(knots / _KAPPA_GRID)) < 1e-9
        if not on_grid.all() or road.length != length:
            exact = False
            break
    return grid, table, exact
