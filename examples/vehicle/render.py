"""Painter for the synthetic front camera: appearance randomisation and drawing with OpenCV.

Layers, back to front: sky gradient, distant tree line (world-anchored by azimuth), verge, verge patches,
asphalt, asphalt patches, lane markings, snow, then ground shadows (trees, cars, by sun direction), then
obstacle cars as shaded boxes sorted far to near (painter's algorithm; back faces culled; every polygon clipped
at the near plane), then fog, downsampling, colour jitter, noise and blur.

Everything random comes from the scene's ``seed`` (episode appearance) and ``frame`` (per-frame noise), through
``numpy.random.default_rng([seed, stream, ...])``; details on the ground are seeded per 50 m block of road, so
they stay put in the world while the ego drives past.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import cv2
import numpy as np

from examples.vehicle.camera import CameraConfig, Scene, camera_rotation, clip_near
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


# ---------------------------------------------------------------------- drawing primitives
class _Painter:
    """Projects world polygons for one frame and fills them on a supersampled float canvas."""

    def __init__(self, config: CameraConfig, pose, height: float, pitch: float):
        self.cfg = config
        ss = config.supersample
        H, W = config.image_size
        self.size = (H * ss, W * ss)
        self.ss = ss
        self.f = config.fx * ss
        self.cx = (config.cx + 0.5) * ss - 0.5
        self.cy = (config.cy + 0.5) * ss - 0.5
        self.pitch = pitch
        self.R = camera_rotation(pitch)
        X, Y, h = pose
        self.heading = h
        self.c, self.s = math.cos(h), math.sin(h)
        self.origin = np.array([X + config.forward * self.c, Y + config.forward * self.s, height])
        self.canvas = np.empty(self.size + (3,), np.float32)

    def to_cam(self, pts: np.ndarray) -> np.ndarray:
        d = pts - self.origin
        f = self.c * d[..., 0] + self.s * d[..., 1]
        left = -self.s * d[..., 0] + self.c * d[..., 1]
        return np.stack([f, left, d[..., 2]], -1) @ self.R.T

    def _pix(self, cam: np.ndarray) -> np.ndarray:
        z = cam[..., 2]
        uv = np.stack([self.f * cam[..., 0] / z + self.cx, self.f * cam[..., 1] / z + self.cy], -1)
        return np.round(np.clip(uv, -1e5, 1e5) * 16).astype(np.int32)

    def polys(self, polys_world: np.ndarray, colours, target: np.ndarray | None = None, disjoint=False) -> None:
        """Fill world polygons ``(P, n, 3)`` with colours ``(3,)`` or ``(P, 3)`` (or a scalar into ``target``).

        ``disjoint=True`` (polygons that do not overlap, one colour) fills them in one OpenCV call.
        """
        if len(polys_world) == 0:
            return
        target = self.canvas if target is None else target
        cam = self.to_cam(np.asarray(polys_world, dtype=float))
        cols = np.asarray(colours, dtype=float)
        per_poly = cols.ndim == 2
        near = self.cfg.near
        z = cam[..., 2]
        whole = z.min(axis=1) >= near
        Hs, Ws = self.size
        uv = self._pix(cam[whole])
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        onscreen = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < Ws * 16) & (lo[:, 1] < Hs * 16)
        idx = list(np.flatnonzero(whole)[onscreen])
        out = list(uv[onscreen])
        for i in np.flatnonzero(~whole & (z.max(axis=1) >= near)):
            poly = clip_near(cam[i], near)
            if len(poly) >= 3:
                idx.append(i)
                out.append(self._pix(poly))
        if not out:
            return
        if disjoint and not per_poly:
            cv2.fillPoly(target, out, cols.tolist() if cols.ndim else float(cols), lineType=cv2.LINE_8, shift=4)
            return
        for i, pts in zip(idx, out, strict=True):
            c = cols[i] if per_poly else cols
            cv2.fillPoly(target, [pts], c.tolist() if c.ndim else float(c), lineType=cv2.LINE_8, shift=4)

    def row_of_direction(self, fwd, left, up) -> np.ndarray:
        """Pixel ``(col, row)`` of vehicle-frame directions (arrays of equal shape), assumed in front."""
        cam = np.stack([fwd, left, up], -1) @ self.R.T
        z = cam[..., 2]
        return np.stack([self.f * cam[..., 0] / z + self.cx, self.f * cam[..., 1] / z + self.cy], -1)


def _strip(centre, d_lo: float, d_hi: float, chunk: int = 8) -> np.ndarray:
    """Polygons ``(P, 2 chunk + 2, 3)`` covering ``d_lo <= d <= d_hi`` along centreline samples ``(X, Y, heading)``."""
    Xc, Yc, th = centre
    n = (len(Xc) - 1) // chunk
    sn, cs = np.sin(th), np.cos(th)
    lx, ly = Xc - d_hi * sn, Yc + d_hi * cs
    rx, ry = Xc - d_lo * sn, Yc + d_lo * cs
    idx = np.arange(n)[:, None] * chunk + np.arange(chunk + 1)[None, :]
    xs = np.concatenate([lx[idx], rx[idx][:, ::-1]], axis=1)
    ys = np.concatenate([ly[idx], ry[idx][:, ::-1]], axis=1)
    return np.stack([xs, ys, np.zeros_like(xs)], axis=-1)


def _dashes(road: Road, s0: float, s1: float, marks) -> list[np.ndarray]:
    """World polygons ``(P, 8, 3)`` of the dashes of each dashed marking, anchored to the road (not the ego).

    ``marks`` holds ``(d, width, dash, gap, phase)`` tuples; one centreline evaluation serves all of them.
    """
    t = np.linspace(0.0, 1.0, 4)
    starts, spans = [], []
    for _, _, dash, gap, phase in marks:
        period = dash + gap
        k = np.arange(math.floor((s0 - phase) / period), math.ceil((s1 - phase) / period) + 1)
        starts.append(phase + k * period)
        spans.append(dash)
    ss = np.concatenate([st[:, None] + dash * t[None, :] for st, dash in zip(starts, spans)])
    Xc, Yc, th = road.centre(ss)
    out, i = [], 0
    for (d, width, *_), st in zip(marks, starts):
        sl = slice(i, i + len(st))
        i += len(st)
        sn, cs = np.sin(th[sl]), np.cos(th[sl])
        lx, ly = Xc[sl] - (d + width / 2) * sn, Yc[sl] + (d + width / 2) * cs
        rx, ry = Xc[sl] - (d - width / 2) * sn, Yc[sl] + (d - width / 2) * cs
        xs = np.concatenate([lx, rx[:, ::-1]], axis=1)
        ys = np.concatenate([ly, ry[:, ::-1]], axis=1)
        out.append(np.stack([xs, ys, np.zeros_like(xs)], axis=-1))
    return out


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


def _blobs(road: Road, seed: int, stream: int, s0: float, s1: float, per_block: int, d_range, size_range, n_vert=10):
    """World-anchored random ellipses on the ground: polygons ``(P, n_vert, 3)`` and a value in [-1, 1] each."""
    t = np.linspace(0, 2 * np.pi, n_vert, endpoint=False)
    blocks = range(math.floor(s0 / _BLOCK), math.floor(s1 / _BLOCK) + 1)
    params = [_block_params(seed, stream, b, per_block, tuple(d_range), tuple(size_range)) for b in blocks]
    s, d, a, e, rot, v = np.concatenate(params).T
    keep = (s >= s0 - 5.0) & (s <= s1)
    s, d, a, e, rot, v = (x[keep] for x in (s, d, a, e, rot, v))
    X, Y, h = road.to_world(s, d, rot)
    ct, st = np.cos(t), np.sin(t)
    ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
    ex = a[:, None] * ct * ch - e[:, None] * st * sh
    ey = a[:, None] * ct * sh + e[:, None] * st * ch
    return np.stack([X[:, None] + ex, Y[:, None] + ey, np.zeros_like(ex)], -1), v


# car geometry: boxes (centre x, half length, half width, z low, z high) in the car frame, with shade factors
_CAR_BOXES = (
    (0.0, 0.46 * CAR_LENGTH, 0.45 * CAR_WIDTH, 0.0, 0.35, 0.15),  # wheels / underbody, dark
    (0.0, 0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH, 0.3, 1.0, 1.0),  # body
    (-0.3, 0.26 * CAR_LENGTH, 0.42 * CAR_WIDTH, 1.0, 1.5, 0.55),  # cabin / glass, darker
)
_FACE_IDX = np.array([[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]])
_BODY_REAR = 6 + 5  # second box, rear face
_FACE_N = np.array([[0, 0, -1], [0, 0, 1], [0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], dtype=float)


def _car_faces(X: float, Y: float, h: float):
    """Faces of one car: polygons ``(F, 4, 3)``, outward normals ``(F, 3)``, shade ``(F,)`` (world frame)."""
    c, s = math.cos(h), math.sin(h)
    polys, normals, shade = [], [], []
    for cxo, hl, hw, z0, z1, k in _CAR_BOXES:
        lx = cxo + hl * np.array([-1, 1, 1, -1, -1, 1, 1, -1])
        ly = hw * np.array([-1, -1, 1, 1, -1, -1, 1, 1])
        lz = np.array([z0] * 4 + [z1] * 4)
        corners = np.column_stack([X + c * lx - s * ly, Y + s * lx + c * ly, lz])
        polys.append(corners[_FACE_IDX])
        n = _FACE_N.copy()
        n[:, :2] = np.column_stack([c * _FACE_N[:, 0] - s * _FACE_N[:, 1], s * _FACE_N[:, 0] + c * _FACE_N[:, 1]])
        normals.append(n)
        shade.append(np.full(6, k))
    return np.concatenate(polys), np.concatenate(normals), np.concatenate(shade)


def _car_shadow(X: float, Y: float, h: float, sun: np.ndarray) -> np.ndarray:
    """Ground shadow polygon ``(1, n, 3)`` of a car box cast by the sun (plus its footprint)."""
    c, s = math.cos(h), math.sin(h)
    lx = 0.5 * CAR_LENGTH * np.array([-1, 1, 1, -1])
    ly = 0.5 * CAR_WIDTH * np.array([-1, -1, 1, 1])
    foot = np.column_stack([X + c * lx - s * ly, Y + s * lx + c * ly])
    throw = 1.3 * sun[:2] / max(sun[2], 0.2)  # 1.3 m of box height
    pts = np.concatenate([foot, foot - throw]).astype(np.float32)
    hull = cv2.convexHull(pts)[:, 0, :].astype(float)
    return np.column_stack([hull, np.zeros(len(hull))])[None]


# ---------------------------------------------------------------------- one frame
def render_scene(scene: Scene, config: CameraConfig, appearance: Appearance) -> np.ndarray:
    """Draw one scene before colour jitter: float32 RGB ``(H, W, 3)`` in ``[0, 1]``."""
    road, (s_e, d_e, mu_e) = scene.road, scene.ego
    ap = appearance
    X, Y, hd = road.to_world(s_e, d_e, mu_e)
    height = config.height + ap.height
    pitch = config.pitch + ap.pitch
    P = _Painter(config, (float(X), float(Y), float(hd)), height, pitch)
    Hs, Ws = P.size
    cv = P.canvas

    # sky: vertical gradient down to the horizon
    v_h = P.cy - P.f * math.tan(math.radians(pitch))
    rows = np.arange(Hs, dtype=np.float32)
    w = np.clip(rows / max(v_h, 1.0), 0.0, 1.0)[:, None]
    cv[:] = ((1 - w) * ap.sky_top + w * ap.sky_horizon)[:, None, :].astype(np.float32)

    # distant tree line, anchored to world azimuth (moves with the ego's heading)
    cols = np.linspace(-0.5, Ws - 0.5, 65)
    alpha = np.arctan2(P.cx - cols, P.f)  # azimuth of each column, left positive (ignoring pitch)
    world_az = hd + alpha
    a, k, ph = ap.treeline_shape.T
    elev = 0.004 + np.abs((a[None, :] * np.sin(k[None, :] * world_az[:, None] + ph[None, :])).sum(1))
    pts = P.row_of_direction(np.cos(elev) * np.cos(alpha), np.cos(elev) * np.sin(alpha), np.sin(elev))
    top = np.column_stack([cols, pts[:, 1]])
    poly = np.concatenate([top, [[Ws + 1.0, v_h + 2.0], [-1.0, v_h + 2.0]]])
    cv2.fillPoly(cv, [np.round(poly * 16).astype(np.int32)], ap.treeline.tolist(), lineType=cv2.LINE_8, shift=4)

    # ground plane (verge), as a huge square around the camera
    R = 3000.0
    ground = np.array([[[X - R, Y - R, 0], [X + R, Y - R, 0], [X + R, Y + R, 0], [X - R, Y + R, 0]]], float)
    P.polys(ground, ap.verge)

    s0, s1 = s_e - 15.0, s_e + config.draw_distance
    s = np.concatenate([np.arange(s0, s_e + 40.0, 0.5), np.arange(s_e + 40.0, s1 + 1e-9, 2.0)])
    edge = road.edge_half_width
    # verge patches (grass tufts, dirt), world-anchored
    if ap.verge_patch_contrast > 0:
        vb, vv = _blobs(road, scene.seed, _VERGE, s0, s1, 14, (-4 * edge, 4 * edge), (0.6, 3.5))
        P.polys(vb, np.clip(ap.verge * (1.0 + 2 * ap.verge_patch_contrast * vv[:, None]), 0, 1))

    # asphalt and its repair patches
    centre = road.centre(s)
    P.polys(_strip(centre, -edge, edge), ap.asphalt, disjoint=True)
    if ap.asphalt_patch_contrast > 0:
        ab, av = _blobs(road, scene.seed, _ASPHALT, s0, s1, 8, (-0.7 * edge, 0.7 * edge), (0.4, 1.8))
        P.polys(ab, np.clip(ap.asphalt * (1.0 + ap.asphalt_patch_contrast * av[:, None] * 2), 0, 1))

    # lane markings (solid or dashed, anchored to the road)
    dashed = [m for m in ap.markings if m[2] > 0]
    for m, polys in zip(dashed, _dashes(road, s0, s1, [m[:5] for m in dashed]) if dashed else []):
        P.polys(polys, m[5], disjoint=True)
    for d, wd, dash, _, _, colour in ap.markings:
        if dash == 0:
            P.polys(_strip(centre, d - wd / 2, d + wd / 2), colour, disjoint=True)

    # snow lying on the road
    if ap.snow_cover > 0:
        n = int(round(30 * ap.snow_cover))
        sb, sv = _blobs(road, scene.seed, _SNOW, s0, s1, n, (-edge * 0.9, edge * 0.9), (0.2, 1.2))
        P.polys(sb, np.clip(ap.verge[None, :] * (0.97 + 0.03 * sv[:, None]), 0, 1))

    # shadows on the ground: trees beside the road, cars under the sun
    mask = np.zeros((Hs, Ws), np.float32)
    if ap.tree_shadows:
        tb, _ = _blobs(road, scene.seed, _SHADOW, s0, s1, 6, (-edge - 2.0, edge + 2.0), (1.5, 5.0), n_vert=14)
        P.polys(tb, 1.0, target=mask)
    obs = scene.obstacles
    if len(obs):
        OX, OY, OH = road.to_world(obs[:, 0], obs[:, 1], obs[:, 2])
    for i in range(len(obs)):
        P.polys(_car_shadow(OX[i], OY[i], OH[i], ap.sun), 1.0, target=mask)
    if mask.any():
        mask = cv2.GaussianBlur(mask, (0, 0), 0.7 * P.ss)
        cv *= (1.0 - ap.shadow_strength * mask)[..., None]

    # obstacle cars: far to near, back faces culled, Lambert shading
    if len(obs):
        cam_pos = P.origin
        dist = np.hypot(OX - cam_pos[0], OY - cam_pos[1])
        for i in np.argsort(-dist, kind="stable"):
            faces, normals, shade = _car_faces(OX[i], OY[i], OH[i])
            centres = faces.mean(axis=1)
            visible = np.einsum("ij,ij->i", normals, cam_pos - centres) > 0
            base = ap.car_palette[i % len(ap.car_palette)]
            light = ap.ambient + (1 - ap.ambient) * np.clip(normals @ ap.sun, 0.0, 1.0)
            col = np.clip(base[None, :] * (shade * light)[:, None], 0, 1)
            col[shade < 0.5] = 0.08 * light[shade < 0.5, None]  # wheels: near black
            col[(shade > 0.5) & (shade < 0.9)] = 0.35 * base + 0.25 * ap.sky_horizon  # glass reflects the sky
            P.polys(faces[visible], col[visible])
            if visible[_BODY_REAR]:  # tail lights on the rear face, when it faces the camera
                _tail_lights(P, OX[i], OY[i], OH[i])

    # fog: blend towards the fog colour by ground distance of each row
    if math.isfinite(ap.fog_visibility):
        y = (rows - P.cy) / P.f
        th = math.radians(pitch)
        denom = math.sin(th) + y * math.cos(th)
        dist = np.where(denom > 1e-6, height * (math.cos(th) - y * math.sin(th)) / np.maximum(denom, 1e-6), np.inf)
        fog = (1.0 - np.exp(-dist / ap.fog_visibility)).astype(np.float32)[:, None, None]
        cv *= 1.0 - fog
        cv += fog * ap.fog_colour.astype(np.float32)

    H, W = config.image_size
    return cv2.resize(cv, (W, H), interpolation=cv2.INTER_AREA) if P.ss > 1 else cv.copy()


def _tail_lights(P: _Painter, X: float, Y: float, h: float) -> None:
    c, s = math.cos(h), math.sin(h)
    x = -0.5 * CAR_LENGTH - 0.01
    quads = []
    for side in (-1.0, 1.0):
        ly = side * np.array([0.55, 0.9, 0.9, 0.55])
        lz = np.array([0.65, 0.65, 0.9, 0.9])
        quads.append(np.column_stack([X + c * x - s * ly, Y + s * x + c * ly, lz]))
    P.polys(np.array(quads), np.array([0.85, 0.05, 0.05]))


# ---------------------------------------------------------------------- batch post-processing
def _jitter(img: np.ndarray, ap: Appearance) -> np.ndarray:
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
        lum = cv2.transform(img, _LUMA)[..., None]
        img -= lum
        img *= ap.saturation
        img += lum
    return img


_LUMA = np.array([[0.299, 0.587, 0.114]], np.float32)


def render_batch(scenes: Sequence[Scene], config: CameraConfig, randomization: Randomization) -> np.ndarray:
    """Scenes -> uint8 RGB ``(B, H, W, 3)``; see :class:`examples.vehicle.camera.Camera`."""
    H, W = config.image_size
    aps = [_appearance(sc.seed, sc.road, randomization) for sc in scenes]
    img = np.stack([render_scene(sc, config, ap) for sc, ap in zip(scenes, aps)])
    # ground texture (per episode, low frequency) and snowflakes (per frame)
    for b, (sc, ap) in enumerate(zip(scenes, aps)):
        frng = np.random.default_rng([sc.seed, _FRAME, sc.frame])
        if ap.texture > 0:
            img[b] *= _texture(sc.seed, H, W, config.horizon_row(config.pitch + ap.pitch), ap.texture)
        if ap.weather == "snow":
            n = int(0.004 * H * W)
            r, c = frng.integers(0, H, n), frng.integers(0, W, n)
            img[b, r, c] = 0.5 * img[b, r, c] + 0.5
        if ap.noise_std > 0:
            img[b] += np.float32(ap.noise_std) * frng.standard_normal((H, W, 3), dtype=np.float32)
    for b, ap in enumerate(aps):
        _jitter(img[b], ap)
        if ap.blur_sigma > 0:
            img[b] = cv2.GaussianBlur(img[b], (0, 0), ap.blur_sigma)
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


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


_CACHE: dict = {}


def _appearance(seed: int, road: Road, randomization: Randomization) -> Appearance:
    key = (seed, road.lane_half_width, road.edge_half_width, randomization)
    ap = _CACHE.get(key)
    if ap is None:
        if len(_CACHE) > 4096:
            _CACHE.clear()
        ap = _CACHE[key] = sample_appearance(seed, road, randomization)
    return ap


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
