"""The vehicle case study reaches its controls through the library's doors and gets the controls it got by hand.

Before, the policy, the vision controller and the filtered expert each called the generic QP solver themselves:
``solve_qp(None, -u_ref, -A, c, lo=U_MIN, hi=U_MAX, infeasible="relax")`` on rows ``A u + c >= 0`` (``_old_qp``
below). Now the policy holds a :class:`hocbf.nn.BarrierLayer` and the controllers a :class:`hocbf.SafetyFilter`
(``filter_batch``). On recorded closed-loop states, feasible and relaxed, each new path gives the old controls and
statuses (float64: 1e-10), and the policy the old gradients with respect to its network's outputs.
"""

import ast
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from examples.vehicle.constants import DISK_SHIFT, LANE_THRESHOLD, PARK_GAP, U_MAX, U_MIN  # noqa: E402
from examples.vehicle.evaluation.commands import ASSETS  # noqa: E402
from examples.vehicle.evaluation.evaluate import DEPLOYMENTS, make_controller  # noqa: E402
from examples.vehicle.evaluation.vision import row_inputs  # noqa: E402
from examples.vehicle.expert.filtered import SafetyFiltered  # noqa: E402
from examples.vehicle.expert.lqr import LaneLQR  # noqa: E402
from examples.vehicle.learn.checkpoint import read_checkpoint  # noqa: E402
from examples.vehicle.learn.policy import PARKED_D, DrivingPolicy  # noqa: E402
from examples.vehicle.learn.train import load_policy  # noqa: E402
from examples.vehicle.sim.scenarios import sample_scenarios  # noqa: E402
from examples.vehicle.sim.simulate import simulate  # noqa: E402
from hocbf.qp import Status, solve_qp, solve_qp_numpy  # noqa: E402

OPTIMAL, RELAXED = int(Status.OPTIMAL), int(Status.RELAXED)
LANE_MARGIN = 0.45   #: a lane margin on estimated states (m); any value in [0, 2) exercises the same rows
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


@pytest.mark.parametrize("module", ["expert/filtered.py", "evaluation/vision.py", "learn/policy.py"])
def test_the_case_study_calls_no_generic_qp_solver(module):
    """The filtered expert, the vision controller and the policy name neither solve_qp nor solve_qp_numpy."""
    path = Path(__file__).resolve().parents[2] / "examples" / "vehicle" / module
    assert not set(_names(path)) & {"solve_qp", "solve_qp_numpy"}


def _old_qp(u_ref, A, c, relax_weight=1e6):
    """``(u, status)`` of the call the case study made by hand (float64 tensors in, as it passed them)."""
    u_max = torch.tensor(U_MAX, dtype=torch.float64)
    sol = solve_qp(None, -u_ref, -A, c, lo=-u_max, hi=u_max, infeasible="relax", relax_weight=relax_weight)
    return sol.u, sol.status


def _old_qp_numpy(u_ref, A, c, relax_weight=1e6):
    """The same call on NumPy arrays, as the controllers made it."""
    res = solve_qp_numpy(None, -u_ref, -A, c, lo=U_MIN, hi=U_MAX, infeasible="relax", relax_weight=relax_weight)
    return res.u, res.status


def _counts(status) -> dict:
    return dict(zip(*(v.tolist() for v in np.unique(np.asarray(status), return_counts=True))))


@pytest.fixture(scope="module")
def vision_run():
    """A short closed-loop run of the shipped dCBF policy (paper deployment, policy's own state head): the
    controller's inputs and outputs at every recorded step, one row per (episode, step)."""
    controller = make_controller("dcbf", ASSETS / "policy_dcbf.pt", LANE_MARGIN)
    traj = simulate(sample_scenarios(4, 1000), controller, steps=30, progress=False)
    live = traj.status >= 0
    ex = traj.extras
    return controller, {
        "x": traj.states[:, :-1][live], "u": traj.controls[live], "status": traj.status[live],
        "estimate": np.column_stack([ex["estimates"][live], ex["present_estimated"][live]]),
        "u_ref": ex["u_ref"][live], "penalties": ex["penalties"][live],
    }


def _deployed_rows(controller, x, estimate, penalties):
    """``(x, theta, A, c)`` of the controller's deployment rows, evaluated here with the constraint set alone."""
    radius, shift = controller.disk
    layer_x, theta = row_inputs(estimate, x[:, 3], x[:, 4], penalties, controller.obstacle, shift,
                                LANE_THRESHOLD + PARK_GAP + radius)
    rows = controller.constraints.evaluator("numpy")(layer_x, theta)
    return layer_x, theta, rows["A"], rows["c"]


