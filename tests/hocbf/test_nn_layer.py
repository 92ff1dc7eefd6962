"""BarrierLayer, its functional twin and positive penalties: values, gradients, dtypes, errors."""

from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest
import torch

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf._validation import MESSAGES as CHECKS
from hocbf.errors import NameMismatchError, NonFiniteInputError, NotPositiveDefiniteError, PenaltyError, ShapeError
from hocbf.nn import BarrierLayer, BarrierOutput, barrier_qp, positive_penalty
from hocbf.nn.functional import MESSAGES as FUNCTIONAL
from hocbf.qp import Status, solve_qp


@pytest.fixture(autouse=True)
def _float64_default():
    """This module's tests run with float64 as torch's default dtype (see tests/conftest.py)."""
    torch.set_default_dtype(torch.float64)
    yield

RADIUS = 1.0


def _constraints() -> ConstraintSet:
    """Planar double integrator; a disk obstacle (dCBF penalties, centre parameters) and a wall x <= 3."""
    px, py, vx, vy = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy"))
    ax, ay = ca.SX.sym("ax"), ca.SX.sym("ay")
    system = ControlAffineSystem.from_dynamics([px, py, vx, vy], [ax, ay], [vx, vy, ax, ay], name="di2")
    ox, oy = ca.SX.sym("ox"), ca.SX.sym("oy")
    disk = HOCBF(system, (px - ox) ** 2 + (py - oy) ** 2 - RADIUS**2, penalties=None, params=[ox, oy], name="obs")
    wall = HOCBF(system, 3.0 - px, penalties=[1.0, 2.0], name="wall")
    return ConstraintSet([disk, wall], name="di2")


def _hand_evaluator(x, theta):
    """The same rows written by hand: theta = (ox, oy, obs_p1, obs_p2)."""
    px, py, vx, vy = x.unbind(-1)
    ox, oy, p1, p2 = theta.unbind(-1)
    dx, dy = px - ox, py - oy
    b = dx**2 + dy**2 - RADIUS**2
    bdot = 2 * dx * vx + 2 * dy * vy
    lf2b = 2 * vx**2 + 2 * vy**2
    A_obs = torch.stack((2 * dx, 2 * dy), -1)
    c_obs = lf2b + (p1 + p2) * bdot + p1 * p2 * b
    A_wall = torch.stack((-torch.ones_like(px), torch.zeros_like(px)), -1)
    c_wall = (1.0 + 2.0) * -vx + (1.0 * 2.0) * (3.0 - px)  # b = 3 - px, b' = -vx, L_f^2 b = 0
    return {"A": torch.stack((A_obs, A_wall), 1), "c": torch.stack((c_obs, c_wall), 1)}


@pytest.fixture(scope="module")
def cs():
    return _constraints()


