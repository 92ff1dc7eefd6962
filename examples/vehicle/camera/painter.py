"""Painter of the synthetic front camera: projects the layers of :mod:`examples.vehicle.camera.scene` and draws
them with OpenCV, then fog, downsampling, colour jitter, noise and blur.

Each frame's polygons are projected and clipped at the near plane in one go, and what an episode shares
(appearance, sky, fog) is computed once; the arithmetic is that of drawing polygon by polygon, so the images are
the same to the bit.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import cv2
import numpy as np

from examples.vehicle.camera.appearance import (
    _FRAME,
    Appearance,
    Randomization,
    _Episode,
    _episode,
    sample_appearance,
)
from examples.vehicle.camera.geometry import CameraConfig
from examples.vehicle.camera.scene import Scene, _Frame, _frames, _runs, _split

__all__ = ["render_scene", "render_batch"]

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

    The Sutherland-Hodgman step of :func:`examples.vehicle.camera.geometry.clip_near`, for all of them at once.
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
    """Scenes -> uint8 RGB ``(B, H, W, 3)``; see :class:`examples.vehicle.camera.renderer.Camera`."""
    eps = _episodes(scenes, randomization, config)
    out = np.empty((len(scenes), *config.image_size, 3), np.uint8)
    work = _Work(config)
    for a in range(0, len(scenes), _CHUNK):
        for b, fr in enumerate(_frames(scenes[a : a + _CHUNK], config, eps[a : a + _CHUNK]), a):
            _paint(fr, _project(fr, config), config, work.canvas, work.image)
            _finish(work, fr.scene, fr.ep, config)
            np.copyto(out[b], work.image, casting="unsafe")
    return out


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