def test_the_vision_controller_deployed_the_old_qp_controls_in_closed_loop(vision_run):
    controller, run = vision_run
    assert len(run["x"]) > 100              # 4 episodes, most of their 30 steps live
    _, _, A, c = _deployed_rows(controller, run["x"], run["estimate"], run["penalties"])
    u, status = _old_qp_numpy(run["u_ref"], A, c)
    np.testing.assert_array_equal(run["status"], status)
    np.testing.assert_allclose(run["u"], u, rtol=0, atol=TOL)


@pytest.mark.parametrize("deployment", ["paper", "footprint"])
def test_the_deployment_filter_gives_the_old_qp_on_recorded_and_relaxed_states(vision_run, deployment):
    recorded, run = vision_run
    controller = recorded if deployment == "paper" else make_controller("dcbf_gt", ASSETS / "policy_dcbf.pt",
                                                                        LANE_MARGIN)
    assert controller.obstacle == DEPLOYMENTS[deployment]["obstacle"]
    x = np.concatenate([run["x"], run["x"] + [0.0, 0.0, 0.0, SPEED_UP, 0.0]])
    estimate, u_ref, penalties = (np.concatenate([run[k]] * 2) for k in ("estimate", "u_ref", "penalties"))
    layer_x, theta, A, c = _deployed_rows(controller, x, estimate, penalties)
    assert controller.constraints.param_names == (("kappa", "obs0_s", "obs0_d", "obs0_p1", "obs0_p2")
                                                  + (("fp0_s", "fp0_d", "fp0_p1", "fp0_p2")
                                                     if deployment == "footprint" else ()))
    u_old, status_old = _old_qp_numpy(u_ref, A, c)
    u, res = controller.safety_filter.filter_batch(layer_x, u_ref, theta)
    counts = _counts(status_old)
    assert set(counts) == {OPTIMAL, RELAXED} and counts[OPTIMAL] >= 100 and counts[RELAXED] >= 40, counts
    np.testing.assert_array_equal(res.status.astype(int), status_old)
    np.testing.assert_allclose(u, u_old, rtol=0, atol=TOL)
    np.testing.assert_allclose(res.margins, np.einsum("bij,bj->bi", A, u_old) + c, rtol=0, atol=1e-8)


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


def _old_policy_qp(policy, states, present, v, delta, u_ref, penalties):
    """The policy's dCBF QP as it was solved by hand: theta packed by position, rows evaluated, solve_qp."""
    d, mu, ds, d_obs, kappa = states.double().unbind(-1)
    x = torch.stack([torch.zeros_like(d), d, mu, v.double(), delta.double()], -1)
    side = torch.where(d_obs >= 0, 1.0, -1.0).to(d)
    disk_d = torch.where(present, d_obs + side * DISK_SHIFT, torch.full_like(d, PARKED_D))
    theta = torch.stack([kappa, torch.where(present, ds, torch.zeros_like(d)), disk_d,
                         penalties[:, 0].double(), penalties[:, 1].double()], -1)
    rows = policy.constraints.evaluator("torch")(x, theta)
    u, status = _old_qp(u_ref.double(), rows["A"], rows["c"])
    return u.to(u_ref.dtype), status


