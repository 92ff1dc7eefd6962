"""SafetyFilter.filter's compiled one-call path: the validating path's answers and errors, at a fraction of its cost.

A call whose inputs go straight into the compiled Function's buffers (float64 arrays, lists, a dict naming exactly
the scalar parameters) is answered from that call alone when the Function clears it; everything else takes the
validating path. The reference is the same filter with ``compile=False`` (the CasADi virtual machine, never the
one-call path). The Function's ``feasible`` flag now also requires finite inputs and positive run-time penalties,
so a NaN in a state that no row reads cannot come out feasible.
"""

import re

import casadi as ca
import numpy as np
import pytest

import hocbf.filter as filter_module
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter, models
from hocbf.errors import NameMismatchError, NonFiniteInputError, PenaltyError, ShapeError
from hocbf.qp.status import Status


def vehicle(compile="auto"):
    system = models.bicycle_system()
    rows = [models.obstacle_barrier(system, 0), *models.lane_barriers(system)]
    return SafetyFilter(ConstraintSet(rows, name="driving"), models.BICYCLE_U_MIN, models.BICYCLE_U_MAX,
                        infeasible="relax", compile=compile)


@pytest.fixture(scope="module")
def filters():
    sf = vehicle()
    if not sf.compiled:
        pytest.skip("no C compiler: the one-call path needs the compiled Function")
    return sf, vehicle(compile=False)


