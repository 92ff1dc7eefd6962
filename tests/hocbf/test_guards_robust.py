"""RobustRows: the extra margin (one entry per row, as (r,), (1, r) or (B, r)), input checks, the Lipschitz QP and
the tightened rows by hand on a wall, the cutting planes of the tight form, the auxiliary weight's small effect."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import NonFiniteInputError, NotPositiveDefiniteError, ShapeError
from hocbf.robust import MESSAGES, RobustRows
from hocbf.uncertainty import BoxError
from tests.hocbf._systems import robust_system

X = np.array([1.5, 0.0, 0.0, 0.5])


@pytest.fixture(scope="module")
def unicycle():
    cs, rr, *_ = robust_system("unicycle")
    return cs, rr


def test_a_margin_of_shape_r_1_r_and_b_r_is_the_same_margin(unicycle):
    cs, rr = unicycle
    r = len(cs.row_names)
    box = BoxError([0.1] * 4)
    base = np.asarray(rr.filter(X, [0.0, 0.0], box).u)
    per_row = np.asarray(rr.filter(X, [0.0, 0.0], box, margin=np.full(r, 0.05)).u)
    assert not np.allclose(per_row, base)          # a margin of 0.05 on both rows moves the filtered control
    for shape in [(1, r), (2, r)]:          # for a batch of two states: one row shared, or one row each
        got = np.asarray(rr.filter(np.tile(X, (2, 1)), [0.0, 0.0], box, margin=np.full(shape, 0.05)).u)
        np.testing.assert_allclose(got, np.broadcast_to(per_row, got.shape), rtol=1e-12, atol=1e-14)


def test_a_margin_of_another_shape_is_refused_naming_the_rows(unicycle):
    cs, rr = unicycle
    with pytest.raises(ShapeError) as err:
        rr.filter(X, [0.0, 0.0], BoxError([0.1] * 4), margin=np.full(3, 0.05))
    assert str(err.value) == MESSAGES["margin"].format(r=2, rows=["disk0", "disk1"], why="shape (3,)")


@pytest.mark.parametrize("bad", [np.ones(4), [0.1] * 4, None])
def test_initial_conditions_need_an_error_model(unicycle, bad):
    _, rr = unicycle
    with pytest.raises(TypeError) as err:
        rr.initial_conditions(X, bad)
    assert str(err.value) == MESSAGES["error_type"].format(got=type(bad).__name__)


@pytest.mark.parametrize("H, eig", [([1.0, 0.0], 0.0), ([[1.0, 2.0], [2.0, 1.0]], -1.0)])
def test_a_weight_that_is_not_positive_definite_is_refused(unicycle, H, eig):
    cs, rr = unicycle
    with pytest.raises(NotPositiveDefiniteError) as err:
        RobustRows(cs, rr.u_min, rr.u_max, H=H)
    assert str(err.value) == MESSAGES["H_pd"].format(eig=eig)


@pytest.fixture(scope="module")
def wall():
    """``p' = v, v' = a``, ``psi = -a - 2 v + 1 - p``, scalar bounds ``|a| <= 2``."""
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    return RobustRows(ConstraintSet([HOCBF(di, 1 - p, penalties=[1.0, 1.0], name="wall")]), -2.0, 2.0)


@pytest.mark.parametrize("form", ["tight", "lipschitz"])
def test_the_wall_by_hand(wall, form):
    """Over the box |p - 0| <= 0.1, |v - 1| <= 0.05 the row loses at most 0.1 * 1 + 0.05 * 2 = 0.2; with an extra
    margin 0.1 the control must keep -a - 2 + 1 - 0.2 >= 0.1: a <= -1.3."""
    res = wall.filter([0.0, 1.0], [1.0], BoxError([0.1, 0.05]), form=form, margin=[0.1])
    assert int(res.status[0]) == 0
    np.testing.assert_allclose(res.u, [[-1.3]], atol=1e-9)
    np.testing.assert_allclose(res.lower, [[0.1]], atol=1e-9)


def test_the_lipschitz_qp_by_hand(wall):
    pytest.importorskip("torch")
    from hocbf.qp import solve_qp

    prob = wall.qp(wall.bounds([0.0, 1.0], BoxError([0.1, 0.05])), [1.0], form="lipschitz", margin=[0.1])
    np.testing.assert_allclose(prob["h"].numpy(), [[-1.0 - 0.1 - 0.2]], atol=1e-12)    # -A u <= c - nu - m
    out = solve_qp(prob["H"], prob["F"], prob["G"], prob["h"], lo=prob["lo"], hi=prob["hi"])
    np.testing.assert_allclose(out.u.numpy(), [[-1.3]], atol=1e-9)


@pytest.mark.parametrize("x_hat, error, message", [
    ([0.0, 1.0, 2.0], ShapeError, MESSAGES["x_shape"].format(n=2, names=["p", "v"], shape=(3,))),
    (np.zeros((2, 2, 1)), ShapeError, MESSAGES["x_shape"].format(n=2, names=["p", "v"], shape=(2, 2, 1))),
    ([[0.0, 1.0], [np.nan, 1.0], [0.0, np.inf]], NonFiniteInputError, MESSAGES["x_nan"].format(where=[1, 2])),
])
def test_estimates_of_another_shape_or_not_finite_are_refused(wall, x_hat, error, message):
    with pytest.raises(error) as err:
        wall.bounds(x_hat, BoxError([0.1, 0.05]))
    assert str(err.value) == message


def test_the_tightened_rows_by_hand(wall):
    """Over p in [-1, 1], v in [0, 2]: |dc/dp| = 1, |dc/dv| = 2, A constant: W = (1, 2); offset 0.05."""
    tight = wall.lipschitz_rows([-1.0, 0.0], [1.0, 2.0], offset=[0.05])
    np.testing.assert_allclose(tight.weights, [[1.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(tight.margin([0.1, 0.05]), [0.1 + 0.1 + 0.05], atol=1e-12)
    assert tight.param_names == ("eps_p", "eps_v") and tight.param_shapes == ((), ())
    np.testing.assert_allclose(tight.offset, [0.05])


@pytest.mark.parametrize("shape", [(2, 1), (10, 1)])
def test_the_offset_is_one_constant_per_row_not_one_per_state(wall, shape):
    with pytest.raises(ShapeError) as err:
        wall.lipschitz_rows([-1.0, 0.0], [1.0, 2.0], offset=np.full(shape, 0.05))
    assert str(err.value) == MESSAGES["margin"].format(r=1, rows=["wall"], why=f"shape {shape}")


def test_a_cutting_plane_equals_the_robust_bound_at_its_control_and_lies_above_it_elsewhere(unicycle):
    """The tight form's cuts: the linear piece taken at ``u`` equals ``L(u) - nu`` there and majorises it at
    every other control (the unicycle's ``A`` depends on the heading, so the control's sign term matters)."""
    cs, rr = unicycle
    rng = np.random.default_rng(4)
    x = np.tile(X, (6, 1)) + 0.05 * rng.normal(size=(6, 4))
    bounds = rr.bounds(x, BoxError([0.1, 0.1, 0.2, 0.1]))
    assert np.abs(bounds.beta).max() > 0
    nu = np.full((6, 2), 0.01)
    u = rng.uniform(-1.0, 1.0, (6, 2))
    u[:, 0] = np.array([-1.0, -0.5, -0.1, 0.1, 0.5, 1.0])               # both signs of each control
    coef, off = rr._piece(bounds, u, nu)
    at_u = np.einsum("brq,bq->br", coef, u) + off
    np.testing.assert_allclose(at_u, rr.lower_bound(bounds, u) - nu, atol=1e-12)
    for v in rng.uniform(-1.0, 1.0, (20, 6, 2)):
        assert (np.einsum("brq,bq->br", coef, v) + off >= rr.lower_bound(bounds, v) - nu - 1e-12).all()


def test_the_auxiliary_weight_moves_the_control_by_about_its_size(unicycle):
    """The tight QP's auxiliary variables carry ``aux_weight/2 (|t|^2 + |s|^2)``: with the default weight its
    control is the robust optimum (the cutting planes) to a few 1e-6, and a tenth of it moves it ten times less."""
    torch = pytest.importorskip("torch")
    from hocbf.qp import solve_qp

    cs, rr = unicycle
    x, theta, eps, u_ref = robust_system("unicycle")[4](np.random.default_rng(11), 16)
    exact = rr.filter(x, u_ref, BoxError(eps), theta)
    gaps = []
    for robust in (rr, RobustRows(cs, rr.u_min, rr.u_max, aux_weight=1e-7)):
        prob = robust.qp(robust.bounds(x, BoxError(eps), theta), u_ref)
        with torch.no_grad():
            aux = solve_qp(prob["H"], prob["F"], prob["G"], prob["h"], lo=prob["lo"], hi=prob["hi"], method="general",
                           infeasible="flag", max_iter=200)
        both = exact.optimal & (aux.status.numpy() == 0)
        assert both.sum() >= 12
        gaps.append(np.abs(exact.u[both] - aux.u[both, : cs.n_controls].numpy()).max())
    assert gaps[0] < 5e-6 and gaps[1] < gaps[0] / 5