def _inputs(B=16, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.cat((torch.rand(B, 2, generator=gen) * 2 - 3, torch.randn(B, 2, generator=gen)), 1)
    u_ref = 3 * torch.randn(B, 2, generator=gen)
    pen = positive_penalty(torch.randn(B, 2, generator=gen))
    params = {"ox": torch.zeros(B), "oy": 0.2 * torch.randn(B, generator=gen)}
    return x, u_ref, pen, params


def test_layer_from_constraint_set(cs):
    layer = BarrierLayer.from_constraints(cs)
    assert layer.penalty_names == ("obs_p1", "obs_p2")
    assert layer.other_names == ("ox", "oy")
    x, u_ref, pen, params = _inputs()
    out = layer(x, u_ref, pen, params)
    assert isinstance(out, BarrierOutput)
    assert out.u.shape == (16, 2) and out.status.shape == (16,) and out.margins.shape == (16, 2)
    assert (out.status == Status.OPTIMAL).all()
    assert (out.margins > -1e-10).all()
    assert out.active.any(), "the test needs some active rows"
    # the same QP assembled from the CasADi Function, one state at a time
    for b in range(16):
        theta = {"ox": float(params["ox"][b]), "oy": float(params["oy"][b]),
                 "obs_p1": float(pen[b, 0]), "obs_p2": float(pen[b, 1])}
        rows = cs.evaluate(x[b].numpy(), theta)
        ref = solve_qp(None, -u_ref[b], -torch.tensor(rows["A"]), torch.tensor(rows["c"])).u
        assert torch.allclose(out.u[b], ref, atol=1e-12)


def test_hand_written_evaluator_gives_the_same_layer(cs):
    x, u_ref, pen, params = _inputs(seed=1)
    generated = BarrierLayer.from_constraints(cs)
    assert cs.param_names == ("ox", "oy", "obs_p1", "obs_p2")
    hand = BarrierLayer(2, 2, _hand_evaluator, param_names=cs.param_names, penalty_names=("obs_p1", "obs_p2"),
                        n_states=4)
    a, b = generated(x, u_ref, pen, params), hand(x, u_ref, pen, params)
    assert torch.allclose(a.u, b.u, atol=1e-12)
    assert torch.equal(a.active, b.active)


def test_gradients_flow_to_every_input(cs):
    layer = BarrierLayer.from_constraints(cs)
    x, u_ref, pen, params = _inputs(B=6, seed=2)
    x = torch.tensor([[-1.6, 0.1, 2.0, 0.0]]).repeat(6, 1) + 0.05 * x  # heading for the disk
    u_ref = u_ref.abs()  # accelerating towards it
    z = torch.randn(6, 2, requires_grad=True)
    x, u_ref = x.detach().requires_grad_(), u_ref.detach().requires_grad_()
    oy = params["oy"].requires_grad_()
    out = layer(x, u_ref, positive_penalty(z), {"ox": params["ox"], "oy": oy})
    assert out.active[:, 0].all(), "the obstacle row must bind"
    (out.u**2).sum().backward()
    for t in (x, u_ref, z, oy):
        assert t.grad is not None and torch.isfinite(t.grad).all()
    assert z.grad.abs().sum() > 0, "penalties of active rows must receive gradient"


def test_gradcheck_through_the_layer(cs):
    layer = BarrierLayer.from_constraints(cs)
    x, u_ref, pen, params = _inputs(B=4, seed=3)
    z = torch.randn(4, 2)

    def fn(x, u_ref, z):
        return layer(x, u_ref, positive_penalty(z), params).u

    leaves = [t.clone().requires_grad_() for t in (x, u_ref, z)]
    assert torch.autograd.gradcheck(fn, leaves, atol=1e-6, rtol=1e-5)


def test_float32_network_with_float64_solve(cs):
    layer = BarrierLayer.from_constraints(cs, solve_dtype=torch.float64)
    assert "solve_dtype=torch.float64" in repr(layer)
    x, u_ref, pen, params = _inputs(seed=4)
    z = torch.randn(16, 2, dtype=torch.float32, requires_grad=True)
    out = layer(x.float(), u_ref.float(), positive_penalty(z), {k: v.float() for k, v in params.items()})
    assert out.u.dtype == torch.float32
    out.u.sum().backward()
    assert z.grad.dtype == torch.float32 and torch.isfinite(z.grad).all()
    ref = BarrierLayer.from_constraints(cs)(x.float().double(), u_ref.float().double(),
                                            positive_penalty(z.detach().double()),
                                            {k: v.float().double() for k, v in params.items()})
    assert (out.u.double() - ref.u).abs().max() < 1e-5


def test_bounds_buffers_and_per_call_overrides(cs):
    layer = BarrierLayer.from_constraints(cs, u_min=[-1.0, -1.0], u_max=[1.0, 1.0])
    assert "bounds=on" in layer.extra_repr()
    assert set(dict(layer.named_buffers())) >= {"H", "u_min", "u_max"}
    x, u_ref, pen, params = _inputs(seed=5)
    out = layer(x, u_ref, pen, params)
    assert (out.u.abs() <= 1 + 1e-12).all()
    wide = layer(x, u_ref, pen, params, u_min=torch.full((2,), -50.0), u_max=torch.full((2,), 50.0))
    assert (wide.u.abs() > 1).any()
    H = torch.diag(torch.tensor([1.0, 10.0])).expand(16, 2, 2)
    weighted = layer(x, u_ref, pen, params, H=H, u_min=torch.full((2,), -50.0), u_max=torch.full((2,), 50.0))
    assert not torch.allclose(weighted.u, wide.u)


def test_raw_rows_layer_equals_functional_twin():
    layer = BarrierLayer(2, 1)
    u_ref = torch.tensor([[1.0, 1.0], [0.0, 0.0]])
    A = torch.tensor([[[-1.0, -1.0]], [[-1.0, -1.0]]])
    c = torch.tensor([[1.0], [1.0]])
    out = layer(None, u_ref, rows=(A, c))
    twin = barrier_qp(u_ref, A, c)
    assert torch.allclose(out.u, twin.u) and torch.allclose(out.u[0], torch.tensor([0.5, 0.5]))
    assert out.status.tolist() == [0, 0] and out.active.tolist() == [[True], [False]]


def test_infeasible_rows_are_relaxed_by_default():
    u_ref = torch.zeros(1, 1)
    A = torch.tensor([[[1.0], [-1.0]]])
    c = torch.tensor([[-2.0, -2.0]])  # u >= 2 and u <= -2
    out = barrier_qp(u_ref, A, c, relax_weight=10.0)
    assert int(out.status[0]) == Status.RELAXED and torch.isfinite(out.u).all()
    assert (out.slack > 0).all()


def test_positive_penalty():
    z = torch.tensor([[-50.0, 0.0, 50.0]], requires_grad=True)
    p = positive_penalty(z)
    assert (p >= 0).all() and p[0, 1] == 2.0 and p[0, 2] <= 4.0
    s = positive_penalty(z, kind="softplus", minimum=0.1)
    assert (s > 0.1 - 1e-12).all() and s[0, 2] > 40
    (p.sum() + s.sum()).backward()
    assert torch.isfinite(z.grad).all() and z.grad[0, 1] > 0
    with pytest.raises(ValueError, match="kind must be one of"):
        positive_penalty(z, kind="relu")
    with pytest.raises(ValueError, match="scale must be > 0"):
        positive_penalty(z, scale=0.0)
    with pytest.raises(ValueError, match="minimum must be >= 0"):
        positive_penalty(z, minimum=-1.0)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["sigmoid", "softplus"])
