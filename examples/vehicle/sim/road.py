"""Reference paths defined by a curvature profile, and the curvilinear (Frenet) frame along them.

Conventions (used by the whole vehicle case study):

- World frame: ``X`` east, ``Y`` north, metres; headings in radians, counter-clockwise from ``+X``.
- Curvilinear frame: ``s`` arc length along the centreline (m); ``d`` signed lateral offset, positive to the
  **left** of the direction of travel (m); ``mu`` heading relative to the road tangent, counter-clockwise
  positive (rad).
- ``kappa(s) > 0`` turns left (counter-clockwise), so ``heading'(s) = kappa(s)`` and ``1 - d kappa`` is the
  metric factor of paper eq. 12.

A :class:`CurvatureProfile` is piecewise linear in ``s`` (knots ``s_i``, values ``kappa_i``) and holds its end
values outside ``[0, L]``. Piecewise-linear curvature gives clothoid transitions, an exact heading (piecewise
quadratic) and an exact CasADi form, so the NMPC and the simulator see the same road. The centreline is
integrated with 3-point Gauss-Legendre quadrature on a fine grid and evaluated between grid points by the same
quadrature, so positions are accurate to far below a micrometre; beyond the ends the road continues as the arc
(or line) of its end curvature, in closed form.

Example
-------
>>> road = s_bend(kappa=0.03)
>>> X, Y, heading = road.to_world(10.0, 1.0, mu=0.1)
>>> s, d = road.to_curvilinear(X, Y)
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from examples.vehicle.constants import CAR_LENGTH, CAR_WIDTH, EDGE_HALF_WIDTH, LANE_HALF_WIDTH

__all__ = [
    "CurvatureProfile",
    "Road",
    "straight",
    "arc",
    "s_bend",
    "random_road",
    "car_corners",
    "car_polygons",
]

# 3-point Gauss-Legendre nodes/weights on [-1, 1]
_GL_X = np.array([-math.sqrt(3.0 / 5.0), 0.0, math.sqrt(3.0 / 5.0)])
_GL_W = np.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])


def _as_float_array(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite; got NaN or infinity")
    return arr


class CurvatureProfile:
    """Piecewise-linear curvature ``kappa(s)`` (1/m) over arc length ``s`` (m).

    Parameters
    ----------
    s : array_like, shape (n,)
        Knots, strictly increasing, starting at 0 (m); ``n >= 2``.
    kappa : array_like, shape (n,)
        Curvature at the knots (1/m), positive turns left.

    Notes
    -----
    Outside ``[0, L]`` the profile holds its end values (``np.interp`` semantics), in both the NumPy and the
    CasADi forms.
    """

    def __init__(self, s, kappa):
        s = _as_float_array("s", s).ravel().copy()
        kappa = _as_float_array("kappa", kappa).ravel().copy()
        if s.shape != kappa.shape:
            raise ValueError(f"s and kappa must have the same length; got {s.size} and {kappa.size}")
        if s.size < 2:
            raise ValueError(f"s needs at least 2 knots; got {s.size}")
        if s[0] != 0.0:
            raise ValueError(f"s must start at 0; got s[0] = {s[0]}")
        if np.any(np.diff(s) <= 0):
            raise ValueError("s must be strictly increasing")
        s.flags.writeable = False
        kappa.flags.writeable = False
        self._s = s
        self._k = kappa
        self._slope = np.diff(kappa) / np.diff(s)
        # heading change from s = 0 to each knot: exact trapezoid for piecewise-linear kappa
        self._theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[:-1] + kappa[1:]) * np.diff(s))])

    @property
    def knots(self) -> np.ndarray:
        """Knot positions ``s_i``, shape (n,) (m), read-only."""
        return self._s

    @property
    def values(self) -> np.ndarray:
        """Curvature at the knots, shape (n,) (1/m), read-only."""
        return self._k

    @property
    def length(self) -> float:
        """Arc length ``L`` covered by the knots (m)."""
        return float(self._s[-1])

    @property
    def max_abs(self) -> float:
        """``max |kappa|`` (1/m)."""
        return float(np.max(np.abs(self._k)))

    def __repr__(self) -> str:
        return f"CurvatureProfile(length={self.length:g} m, knots={self._s.size}, max|kappa|={self.max_abs:.4g})"

    def __call__(self, s) -> np.ndarray:
        """Curvature at ``s`` (any shape, m) -> same shape (1/m)."""
        return np.interp(np.asarray(s, dtype=float), self._s, self._k)

    def heading(self, s) -> np.ndarray:
        """Heading change ``integral_0^s kappa`` (rad), exact; ``s`` any shape (m)."""
        s = np.asarray(s, dtype=float)
        sc = np.clip(s, 0.0, self._s[-1])
        j = np.clip(np.searchsorted(self._s, sc, side="right") - 1, 0, self._s.size - 2)
        t = sc - self._s[j]
        inside = self._theta[j] + self._k[j] * t + 0.5 * self._slope[j] * t * t
        return inside + np.interp(sc, self._s, self._k) * (s - sc)

    def casadi(self, s, method: str = "interpolant"):
        """Symbolic ``kappa(s)`` for CasADi (SX or MX ``s``), identical to the NumPy form.

        Parameters
        ----------
        s : casadi.SX or casadi.MX or float
            Arc length (m).
        method : {"interpolant", "ramps"}
            ``"interpolant"`` calls a ``casadi.interpolant`` (linear; compact for many knots);
            ``"ramps"`` writes the profile as a sum of ``fmax`` ramps (plain SX, best for few knots).
        """
        import casadi as ca

        sc = ca.fmin(ca.fmax(s, self._s[0]), self._s[-1])
        if method == "interpolant":
            return self._interpolant(sc)
        if method == "ramps":
            out = self._k[0] + self._slope[0] * sc
            for i in range(1, self._s.size - 1):
                change = self._slope[i] - self._slope[i - 1]
                if change != 0.0:
                    out = out + change * ca.fmax(sc - self._s[i], 0.0)
            return out
        raise ValueError(f"method must be 'interpolant' or 'ramps'; got {method!r}")

    def function(self, method: str = "interpolant"):
        """Named ``casadi.Function`` ``kappa(s) -> kappa`` (see :meth:`casadi`)."""
        import casadi as ca

        s = ca.SX.sym("s")
        return ca.Function("kappa", [s], [self.casadi(s, method)], ["s"], ["kappa"])

    @cached_property
    def _interpolant(self):
        import casadi as ca

        return ca.interpolant("kappa_table", "linear", [self._s.tolist()], self._k.tolist())


class Road:
    """A reference path: centreline from a curvature profile, lane and road-edge half-widths.

    Parameters
    ----------
    profile : CurvatureProfile
        Curvature ``kappa(s)``.
    lane_half_width : float
        Lane boundary ``|d|`` (m); default 2 m (paper protocol).
    edge_half_width : float
        Asphalt edge ``|d|`` for rendering (m); at least ``lane_half_width``.
    grid_step : float
        Integration grid spacing (m).
    origin : tuple of float
        World pose ``(X, Y, heading)`` of ``s = 0`` (m, m, rad).
    """

    def __init__(
        self,
        profile: CurvatureProfile,
        *,
        lane_half_width: float = LANE_HALF_WIDTH,
        edge_half_width: float = EDGE_HALF_WIDTH,
        grid_step: float = 0.1,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ):
        if not isinstance(profile, CurvatureProfile):
            raise TypeError(f"profile must be a CurvatureProfile; got {type(profile).__name__}")
        if not lane_half_width > 0:
            raise ValueError(f"lane_half_width must be > 0; got {lane_half_width}")
        if not edge_half_width >= lane_half_width:
            raise ValueError(f"edge_half_width must be >= lane_half_width ({lane_half_width}); got {edge_half_width}")
        if not grid_step > 0:
            raise ValueError(f"grid_step must be > 0; got {grid_step}")
        origin = tuple(float(v) for v in _as_float_array("origin", origin).ravel())
        if len(origin) != 3:
            raise ValueError(f"origin must be (X, Y, heading); got {len(origin)} values")
        self._profile = profile
        self._lane = float(lane_half_width)
        self._edge = float(edge_half_width)
        self._origin = origin
        n = max(1, math.ceil(profile.length / grid_step))
        self._h = profile.length / n
        self._sg = np.linspace(0.0, profile.length, n + 1)
        dx, dy = self._quad(self._sg[:-1], np.full(n, self._h))
        self._xg = origin[0] + np.concatenate([[0.0], np.cumsum(dx)])
        self._yg = origin[1] + np.concatenate([[0.0], np.cumsum(dy)])

    # ------------------------------------------------------------------ properties
    @property
    def profile(self) -> CurvatureProfile:
        """The curvature profile."""
        return self._profile

    @property
    def length(self) -> float:
        """Arc length ``L`` of the defined road (m); it extends beyond as its end arcs."""
        return self._profile.length

    @property
    def lane_half_width(self) -> float:
        """Lane boundary ``|d|`` (m)."""
        return self._lane

    @property
    def edge_half_width(self) -> float:
        """Road-edge ``|d|`` used for rendering (m)."""
        return self._edge

    @property
    def origin(self) -> tuple[float, float, float]:
        """World pose ``(X, Y, heading)`` of ``s = 0``."""
        return self._origin

    def __repr__(self) -> str:
        return (
            f"Road(length={self.length:g} m, lane_half_width={self._lane:g} m, "
            f"edge_half_width={self._edge:g} m, max|kappa|={self._profile.max_abs:.4g} 1/m)"
        )

    # ------------------------------------------------------------------ centreline
    def kappa(self, s) -> np.ndarray:
        """Curvature at ``s`` (any shape, m) -> same shape (1/m)."""
        return self._profile(s)

    def kappa_casadi(self, s, method: str = "interpolant"):
        """Symbolic curvature for CasADi; see :meth:`CurvatureProfile.casadi`."""
        return self._profile.casadi(s, method)

    def heading(self, s) -> np.ndarray:
        """World heading of the centreline tangent at ``s`` (any shape, m) -> same shape (rad)."""
        return self._origin[2] + self._profile.heading(s)

    def centre(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centreline ``(X, Y, heading)`` at ``s`` (any shape, m), each of the shape of ``s``."""
        s = _as_float_array("s", s)
        L = self.length
        sc = np.clip(s, 0.0, L)
        i = np.clip(np.floor(sc / self._h).astype(np.int64), 0, self._sg.size - 2)
        dx, dy = self._quad(self._sg[i], sc - self._sg[i])
        X = self._xg[i] + dx
        Y = self._yg[i] + dy
        # beyond the ends: closed-form arc of the end curvature
        t = s - sc
        if np.any(t != 0.0):
            th = self.heading(sc)
            k = self._profile(sc)
            x = k * t
            sinc = np.sinc(x / np.pi)  # sin(x)/x
            c1 = 0.5 * x * np.sinc(x / (2 * np.pi)) ** 2  # (1 - cos x)/x
            X = X + t * (np.cos(th) * sinc - np.sin(th) * c1)
            Y = Y + t * (np.sin(th) * sinc + np.cos(th) * c1)
        return X, Y, self.heading(s)

    def _quad(self, s0: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Legendre ``integral_{s0}^{s0+length} (cos, sin)(heading)``, shapes of ``s0``."""
        half = 0.5 * length[..., None]
        nodes = s0[..., None] + half * (1.0 + _GL_X)
        th = self.heading(nodes)
        return (half[..., 0] * (np.cos(th) @ _GL_W), half[..., 0] * (np.sin(th) @ _GL_W))

    # ------------------------------------------------------------------ frames
    def to_world(self, s, d, mu=None):
        """Curvilinear ``(s, d[, mu])`` -> world ``(X, Y[, heading])``.

        Parameters
        ----------
        s, d : array_like
            Arc length and lateral offset (m, positive left); broadcast together.
        mu : array_like, optional
            Heading relative to the road tangent (rad, counter-clockwise positive).

        Returns
        -------
        X, Y : ndarray
            World position (m), broadcast shape.
        heading : ndarray
            World heading ``heading(s) + mu`` (rad), only when ``mu`` is given.
        """
        s, d = np.broadcast_arrays(_as_float_array("s", s), _as_float_array("d", d))
        Xc, Yc, th = self.centre(s)
        X = Xc - d * np.sin(th)
        Y = Yc + d * np.cos(th)
        if mu is None:
            return X, Y
        return X, Y, th + _as_float_array("mu", mu)

    def to_curvilinear(self, X, Y, heading=None, *, tol: float = 1e-10, max_iter: int = 20):
        """World ``(X, Y[, heading])`` -> curvilinear ``(s, d[, mu])`` by the nearest centreline point.

        Parameters
        ----------
        X, Y : array_like
            World position (m); broadcast together.
        heading : array_like, optional
            World heading (rad); then ``mu`` is returned, wrapped to ``(-pi, pi]``.
        tol : float
            Newton tolerance on the tangential residual (m).
        max_iter : int
            Newton iterations after the nearest-grid-point start.

        Returns
        -------
        s, d[, mu] : ndarray
            Broadcast shape. ``s`` may lie outside ``[0, L]`` (the road extends as its end arcs).

        Notes
        -----
        The projection is unique only within the radius of curvature, ``|d| < 1/|kappa|``.
        """
        X, Y = np.broadcast_arrays(_as_float_array("X", X), _as_float_array("Y", Y))
        shape = X.shape
        px, py = X.ravel(), Y.ravel()
        _, idx = self._tree.query(np.column_stack([px, py]))
        s = self._sg[idx].astype(float)
        for _ in range(max_iter):
            cx, cy, th = self.centre(s)
            rx, ry = px - cx, py - cy
            c, sn = np.cos(th), np.sin(th)
            g = rx * c + ry * sn
            dn = -rx * sn + ry * c
            denom = np.maximum(1.0 - self._profile(s) * dn, 0.1)
            s = s + g / denom
            if np.max(np.abs(g), initial=0.0) < tol:
                break
        cx, cy, th = self.centre(s)
        d = -(px - cx) * np.sin(th) + (py - cy) * np.cos(th)
        s, d = s.reshape(shape), d.reshape(shape)
        if heading is None:
            return s, d
        heading = np.broadcast_to(_as_float_array("heading", heading), shape)
        mu = np.angle(np.exp(1j * (heading - th.reshape(shape))))
        return s, d, mu

    @cached_property
    def _tree(self):
        from scipy.spatial import cKDTree

        return cKDTree(np.column_stack([self._xg, self._yg]))

    # ------------------------------------------------------------------ geometry helpers
    def polyline(self, d: float = 0.0, s_start: float = 0.0, s_end: float | None = None, step: float = 1.0):
        """World polyline at lateral offset ``d`` (m) from ``s_start`` to ``s_end``; shape (N, 2) (m)."""
        s_end = self.length if s_end is None else float(s_end)
        if not s_end > s_start:
            raise ValueError(f"s_end must be > s_start ({s_start}); got {s_end}")
        if not step > 0:
            raise ValueError(f"step must be > 0; got {step}")
        n = max(2, math.ceil((s_end - s_start) / step) + 1)
        X, Y = self.to_world(np.linspace(s_start, s_end, n), d)
        return np.column_stack([X, Y])

    def car_corners(self, s, d, mu=0.0, length: float = CAR_LENGTH, width: float = CAR_WIDTH) -> np.ndarray:
        """World corners of cars at curvilinear poses; shape ``(*shape, 4, 2)`` (see :func:`car_corners`)."""
        X, Y, h = self.to_world(s, d, mu)
        return car_corners(X, Y, h, length, width)


# ---------------------------------------------------------------------- factories
def straight(length: float = 300.0, **road_kwargs) -> Road:
    """A straight road of ``length`` (m); ``road_kwargs`` go to :class:`Road`."""
    return Road(CurvatureProfile([0.0, length], [0.0, 0.0]), **road_kwargs)


def arc(length: float = 300.0, kappa: float = 0.02, **road_kwargs) -> Road:
    """A constant-curvature road: a circular arc of curvature ``kappa`` (1/m, > 0 turns left)."""
    return Road(CurvatureProfile([0.0, length], [kappa, kappa]), **road_kwargs)


def s_bend(
    kappa: float = 0.03,
    *,
    lead_in: float = 20.0,
    arc_length: float = 40.0,
    transition: float = 10.0,
    lead_out: float = 60.0,
    **road_kwargs,
) -> Road:
    """An S-bend: straight, clothoid to ``+kappa``, arc, clothoid to ``-kappa``, arc, clothoid, straight."""
    for name, v in [("lead_in", lead_in), ("arc_length", arc_length), ("lead_out", lead_out)]:
        if not v >= 0:
            raise ValueError(f"{name} must be >= 0; got {v}")
    if not transition > 0:
        raise ValueError(f"transition must be > 0; got {transition}")
    seg = [lead_in, transition, arc_length, 2 * transition, arc_length, transition, lead_out]
    val = [0.0, 0.0, kappa, kappa, -kappa, -kappa, 0.0, 0.0]
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], np.diff(s) > 0])  # drop zero-length segments
    return Road(CurvatureProfile(s[keep], np.asarray(val)[keep]), **road_kwargs)


def random_road(
    seed=None,
    *,
    length: float = 300.0,
    kappa_max: float = 0.03,
    wavelength: tuple[float, float] = (40.0, 200.0),
    n_modes: int = 4,
    lead_in: float = 0.0,
    knot_step: float = 1.0,
    **road_kwargs,
) -> Road:
    """A random smooth road: ``kappa(s)`` is a sum of ``n_modes`` random sinusoids, seeded.

    Parameters
    ----------
    seed : int or numpy.random.Generator or None
        Randomness; same seed, same road.
    length : float
        Arc length (m).
    kappa_max : float
        Peak ``|kappa|`` (1/m); each road is scaled to a random peak in ``[0.3, 1] * kappa_max``.
    wavelength : (float, float)
        Range of the sinusoids' wavelengths (m), sampled log-uniformly.
    n_modes : int
        Number of sinusoids.
    lead_in : float
        Straight stretch at the start (m); the curvature then fades in over one shortest wavelength.
    knot_step : float
        Knot spacing of the piecewise-linear profile (m).
    """
    rng = np.random.default_rng(seed)
    if not (0 < wavelength[0] <= wavelength[1]):
        raise ValueError(f"wavelength must satisfy 0 < low <= high; got {wavelength}")
    if n_modes < 1:
        raise ValueError(f"n_modes must be >= 1; got {n_modes}")
    if not kappa_max >= 0:
        raise ValueError(f"kappa_max must be >= 0; got {kappa_max}")
    n = max(2, math.ceil(length / knot_step) + 1)
    s = np.linspace(0.0, length, n)
    lam = np.exp(rng.uniform(np.log(wavelength[0]), np.log(wavelength[1]), n_modes))
    amp = rng.normal(size=n_modes)
    phase = rng.uniform(0, 2 * np.pi, n_modes)
    k = (amp[:, None] * np.sin(2 * np.pi * s[None, :] / lam[:, None] + phase[:, None])).sum(0)
    fade = np.clip((s - lead_in) / wavelength[0], 0.0, 1.0)
    fade = fade * fade * (3 - 2 * fade)  # smoothstep
    k = k * fade
    peak = np.max(np.abs(k))
    scale = rng.uniform(0.3, 1.0) * kappa_max / peak if peak > 0 else 0.0
    return Road(CurvatureProfile(s, k * scale), **road_kwargs)


# ---------------------------------------------------------------------- car boxes
def car_corners(X, Y, heading, length: float = CAR_LENGTH, width: float = CAR_WIDTH) -> np.ndarray:
    """Corners of car boxes centred at world poses.

    Parameters
    ----------
    X, Y, heading : array_like
        Box centre (m) and heading (rad); broadcast together to ``shape``.
    length, width : float
        Box size (m); default 5 x 2 m.

    Returns
    -------
    ndarray, shape ``(*shape, 4, 2)``
        Corners counter-clockwise: rear-right, front-right, front-left, rear-left.
    """
    X, Y, h = np.broadcast_arrays(_as_float_array("X", X), _as_float_array("Y", Y), _as_float_array("heading", heading))
    lx = 0.5 * length * np.array([-1.0, 1.0, 1.0, -1.0])
    ly = 0.5 * width * np.array([-1.0, -1.0, 1.0, 1.0])
    c, sn = np.cos(h)[..., None], np.sin(h)[..., None]
    return np.stack([X[..., None] + c * lx - sn * ly, Y[..., None] + sn * lx + c * ly], axis=-1)


def car_polygons(X, Y, heading, length: float = CAR_LENGTH, width: float = CAR_WIDTH) -> np.ndarray:
    """Car boxes as a shapely ``Polygon`` array of the broadcast shape (see :func:`car_corners`)."""
    import shapely

    return shapely.polygons(car_corners(X, Y, heading, length, width))