def _policy_inputs(run, dtype):
    """The recorded network outputs (state head, presence, control and penalty heads) and odometry, twice: as
    recorded and sped up (relaxed QPs); leaves that require grad."""
    est, x = np.concatenate([run["estimate"]] * 2), np.concatenate([run["x"]] * 2)
    x[len(run["x"]):, 3] += SPEED_UP
    leaves = [torch.tensor(a, dtype=dtype, requires_grad=True)
              for a in (est[:, :5], x[:, 3], x[:, 4], np.concatenate([run["u_ref"]] * 2),
                        np.concatenate([run["penalties"]] * 2))]
    states, v, delta, u_ref, penalties = leaves
    return leaves, (states, torch.from_numpy(est[:, 5] > 0.5), v, delta, u_ref, penalties)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_policy_layer_gives_the_old_controls_and_gradients(vision_run, dtype):
    _, run = vision_run
    policy = load_policy(ASSETS / "policy_dcbf.pt")
    old_leaves, old_args = _policy_inputs(run, dtype)
    new_leaves, new_args = _policy_inputs(run, dtype)
    u_old, status_old = _old_policy_qp(policy, *old_args)
    u, status = policy.barrier_layer(*(a[:, None] for a in new_args))
    u, status = u[:, 0], status[:, 0]
    counts = _counts(status_old)
    assert set(counts) == {OPTIMAL, RELAXED} and counts[OPTIMAL] >= 100 and counts[RELAXED] >= 40, counts
    assert u.dtype == dtype and torch.equal(status, status_old)
    tol = TOL if dtype == torch.float64 else TOL32
    torch.testing.assert_close(u, u_old, rtol=0, atol=tol)
    weights = torch.linspace(-1.0, 1.0, 2 * len(u), dtype=dtype).reshape(-1, 2)   # any cotangent
    grads_old = torch.autograd.grad((u_old * weights).sum(), old_leaves)
    grads = torch.autograd.grad((u * weights).sum(), new_leaves)
    for name, g, g_old in zip(("states", "v", "delta", "u_ref", "penalties"), grads, grads_old):
        assert g_old.abs().max() > 0, name
        torch.testing.assert_close(g, g_old, rtol=1e-10 if dtype == torch.float64 else 1e-5,
                                   atol=1e-10 * float(g_old.abs().max()), msg=name)


def test_the_policy_layer_gradient_matches_finite_differences():
    """The layer's KKT gradient with respect to the control and penalty heads' outputs against central differences
    (gradcheck, float64), at four instances with the obstacle row active and two relaxed ones."""
    policy = DrivingPolicy("dcbf")
    states = torch.zeros(6, 5, dtype=torch.float64)
    states[:, 0], states[:, 2] = torch.linspace(-0.5, 0.5, 6), torch.linspace(10.0, 16.0, 6)       # d, ds (m)
    states[:, 3] = torch.tensor([1.2, 0.8, -1.0, 1.5, -0.6, 1.0])                                   # d_obs (m)
    present = torch.ones(6, dtype=torch.bool)
    v, delta = torch.tensor([5.0, 6.0, 7.0, 8.0, 16.0, 18.0], dtype=torch.float64), torch.zeros(6, dtype=torch.float64)
    u_ref = torch.tensor([[3.0, 0.0], [2.0, 0.1], [3.0, -0.1], [1.0, 0.0], [3.0, 0.0], [0.0, 0.2]],
                         dtype=torch.float64, requires_grad=True)
    penalties = torch.tensor([[1.5, 2.0], [2.5, 1.2], [1.1, 3.0], [2.0, 2.0], [1.5, 1.5], [3.0, 1.3]],
                             dtype=torch.float64, requires_grad=True)

    def control(u_ref, penalties):
        u, status = policy.barrier_layer(states[:, None], present[:, None], v[:, None], delta[:, None],
                                         u_ref[:, None], penalties[:, None])
        assert status[:, 0].tolist() == [OPTIMAL] * 4 + [RELAXED] * 2
        return u[:, 0]

    u = control(u_ref, penalties)
    assert (u[:4] - u_ref[:4]).norm(dim=1).min() > 0.1, "the obstacle row must be active"
    assert torch.autograd.gradcheck(control, (u_ref, penalties), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_the_shipped_checkpoints_load_into_the_layer_and_drive_as_before():
    """The layer's buffers stay out of the checkpoint (the shipped files load strictly, no retraining) and the
    loaded policy's controls are the old path's on its own outputs."""
    images = (torch.arange(3 * 3 * 80 * 200) % 251 / 250.0).reshape(1, 3, 3, 80, 200).float()
    measured = torch.tensor([[[6.0, 0.01], [6.5, 0.0], [12.0, -0.02]]])
    for key in ("none", "dcbf"):
        state = read_checkpoint(ASSETS / f"policy_{key}.pt")
        policy = load_policy(ASSETS / f"policy_{key}.pt", "dcbf")
        assert set(policy.state_dict()) == set(state["model"])
        with torch.no_grad():
            out = policy(images, measured)
            u_old, status_old = _old_policy_qp(policy, out.estimates[0], out.presence[0] > 0, measured[0, :, 0],
                                               measured[0, :, 1], out.u_ref[0], out.penalties[0])
        torch.testing.assert_close(out.u[0], u_old, rtol=0, atol=TOL32)
        assert torch.equal(out.status[0], status_old)