def test_positive_penalty_stays_positive_in_every_dtype(dtype, kind):
    """sigmoid / softplus of a very negative input underflow to 0; the penalty must not (0 turns the row off)."""
    z = torch.tensor([[-1e4, -200.0, -60.0, -8.0, 0.0]], dtype=dtype, requires_grad=True)
    p = positive_penalty(z, kind=kind)
    values = p.detach()
    assert p.dtype == dtype and bool((values > 0).all())
    assert float(values[0, 0]) == torch.finfo(dtype).tiny              # the floor, exactly where it is needed
    assert float(values[0, 4]) == (2.0 if kind == "sigmoid" else pytest.approx(4 * math.log(2.0), rel=1e-2))
    (grad,) = torch.autograd.grad(p.sum(), z)
    assert bool(torch.isfinite(grad).all())
    # where the value is representable the gradient is the unfloored one: 4 sigmoid'(z), softplus' = sigmoid
    s = 1 / (1 + math.exp(8.0))
    assert float(grad[0, 3]) == pytest.approx(4 * s * (1 - s) if kind == "sigmoid" else 4 * s, rel=1e-2)


def test_extra_repr(cs):
    text = repr(BarrierLayer.from_constraints(cs))
    assert "n_controls=2, n_rows=2, n_states=4" in text
    assert "penalties=['obs_p1', 'obs_p2']" in text and "params=['ox', 'oy']" in text


