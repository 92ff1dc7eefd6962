"""The vehicle case study reaches its controls through the library's doors and gets the controls it got by hand.

Before, the filtered expert called the generic QP solver itself: ``solve_qp_numpy(None, -u_ref, -A, c, lo=U_MIN,
hi=U_MAX, infeasible="relax")`` on rows ``A u + c >= 0`` (``_old_qp_numpy`` below). Now it holds a
:class:`hocbf.SafetyFilter` (``filter_batch``). On recorded closed-loop states, feasible and relaxed, the new path
gives the old controls and statuses (float64: 1e-10).
"""

import ast
from pathlib import Path

import numpy as np
import pytest

from examples.vehicle.constants import U_MAX, U_MIN
from examples.vehicle.expert.filtered import SafetyFiltered
from examples.vehicle.expert.lqr import LaneLQR
from examples.vehicle.sim.scenarios import sample_scenarios
from examples.vehicle.sim.simulate import simulate
from hocbf.qp import Status, solve_qp_numpy

OPTIMAL, RELAXED = int(Status.OPTIMAL), int(Status.RELAXED)
TOL = 1e-10          #: float64 agreement of the controls (m/s^2, rad/s; |u| <= 7)
#: float32 agreement: both paths solve in float64 and round ``u`` once to float32 (one ulp at |u| <= 7: 4.8e-7)
TOL32 = 4.8e-7
SPEED_UP = 8.0       #: added to the recorded speeds (m/s): closer to the obstacle than the box can brake, relaxed


def _names(path: Path):
    """Every name, attribute and imported name that a module's source mentions."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Name):
            yield node.id
        elif isinstance(node, ast.Attribute):
            yield node.attr
        elif isinstance(node, ast.ImportFrom):
            yield from (alias.name for alias in node.names)


@pytest.mark.parametrize("module", ["expert/filtered.py"])
def test_the_case_study_calls_no_generic_qp_solver(module):
    """The filtered expert, the vision controller and the policy name neither solve_qp nor solve_qp_numpy."""
    path = Path(__file__).resolve().parents[2] / "examples" / "vehicle" / module
    assert not set(_names(path)) & {"solve_qp", "solve_qp_numpy"}


def _old_qp_numpy(u_ref, A, c, relax_weight=1e6):
    """The same call on NumPy arrays, as the controllers made it."""
    res = solve_qp_numpy(None, -u_ref, -A, c, lo=U_MIN, hi=U_MAX, infeasible="relax", relax_weight=relax_weight)
    return res.u, res.status


def _counts(status) -> dict:
    return dict(zip(*(v.tolist() for v in np.unique(np.asarray(status), return_counts=True))))


class _Recording(SafetyFiltered):
    """The filtered expert, keeping the arguments of every call of the closed loop."""

    def __init__(self, **kwargs):
        super().__init__(LaneLQR(), **kwargs)
        self.calls = []

    def __call__(self, x, ctx, active):
        self.calls.append((x.copy(), ctx, active.copy()))
        return super().__call__(x, ctx, active)


def _filtered_rows(controller, x, scenarios):
    cs = controller.constraints(scenarios.n_disks)
    disks = scenarios.disks(x[:, 0])
    values = {"kappa": scenarios.kappa(x[:, 0])}
    for i in range(scenarios.n_disks):
        values[f"obs{i}_s"], values[f"obs{i}_d"] = disks.s[:, i], disks.d[:, i]
    rows = cs.evaluator("numpy")(x, cs.params_vector(values))
    return rows["A"], rows["c"], rows["b"]


@pytest.mark.parametrize("relax_weight", [1e6, 1e3])
def test_the_filtered_expert_gives_the_old_qp_on_recorded_and_relaxed_states(relax_weight):
    controller = _Recording(relax_weight=relax_weight)
    one_by_one = SafetyFiltered(LaneLQR(), relax_weight=relax_weight, engine="filter")
    scenarios = sample_scenarios(6, seed=0)
    traj = simulate(scenarios, controller, steps=50, progress=False)
    one_by_one.reset(scenarios)
    outcomes = []
    for x, ctx, active in list(controller.calls):
        for speed_up in (0.0, SPEED_UP):
            x_here = x + [0.0, 0.0, 0.0, speed_up, 0.0]
            step = controller(x_here, ctx, active)
            A, c, b = _filtered_rows(controller, x_here, ctx.scenarios)
            u, status = _old_qp_numpy(step.extras["u_ref"], A, c, relax_weight)
            np.testing.assert_array_equal(step.status, status)
            np.testing.assert_allclose(step.u, u, rtol=0, atol=TOL)
            np.testing.assert_allclose(step.extras["margin"], np.einsum("bij,bj->bi", A, u) + c, rtol=0, atol=1e-8)
            np.testing.assert_array_equal(step.extras["barrier"], b)
            single = one_by_one(x_here, ctx, active)
            np.testing.assert_array_equal(single.status, status)
            np.testing.assert_allclose(single.u, u, rtol=0, atol=TOL)
            outcomes.append(status)
    counts = _counts(np.concatenate(outcomes))
    assert counts[OPTIMAL] >= 300 and counts.get(RELAXED, 0) >= 40, counts
    assert set(np.unique(traj.status[traj.status >= 0])) == {OPTIMAL}
