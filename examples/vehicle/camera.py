"""Synthetic pinhole front camera: geometry, scenes, and the batched renderer entry point.

Frames and signs (see also :mod:`examples.vehicle.road`):

- World: ``X`` east, ``Y`` north, ``Z`` up (m). Ego pose from the curvilinear state ``(s, d, mu)``:
  ``d > 0`` is to the **left** of the centreline, ``mu`` is the heading relative to the road tangent,
  counter-clockwise positive.
- Vehicle: ``f`` forward, ``l`` left, ``u`` up (m), origin at the ego reference point (CoG) on the ground.
  The camera sits ``forward`` metres ahead of it at height ``height``, pitched ``pitch`` down.
- Camera (OpenCV): ``x`` right, ``y`` down, ``z`` along the optical axis (m). With pitch ``theta``::

      x = -l,   y = -f sin(theta) - u cos(theta),   z = f cos(theta) - u sin(theta)

- Pixels (OpenCV): ``col = fx x / z + cx``, ``row = fy y / z + cy``; integer coordinates are pixel centres,
  ``fx = fy = (W / 2) / tan(hfov / 2)``, ``cx = (W - 1) / 2``, ``cy = principal_row * H - 0.5``. The default
  ``principal_row = 0.35`` keeps most of the picture on the road: the render is the lower part of a taller
  sensor image, as the reference network saw a crop of its camera's render. The horizon is at
  ``row = cy - fy tan(pitch)``.

Example
-------
>>> from examples.vehicle.road import s_bend
>>> from examples.vehicle.camera import Camera, Scene
>>> cam = Camera()
>>> images = cam.render([Scene(s_bend(), ego=(10.0, 0.5, 0.0), obstacles=[(30.0, 1.2)], seed=0)])
>>> images.shape
(1, 80, 200, 3)

Run ``python -m examples.vehicle.camera --montage docs/camera_montage.png`` for a sheet of sample frames.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from examples.vehicle.road import Road

__all__ = ["CameraConfig", "Scene", "Camera", "camera_rotation", "world_to_camera", "clip_near", "main"]


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics, mounting and rendering settings of the front camera.

    Parameters
    ----------
    image_size : (int, int)
        ``(H, W)`` in pixels.
    hfov : float
        Horizontal field of view (degrees); the reference rig has 130.
    height : float
        Mounting height above the ground (m); 1.77 in the reference rig.
    pitch : float
        Downward pitch (degrees); about 5 in the reference rig.
    forward : float
        Mount position ahead of the ego reference point (m).
    principal_row : float
        Principal point row as a fraction of ``H`` (see the module notes).
    near : float
        Near clipping plane (m along the optical axis); nothing closer, nothing behind, is drawn.
    draw_distance : float
        Road drawn up to this arc length ahead of the ego (m).
    supersample : int
        Render at this integer multiple of the size, then area-downsample (anti-aliasing). ``1`` is the fast
        mode: aliased edges, about 1.3-1.5x the throughput of the default ``2`` (``benchmarks/RENDER_RESULTS.md``).
    """

    image_size: tuple[int, int] = (80, 200)
    hfov: float = 100.0
    height: float = 1.77
    pitch: float = 5.0
    forward: float = 0.5
    principal_row: float = 0.35
    near: float = 0.3
    draw_distance: float = 120.0
    supersample: int = 2

    def __post_init__(self):
        H, W = (int(v) for v in self.image_size)
        if H < 4 or W < 4:
            raise ValueError(f"image_size must be (H, W) with both >= 4; got {self.image_size!r}")
        object.__setattr__(self, "image_size", (H, W))
        if not 1.0 <= self.hfov < 179.0:
            raise ValueError(f"hfov must be in [1, 179) degrees; got {self.hfov}")
        if not self.height > 0:
            raise ValueError(f"height must be > 0 m; got {self.height}")
        if not -45.0 < self.pitch < 45.0:
            raise ValueError(f"pitch must be in (-45, 45) degrees; got {self.pitch}")
        if not self.near > 0:
            raise ValueError(f"near must be > 0 m; got {self.near}")
        if not self.draw_distance > 0:
            raise ValueError(f"draw_distance must be > 0 m; got {self.draw_distance}")
        if int(self.supersample) != self.supersample or self.supersample < 1:
            raise ValueError(f"supersample must be a positive integer; got {self.supersample}")

    @property
    def fx(self) -> float:
        """Focal length in pixels (``fx = fy``)."""
        return 0.5 * self.image_size[1] / math.tan(math.radians(self.hfov) / 2)

    @property
    def cx(self) -> float:
        """Principal point column (pixels)."""
        return (self.image_size[1] - 1) / 2

    @property
    def cy(self) -> float:
        """Principal point row (pixels)."""
        return self.principal_row * self.image_size[0] - 0.5

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix, shape (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fx, self.cy], [0.0, 0.0, 1.0]])

    def horizon_row(self, pitch: float | None = None) -> float:
        """Image row of the horizon for ``pitch`` (degrees; default the configured one)."""
        p = self.pitch if pitch is None else pitch
        return self.cy - self.fx * math.tan(math.radians(p))

    def project(self, points_cam) -> np.ndarray:
        """Camera-frame points ``(N, 3)`` (m, ``z > 0``) -> pixel coordinates ``(N, 2)`` as ``(col, row)``."""
        p = np.asarray(points_cam, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points_cam must have shape (N, 3); got {p.shape}")
        z = p[:, 2]
        if np.any(z <= 0):
            raise ValueError("points_cam must lie in front of the camera (z > 0); clip with clip_near first")
        return np.column_stack([self.fx * p[:, 0] / z + self.cx, self.fx * p[:, 1] / z + self.cy])


def camera_rotation(pitch: float) -> np.ndarray:
    """Rotation ``(3, 3)`` from vehicle ``(f, l, u)`` to camera ``(x, y, z)`` for ``pitch`` down (degrees)."""
    t = math.radians(pitch)
    c, s = math.cos(t), math.sin(t)
    return np.array([[0.0, -1.0, 0.0], [-s, 0.0, -c], [c, 0.0, -s]])


def world_to_camera(points_world, pose, *, height: float, pitch: float, forward: float = 0.0) -> np.ndarray:
    """World points ``(..., 3)`` (m) -> camera frame ``(..., 3)`` for an ego at ``pose``.

    Parameters
    ----------
    points_world : array_like, shape (..., 3)
        ``(X, Y, Z)`` in metres.
    pose : (float, float, float)
        Ego ``(X, Y, heading)`` in the world (m, m, rad).
    height, pitch, forward : float
        Camera mounting: height (m), pitch down (degrees), offset ahead of the ego reference point (m).
    """
    p = np.asarray(points_world, dtype=float)
    X, Y, h = (float(v) for v in pose)
    c, s = math.cos(h), math.sin(h)
    # vehicle frame: rotate by -heading about Z, after moving the origin to the camera
    cam_x, cam_y = X + forward * c, Y + forward * s
    dx, dy, dz = p[..., 0] - cam_x, p[..., 1] - cam_y, p[..., 2] - height
    flu = np.stack([c * dx + s * dy, -s * dx + c * dy, dz], axis=-1)
    return flu @ camera_rotation(pitch).T


def clip_near(poly_cam: np.ndarray, near: float) -> np.ndarray:
    """Clip a polygon ``(n, 3)`` in the camera frame to ``z >= near`` (Sutherland-Hodgman, one plane).

    Returns the clipped polygon ``(m, 3)``; ``m = 0`` when it lies wholly behind the plane.
    """
    p = np.asarray(poly_cam, dtype=float)
    z = p[:, 2] - near
    inside = z >= 0
    if inside.all():
        return p
    if not inside.any():
        return p[:0]
    q = np.roll(p, -1, axis=0)
    zq = np.roll(z, -1)
    cross = inside != (zq >= 0)
    t = np.where(cross, z / np.where(cross, z - zq, 1.0), 0.0)
    hit = p + t[:, None] * (q - p)
    # per edge (p_i -> p_{i+1}): emit p_i if inside, then the crossing point if the edge crosses
    cand = np.stack([p, hit], axis=1).reshape(-1, 3)
    keep = np.stack([inside, cross], axis=1).reshape(-1)
    return cand[keep]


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


class Camera:
    """Front camera renderer: scenes -> RGB images, batched, seeded and deterministic.

    Parameters
    ----------
    config : CameraConfig, optional
        Geometry and rendering settings.
    randomization : examples.vehicle.render.Randomization, optional
        Domain-randomisation ranges; default the full ranges, ``Randomization.none()`` for nominal images.

    Notes
    -----
    The same ``(scene, config, randomization)`` always gives the same image, independent of the batch it is
    rendered in.
    """

    def __init__(self, config: CameraConfig | None = None, randomization=None):
        from examples.vehicle.render import Randomization

        self._config = CameraConfig() if config is None else config
        if not isinstance(self._config, CameraConfig):
            raise TypeError(f"config must be a CameraConfig; got {type(self._config).__name__}")
        self._rand = Randomization() if randomization is None else randomization
        if not isinstance(self._rand, Randomization):
            raise TypeError(f"randomization must be a Randomization; got {type(self._rand).__name__}")

    @property
    def config(self) -> CameraConfig:
        """Camera settings."""
        return self._config

    @property
    def randomization(self):
        """Domain-randomisation ranges."""
        return self._rand

    def __repr__(self) -> str:
        return f"Camera({self._config!r}, {self._rand!r})"

    def render(self, scenes: Sequence[Scene]) -> np.ndarray:
        """Render a batch of scenes.

        Parameters
        ----------
        scenes : sequence of Scene, length B

        Returns
        -------
        ndarray of uint8, shape (B, H, W, 3)
            RGB images.
        """
        from examples.vehicle import render as _render

        scenes = list(scenes)
        for i, sc in enumerate(scenes):
            if not isinstance(sc, Scene):
                raise TypeError(f"scenes[{i}] must be a Scene; got {type(sc).__name__}")
        H, W = self._config.image_size
        if not scenes:
            return np.zeros((0, H, W, 3), np.uint8)
        return _render.render_batch(scenes, self._config, self._rand)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m examples.vehicle.camera --montage PATH [--rows R --cols C --seed S]``."""
    parser = argparse.ArgumentParser(prog="python -m examples.vehicle.camera", description=main.__doc__)
    parser.add_argument("--montage", required=True, help="output PNG path")
    parser.add_argument("--rows", type=int, default=6)
    parser.add_argument("--cols", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scale", type=int, default=2, help="nearest-neighbour upscaling of each frame")
    args = parser.parse_args(argv)
    from examples.vehicle import render as _render

    _render.write_montage(args.montage, rows=args.rows, cols=args.cols, seed=args.seed, scale=args.scale)
    print(f"wrote {args.montage}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