def test_layer_errors(cs):
    layer = BarrierLayer.from_constraints(cs)
    x, u_ref, pen, params = _inputs(B=3)
    cases = [
        (lambda: layer(x, u_ref, -pen, params), PenaltyError, "penalties ['obs_p1', 'obs_p2'] must be > 0"),
        (lambda: layer(x, u_ref, pen[:, :1], params), ShapeError, CHECKS["params_shape"].format(
            arg="penalties", expected="(3, 2) or (2,)", names=["obs_p1", "obs_p2"], shape=(3, 1))),
        (lambda: layer(x, u_ref, None, params), NameMismatchError, CHECKS["params_missing"].format(
            arg="penalties", owner="this layer", names=["obs_p1", "obs_p2"])),
        (lambda: layer(x, u_ref, pen, {"ox": params["ox"]}), NameMismatchError, CHECKS["params_names"].format(
            arg="params", owner="this layer", unknown=[], missing=["oy"], names=["ox", "oy"])),
        (lambda: layer(x, u_ref, pen, {**params, "r": 1.0}), NameMismatchError, CHECKS["params_names"].format(
            arg="params", owner="this layer", unknown=["r"], missing=[], names=["ox", "oy"])),
        (lambda: layer(x, u_ref, pen, {"ox": torch.zeros(2), "oy": params["oy"]}), ShapeError,
         CHECKS["params_entry"].format(arg="params", name="ox", entry=" or have shape (3,)", shape=(2,))),
        (lambda: layer(x, u_ref, pen, None), NameMismatchError, CHECKS["params_missing"].format(
            arg="params", owner="this layer", names=["ox", "oy"])),
        (lambda: layer(x[:, :3], u_ref, pen, params), ShapeError, "x must have 4 columns"),
        (lambda: layer(x, u_ref[:, :1], pen, params), ShapeError, "u_ref must have shape (B, 2)"),
        (lambda: layer(x[:2], u_ref, pen, params), ShapeError, "x has batch 2 but u_ref has batch 3"),
        (lambda: layer(None, u_ref, pen, params), ValueError, "x is required"),
        (lambda: layer(x, u_ref, pen, params, rows=(None, None)), ValueError, "do not pass rows="),
        (lambda: BarrierLayer(2, 1)(None, u_ref, rows=(torch.zeros(3, 2, 2), torch.zeros(3, 2))), ShapeError,
         "rows A must have shape (B, 1, 2)"),
        (lambda: BarrierLayer(2, 1).rows(x), ValueError, "this layer has no evaluator"),
        (lambda: BarrierLayer(2, 1, param_names=["a"]), ValueError, "param_names need an evaluator"),
        (lambda: BarrierLayer(2, 1, _hand_evaluator, param_names=["a"], penalty_names=["b"]), NameMismatchError,
         "penalty_names ['b'] are not in param_names ['a']"),
        (lambda: BarrierLayer(2, 1, _hand_evaluator, param_names=["a", "a"]), NameMismatchError, "duplicates"),
        (lambda: BarrierLayer(2, 1, "not callable"), TypeError, "evaluator must be callable"),
        (lambda: BarrierLayer(0, 1), ShapeError, "n_controls must be >= 1"),
        (lambda: BarrierLayer(2, 1, method="fast"), ValueError, "method must be one of"),
        (lambda: BarrierLayer(2, 1, infeasible="skip"), ValueError, "infeasible must be one of"),
        (lambda: BarrierLayer(2, 1, H=torch.eye(3)), ShapeError, "H must have shape (2, 2)"),
        (lambda: BarrierLayer(2, 2, _hand_evaluator, param_names=cs.param_names, penalty_names=["obs_p1"]).rows(
            x, pen[:, :1], torch.zeros(3, 2)), ShapeError, CHECKS["params_shape"].format(
            arg="params", expected="(3, 3) or (3,)", names=["ox", "oy", "obs_p2"], shape=(3, 2))),
        (lambda: barrier_qp(u_ref, torch.zeros(3, 1, 3), torch.zeros(3, 1)), ShapeError, "A must have shape (r, 2)"),
        (lambda: barrier_qp(u_ref, torch.zeros(3, 1, 2), torch.zeros(3, 2)), ShapeError, "c must have shape (1,)"),
        (lambda: barrier_qp(u_ref, torch.zeros(3, 1, 2), torch.zeros(3, 1), H=torch.eye(3)), ShapeError,
         "H must have shape (2, 2)"),
        (lambda: barrier_qp([1.0, 2.0], torch.zeros(1, 2), torch.zeros(1)), ShapeError, "u_ref must be a tensor"),
    ]
    for call, exc, message in cases:
        with pytest.raises(exc, match=re.escape(message)):
            call()


def test_wrong_evaluator_output_shape_is_reported():
    def bad(x, theta):
        return {"A": torch.zeros(x.shape[0], 3, 2), "c": torch.zeros(x.shape[0], 3)}

    layer = BarrierLayer(2, 2, bad)
    with pytest.raises(ShapeError, match=re.escape("the evaluator returned A (4, 3, 2)")):
        layer(torch.zeros(4, 1), torch.zeros(4, 2))


