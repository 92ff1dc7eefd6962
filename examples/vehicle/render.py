"""Painter for the synthetic front camera: appearance randomisation and drawing with OpenCV.

Layers, back to front: sky gradient, distant tree line (world-anchored by azimuth), verge, verge patches,
asphalt, asphalt patches, lane markings, snow, then ground shadows (trees, cars, by sun direction), then
obstacle cars as shaded boxes sorted far to near (painter's algorithm; back faces culled; every polygon clipped
at the near plane), then fog, downsampling, colour jitter, noise and blur.

Everything random comes from the scene's ``seed`` (episode appearance) and ``frame`` (per-frame noise), through
``numpy.random.default_rng([seed, stream, ...])``; details on the ground are seeded per 50 m block of road, so
they stay put in the world while the ego drives past.

For speed, the world geometry of a chunk of frames is built with array operations over all of them (one
centreline evaluation per road), each frame's polygons are projected and clipped in one go, and what an episode
shares (appearance, sky, fog) is computed once; the arithmetic is that of drawing polygon by polygon, so the
images are the same to the bit.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import cv2
import numpy as np

from examples.vehicle.camera import CameraConfig, Scene, camera_rotation
from examples.vehicle.road import CAR_LENGTH, CAR_WIDTH, Road

__all__ = ["Randomization", "Appearance", "sample_appearance", "render_scene", "render_batch", "write_montage"]

_BLOCK = 50.0  # m of road per block of world-anchored details
_WEATHERS = ("clear", "overcast", "snow", "fog")
# random streams
_APPEARANCE, _FRAME, _VERGE, _ASPHALT, _SHADOW, _SNOW = range(6)


@dataclass(frozen=True)
class Randomization:
    """Domain-randomisation ranges (uniform in each ``(low, high)``; probabilities per episode).

    The colour-jitter defaults are the paper's training ranges. ``Randomization.none()`` gives nominal
    images: mid-range colours, clear weather, no jitter, noise, blur or shadows.

    Parameters
    ----------
    gamma, brightness, contrast, saturation : (float, float)
        Colour jitter factors, applied in this order to the image in ``[0, 1]``.
    height, pitch : (float, float)
        Camera height offset (m) and pitch offset (degrees) added to the configured mounting.
    noise_std : (float, float)
        Per-pixel Gaussian noise standard deviation (fraction of full scale), fresh each frame.
    blur_prob, blur_sigma : float, (float, float)
        Probability and Gaussian sigma (pixels) of blur.
    shadow_prob : float
        Probability of tree shadows across the road.
    weather : dict
        Probabilities of ``clear``, ``overcast``, ``snow`` (white verge, snow on the road, flakes, icy tint)
        and ``fog`` (distance haze).
    colours : bool
        Randomise sky, verge, asphalt, marking and car colours, marking styles and textures.
    """

    gamma: tuple[float, float] = (0.5, 1.5)
    brightness: tuple[float, float] = (0.5, 1.5)
    contrast: tuple[float, float] = (0.3, 1.7)
    saturation: tuple[float, float] = (0.5, 1.5)
    height: tuple[float, float] = (-0.15, 0.15)
    pitch: tuple[float, float] = (-1.5, 1.5)
    noise_std: tuple[float, float] = (0.0, 0.03)
    blur_prob: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.0)
    shadow_prob: float = 0.4
    weather: dict = field(default_factory=lambda: {"clear": 0.55, "overcast": 0.2, "snow": 0.15, "fog": 0.1})
    colours: bool = True

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                if len(v) != 2 or not (np.isfinite(v).all() and v[0] <= v[1]):
                    raise ValueError(f"{f.name} must be a (low, high) pair with low <= high; got {v!r}")
        for name in ("blur_prob", "shadow_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]; got {getattr(self, name)}")
        unknown = set(self.weather) - set(_WEATHERS)
        if unknown or not self.weather or min(self.weather.values()) < 0 or sum(self.weather.values()) <= 0:
            raise ValueError(f"weather must map some of {_WEATHERS} to non-negative weights; got {self.weather!r}")
        if self.gamma[0] <= 0:
            raise ValueError(f"gamma must be > 0; got {self.gamma!r}")

    @classmethod
    def none(cls) -> Randomization:
        """Nominal appearance, no randomisation at all."""
        one, zero = (1.0, 1.0), (0.0, 0.0)
        return cls(
            gamma=one, brightness=one, contrast=one, saturation=one, height=zero, pitch=zero, noise_std=zero,
            blur_prob=0.0, shadow_prob=0.0, weather={"clear": 1.0}, colours=False,
        )  # fmt: skip

    def __hash__(self):
        return hash(tuple((f.name, repr(getattr(self, f.name))) for f in fields(self)))


@dataclass(frozen=True, eq=False)
class Appearance:
    """Concrete appearance of one episode (sampled by :func:`sample_appearance`); colours RGB in ``[0, 1]``."""

    weather: str
    sky_top: np.ndarray
    sky_horizon: np.ndarray
    treeline: np.ndarray
    treeline_shape: np.ndarray  # (k, 3): amplitude (rad), harmonic, phase
    verge: np.ndarray
    verge_patch_contrast: float
    asphalt: np.ndarray
    asphalt_patch_contrast: float
    markings: tuple  # of (d, width, dash, gap, phase, rgb)
    car_palette: np.ndarray  # (8, 3)
    sun: np.ndarray  # unit vector towards the sun, world frame
    ambient: float
    shadow_strength: float
    tree_shadows: bool
    snow_cover: float
    fog_visibility: float  # m; inf when clear
    fog_colour: np.ndarray
    height: float  # m, offset
    pitch: float  # degrees, offset
    gamma: float
    brightness: float
    contrast: float
    saturation: float
    noise_std: float
    blur_sigma: float
    texture: float


def _u(rng, rng_range) -> float:
    lo, hi = rng_range
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def _hsv(h, s, v) -> np.ndarray:
    """HSV (h in degrees) -> RGB in [0, 1]."""
    px = np.array([[[h / 2.0, s * 255.0, v * 255.0]]], dtype=np.float32)
    return cv2.cvtColor(px.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(float) / 255.0


def sample_appearance(seed: int, road: Road, randomization: Randomization) -> Appearance:
    """The appearance of the episode with ``seed`` on ``road`` (deterministic).

    Parameters
    ----------
    seed : int
        Episode seed (non-negative).
    road : Road
        Supplies the lane and edge half-widths where markings are painted (m).
    randomization : Randomization
        Ranges to sample from.

    Returns
    -------
    Appearance
        Colours, marking styles, sun, weather, camera offsets and jitter factors of the episode.
    """
    r = randomization
    rng = np.random.default_rng([seed, _APPEARANCE])
    names = [w for w in _WEATHERS if w in r.weather]
    p = np.array([r.weather[w] for w in names], dtype=float)
    weather = names[int(rng.choice(len(names), p=p / p.sum()))]
    c = r.colours
    jit = (lambda lo, hi: float(rng.uniform(lo, hi))) if c else (lambda lo, hi: 0.5 * (lo + hi))
    snowy = weather == "snow"
    grey_sky = weather in ("overcast", "snow", "fog")
    if grey_sky:
        g = jit(0.6, 0.85)
        sky_top, sky_hor = np.array([g, g, g + 0.03]), np.array([g + 0.1, g + 0.1, g + 0.1])
    else:
        sky_top = _hsv(jit(200, 225), jit(0.35, 0.65), jit(0.7, 0.95))
        sky_hor = _hsv(jit(195, 215), jit(0.1, 0.25), jit(0.85, 1.0))
    if snowy:
        verge = np.full(3, jit(0.82, 0.95)) + np.array([-0.02, 0.0, 0.03])
        asphalt = np.full(3, jit(0.45, 0.62)) + np.array([-0.02, 0.0, 0.04])  # icy, light and bluish
        treeline = _hsv(jit(150, 200), jit(0.05, 0.2), jit(0.3, 0.5))
    else:
        verge = _hsv(jit(60, 115), jit(0.35, 0.7), jit(0.3, 0.6))  # grass, from yellowish to deep green
        if c and rng.random() < 0.2:
            verge = _hsv(jit(25, 45), jit(0.25, 0.5), jit(0.35, 0.6))  # dry / dirt verge
        asphalt = np.full(3, jit(0.22, 0.42)) + (rng.normal(0.0, 0.015, 3) if c else 0.0)
        treeline = _hsv(jit(90, 140), jit(0.3, 0.6), jit(0.15, 0.35))
    k = np.arange(1, 9)
    treeline_shape = np.column_stack(
        [
            (rng.uniform(0.005, 0.05, k.size) / k if c else np.full(k.size, 0.02) / k),
            k,
            (rng.uniform(0, 2 * np.pi, k.size) if c else np.zeros(k.size)),
        ]
    )
    white, yellow = np.array([0.92, 0.92, 0.9]), np.array([0.9, 0.75, 0.2])
    lane, edge = road.lane_half_width, road.edge_half_width
    if c:
        markings = []
        for side in (1.0, -1.0):
            style = rng.choice(["solid", "dashed", "none"], p=[0.5, 0.4, 0.1])
            if style != "none":
                colour = yellow if (side > 0 and rng.random() < 0.3) else white
                dash = (float(rng.uniform(2.0, 4.0)), float(rng.uniform(4.0, 8.0))) if style == "dashed" else (0, 0)
                markings.append((side * lane, float(rng.uniform(0.1, 0.2)), *dash, float(rng.uniform(0, 10)), colour))
            if rng.random() < 0.5 and edge - lane > 0.4:
                markings.append((side * (edge - 0.2), 0.12, 0.0, 0.0, 0.0, white))
    else:
        markings = [(lane, 0.15, 3.0, 6.0, 0.0, white), (-lane, 0.15, 0.0, 0.0, 0.0, white)]
    if snowy:
        markings = [(d, w, a, b, ph, 0.85 * col + 0.15 * asphalt) for (d, w, a, b, ph, col) in markings]
    palette = np.array([_hsv(rng.uniform(0, 360), rng.uniform(0.0, 0.9), rng.uniform(0.15, 0.95)) for _ in range(8)])
    if not c:
        palette = np.tile(np.array([0.7, 0.1, 0.1]), (8, 1))
    az = jit(0, 2 * np.pi)
    el = jit(math.radians(20), math.radians(70))
    sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    fog_vis = float(rng.uniform(40.0, 150.0)) if weather == "fog" else math.inf
    if weather == "snow" and c and rng.random() < 0.5:
        fog_vis = float(rng.uniform(80.0, 250.0))
    return Appearance(
        weather=weather,
        sky_top=sky_top,
        sky_horizon=sky_hor,
        treeline=treeline,
        treeline_shape=treeline_shape,
        verge=verge,
        verge_patch_contrast=(float(rng.uniform(0.01, 0.03) if snowy else rng.uniform(0.03, 0.12)) if c else 0.0),
        asphalt=asphalt,
        asphalt_patch_contrast=float(rng.uniform(0.0, 0.08)) if c else 0.0,
        markings=tuple(markings),
        car_palette=palette,
        sun=sun,
        ambient=0.75 if grey_sky else jit(0.35, 0.55),
        shadow_strength=0.15 if grey_sky else jit(0.35, 0.55),
        tree_shadows=bool(rng.random() < r.shadow_prob) and not grey_sky,
        snow_cover=jit(0.2, 0.6) if snowy else 0.0,
        fog_visibility=fog_vis,
        fog_colour=sky_hor.copy(),
        height=_u(rng, r.height),
        pitch=_u(rng, r.pitch),
        gamma=_u(rng, r.gamma),
        brightness=_u(rng, r.brightness),
        contrast=_u(rng, r.contrast),
        saturation=_u(rng, r.saturation),
        noise_std=_u(rng, r.noise_std),
        blur_sigma=_u(rng, r.blur_sigma) if rng.random() < r.blur_prob else 0.0,
        texture=float(rng.uniform(0.0, 0.05)) if c else 0.0,
    )


# ---------------------------------------------------------------------- per-episode constants
@dataclass(frozen=True, eq=False)
class _Episode:
    """What every frame of an episode shares under one config: appearance, mounting, sky and fog rows."""

    ap: Appearance
    height: float  # m, configured mounting height plus the episode's offset
    pitch: float  # degrees, likewise
    R: np.ndarray  # (3, 3) vehicle -> camera rotation
    horizon: float  # canvas row of the horizon
    sky: np.ndarray  # (Hs, 1, 3) float32 gradient
    fog: np.ndarray | None  # (Hs, 1) float32 fog fraction per canvas row; None in clear air
    fog_colour: np.ndarray  # (Ws * 3,) float32 fog colour repeated along a row


def _episode(config: CameraConfig, ap: Appearance) -> _Episode:
    """The constants of an episode of appearance ``ap`` under ``config``."""
    ss = config.supersample
    Hs, Ws = config.image_size[0] * ss, config.image_size[1] * ss
    f, cy = config.fx * ss, (config.cy + 0.5) * ss - 0.5
    height, pitch = config.height + ap.height, config.pitch + ap.pitch
    v_h = cy - f * math.tan(math.radians(pitch))
    rows = np.arange(Hs, dtype=np.float32)
    w = np.clip(rows / max(v_h, 1.0), 0.0, 1.0)[:, None]
    sky = ((1 - w) * ap.sky_top + w * ap.sky_horizon)[:, None, :].astype(np.float32)
    fog = None
    if math.isfinite(ap.fog_visibility):  # blend towards the fog colour by the ground distance of each row
        y = (rows - cy) / f
        th = math.radians(pitch)
        denom = math.sin(th) + y * math.cos(th)
        dist = np.where(denom > 1e-6, height * (math.cos(th) - y * math.sin(th)) / np.maximum(denom, 1e-6), np.inf)
        fog = (1.0 - np.exp(-dist / ap.fog_visibility)).astype(np.float32)[:, None]
    fog_colour = np.tile(ap.fog_colour.astype(np.float32), Ws)
    return _Episode(ap, height, pitch, camera_rotation(pitch), v_h, sky, fog, fog_colour)


_CACHE: dict = {}


def _episodes(scenes: Sequence[Scene], randomization: Randomization, config: CameraConfig) -> list[_Episode]:
    """The (cached) episode constants of each scene."""
    cache = _CACHE.setdefault((randomization, config), {})
    out = []
    for sc in scenes:
        key = (sc.seed, sc.road.lane_half_width, sc.road.edge_half_width)
        ep = cache.get(key)
        if ep is None:
            if len(cache) > 4096:
                cache.clear()
            ep = cache[key] = _episode(config, sample_appearance(sc.seed, sc.road, randomization))
        out.append(ep)
    return out


# ---------------------------------------------------------------------- world geometry
_DASH_T = np.linspace(0.0, 1.0, 4)


def _dash_starts(s0: float, s1: float, marks) -> list[np.ndarray]:
    """Arc lengths where the dashes of each ``(d, width, dash, gap, phase, ...)`` marking start (on the road)."""
    out = []
    for _, _, dash, gap, phase, *_ in marks:
        period = dash + gap
        k = np.arange(math.floor((s0 - phase) / period), math.ceil((s1 - phase) / period) + 1)
        out.append(phase + k * period)
    return out


def _band(X, Y, sn, cs, d_lo, d_hi, idx) -> np.ndarray:
    """Polygons ``(P, 2 m, 3)`` covering ``d_lo <= d <= d_hi`` (per sample) along samples ``idx`` ``(P, m)``."""
    lx, ly = X - d_hi * sn, Y + d_hi * cs
    rx, ry = X - d_lo * sn, Y + d_lo * cs
    xs = np.concatenate([lx[idx], rx[idx][:, ::-1]], axis=1)
    ys = np.concatenate([ly[idx], ry[idx][:, ::-1]], axis=1)
    return np.stack([xs, ys, np.zeros_like(xs)], axis=-1)


@functools.lru_cache(maxsize=16384)
def _block_params(seed: int, stream: int, block: int, n: int, d_range, size_range) -> np.ndarray:
    """Seeded blob parameters ``(n, 6)``: s, d, semi-axes a and e, rotation, value; cached per road block."""
    rng = np.random.default_rng([seed, stream, block + 1_000_000])
    s = (block + rng.random(n)) * _BLOCK
    a = rng.uniform(*size_range, n)
    out = np.column_stack(
        [s, rng.uniform(*d_range, n), a, rng.uniform(0.25, 1.0, n) * a, rng.uniform(0, np.pi, n), rng.uniform(-1, 1, n)]
    )
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=4096)
def _blocks_params(seed: int, stream: int, b0: int, b1: int, n: int, d_range, size_range) -> np.ndarray:
    """The parameters of blocks ``b0`` to ``b1`` (inclusive), concatenated."""
    return np.concatenate([_block_params(seed, stream, b, n, d_range, size_range) for b in range(b0, b1 + 1)])


def _blob_kinds(ap: Appearance, edge: float) -> list:
    """World-anchored blobs of an episode: ``(stream, per block, d range, size range)`` of those present."""
    kinds = [
        (ap.verge_patch_contrast > 0, _VERGE, 14, (-4 * edge, 4 * edge), (0.6, 3.5)),  # grass tufts, dirt
        (ap.asphalt_patch_contrast > 0, _ASPHALT, 8, (-0.7 * edge, 0.7 * edge), (0.4, 1.8)),  # repairs
        (ap.snow_cover > 0, _SNOW, int(round(30 * ap.snow_cover)), (-edge * 0.9, edge * 0.9), (0.2, 1.2)),
        (ap.tree_shadows, _SHADOW, 6, (-edge - 2.0, edge + 2.0), (1.5, 5.0)),
    ]
    return [(stream, *rest) for on, stream, *rest in kinds if on]


@functools.lru_cache(maxsize=8)
def _unit_circle(n_vert: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0, 2 * np.pi, n_vert, endpoint=False)
    return np.cos(t), np.sin(t)


def _ellipses(X, Y, h, a, e, n_vert: int) -> np.ndarray:
    """Ground ellipses at ``(X, Y)``, semi-axes ``a`` along heading ``h`` and ``e`` across: ``(P, n_vert, 3)``."""
    ct, st = _unit_circle(n_vert)
    ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
    ex = a[:, None] * ct * ch - e[:, None] * st * sh
    ey = a[:, None] * ct * sh + e[:, None] * st * ch
    return np.stack([X[:, None] + ex, Y[:, None] + ey, np.zeros_like(ex)], -1)


# car geometry: boxes (centre x, half length, half width, z low, z high) in the car frame, with shade factors
_CAR_BOXES = (
    (0.0, 0.46 * CAR_LENGTH, 0.45 * CAR_WIDTH, 0.0, 0.35, 0.15),  # wheels / underbody, dark
    (0.0, 0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH, 0.3, 1.0, 1.0),  # body
    (-0.3, 0.26 * CAR_LENGTH, 0.42 * CAR_WIDTH, 1.0, 1.5, 0.55),  # cabin / glass, darker
)
_BOX_X = np.array([cxo + hl * np.array([-1, 1, 1, -1, -1, 1, 1, -1]) for cxo, hl, *_ in _CAR_BOXES])  # (3, 8)
_BOX_Y = np.array([hw * np.array([-1, -1, 1, 1, -1, -1, 1, 1]) for _, _, hw, *_ in _CAR_BOXES])
_BOX_Z = np.array([[z0] * 4 + [z1] * 4 for *_, z0, z1, _ in _CAR_BOXES], dtype=float)
_FACE_IDX = np.array([[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]])
_BODY_REAR = 6 + 5  # second box, rear face
_FACE_N = np.array([[0, 0, -1], [0, 0, 1], [0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], dtype=float)
_FACE_SHADE = np.repeat([box[-1] for box in _CAR_BOXES], 6)
_WHEELS, _GLASS = _FACE_SHADE < 0.5, (_FACE_SHADE > 0.5) & (_FACE_SHADE < 0.9)
_FOOT_X = 0.5 * CAR_LENGTH * np.array([-1, 1, 1, -1])
_FOOT_Y = 0.5 * CAR_WIDTH * np.array([-1, -1, 1, 1])
_TAIL_X = -0.5 * CAR_LENGTH - 0.01
_TAIL_Y = np.array([side * np.array([0.55, 0.9, 0.9, 0.55]) for side in (-1.0, 1.0)])
_TAIL_Z = np.array([0.65, 0.65, 0.9, 0.9])


def _cars(X, Y, h, cam_pos, suns, ambient, palette, horizon_sky):
    """World geometry of cars ``(n,)`` seen from ``cam_pos`` ``(n, 3)``, lit by their episode's sun ``(n, 3)``.

    Returns faces ``(n, 18, 4, 3)``, front-facing flags ``(n, 18)``, face colours ``(n, 18, 3)`` (Lambert
    shading, near-black wheels, glass reflecting the sky), tail-light quads ``(n, 2, 4, 3)`` and ground shadows
    (a list of polygons ``(1, m, 3)``, the box cast by the sun plus its footprint).
    """
    c = np.array([math.cos(v) for v in h])[:, None, None]
    s = np.array([math.sin(v) for v in h])[:, None, None]
    X, Y = X[:, None, None], Y[:, None, None]
    corners = np.stack(np.broadcast_arrays(X + c * _BOX_X - s * _BOX_Y, Y + s * _BOX_X + c * _BOX_Y, _BOX_Z), -1)
    faces = corners[:, :, _FACE_IDX].reshape(-1, 18, 4, 3)
    nx, ny = c[:, 0] * _FACE_N[:, 0] - s[:, 0] * _FACE_N[:, 1], s[:, 0] * _FACE_N[:, 0] + c[:, 0] * _FACE_N[:, 1]
    normals = np.tile(np.stack(np.broadcast_arrays(nx, ny, _FACE_N[:, 2]), -1), (1, 3, 1))
    visible = np.einsum("nij,nij->ni", normals, cam_pos[:, None, :] - faces.mean(axis=2)) > 0
    light = ambient[:, None] + (1 - ambient[:, None]) * np.clip(np.einsum("nij,nj->ni", normals, suns), 0.0, 1.0)
    colours = np.clip(palette[:, None, :] * (_FACE_SHADE * light)[..., None], 0, 1)
    colours[:, _WHEELS] = 0.08 * light[:, _WHEELS, None]
    colours[:, _GLASS] = (0.35 * palette + 0.25 * horizon_sky)[:, None, :]
    tails = np.stack(np.broadcast_arrays(X + c * _TAIL_X - s * _TAIL_Y, Y + s * _TAIL_X + c * _TAIL_Y, _TAIL_Z), -1)
    c, s, X, Y = c[:, 0], s[:, 0], X[:, 0], Y[:, 0]
    feet = np.stack([X + c * _FOOT_X - s * _FOOT_Y, Y + s * _FOOT_X + c * _FOOT_Y], -1)
    throw = 1.3 * suns[:, :2] / np.maximum(suns[:, 2:], 0.2)  # 1.3 m of box height
    shadows = []
    for foot, t in zip(feet, throw):
        hull = cv2.convexHull(np.concatenate([foot, foot - t]).astype(np.float32))[:, 0, :].astype(float)
        shadows.append(np.column_stack([hull, np.zeros(len(hull))])[None])
    return faces, visible, colours, tails, shadows


# ---------------------------------------------------------------------- batch geometry
_EGO, _ROAD, _DASH, _OBSTACLE, _BLOB = range(5)  # tags of centreline samples; blobs: _BLOB + stream


@dataclass(eq=False)
class _Frame:
    """One frame being drawn: camera pose, tree line, and layers of world polygons, back to front."""

    scene: Scene
    ep: _Episode
    pose: tuple  # ego (X, Y, heading)
    origin: np.ndarray  # camera position, world frame
    treeline: np.ndarray | None = None  # (m, 2) int32 pixel polygon, 1/16 px
    ground: list = field(default_factory=list)  # (polygons (P, n, 3), colour(s), disjoint)
    shadows: list = field(default_factory=list)  # polygons (P, n, 3) into the shadow mask
    cars: list = field(default_factory=list)  # (polygons (P, n, 3), colour(s)), far to near


class _Plan(NamedTuple):
    """What a frame needs from the centreline: arc lengths ``s`` tagged by use, and what they are for."""

    s: np.ndarray
    tags: np.ndarray  # _EGO, _ROAD, _DASH, _OBSTACLE or _BLOB + stream, per arc length
    n_road: int  # samples along the drawn stretch of road
    dashed: list  # (marking, number of dashes) per dashed marking
    blobs: dict  # stream -> blob parameters (n, 6) in range


def _sample(scene: Scene, config: CameraConfig, ep: _Episode) -> _Plan:
    """The centreline arc lengths a frame needs (see :class:`_Plan`)."""
    s_e, edge = scene.ego[0], scene.road.edge_half_width
    s0, s1 = s_e - 15.0, s_e + config.draw_distance
    road_s = np.concatenate([np.arange(s0, s_e + 40.0, 0.5), np.arange(s_e + 40.0, s1 + 1e-9, 2.0)])
    dashed = [m for m in ep.ap.markings if m[2] > 0]
    dash_s = [st[:, None] + m[2] * _DASH_T[None, :] for m, st in zip(dashed, _dash_starts(s0, s1, dashed))]
    blobs = {}
    for stream, n, d_range, size_range in _blob_kinds(ep.ap, edge):
        p = _blocks_params(scene.seed, stream, math.floor(s0 / _BLOCK), math.floor(s1 / _BLOCK), n, d_range, size_range)
        blobs[stream] = p[(p[:, 0] >= s0 - 5.0) & (p[:, 0] <= s1)]
    parts = [(np.array([s_e]), _EGO), (road_s, _ROAD), *[(d.ravel(), _DASH) for d in dash_s]]
    parts += [(p[:, 0], _BLOB + k) for k, p in blobs.items()] + [(scene.obstacles[:, 0], _OBSTACLE)]
    s = np.concatenate([p for p, _ in parts])
    tags = np.repeat([t for _, t in parts], [len(p) for p, _ in parts])
    return _Plan(s, tags, len(road_s), [(m, len(d)) for m, d in zip(dashed, dash_s)], blobs)


def _split(a: np.ndarray, counts) -> list[np.ndarray]:
    """``a`` cut into consecutive pieces of ``counts`` rows."""
    ends = np.cumsum(counts).tolist()
    return [a[e - n : e] for e, n in zip(ends, counts)]


def _runs(counts) -> tuple[np.ndarray, np.ndarray]:
    """For runs of ``counts`` items: the run of each item and its index within its run."""
    counts = np.asarray(counts, dtype=np.int64)
    run = np.repeat(np.arange(len(counts)), counts)
    return run, np.arange(len(run)) - (np.cumsum(counts) - counts)[run]


def _frames(scenes: Sequence[Scene], config: CameraConfig, eps: Sequence[_Episode]) -> list[_Frame]:
    """World geometry of a batch of frames: one centreline evaluation per road, arrays over the batch."""
    plans = [_sample(sc, config, ep) for sc, ep in zip(scenes, eps)]
    s = np.concatenate([p.s for p in plans])
    tags = np.concatenate([p.tags for p in plans])
    roads = {id(sc.road): sc.road for sc in scenes}
    if len(roads) == 1:
        Xc, Yc, th = scenes[0].road.centre(s)
    else:
        which = np.repeat([id(sc.road) for sc in scenes], [len(p.s) for p in plans])
        Xc, Yc, th = np.empty_like(s), np.empty_like(s), np.empty_like(s)
        for key, road in roads.items():
            m = which == key
            Xc[m], Yc[m], th[m] = road.centre(s[m])
    order = np.argsort(tags, kind="stable")  # by use, each in frame order
    Xc, Yc, th = Xc[order], Yc[order], th[order]
    sn, cs = np.sin(th), np.cos(th)
    used, first, count = np.unique(tags[order], return_index=True, return_counts=True)
    samples = {
        tag: [v[i : i + n] for v in (Xc, Yc, th, sn, cs)]
        for tag, i, n in zip(used.tolist(), first.tolist(), count.tolist())
    }

    X, Y, th_e, sn_e, cs_e = samples[_EGO]
    ego = np.array([sc.ego for sc in scenes])
    poses = zip((X - ego[:, 1] * sn_e).tolist(), (Y + ego[:, 1] * cs_e).tolist(), (th_e + ego[:, 2]).tolist())
    frames = []
    for sc, ep, (x, y, h) in zip(scenes, eps, poses):
        origin = np.array([x + config.forward * math.cos(h), y + config.forward * math.sin(h), ep.height])
        frames.append(_Frame(sc, ep, (x, y, h), origin))
    _treelines(frames, config)
    strips = _strips(frames, [p.n_road for p in plans], samples[_ROAD])
    dashes = _dashes([p.dashed for p in plans], samples.get(_DASH))
    blobs = {k: _blobs(frames, [p.blobs for p in plans], k, samples.get(_BLOB + k)) for k in _BLOB_STREAMS}
    for fr, strip, dash, *blob in zip(frames, strips, dashes, *blobs.values()):
        _ground(fr, strip, dash, dict(zip(blobs, blob)))
    if _OBSTACLE in samples:
        _car_layers(frames, samples[_OBSTACLE])
    return frames


_BLOB_STREAMS = (_VERGE, _ASPHALT, _SNOW, _SHADOW)


def _treelines(frames: list[_Frame], config: CameraConfig) -> None:
    """Distant tree lines, anchored to world azimuth (they move with the ego's heading), as pixel polygons."""
    ss = config.supersample
    Ws, f = config.image_size[1] * ss, config.fx * ss
    cx, cy = (config.cx + 0.5) * ss - 0.5, (config.cy + 0.5) * ss - 0.5
    cols = np.linspace(-0.5, Ws - 0.5, 65)
    alpha = np.arctan2(cx - cols, f)  # azimuth of each column, left positive (ignoring pitch)
    a, k, ph = np.moveaxis(np.array([fr.ep.ap.treeline_shape for fr in frames]), 2, 0)[:, :, None, :]
    world_az = np.array([fr.pose[2] for fr in frames])[:, None] + alpha
    elev = 0.004 + np.abs((a * np.sin(k * world_az[..., None] + ph)).sum(-1))
    dirs = np.stack([np.cos(elev) * np.cos(alpha), np.cos(elev) * np.sin(alpha), np.sin(elev)], -1)
    cam = dirs @ np.array([fr.ep.R.T for fr in frames])
    rows = f * cam[..., 1] / cam[..., 2] + cy
    for fr, row in zip(frames, rows):
        v_h = fr.ep.horizon
        poly = np.concatenate([np.column_stack([cols, row]), [[Ws + 1.0, v_h + 2.0], [-1.0, v_h + 2.0]]])
        fr.treeline = np.round(poly * 16).astype(np.int32)


def _strips(frames: list[_Frame], n_samples: list[int], samples) -> list[list[np.ndarray]]:
    """Per frame, polygons ``(P, 18, 3)`` of the asphalt, then of each solid marking, along the road samples."""
    X, Y, _, sn, cs = samples
    first = np.cumsum(n_samples) - n_samples
    inst = []  # (frame, d_lo, d_hi) per strip
    for b, fr in enumerate(frames):
        edge = fr.scene.road.edge_half_width
        inst += [(b, -edge, edge)] + [(b, d - wd / 2, d + wd / 2) for d, wd, dash, *_ in fr.ep.ap.markings if dash == 0]
    b, d_lo, d_hi = (np.array(v) for v in zip(*inst))
    n = np.asarray(n_samples)[b]
    run, k = _runs(n)  # the strip of each of its samples, and the sample
    g = first[b][run] + k
    chunks = (n - 1) // 8
    poly_run, c = _runs(chunks)
    idx = ((np.cumsum(n) - n)[poly_run] + 8 * c)[:, None] + np.arange(9)
    polys = _split(_band(X[g], Y[g], sn[g], cs[g], d_lo[run], d_hi[run], idx), chunks.tolist())
    out = [[] for _ in frames]
    for j, p in zip(b.tolist(), polys):
        out[j].append(p)
    return out


def _dashes(plans, samples) -> list[list]:
    """Per frame, ``(polygons (P, 8, 3), colour)`` for each dashed marking, anchored to the road."""
    if samples is None:
        return [[] for _ in plans]
    marks = [m for plan in plans for m, _ in plan]
    counts = [n for plan in plans for _, n in plan]
    d, w = (np.repeat([m[i] for m in marks], counts)[:, None] for i in (0, 1))
    X, Y, _, sn, cs = samples
    polys = _split(_band(X, Y, sn, cs, np.repeat(d - w / 2, 4, 1).ravel(), np.repeat(d + w / 2, 4, 1).ravel(),
                         np.arange(4 * sum(counts)).reshape(-1, 4)), counts)  # fmt: skip
    out, j = [], 0
    for plan in plans:
        out.append([(polys[j + i], m[5].tolist(), True) for i, (m, _) in enumerate(plan)])
        j += len(plan)
    return out


def _blobs(frames: list[_Frame], params: list[dict], stream: int, samples) -> list:
    """Per frame, ``(polygons (P, n, 3), colours (P, 3))`` of one stream of world-anchored blobs (or None)."""
    out = [None] * len(frames)
    have = [j for j, p in enumerate(params) if len(p.get(stream, ()))]
    if not have:
        return out
    p = np.concatenate([params[j][stream] for j in have])
    counts = [len(params[j][stream]) for j in have]
    Xc, Yc, th, sn, cs = samples
    n_vert = 14 if stream == _SHADOW else 10
    polys = _ellipses(Xc - p[:, 1] * sn, Yc + p[:, 1] * cs, th + p[:, 4], p[:, 2], p[:, 3], n_vert)
    colours = _blob_colours(stream, [frames[j].ep.ap for j in have], counts, p[:, 5:])
    for j, pp, cc in zip(have, _split(polys, counts), _split(colours, counts)):
        out[j] = (pp, cc)
    return out


def _blob_colours(stream: int, aps: list, counts: list, v: np.ndarray) -> np.ndarray:
    """Colours ``(P, 3)`` of blobs with values ``v`` ``(P, 1)``; ``counts[j]`` of them in the episode ``aps[j]``."""

    def each(values):
        return np.repeat(np.array(values, dtype=float), counts, axis=0)

    if stream == _VERGE:  # grass tufts, dirt
        k = each([2 * a.verge_patch_contrast for a in aps])[:, None]
        return np.clip(each([a.verge for a in aps]) * (1.0 + k * v), 0, 1)
    if stream == _ASPHALT:  # repairs
        k = each([a.asphalt_patch_contrast for a in aps])[:, None]
        return np.clip(each([a.asphalt for a in aps]) * (1.0 + k * v * 2), 0, 1)
    if stream == _SNOW:
        return np.clip(each([a.verge for a in aps]) * (0.97 + 0.03 * v), 0, 1)
    return np.ones((len(v), 1))  # tree shadows: into the shadow mask


def _ground(fr: _Frame, strips: list, dashes: list, blobs: dict) -> None:
    """The frame's ground layers, back to front: verge, verge patches, asphalt, asphalt patches, lane markings
    (dashed, then solid), snow; and its tree shadows."""
    ap = fr.ep.ap
    X, Y, R = fr.pose[0], fr.pose[1], 3000.0  # the verge: a huge square around the camera
    verge = np.array([[[X - R, Y - R, 0], [X + R, Y - R, 0], [X + R, Y + R, 0], [X - R, Y + R, 0]]])
    solid = [m for m in ap.markings if m[2] == 0]

    def patches(stream):
        return [(blobs[stream][0], blobs[stream][1].tolist(), False)] if blobs[stream] else []

    fr.ground = [(verge, ap.verge.tolist(), False), *patches(_VERGE), (strips[0], ap.asphalt.tolist(), True)]
    fr.ground += patches(_ASPHALT) + dashes + [(p, m[5].tolist(), True) for m, p in zip(solid, strips[1:])]
    fr.ground += patches(_SNOW)
    fr.shadows = [blobs[_SHADOW][0]] if blobs[_SHADOW] else []


def _car_layers(frames: list[_Frame], samples) -> None:
    """Add the obstacle cars of the batch: their ground shadows, then faces and tail lights far to near."""
    Xc, Yc, th, sn, cs = samples
    counts = [len(fr.scene.obstacles) for fr in frames]
    o = np.concatenate([fr.scene.obstacles for fr in frames])
    X, Y, h = Xc - o[:, 1] * sn, Yc + o[:, 1] * cs, th + o[:, 2]
    run, k = _runs(counts)
    cam = np.array([fr.origin for fr in frames])[run]
    aps = [frames[j].ep.ap for j in run.tolist()]
    faces, visible, colours, tails, shadows = _cars(
        X, Y, h, cam, np.array([a.sun for a in aps]), np.array([a.ambient for a in aps]),
        np.array([a.car_palette[i % len(a.car_palette)] for a, i in zip(aps, k.tolist())]),
        np.array([a.sky_horizon for a in aps]),
    )  # fmt: skip
    dist = np.hypot(X - cam[:, 0], Y - cam[:, 1])
    first = 0
    for fr, n in zip(frames, counts):
        fr.shadows += shadows[first : first + n]
        for i in (first + np.argsort(-dist[first : first + n], kind="stable")).tolist():
            fr.cars.append((faces[i][visible[i]], colours[i][visible[i]].tolist()))
            if visible[i, _BODY_REAR]:  # tail lights on the rear face, when it faces the camera
                fr.cars.append((tails[i], [0.85, 0.05, 0.05]))
        first += n


# ---------------------------------------------------------------------- projection
def _project(fr: _Frame, config: CameraConfig) -> list[list[tuple[int, np.ndarray]]]:
    """Pixel polygons (1/16 px) of each layer of a frame, by one vectorised projection of all of them.

    Returns, per layer, ``(index, points (m, 2) int32)`` pairs in drawing order: first the polygons wholly in
    front of the near plane whose bounding box meets the canvas, then those crossing the plane, clipped to it
    (kept with at least 3 vertices).
    """
    ss = config.supersample
    Hs, Ws = config.image_size[0] * ss, config.image_size[1] * ss
    layers = [p for p, *_ in fr.ground] + fr.shadows + [p for p, _ in fr.cars]
    sizes = [len(p) for p in layers]
    counts = np.repeat([p.shape[1] for p in layers], sizes)
    starts = np.cumsum(counts) - counts
    d = np.concatenate([p.reshape(-1, 3) for p in layers]) - fr.origin
    c, s = math.cos(fr.pose[2]), math.sin(fr.pose[2])
    flu = np.empty_like(d)
    flu[:, 0] = c * d[:, 0] + s * d[:, 1]
    flu[:, 1] = -s * d[:, 0] + c * d[:, 1]
    flu[:, 2] = d[:, 2]
    cam = flu @ fr.ep.R.T
    with np.errstate(divide="ignore", invalid="ignore"):  # points behind the camera belong to unused polygons
        uv = _pixels(cam, config)
    key = np.empty_like(cam)  # per vertex: depth and pixel coordinates, reduced per polygon
    key[:, 0], key[:, 1:] = cam[:, 2], uv
    lo, hi = np.minimum.reduceat(key, starts), np.maximum.reduceat(key, starts)
    whole = lo[:, 0] >= config.near
    crossing = np.flatnonzero(~whole & (hi[:, 0] >= config.near))
    draw = whole & (hi[:, 1] >= 0) & (hi[:, 2] >= 0) & (lo[:, 1] < Ws * 16) & (lo[:, 2] < Hs * 16)
    polys = [(i, uv[starts[i] : starts[i] + counts[i]]) for i in np.flatnonzero(draw).tolist()]
    polys += zip(crossing.tolist(), _clip(cam, starts[crossing], counts[crossing], config))
    first = np.cumsum(sizes) - sizes
    out = [[] for _ in layers]
    for layer, (i, pts) in zip((np.searchsorted(first, [i for i, _ in polys], side="right") - 1).tolist(), polys):
        if len(pts) >= 3:
            out[layer].append((i - first[layer], pts))
    return out


def _pixels(cam: np.ndarray, config: CameraConfig) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` -> canvas pixel coordinates ``(N, 2)`` in 1/16 px, int32."""
    ss = config.supersample
    f, cx, cy = config.fx * ss, (config.cx + 0.5) * ss - 0.5, (config.cy + 0.5) * ss - 0.5
    z = cam[..., 2]
    uv = np.stack([f * cam[..., 0] / z + cx, f * cam[..., 1] / z + cy], -1)
    return np.round(np.clip(uv, -1e5, 1e5) * 16).astype(np.int32)


def _clip(cam: np.ndarray, starts: np.ndarray, counts: np.ndarray, config: CameraConfig) -> list[np.ndarray]:
    """Pixel polygons of camera-frame polygons (vertex ranges of ``cam``) clipped at the near plane.

    The Sutherland-Hodgman step of :func:`examples.vehicle.camera.clip_near`, for all of them at once.
    """
    if not len(starts):
        return []
    run, k = _runs(counts)
    base = starts[run]
    p, q = cam[base + k], cam[base + (k + 1) % counts[run]]
    z, zq = p[:, 2] - config.near, q[:, 2] - config.near
    inside = z >= 0
    cross = inside != (zq >= 0)
    t = np.where(cross, z / np.where(cross, z - zq, 1.0), 0.0)
    hit = p + t[:, None] * (q - p)
    # per edge (p_i -> p_{i+1}): p_i if inside, then the crossing point if the edge crosses
    keep = np.stack([inside, cross], axis=1).reshape(-1)
    pts = _pixels(np.stack([p, hit], axis=1).reshape(-1, 3)[keep], config)
    return _split(pts, np.add.reduceat(inside + cross.astype(int), np.cumsum(counts) - counts).tolist())


# ---------------------------------------------------------------------- painting
def _fill(target: np.ndarray, polys: list[tuple[int, np.ndarray]], colour, disjoint: bool = False) -> None:
    """Fill pixel polygons with one colour (a list of floats, or a float) or per-polygon ``colour[index]``.

    ``disjoint=True`` (polygons that do not overlap, one colour) fills them in one OpenCV call.
    """
    if not polys:
        return
    if disjoint:
        cv2.fillPoly(target, [pts for _, pts in polys], colour, lineType=cv2.LINE_8, shift=4)
        return
    if isinstance(colour, list) and isinstance(colour[0], list):
        for i, pts in polys:
            cv2.fillPoly(target, [pts], colour[i], cv2.LINE_8, 4)  # positional: a faster call
    else:
        for _, pts in polys:
            cv2.fillPoly(target, [pts], colour, cv2.LINE_8, 4)


def _paint(fr: _Frame, pix: list, config: CameraConfig, canvas: np.ndarray, out: np.ndarray) -> None:
    """Paint a frame from its pixel polygons on ``canvas`` (float32 ``(Hs, Ws, 3)``, supersampled; ``out`` itself
    without supersampling), then downsample into ``out`` (float32 ``(H, W, 3)``), before colour jitter."""
    ep = fr.ep
    cv = cv2.resize(ep.sky, canvas.shape[1::-1], dst=canvas, interpolation=cv2.INTER_NEAREST)
    cv2.fillPoly(cv, [fr.treeline], ep.ap.treeline.tolist(), lineType=cv2.LINE_8, shift=4)
    ng, ns = len(fr.ground), len(fr.shadows)
    for (_, colour, disjoint), px in zip(fr.ground, pix):
        _fill(cv, px, colour, disjoint)
    _shadows(cv, pix[ng : ng + ns], ep.ap.shadow_strength, 0.7 * config.supersample)
    for (_, colour), px in zip(fr.cars, pix[ng + ns :]):
        _fill(cv, px, colour)
    if ep.fog is not None:
        rows = cv.reshape(len(cv), -1)
        rows *= 1.0 - ep.fog
        rows += ep.fog * ep.fog_colour
    if cv is not out:
        cv2.resize(cv, out.shape[1::-1], dst=out, interpolation=cv2.INTER_AREA)


def _shadows(cv: np.ndarray, pix: list, strength: float, sigma: float) -> None:
    """Darken ``cv`` under the shadow polygons, softened by a Gaussian blur (only around them)."""
    pts = [p for layer in pix for p in layer]
    if not pts:
        return
    Hs, Ws = cv.shape[:2]
    allp = np.concatenate([p for _, p in pts])
    pad = math.ceil(4 * sigma) + 2  # beyond the blur kernel's radius, the blurred mask is exactly 0
    x0, y0 = np.maximum((allp.min(axis=0) >> 4) - pad, 0).tolist()
    x1, y1 = np.minimum((allp.max(axis=0) >> 4) + pad + 2, (Ws, Hs)).tolist()
    if x0 >= x1 or y0 >= y1:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.float32)
    for _, p in pts:
        cv2.fillPoly(mask, [p], 1.0, lineType=cv2.LINE_8, shift=4, offset=(-x0 << 4, -y0 << 4))
    if mask.any():
        factor = 1.0 - strength * cv2.GaussianBlur(mask, (0, 0), sigma)
        cv[y0:y1, x0:x1] *= cv2.cvtColor(factor, cv2.COLOR_GRAY2RGB)


def render_scene(scene: Scene, config: CameraConfig, appearance: Appearance) -> np.ndarray:
    """Draw one scene before colour jitter: float32 RGB ``(H, W, 3)`` in ``[0, 1]``."""
    work = _Work(config)
    (fr,) = _frames([scene], config, [_episode(config, appearance)])
    _paint(fr, _project(fr, config), config, work.canvas, work.image)
    return work.image


class _Work:
    """Image-sized arrays reused from frame to frame of a batch rather than allocated for each."""

    def __init__(self, config: CameraConfig):
        ss, (H, W) = config.supersample, config.image_size
        self.image = np.empty((H, W, 3), np.float32)
        self.canvas = self.image if ss == 1 else np.empty((H * ss, W * ss, 3), np.float32)
        self.noise, self.rgb = np.empty_like(self.image), np.empty_like(self.image)
        self.grey = np.empty((H, W), np.float32)


_CHUNK = 16  # frames whose geometry is built together: fewer NumPy calls, arrays still in cache


def render_batch(scenes: Sequence[Scene], config: CameraConfig, randomization: Randomization) -> np.ndarray:
    """Scenes -> uint8 RGB ``(B, H, W, 3)``; see :class:`examples.vehicle.camera.Camera`."""
    eps = _episodes(scenes, randomization, config)
    out = np.empty((len(scenes), *config.image_size, 3), np.uint8)
    work = _Work(config)
    for a in range(0, len(scenes), _CHUNK):
        for b, fr in enumerate(_frames(scenes[a : a + _CHUNK], config, eps[a : a + _CHUNK]), a):
            _paint(fr, _project(fr, config), config, work.canvas, work.image)
            _finish(work, fr.scene, fr.ep, config)
            np.copyto(out[b], work.image, casting="unsafe")
    return out


# ---------------------------------------------------------------------- post-processing
def _finish(work: _Work, scene: Scene, ep: _Episode, config: CameraConfig) -> None:
    """Ground texture, snowflakes, sensor noise, colour jitter and blur on the drawn ``work.image``, then scale
    to ``[0, 255]`` (in place; truncating to uint8 gives the pixel values)."""
    img, ap, (H, W) = work.image, ep.ap, config.image_size
    frng = np.random.default_rng([scene.seed, _FRAME, scene.frame])
    if ap.texture > 0:  # per episode, low frequency
        tex = _texture(scene.seed, H, W, config.horizon_row(ep.pitch), ap.texture)
        img *= cv2.cvtColor(tex, cv2.COLOR_GRAY2RGB, dst=work.rgb)
    if ap.weather == "snow":
        n = int(0.004 * H * W)
        r, c = frng.integers(0, H, n), frng.integers(0, W, n)
        img[r, c] = 0.5 * img[r, c] + 0.5
    if ap.noise_std > 0:
        noise = frng.standard_normal(dtype=np.float32, out=work.noise)
        noise *= np.float32(ap.noise_std)
        img += noise
    _jitter(img, ap, work)
    if ap.blur_sigma > 0:
        cv2.GaussianBlur(img, (0, 0), ap.blur_sigma, dst=img)
    img *= 255.0
    img += 0.5
    np.clip(img, 0, 255, out=img)


def _jitter(img: np.ndarray, ap: Appearance, work: _Work) -> np.ndarray:
    """Gamma, brightness, contrast, saturation on one float image ``(H, W, 3)`` in [0, 1] (in place)."""
    np.clip(img, 0.0, 1.0, out=img)
    if ap.gamma != 1.0:
        cv2.pow(img, ap.gamma, dst=img)
    img *= ap.brightness
    if ap.contrast != 1.0:
        grey = float(img.mean())
        img -= grey
        img *= ap.contrast
        img += grey
    if ap.saturation != 1.0:
        lum = cv2.cvtColor(cv2.transform(img, _LUMA, dst=work.grey), cv2.COLOR_GRAY2RGB, dst=work.rgb)
        img -= lum
        img *= ap.saturation
        img += lum
    return img


_LUMA = np.array([[0.299, 0.587, 0.114]], np.float32)


@functools.lru_cache(maxsize=1024)
def _texture(seed: int, H: int, W: int, horizon: float, amount: float) -> np.ndarray:
    """Per-episode low-frequency multiplicative texture below the horizon, ``(H, W, 1)``."""
    rng = np.random.default_rng([seed, _FRAME, 2**31])
    low = rng.standard_normal((max(2, H // 6), max(2, W // 6)), dtype=np.float32)
    tex = cv2.resize(low, (W, H), interpolation=cv2.INTER_CUBIC)
    below = np.clip(np.arange(H, dtype=np.float32) - horizon, 0.0, 1.0)
    out = (1.0 + amount * tex * below[:, None])[..., None].astype(np.float32)
    out.flags.writeable = False
    return out


# ---------------------------------------------------------------------- montage
def write_montage(path: str, rows: int = 6, cols: int = 4, seed: int = 0, scale: int = 2) -> np.ndarray:
    """Write a PNG sheet of sample frames: the first row nominal, the rest randomised; returns the sheet."""
    from examples.vehicle import road as rd
    from examples.vehicle.camera import Camera

    rng = np.random.default_rng(seed)
    cam_nominal = Camera(randomization=Randomization.none())
    cam = Camera()
    roads = [rd.straight(400.0), rd.arc(400.0, kappa=0.02), rd.s_bend(kappa=0.03), rd.random_road(seed, length=400.0)]
    tiles = []
    for r in range(rows):
        scenes = []
        for c in range(cols):
            road = roads[(r + c) % len(roads)]
            s_e = float(rng.uniform(5.0, 60.0))
            ego = (s_e, float(rng.uniform(-1.2, 1.2)), float(rng.uniform(-0.12, 0.12)))
            n_obs = int(rng.integers(0, 3)) if r else min(c, 2)
            obs = [
                (s_e + float(rng.uniform(12, 30)), float(rng.choice([-1, 1]) * rng.uniform(1.0, 1.5)))
                for _ in range(n_obs)
            ]
            scenes.append(Scene(road, ego, obs, seed=int(seed * 1000 + r * cols + c)))
        tiles.append((cam_nominal if r == 0 else cam).render(scenes))
    H, W = cam.config.image_size
    gap = 2
    sheet = np.full((rows * (H * scale + gap) + gap, cols * (W * scale + gap) + gap, 3), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            tile = cv2.resize(tiles[r][c], (W * scale, H * scale), interpolation=cv2.INTER_NEAREST)
            y0, x0 = gap + r * (H * scale + gap), gap + c * (W * scale + gap)
            sheet[y0 : y0 + H * scale, x0 : x0 + W * scale] = tile
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {path!r}")
    return sheet
