"""Road geometry: integrated centreline vs. curvature, frames round trip, arc length, closed circles."""

import math

import numpy as np
import pytest

from examples.vehicle.sim import road as rd

ROADS = {
    "straight": lambda: rd.straight(200.0),
    "arc": lambda: rd.arc(200.0, kappa=-0.02),
    "s_bend": lambda: rd.s_bend(kappa=0.05),
    "random": lambda: rd.random_road(3, length=250.0, kappa_max=0.05),
}


@pytest.fixture(params=sorted(ROADS))
def road(request):
    return ROADS[request.param]()


def test_curvature_of_integrated_centreline_matches_kappa(road):
    h = 0.01
    s = np.linspace(1.0, road.length - 1.0, 400)
    X, Y = road.to_world(s, 0.0)
    Xp, Yp = road.to_world(s + h, 0.0)
    Xm, Ym = road.to_world(s - h, 0.0)
    dx, dy = (Xp - Xm) / (2 * h), (Yp - Ym) / (2 * h)
    ddx, ddy = (Xp - 2 * X + Xm) / h**2, (Yp - 2 * Y + Ym) / h**2
    kappa_fd = (dx * ddy - dy * ddx) / (dx**2 + dy**2) ** 1.5
    # piecewise-linear kappa has kinks; the central difference is exact elsewhere up to O(h^2)
    np.testing.assert_allclose(kappa_fd, road.kappa(s), atol=2e-4)
    np.testing.assert_allclose(np.hypot(dx, dy), 1.0, atol=1e-6)  # unit speed: s is arc length


def test_heading_is_tangent_direction(road):
    s = np.linspace(0.0, road.length, 101)
    h = 1e-4
    Xp, Yp = road.to_world(s + h, 0.0)
    Xm, Ym = road.to_world(s - h, 0.0)
    wrapped = np.angle(np.exp(1j * road.heading(s)))
    np.testing.assert_allclose(np.arctan2(Yp - Ym, Xp - Xm), wrapped, atol=1e-7)


def test_round_trip_world_curvilinear(road):
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, road.length, 500)
    d = rng.uniform(-3.0, 3.0, 500)
    mu = rng.uniform(-1.0, 1.0, 500)
    X, Y, heading = road.to_world(s, d, mu)
    s2, d2, mu2 = road.to_curvilinear(X, Y, heading)
    np.testing.assert_allclose(s2, s, atol=1e-6)
    np.testing.assert_allclose(d2, d, atol=1e-6)
    np.testing.assert_allclose(mu2, mu, atol=1e-9)


def test_round_trip_beyond_the_ends(road):
    s = np.array([-20.0, -1.0, road.length + 0.5, road.length + 30.0])
    d = np.array([1.0, -1.5, 0.5, -2.0])
    s2, d2 = road.to_curvilinear(*road.to_world(s, d))
    np.testing.assert_allclose(s2, s, atol=1e-6)
    np.testing.assert_allclose(d2, d, atol=1e-6)


def test_extension_is_continuous(road):
    for s0 in (0.0, road.length):
        a = np.array(road.to_world(s0 - 1e-9, 0.7))
        b = np.array(road.to_world(s0 + 1e-9, 0.7))
        np.testing.assert_allclose(a, b, atol=1e-8)


def test_left_is_positive_d():
    road = rd.straight(50.0)  # along +X: left is +Y
    X, Y = road.to_world(10.0, 1.5)
    assert (float(X), float(Y)) == pytest.approx((10.0, 1.5))
    road = rd.arc(50.0, kappa=0.1)  # left turn: centre of the circle is on the left
    X, Y = road.to_world(0.0, 10.0)
    assert (float(X), float(Y)) == pytest.approx((0.0, 10.0))


def test_arc_length_of_polyline(road):
    pts = road.polyline(0.0, step=0.05)
    assert np.sum(np.hypot(*np.diff(pts, axis=0).T)) == pytest.approx(road.length, abs=1e-3)
    # offset curve length is integral of (1 - d kappa) ds
    d = 1.5
    pts = road.polyline(d, step=0.05)
    s = np.linspace(0.0, road.length, 20001)
    f = 1.0 - d * road.kappa(s)
    expected = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(s)))
    assert np.sum(np.hypot(*np.diff(pts, axis=0).T)) == pytest.approx(expected, abs=2e-3)


