"""Geometry of the synthetic pinhole front camera: intrinsics, mounting, frames, projection and clipping.

Frames and signs (see also :mod:`examples.vehicle.sim.road`):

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraConfig", "camera_rotation", "world_to_camera", "clip_near"]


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
        mode: aliased edges, about 1.3-1.5x the throughput of the default ``2``
        (``docs/results/benchmarks/RENDER_RESULTS.md``).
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
