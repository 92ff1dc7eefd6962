"""The feasibility-CBF chain: default penalty, depth limit, common corner, new rows, what describe() reports."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.chain import feasibility_cbf
from hocbf import HOCBF, ControlAffineSystem
from hocbf.models import hocbf_acc

# the braking ACC of c_d = 0.2 on its cruising region: one level leaves conflicts, four remove them
ACC_REGION = fz.Region({"p": 0.0, "v": (13.89, 24.0), "z": (10.0, 100.0)})


@pytest.fixture(scope="module")
def acc():
    model = hocbf_acc(c_d=0.3)
    return model, fz.ControlBox([model.u_min], [model.u_max], names=["u"])


@pytest.fixture(scope="module")
def braking():
    """The c_d = 0.2 ACC enlarged once (conflicts left) and up to six times (stops conflict-free)."""
    model = hocbf_acc(c_d=0.2)
    box = fz.ControlBox([model.u_min], [model.u_max])
    once = fz.enlarge(model.constraints, box, max_depth=1, region=ACC_REGION, n_samples=500)
    full = fz.enlarge(model.constraints, box, max_depth=6, region=ACC_REGION, n_samples=500)
    return model, box, once, full


def test_the_default_penalty_is_one(acc):
    model, box = acc
    default, one, two = (feasibility_cbf(model.cbf, box, **kw) for kw in ({}, {"penalties": 1.0},
                                                                            {"penalties": 2.0}))
    x = [0.0, 20.0, 50.0]
    (A_d, c_d, b_d), (A_1, c_1, b_1), (_, c_2, _) = (h.evaluate(x) for h in (default, one, two))
    np.testing.assert_array_equal(A_d, A_1)
    np.testing.assert_array_equal(c_d, c_1)
    # c = L_f b_F + p b_F: doubling the penalty adds b_F once more
    np.testing.assert_allclose(c_2 - c_1, b_1, rtol=1e-12)


@pytest.mark.parametrize("depth", [0, -1])
def test_a_depth_below_one_is_refused(acc, depth):
    model, box = acc
    with pytest.raises(ValueError) as err:
        fz.enlarge(model.constraints, box, max_depth=depth)
    assert str(err.value) == f"max_depth must be >= 1, got {depth}"


def test_one_level_is_the_smallest_depth(acc):
    model, box = acc
    enl = fz.enlarge(model.constraints, box, max_depth=1)
    assert enl.depth == 1 and enl.stop_reason == "depth limit 1 reached"


def test_new_rows_are_the_added_hocbfs_level_by_level(braking):
    _, _, _, full = braking
    assert [h.name for h in full.new_rows] == [f"gap_F{k}" for k in range(1, full.depth + 1)]
    # the same objects the enlarged set appends after the original row
    assert all(a is b for a, b in zip(full.new_rows, full.constraints.constraints[1:]))
    assert len(full.constraints.constraints) == 1 + full.depth


def test_the_records_are_immutable(braking):
    _, _, once, _ = braking
    with pytest.raises(dataclasses.FrozenInstanceError):
        once.links[0].level = 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        once.stop_reason = "edited"


def test_describe_reports_the_conflicts_left_after_the_last_level(braking):
    _, _, once, full = braking
    ver = once.checks[-1].verification
    bad = ver.margin[ver.in_scope] < 0
    assert 0 < bad.mean() < 1                       # one level of braking rows still conflicts on some samples
    lines = once.describe().splitlines()
    remaining = [ln for ln in lines if "remaining after level" in ln]
    assert remaining == [f"  remaining after level 1: QP infeasible on {100 * bad.mean():.2f}% of the safe samples "
                         f"(worst margin {ver.margin[ver.in_scope].min():.4g})"]
    # the counterexample named next is a diagnosed infeasible sample
    assert lines[lines.index(remaining[0]) + 1].startswith("    e.g. INFEASIBLE")
    # conflict-free after the last level: nothing remaining to report
    assert full.checks[-1].conflict_free and "remaining" not in full.describe()


def _two_walls():
    """Single integrator in the plane, walls x >= -5 and y >= -5: L_g b = (1, 0) and (0, 1)."""
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    return [HOCBF(s, x + 5.0, penalties=1.0, name="right"), HOCBF(s, y + 5.0, penalties=1.0, name="up")]


def test_a_control_absent_from_a_row_leaves_the_common_corner_standing():
    """Each wall wants its own control at the upper bound and ignores the other: the corner (u_max_x, u_max_y)
    satisfies both rows, u_max + b >= 0 wherever b >= 0."""
    enl = fz.enlarge(_two_walls(), ([-1.0, -2.0], [1.0, 2.0]), region=fz.Region({"x": (-5, 5), "y": (-5, 5)}),
                     n_samples=200)
    chk = enl.checks[0]
    np.testing.assert_array_equal(chk.common_corner, [1.0, 2.0])
    assert chk.fraction_guaranteed == 1.0
    assert "common corner {'ux': 1.0, 'uy': 2.0}" in chk.describe()