@pytest.mark.parametrize("kappa", [0.05, -0.1, 0.013])
def test_constant_kappa_circle_closes(kappa):
    R = 1.0 / abs(kappa)
    road = rd.arc(2 * math.pi * R, kappa=kappa)
    X, Y, h = road.to_world(road.length, 0.0, 0.0)
    assert (float(X), float(Y)) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert float(h) == pytest.approx(math.copysign(2 * math.pi, kappa), abs=1e-12)
    s = np.linspace(0.0, road.length, 300)
    X, Y = road.to_world(s, 0.0)
    np.testing.assert_allclose(np.hypot(X, Y - math.copysign(R, kappa)), R, atol=1e-9)


def test_kappa_numpy_and_casadi_agree():
    import casadi as ca

    road = rd.random_road(11, length=120.0)
    s = np.linspace(-10.0, road.length + 10.0, 333)
    for method in ("interpolant", "ramps"):
        f = road.profile.function(method)
        assert f.name() == "kappa"
        np.testing.assert_allclose(np.asarray(f.map(s.size)(s[None, :])).ravel(), road.kappa(s), atol=1e-12)
    sym = ca.SX.sym("s")
    expr = rd.s_bend().kappa_casadi(sym, "ramps")
    assert ca.depends_on(expr, sym)


def test_random_road_is_seeded():
    a, b, c = rd.random_road(5), rd.random_road(5), rd.random_road(6)
    np.testing.assert_array_equal(a.profile.values, b.profile.values)
    assert not np.array_equal(a.profile.values, c.profile.values)
    assert a.profile.max_abs <= 0.03 + 1e-12


def test_car_corners_box():
    corners = rd.car_corners([0.0, 10.0], [0.0, 5.0], [0.0, math.pi / 2])
    assert corners.shape == (2, 4, 2)
    np.testing.assert_allclose(corners[0], [[-2.5, -1.0], [2.5, -1.0], [2.5, 1.0], [-2.5, 1.0]])
    np.testing.assert_allclose(corners[1], [[11.0, 2.5], [11.0, 7.5], [9.0, 7.5], [9.0, 2.5]], atol=1e-12)
    polys = rd.car_polygons([0.0, 10.0], [0.0, 5.0], [0.0, 1.0])
    assert polys.shape == (2,) and polys[0].area == pytest.approx(10.0)
    road = rd.arc(100.0, kappa=0.02)
    c = road.car_corners(np.array([10.0, 20.0]), np.array([1.0, -1.0]), 0.0)
    assert c.shape == (2, 4, 2)


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda: rd.CurvatureProfile([1.0, 2.0], [0.0, 0.0]), ValueError, "s must start at 0"),
        (lambda: rd.CurvatureProfile([0.0, 0.0], [0.0, 0.0]), ValueError, "strictly increasing"),
        (lambda: rd.CurvatureProfile([0.0, 1.0], [0.0]), ValueError, "same length"),
        (lambda: rd.CurvatureProfile([0.0, 1.0], [0.0, np.nan]), ValueError, "kappa must be finite"),
        (lambda: rd.Road([0.0]), TypeError, "profile must be a CurvatureProfile"),
        (lambda: rd.straight(10.0, lane_half_width=2.0, edge_half_width=1.0), ValueError, "edge_half_width"),
        (lambda: rd.straight(10.0).to_world(np.nan, 0.0), ValueError, "s must be finite"),
        (lambda: rd.straight(10.0).to_curvilinear(0.0, np.inf), ValueError, "Y must be finite"),
        (lambda: rd.straight(10.0).kappa_casadi(0.0, "spline"), ValueError, "method must be"),
    ],
)
def test_bad_arguments(call, exc, match):
    with pytest.raises(exc, match=match):
        call()
