"""Appearance of the synthetic front camera's episodes: domain-randomisation ranges, the sampled appearance of
an episode, and what every frame of an episode shares (mounting, sky and fog rows).

Everything random comes from the scene's ``seed`` (episode appearance) and ``frame`` (per-frame noise), through
``numpy.random.default_rng([seed, stream, ...])`` with the streams below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import cv2
import numpy as np

from examples.vehicle.camera.geometry import CameraConfig, camera_rotation
from examples.vehicle.sim.road import Road

__all__ = ["Randomization", "Appearance", "sample_appearance"]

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