def test_a_training_step_reduces_the_imitation_loss(cs):
    """Penalties from a tiny network: one Adam step on an imitation loss through the QP lowers the loss."""
    torch.manual_seed(0)
    layer = BarrierLayer.from_constraints(cs)
    x, u_ref, _, params = _inputs(B=32, seed=6)
    target = layer(x, u_ref, torch.full((32, 2), 0.5), params).u.detach()
    head = torch.nn.Linear(4, 2)
    opt = torch.optim.Adam(head.parameters(), lr=0.05)

    def loss():
        return ((layer(x, u_ref, positive_penalty(head(x)), params).u - target) ** 2).mean()

    before = loss()
    for _ in range(5):
        opt.zero_grad()
        value = loss()
        value.backward()
        opt.step()
    assert loss() < before


def test_bounds_are_u_min_u_max_and_lo_hi_are_deprecated_aliases(cs):
    x, u_ref, pen, params = _inputs(seed=7)
    layer = BarrierLayer.from_constraints(cs, u_min=[-1.0, -0.5], u_max=[1.0, 0.5])
    out = layer(x, u_ref, pen, params)
    assert (out.u[:, 1].abs() <= 0.5 + 1e-12).all() and (out.u[:, 1].abs() > 0.5 - 1e-9).any()
    with pytest.warns(DeprecationWarning) as record:
        old = BarrierLayer.from_constraints(cs, lo=[-1.0, -0.5], hi=[1.0, 0.5])
    assert [str(w.message) for w in record] == [FUNCTIONAL["alias"].format(old="lo", new="u_min"),
                                                FUNCTIONAL["alias"].format(old="hi", new="u_max")]
    assert torch.equal(old(x, u_ref, pen, params).u, out.u)
    wide = layer(x, u_ref, pen, params, u_min=torch.full((2,), -50.0), u_max=torch.full((2,), 50.0))
    with pytest.warns(DeprecationWarning, match="is deprecated: pass u_m"):
        old_wide = layer(x, u_ref, pen, params, lo=torch.full((2,), -50.0), hi=torch.full((2,), 50.0))
    assert torch.equal(old_wide.u, wide.u)
    A, c = layer.rows(x, pen, params)
    with pytest.warns(DeprecationWarning, match="lo is deprecated: pass u_min"):
        assert torch.equal(barrier_qp(u_ref, A, c, lo=torch.full((2,), -1.0)).u,
                           barrier_qp(u_ref, A, c, u_min=torch.full((2,), -1.0)).u)
    with pytest.raises(TypeError, match=re.escape(FUNCTIONAL["alias_both"].format(new="u_min", old="lo"))):
        BarrierLayer(2, 1, u_min=0.0, lo=0.0)
    # a checkpoint written with the old buffer names loads into the new ones
    state = {("lo" if k == "u_min" else "hi" if k == "u_max" else k): v for k, v in layer.state_dict().items()}
    fresh = BarrierLayer.from_constraints(cs, u_min=[0.0, 0.0], u_max=[2.0, 2.0])
    fresh.load_state_dict(state)
    assert torch.equal(fresh.u_min, layer.u_min) and torch.equal(fresh(x, u_ref, pen, params).u, out.u)


def test_parameters_by_name_or_ordered_like_their_names(cs):
    layer = BarrierLayer.from_constraints(cs)
    x, u_ref, pen, params = _inputs(seed=8)
    ref = layer(x, u_ref, pen, params).u
    ordered = torch.stack((params["ox"], params["oy"]), 1)              # like layer.other_names
    assert layer.other_names == ("ox", "oy")
    assert torch.equal(layer(x, u_ref, pen, ordered).u, ref)
    by_name = {"obs_p2": pen[:, 1], "obs_p1": pen[:, 0]}
    assert torch.equal(layer(x, u_ref, by_name, {"oy": params["oy"], "ox": 0.0}).u, ref)
    one = layer(x, u_ref, torch.tensor([0.5, 2.0]), torch.tensor([0.0, 0.1])).u     # one row for every state
    assert torch.equal(one, layer(x, u_ref, torch.tensor([[0.5, 2.0]]).expand(16, 2),
                                  {"ox": torch.zeros(16), "oy": torch.full((16,), 0.1)}).u)


