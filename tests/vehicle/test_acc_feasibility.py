"""The ACC benchmarks of Xiao, Belta and Cassandras (2022) reproduce.

The plain QP turns infeasible, the feasibility CBF stays feasible, and the tests say why it stops helping.
"""

import numpy as np
import pytest

import feasibility as fz
from examples.acc_feasibility import ACC_REGION, explain_failure, hocbf_acc_run, optimal_decay_run
from feasibility.chain import feasibility_cbf
from hocbf.models import hocbf_acc

NO_C = False   # the CasADi VM: no C compilation in the unit tests


@pytest.mark.parametrize("c_d", [0.20, 0.25, 0.30, 0.35])
def test_plain_hocbf_qp_turns_infeasible_near_7_5_to_8_s(c_d):
    run = hocbf_acc_run(c_d, 0, compile=NO_C)[0]
    assert run.first_infeasible is not None and 7.5 <= run.first_infeasible <= 8.0


@pytest.mark.parametrize("c_d", [0.25, 0.30, 0.35, 0.40])
def test_feasibility_cbf_keeps_the_qp_feasible_and_the_gap(c_d):
    run, enl, _ = hocbf_acc_run(c_d, 1, compile=NO_C)
    assert run.feasible, run.monitor.describe()
    assert run.min_gap >= 10.0 - 1e-6
    assert enl.depth == 1 and enl.constraints.row_names == ("gap", "gap_F1")
    a = run.monitor.arrays()
    assert np.all(a["b_F"][:, 0] >= -1e-9)          # the original row stays feasible with the bounds
    assert np.all(a["slack"] == 0)


def test_where_the_feasibility_cbf_stops_helping_and_why():
    run, enl, model = hocbf_acc_run(0.20, 1, compile=NO_C)
    assert not run.feasible and 6.5 <= run.first_infeasible <= 7.5
    box = fz.ControlBox([model.u_min], [model.u_max])
    visited = fz.Region({"p": 0.0, "v": (13.0, 24.5), "z": (10.0, 100.0)})
    why = explain_failure(run, enl, box, visited)
    d = why["diagnosis"]
    assert not d.feasible and d.conflicting == ("gap_F1", "u_min[u]") and d.certificate.verify()
    assert why["bF"][0] >= 0 > why["next_bF"]       # b_F[gap] kept, the new row's own b_F is violated
    assert why["verification"].fraction_feasible < 1.0
    assert why["verification_deeper"].fraction_feasible > why["verification"].fraction_feasible
    # one more level of the iterated construction rescues c_d = 0.20
    run2, enl2, _ = hocbf_acc_run(0.20, 2, compile=NO_C)
    assert run2.feasible and run2.min_gap >= 10.0 - 1e-6 and enl2.depth == 2
    # Theorem 1: x0 lies in every C_i of the enlarged rows
    assert fz.check_initial_conditions(enl2.constraints, model.x0).ok


def test_iteration_stops_when_conflict_free_on_the_region():
    model = hocbf_acc(c_d=0.2)
    box = fz.ControlBox([model.u_min], [model.u_max])
    region = fz.Region({"p": 0.0, "v": (13.89, 24.0), "z": (10.0, 100.0)})
    enl = fz.enlarge(model.constraints, box, max_depth=6, region=region, n_samples=3000)
    assert enl.checks[0].fraction_guaranteed < 1.0
    fracs = [chk.verification.fraction_feasible for chk in enl.checks]
    assert fracs[-1] == 1.0 and "conflict-free" in enl.stop_reason and enl.depth < 6
    assert all(chk.common_corner is not None for chk in enl.checks)          # every row brakes: corner u_min
    assert np.all(enl.checks[-1].guaranteed[enl.checks[-1].verification.in_scope])
    assert "level 1" in enl.describe()
    limited = fz.enlarge(model.constraints, box, max_depth=1, region=region, n_samples=3000)
    assert limited.stop_reason == "depth limit 1 reached" and not limited.checks[-1].conflict_free
    assert limited.remaining[0].constant_signs


@pytest.mark.parametrize("v0, plain_infeasible", [(26.0, False), (28.0, False), (30.0, True), (32.0, True)])
def test_optimal_decay_acc(v0, plain_infeasible):
    plain, _ = optimal_decay_run(v0, False, compile=NO_C)
    assert (plain.first_infeasible is not None) == plain_infeasible
    fcbf, rows = optimal_decay_run(v0, True, compile=NO_C)
    assert fcbf.feasible and fcbf.min_barrier >= 0.0
    assert rows.row_names == ("headway", "headway_F1")


def test_acc_region_is_for_iterates():
    model = hocbf_acc(c_d=0.3)
    box = fz.ControlBox([model.u_min], [model.u_max])
    h1 = feasibility_cbf(model.cbf, box)
    with pytest.raises(fz.SignUndeterminedError):
        fz.feasibility_constraint(h1, box)
    assert fz.feasibility_constraint(h1, box, region=ACC_REGION).signs.certain


def test_enlargement_filter_is_a_safety_filter():
    model = hocbf_acc(c_d=0.3)
    box = fz.ControlBox([model.u_min], [model.u_max])
    enl = fz.enlarge(model.constraints, box)
    sf = enl.filter(H=model.H, clf=model.clf, compile=False)
    assert sf.row_names == ("gap", "gap_F1")
    assert np.allclose(sf.u_min, box.u_min) and np.allclose(sf.u_max, box.u_max)
    u, res = sf.filter(model.x0, model.nominal(model.x0))
    assert res.status == "optimal" and box.contains(u)


def test_monitor_records_and_finds_first_infeasible_time():
    run, _, _ = hocbf_acc_run(0.2, 0, compile=False)
    mon = run.monitor
    a = mon.arrays()
    assert mon.first_infeasible_time == pytest.approx(7.5) and mon.n_infeasible > 0
    k = mon.first_infeasible_index
    assert a["status"][k] == "infeasible" and a["margin"][k] < 0 <= a["margin"][k - 1]
    assert a["slack"][k, 0] > 0 and np.all(a["slack"][:k] == 0)
    assert np.allclose(a["b"][:, 0], a["x"][:, 2] - 10.0)
    assert "first at t = 7.5 s" in mon.describe()
    empty = fz.SimulationMonitor(hocbf_acc().constraints)
    with pytest.raises(ValueError, match="no step"):
        empty.arrays()