def states(n=80, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform([0, -1.5, -0.3, 2, -0.3], [30, 1.5, 0.3, 12, 0.3], size=(n, 5))
    theta = rng.uniform([-0.01, 15, -6.5, 0.5, 0.5], [0.01, 40, 6.5, 3, 3], size=(n, 5))
    return X, rng.normal(size=(n, 2)) * [3.0, 0.5], theta


def test_every_input_form_gives_the_validating_paths_result(filters):
    sf, reference = filters
    X, U, theta = states()
    statuses = set()
    for x, u, th in zip(X, U, theta):
        expected = reference.filter(x, u, th)[1]
        statuses.add(str(expected.status))
        named = dict(zip(sf.param_names, th.tolist()))
        for args in ((x, u, th), (x, u, named), (x.tolist(), tuple(u), th.tolist()), (x, list(u), named)):
            u_out, res = sf.filter(*args)
            assert res.status == expected.status
            np.testing.assert_allclose(u_out, expected.u, rtol=0, atol=1e-13)
            for name in ("margins", "b", "slack", "u_ref", "bound_slack", "clf_slack"):
                np.testing.assert_allclose(getattr(res, name), getattr(expected, name), rtol=0, atol=1e-12)
            np.testing.assert_array_equal(res.active, expected.active)
            np.testing.assert_array_equal(res.active_bounds, expected.active_bounds)
            assert res.active.dtype == bool and res.active_bounds.dtype == np.int8
    assert statuses == {"optimal", "relaxed"}


def test_a_dict_that_names_the_parameters_is_not_packed(filters, monkeypatch):
    """The per-call cost of a dict: its values in order, straight into the buffer (no general packer)."""
    sf, reference = filters
    X, U, theta = states(20)
    feasible = [i for i in range(20) if reference.filter(X[i], U[i], theta[i])[1].optimal]

    def refuse(*args, **kwargs):
        raise AssertionError("pack was called")

    monkeypatch.setattr(filter_module, "pack", refuse)
    for i in feasible:
        assert sf.filter(X[i], U[i], dict(zip(sf.param_names, theta[i].tolist())))[1].status == Status.OPTIMAL
    assert len(feasible) >= 10


NAMES = ("kappa", "obs0_s", "obs0_d", "obs0_p1", "obs0_p2")
GOOD_X, GOOD_U, GOOD_TH = [5.0, 0.2, 0.05, 8.0, 0.0], [1.0, 0.1], [0.001, 30.0, 5.0, 1.0, 1.0]


def named(**change):
    values = dict(zip(NAMES, GOOD_TH))
    values.update(change)
    return {k: v for k, v in values.items() if v is not None}


BAD_CALLS = [
    ((np.full(1, 5.0), GOOD_U, GOOD_TH), ShapeError),                     # would broadcast into the buffer
    ((np.array(5.0), GOOD_U, GOOD_TH), ShapeError),
    ((GOOD_X[:4], GOOD_U, GOOD_TH), ShapeError),
    ((np.array([GOOD_X]), GOOD_U, GOOD_TH), ShapeError),
    ((GOOD_X, [1.0], GOOD_TH), ShapeError),
    ((GOOD_X, GOOD_U, np.array(GOOD_TH[:1])), ShapeError),
    (([5.0, np.nan, 0.05, 8.0, 0.0], GOOD_U, GOOD_TH), NonFiniteInputError),
    ((GOOD_X, [np.inf, 0.1], GOOD_TH), NonFiniteInputError),
    ((GOOD_X, GOOD_U, named(kappa=np.nan)), NonFiniteInputError),
    ((GOOD_X, GOOD_U, named(obs0_p1=-1.0)), PenaltyError),
    ((GOOD_X, GOOD_U, [0.001, 30.0, 5.0, 0.0, 1.0]), PenaltyError),
    ((GOOD_X, GOOD_U, named(obs0_p2=None)), NameMismatchError),             # a name missing
    ((GOOD_X, GOOD_U, {**named(obs0_p2=None), "p2": 1.0}), NameMismatchError),  # one wrong name, same count
    ((GOOD_X, GOOD_U, {**named(), "extra": 1.0}), NameMismatchError),
    ((GOOD_X, GOOD_U, named(kappa=np.array([0.001]))), ShapeError),
    ((GOOD_X, GOOD_U, None), NameMismatchError),
]


@pytest.mark.parametrize("args,error", BAD_CALLS)
def test_a_bad_call_raises_what_the_validating_path_raises(filters, args, error):
    sf, reference = filters
    with pytest.raises(error) as expected:
        reference.filter(*args)
    with pytest.raises(error, match=re.escape(str(expected.value))):
        sf.filter(*args)


def test_a_failed_call_leaves_no_trace_in_the_next(filters):
    sf, reference = filters
    with pytest.raises(NonFiniteInputError):
        sf.filter(GOOD_X, GOOD_U, named(kappa=np.nan))
    u, res = sf.filter(GOOD_X, GOOD_U, GOOD_TH)
    np.testing.assert_array_equal(u, reference.filter(GOOD_X, GOOD_U, GOOD_TH)[0])


def clock_filter():
    """A wall ``p <= 1`` on a double integrator with a clock state ``t`` that no row reads; run-time penalties."""
    p, v, t, a = (ca.SX.sym(n) for n in ("p", "v", "t", "a"))
    sys = ControlAffineSystem.from_dynamics([p, v, t], [a], [v, a, 1.0], name="clocked")
    wall = HOCBF(sys, 1 - p, penalties=["p1", "p2"], name="wall")
    return SafetyFilter(wall, u_min=-2.0, u_max=2.0)


@pytest.mark.parametrize("x,theta", [([0.0, 0.0, np.nan], [1.0, 1.0]), ([0.0, 0.0, 0.0], [-1.0, 1.0]),
                                     ([0.0, 0.0, 0.0], [1.0, 0.0]), ([0.0, 0.0, 0.0], [np.inf, 1.0])])
def test_the_functions_feasible_flag_needs_finite_inputs_and_positive_penalties(x, theta):
    """A NaN clock or a penalty <= 0 leaves every row finite (the clock is read by none): still not feasible."""
    sf = clock_filter()
    u, feasible, _ = sf.function(x, theta, [0.5], [-2.0], [2.0])
    assert float(feasible) == 0.0
    assert float(sf.function([0.0, 0.0, 0.0], [1.0, 1.0], [0.5], [-2.0], [2.0])[1]) == 1.0
    with pytest.raises((NonFiniteInputError, PenaltyError)):
        sf.filter(x, [0.5], theta)


def test_two_calls_share_no_writable_array(filters):
    """A caller keeps what it gets (the gym wrapper's infos do): nothing writable is reused by the next call, the
    control returned is independent of ``result.u``, and neither path hands back the caller's own u_ref."""
    for sf in filters:                                  # the one-call path, then the validating path
        u_ref = GOOD_U.copy()
        u1, first = sf.filter(GOOD_X, u_ref, GOOD_TH)
        u2, second = sf.filter(GOOD_X, GOOD_U, named())
        for name in first._fields:
            a, b = getattr(first, name), getattr(second, name)
            if isinstance(a, np.ndarray) and (a.flags.writeable or b.flags.writeable):
                assert not np.shares_memory(a, b), name
        assert not np.shares_memory(u1, first.u) and not np.shares_memory(u1, u2)
        assert not np.shares_memory(first.u_ref, u_ref)


def test_a_single_parameter_given_as_an_array_in_a_dict_is_refused():
    """With one scalar parameter, ``{"name": [value]}`` would broadcast into the buffer: it takes the validating
    path, which refuses it as a filter with several parameters does."""
    di = models.double_integrator_system()
    wall = ca.SX.sym("wall")
    rows = ConstraintSet([HOCBF(di, wall - di.state("p"), penalties=[1.0, 1.0], params=[wall], name="wall")])
    sf = SafetyFilter(rows, [-1.0], [1.0])
    if not sf.compiled:
        pytest.skip("no C compiler: the one-call path needs the compiled Function")
    x, u_ref = np.array([0.0, 0.5]), np.array([1.0])
    # at p = 0, v = 0.5 below a wall at 1: the row -u - 2 v + (1 - p) >= 0 caps u at 0
    np.testing.assert_allclose(sf.filter(x, u_ref, {"wall": 1.0})[0], [0.0], atol=1e-12)
    with pytest.raises(ShapeError):
        sf.filter(x, u_ref, {"wall": [1.0]})



@pytest.mark.parametrize("options", ["clf", "linear_cost"])
def test_relaxed_rows_and_a_linear_cost_come_out_of_the_one_call_path(options, monkeypatch):
    """The one-call path reads CLF values and slacks, and the cost's own minimiser as ``u_ref``, off the packed
    output: every field equals the validating path's, and the validating path never runs."""
    from hocbf.clf import CLF

    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    wall = HOCBF(di, 3 - p, penalties=[1.0, 1.0], name="wall")
    if options == "clf":
        extra = {"clf": CLF(di, p**2, rate=[1.0, 2.0], slack_weight=0.5, name="goal"), "H": [2.0]}
    else:
        extra = {"F": ca.vertcat(0.3 * v - 0.1), "H": [1.0]}
    sf, reference = (SafetyFilter(wall, -2.0, 2.0, compile=c, **extra) for c in ("auto", False))
    if not sf.compiled:
        pytest.skip("no C compiler: the one-call path needs the compiled Function")
    monkeypatch.setattr(sf, "_solve", lambda *args: pytest.fail("the validating path ran"))
    rng = np.random.default_rng(3)
    for x, u in zip(rng.uniform([-2, -1], [2, 1], (20, 2)), rng.uniform(-1, 1, (20, 1))):
        got, res = sf.filter(x, u)
        expected = reference.filter(x, u)[1]
        assert res.status == expected.status == "optimal"
        for name in res._fields:
            if name != "solve_time":
                np.testing.assert_allclose(getattr(res, name), getattr(expected, name), rtol=0, atol=1e-12,
                                           err_msg=name)
        np.testing.assert_array_equal(got, res.u)
        assert not np.shares_memory(got, res.u)
    assert res.clf_values.shape == res.clf_slack.shape == ((1,) if options == "clf" else (0,))
