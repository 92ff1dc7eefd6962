"""The footprint barrier's zero set covers every pose at which the 5 x 2 m car boxes overlap (shapely).

Poses are sampled around an obstacle at the scenarios' offsets ``|d_obs| in [1, 1.5] m`` with ego headings up to
0.8 rad, on straight, constant-curvature (+-0.02 1/m, the scenarios' peak) and random scenario roads; the overlap
of the world boxes is computed by shapely, independently of the barrier's formula.
"""

import numpy as np
import pytest

from examples.vehicle.constants import CAR_LENGTH, CAR_WIDTH, DISK_RADIUS
from examples.vehicle.model import disk_centre, footprint_values
from examples.vehicle.sim import road as rd
from examples.vehicle.sim.geometry import overlap_and_clearance
from examples.vehicle.sim.scenarios import make_road

N = 4000
S_OBS = 60.0


def _roads():
    rng = np.random.default_rng(3)
    return {"straight": rd.straight(200.0), "left": rd.arc(200.0, 0.02), "right": rd.arc(200.0, -0.02),
            "random": make_road("random", rng), "s_bend": make_road("s_bend", rng)}


def _poses(seed):
    rng = np.random.default_rng(seed)
    side = np.where(rng.random(N) < 0.5, 1.0, -1.0)
    d_obs = side * rng.uniform(1.0, 1.5, N)
    s = S_OBS + rng.uniform(-9.0, 9.0, N)
    d = rng.uniform(-2.5, 2.5, N)
    mu = rng.uniform(-0.8, 0.8, N)
    return s, d, mu, d_obs


def _overlap(road, s, d, mu, d_obs):
    ego = road.car_corners(s, d, mu, CAR_LENGTH, CAR_WIDTH)
    other = road.car_corners(np.full_like(s, S_OBS), d_obs, 0.0, CAR_LENGTH, CAR_WIDTH)
    return overlap_and_clearance(ego, other)


@pytest.mark.parametrize("name", ["straight", "left", "right", "random", "s_bend"])
def test_footprint_barrier_nonnegative_implies_no_overlap(name):
    road = _roads()[name]
    s, d, mu, d_obs = _poses(hash(name) % 1000)
    frac, clearance = _overlap(road, s, d, mu, d_obs)
    b = footprint_values(s, d, mu, S_OBS, d_obs)
    safe = b >= 0
    assert (frac > 0).sum() > 300 and safe.sum() > 1000          # both sides of the zero set are sampled
    assert np.all(frac[safe] == 0.0)
    assert np.min(clearance[safe]) > 0.0


def test_footprint_barrier_is_not_vacuous_beside_the_obstacle():
    """Straight road, heading 0: at the obstacle's s the ego may pass 2^(1/16) (1 + 2.5 x 0.12 + 1) + 0.05
    = 2.452 m beside it (the boxes need 2 m), 2^(1/16) (5 + 0.12) + 0.05 = 5.397 m behind or ahead of it (they
    need 5 m); the barrier is 0 there to 1e-4."""
    b = footprint_values([S_OBS, S_OBS - 5.397, S_OBS + 5.397], [1.0 - 2.452, 1.0, 1.0], 0.0, S_OBS, 1.0)
    np.testing.assert_allclose(b, 0.0, atol=1e-4)


def test_paper_disk_lets_overlap_through():
    """The defect the footprint barrier fixes: the 7.9 m off-centre disk's b >= 0 set contains overlapping poses."""
    road = rd.straight(200.0)
    s, d, mu, d_obs = _poses(0)
    frac, _ = _overlap(road, s, d, mu, d_obs)
    disk = (s - S_OBS) ** 2 + (d - disk_centre(d_obs)) ** 2 - DISK_RADIUS**2
    assert np.max(frac[disk >= 0]) > 0.02
