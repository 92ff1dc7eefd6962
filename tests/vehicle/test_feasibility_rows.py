"""The vehicle obstacle HOCBF under |a| <= 7, |omega| <= 1: sign change refused, smooth b_F, region report."""

import importlib.util

import numpy as np
import pytest

import feasibility as fz
from examples.vehicle.constants import U_MAX, U_MIN
from examples.vehicle.feasibility_rows import VISITED_STATES, vehicle_obstacle_feasibility, vehicle_region
from examples.vehicle.model import lane_barriers, layer_model, obstacle_barrier
from feasibility.signs import analyze_signs
from hocbf.errors import NameMismatchError


@pytest.fixture(scope="module")
def rows():
    system = layer_model()
    return obstacle_barrier(system, 0), lane_barriers(system)


def test_corner_form_refused_for_the_obstacle_row(rows):
    obs, _ = rows
    region = vehicle_region(obs)
    assert region.states["v"] == (0.0, 15.0) and region.states["d"] == (-2.0, 2.0)
    assert VISITED_STATES["delta"] == (-0.75, 0.75)
    with pytest.raises(fz.SignChangeError, match=r"a: CHANGES SIGN.*omega: CHANGES SIGN"):
        fz.feasibility_constraint(obs, (U_MIN, U_MAX), region=region)
    # ahead of the obstacle and steering straight, the acceleration entry keeps its sign
    ahead = vehicle_region(obs, s_rel=(2.0, 40.0), mu=(-0.1, 0.1), delta=(-0.1, 0.1), v=(1.0, 15.0))
    assert analyze_signs(obs, ahead).entries[0].sign == 1


def test_vehicle_report(rows):
    obs, lanes = rows
    res = vehicle_obstacle_feasibility(obs, lanes, n_samples=3000, certify=False)
    assert res.constraint.method == "lse" and not res.constraint.is_exact
    assert not res.signs.constant_signs and res.regularity.regular
    assert 0.9 < res.verification.fraction_feasible < 1.0                 # p1, p2 in [0.2, 4]: some conflicts
    assert res.joint.fraction_feasible < res.verification.fraction_feasible
    assert res.enlarged.fraction_feasible > res.verification.fraction_feasible   # the feasibility CBF helps
    assert res.enlargement.constraints.row_names == ("obs0", "lane_left", "lane_right", "obs0_F1")
    assert res.enlargement.new_rows[0].degree == 1
    text = res.report.summary()
    for heading in ("sign analysis", "regularity", "obstacle row alone", "feasibility CBF", "enlarged QP"):
        assert f"## {heading}" in text
    d = res.verification.counterexamples[0]
    assert not d.feasible and d.certificate.verify() and "obs0" in d.conflicting


def test_vehicle_region_names(rows):
    obs, lanes = rows
    with pytest.raises(NameMismatchError, match="must have parameters"):
        vehicle_region(lanes[0])
    fixed = obstacle_barrier(layer_model(), 0, penalties=[1.0, 1.0])
    region = vehicle_region(fixed, disk_d=6.25)
    assert set(region.params) == {"obs0_s", "obs0_d", "kappa"}


def test_vehicle_enlarged_filter_runs(rows):
    obs, lanes = rows
    region = vehicle_region(obs)
    enl = fz.enlarge([obs, *lanes], (U_MIN, U_MAX), rows=["obs0"], region=region, method="lse", lse_tolerance=1.0,
                     stop_when_conflict_free=False, n_samples=500)
    sf = enl.filter(compile=False, infeasible="flag")
    params = {"kappa": 0.0, "obs0_s": 20.0, "obs0_d": 6.25, "obs0_p1": 1.0, "obs0_p2": 1.0}
    x = np.array([0.0, 0.0, 0.0, 8.0, 0.0])
    u, res = sf.filter(x, [3.0, 0.0], sf.params_vector(params))
    assert res.status == "optimal" and np.all(np.abs(u) <= U_MAX + 1e-9)
    with pytest.raises(NameMismatchError, match="unknown row names"):
        fz.enlarge([obs, *lanes], (U_MIN, U_MAX), rows=["obs9"])


def test_feasibility_exports_only_general_tools():
    """The case study's analysis lives in the case study; the library knows nothing of the vehicle."""
    assert not [name for name in fz.__all__ if "vehicle" in name.lower() or "VISITED" in name]
    assert importlib.util.find_spec("feasibility.vehicle") is None