def test_weight_and_bounds_are_checked_by_the_validation_table(cs):
    x, u_ref, pen, params = _inputs(B=3)
    layer = BarrierLayer.from_constraints(cs, u_min=-2.0)
    cases = [
        (lambda: BarrierLayer(2, 1, H=[[1.0, 2.0], [2.0, 1.0]]), NotPositiveDefiniteError,
         CHECKS["H_pd"].format(eig=-1.0)),
        (lambda: BarrierLayer(2, 1, H=[[1.0, float("nan")], [0.0, 1.0]]), NonFiniteInputError, CHECKS["H_finite"]),
        (lambda: BarrierLayer.from_constraints(cs, u_min=[0.0, 1.0], u_max=[1.0, 0.0]), ValueError,
         CHECKS["bound_order"].format(control="ay", lo=1.0, hi=0.0)),
        (lambda: BarrierLayer.from_constraints(cs, u_max=[1.0, float("nan")]), NonFiniteInputError,
         CHECKS["bound_nan"].format(name="u_max")),
        (lambda: BarrierLayer.from_constraints(cs, u_min=[0.0, 0.0, 0.0]), ShapeError,
         CHECKS["bound_shape"].format(name="u_min", q=2, batch="", controls=["ax", "ay"], shape=(3,))),
        (lambda: layer(x, u_ref, pen, params, u_max=torch.tensor([[1.0, 1.0], [1.0, -3.0], [1.0, 1.0]])), ValueError,
         CHECKS["bound_order"].format(control="ay", lo=-2.0, hi=-3.0)),
        (lambda: layer(x, u_ref, pen, params, u_min=torch.tensor([float("inf"), 0.0])), NonFiniteInputError,
         CHECKS["bound_inf"].format(name="u_min", value=float("inf"), control="ax", absent="-inf (or None)")),
    ]
    for call, exc, message in cases:
        with pytest.raises(exc, match=re.escape(message)):
            call()
    assert torch.equal(BarrierLayer(2, 1, H=[1.0, 4.0]).H, torch.diag(torch.tensor([1.0, 4.0])))   # a diagonal
    assert BarrierLayer(2, 1, u_min=[-np.inf, -np.inf]).u_min is None        # an open side stays open


def test_nan_inputs_are_named_by_their_argument(cs):
    layer = BarrierLayer.from_constraints(cs)
    x, u_ref, pen, params = _inputs(B=4)
    nan = float("nan")

    def poke(t, index):
        t = t.clone()
        t[index] = nan
        return t

    def message(what, where, label=""):
        return CHECKS["batch_nonfinite"].format(what=what, where=where, label=label)

    cases = [
        (lambda: layer(poke(x, (2, 1)), u_ref, pen, params), message("x", [2])),
        (lambda: layer(x, poke(u_ref, (1, 0)), pen, params), message("u_ref", [1], " (columns ['ax'])")),
        (lambda: layer(x, u_ref, poke(pen, (3, 1)), params), message("penalties", [3], " (columns ['obs_p2'])")),
        (lambda: layer(x, u_ref, pen, {"ox": params["ox"], "oy": poke(params["oy"], 0)}),
         message("params", [0], " (columns ['oy'])")),
        (lambda: layer.rows(poke(x, (0, 0)), pen, params), message("x", [0])),
        (lambda: BarrierLayer(2, 1)(None, u_ref, rows=(torch.zeros(4, 1, 2), poke(torch.zeros(4, 1), (3, 0)))),
         message("c", [3])),
        (lambda: barrier_qp(poke(u_ref, (0, 1)), torch.zeros(1, 2), torch.zeros(1)), message("u_ref", [0])),
        (lambda: barrier_qp(u_ref, poke(torch.zeros(4, 1, 2), (2, 0, 0)), torch.zeros(4, 1)), message("A", [2])),
    ]
    for call, text in cases:
        with pytest.raises(NonFiniteInputError, match=re.escape(text)):
            call()


def test_rows_that_are_nan_at_finite_inputs_are_the_rows_own():
    def log_barrier(x, theta):                  # b = log(x): outside its domain for x <= 0
        return {"A": torch.ones(x.shape[0], 1, 1), "c": torch.log(x)}

    layer = BarrierLayer(1, 1, log_barrier)
    with pytest.raises(NonFiniteInputError, match=re.escape(FUNCTIONAL["rows_nonfinite"].format(where=[1]))):
        layer(torch.tensor([[1.0], [-1.0]]), torch.zeros(2, 1))
