"""What the front camera looks at: a :class:`Scene` (road, ego pose, obstacle cars, seeds), and the world
geometry of a batch of frames as layers of polygons, back to front.

Layers: distant tree line (world-anchored by azimuth), verge, verge patches, asphalt, asphalt patches, lane
markings, snow, then ground shadows (trees, cars, by sun direction), then obstacle cars as shaded boxes sorted far
to near (painter's algorithm; back faces culled). Details on the ground are seeded per 50 m block of road, so they
stay put in the world while the ego drives past. The geometry of a chunk of frames is built with array operations
over all of them (one centreline evaluation per road).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from examples.vehicle.camera.appearance import _ASPHALT, _SHADOW, _SNOW, _VERGE, Appearance, _Episode
from examples.vehicle.camera.geometry import CameraConfig
from examples.vehicle.sim.road import CAR_LENGTH, CAR_WIDTH, Road

__all__ = ["Scene"]


@dataclass(frozen=True, eq=False)
class Scene:
    """One frame to render.

    Parameters
    ----------
    road : Road
        The road.
    ego : (float, float, float)
        Ego ``(s, d, mu)``: arc length (m), lateral offset (m, left positive), relative heading (rad, CCW).
    obstacles : array_like, shape (n, 2) or (n, 3)
        Static cars ``(s, d[, mu])`` in the same frame; ``mu`` defaults to 0 (aligned with the road).
    seed : int
        Episode appearance seed (colours, weather, camera jitter, world-anchored details); keep it fixed over
        an episode so a sequence looks consistent.
    frame : int
        Frame index; seeds the per-frame randomness (sensor noise, snowflakes).
    """

    road: Road
    ego: tuple[float, float, float]
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    seed: int = 0
    frame: int = 0

    def __post_init__(self):
        if not isinstance(self.road, Road):
            raise TypeError(f"road must be a Road; got {type(self.road).__name__}")
        ego = np.asarray(self.ego, dtype=float).ravel()
        if ego.shape != (3,) or not np.all(np.isfinite(ego)):
            raise ValueError(f"ego must be three finite numbers (s, d, mu); got {self.ego!r}")
        object.__setattr__(self, "ego", tuple(float(v) for v in ego))
        obs = np.asarray(self.obstacles, dtype=float)
        if obs.size == 0:
            obs = np.zeros((0, 3))
        if obs.ndim != 2 or obs.shape[1] not in (2, 3):
            raise ValueError(f"obstacles must have shape (n, 2) or (n, 3); got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("obstacles must be finite")
        if obs.shape[1] == 2:
            obs = np.column_stack([obs, np.zeros(len(obs))])
        obs.flags.writeable = False
        object.__setattr__(self, "obstacles", obs)
        for name in ("seed", "frame"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be a non-negative integer; got {v!r}")
            object.__setattr__(self, name, int(v))


_BLOCK = 50.0  # m of road per block of world-anchored details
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
