"""SafetyFilter.filter_batch: the same answer as one filter call per state, with statuses per state.

Three filters like the package's case studies, built here: the ACC (a relative-degree-2 gap HOCBF and a speed
CLF, one force control, asymmetric bounds), a unicycle with a disk obstacle of symbolic centre and run-time
penalties, and a vehicle-like model with two lane rows and a disk (3 rows, 2 controls). Each batch holds feasible,
infeasible (relaxed or flagged) and NaN states.
"""

import re

import casadi as ca
import numpy as np
import pytest

from hocbf import CLF, HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter
from hocbf._validation import MESSAGES as CHECKS
from hocbf.errors import InfeasibleQPError, NameMismatchError, PenaltyError, ShapeError
from hocbf.filter import MESSAGES, FilterBatchResult
from hocbf.qp.status import Status

MASS, G = 1650.0, 9.81


def acc(mode):
    """Xiao & Belta's ACC: gap ``z - 10 >= 0`` (relative degree 2), speed CLF (24 m/s), ``-0.3 m g <= u <= 0.4 m g``."""
    p, v, z, u = (ca.SX.sym(n) for n in ("p", "v", "z", "u"))
    drag = 0.1 + 5 * v + 0.25 * v**2
    sys = ControlAffineSystem.from_dynamics([p, v, z], [u], [v, (u - drag) / MASS, 13.89 - v], name="acc")
    gap = HOCBF(sys, z - 10, penalties=[1.0, 2.0], name="gap")
    speed = CLF(sys, (v - 24) ** 2, rate=5.0, slack_weight=2e-2, name="speed")
    sf = SafetyFilter([gap], -0.3 * MASS * G, 0.4 * MASS * G, H=[2 / MASS**2], clf=speed, infeasible=mode)
    rng = np.random.default_rng(1)
    X = np.column_stack([np.zeros(40), rng.uniform(10, 30, 40), rng.uniform(8, 80, 40)])
    U = rng.uniform(-5000, 8000, (40, 1))
    return sf, X, U, None


def unicycle(mode):
    """``(px, py, theta, v)``, controls ``(omega, a)``; disk of radius 0.5 around ``(ox, oy)``, penalties p1, p2."""
    px, py, th, v, om, a = (ca.SX.sym(n) for n in ("px", "py", "theta", "v", "omega", "a"))
    sys = ControlAffineSystem.from_dynamics([px, py, th, v], [om, a], [v * ca.cos(th), v * ca.sin(th), om, a],
                                            name="unicycle")
    ox, oy = ca.SX.sym("ox"), ca.SX.sym("oy")
    disk = HOCBF(sys, (px - ox) ** 2 + (py - oy) ** 2 - 0.25, penalties=["p1", "p2"], params=[ox, oy], name="disk")
    sf = SafetyFilter(disk, u_min=[-0.5, -1.0], u_max=[0.5, 1.0], infeasible=mode)
    rng = np.random.default_rng(2)
    bearing, r = rng.uniform(-np.pi, np.pi, 40), rng.uniform(0.55, 2.0, 40)      # heading roughly at the disk
    X = np.column_stack([r * np.cos(bearing), r * np.sin(bearing), bearing + np.pi + rng.uniform(-0.5, 0.5, 40),
                         rng.uniform(0, 3, 40)])
    U = rng.uniform(-2, 2, (40, 2))
    params = {"ox": 0.0, "oy": rng.uniform(-0.1, 0.1, 40), "p1": 1.0, "p2": rng.uniform(0.5, 2.0, 40)}
    return sf, X, U, params


def vehicle(mode):
    """Kinematics ``(s, d, mu, v)``, controls ``(omega, a)``: lanes ``|d| <= 2`` and a unit disk at ``(obs_s, 0)``."""
    s, d, mu, v, om, a = (ca.SX.sym(n) for n in ("s", "d", "mu", "v", "omega", "a"))
    sys = ControlAffineSystem.from_dynamics([s, d, mu, v], [om, a], [v * ca.cos(mu), v * ca.sin(mu), om, a],
                                            name="vehicle")
    obs = ca.SX.sym("obs_s")
    rows = [HOCBF(sys, 2 - d, penalties=[1.0, 1.0], name="lane_left"),
            HOCBF(sys, d + 2, penalties=[1.0, 1.0], name="lane_right"),
            HOCBF(sys, (s - obs) ** 2 + d**2 - 1.0, penalties=[1.0, 1.0], params=[obs], name="obs0")]
    sf = SafetyFilter(ConstraintSet(rows), u_min=[-0.5, -4.0], u_max=[0.5, 2.0], infeasible=mode)
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(0, 20, 40), rng.uniform(-1.9, 1.9, 40), rng.uniform(-0.3, 0.3, 40),
                         rng.uniform(2, 12, 40)])
    U = np.column_stack([rng.uniform(-0.5, 0.5, 40), rng.uniform(-1, 2, 40)])
    return sf, X, U, {"obs_s": rng.uniform(5, 25, 40)}


MODELS = {"acc": acc, "unicycle": unicycle, "vehicle": vehicle}


def param_row(params, i):
    return None if params is None else {n: (v[i] if np.ndim(v) else v) for n, v in params.items()}


def assert_rows_equal(res: FilterBatchResult, i: int, one, tol: float = 0.0):
    """Row ``i`` of the batch equals the single-state result ``one`` (to ``tol`` relative, 0: bit for bit)."""
    assert res.status[i] == one.status and isinstance(res.status[i], Status)
    assert (res.active[i] == one.active).all() and (res.active_bounds[i] == one.active_bounds).all()
    for name in ("u", "margins", "b", "slack", "clf_values", "clf_slack", "u_ref"):
        got, want = getattr(res, name)[i], getattr(one, name)
        np.testing.assert_allclose(got, want, rtol=tol, atol=tol, err_msg=f"{name} of state {i}")


@pytest.mark.parametrize("mode", ["flag", "relax"])
@pytest.mark.parametrize("model", MODELS)
def test_batch_equals_one_filter_call_per_state(model, mode):
    sf, X, U, params = MODELS[model](mode)
    u, res = sf.filter_batch(X, U, params)
    assert sf.compiled and u.shape == U.shape and res.status.shape == (len(X),) and res.status.dtype == object
    for i in range(len(X)):
        ui, one = sf.filter(X[i], U[i], param_row(params, i))
        np.testing.assert_array_equal(u[i], ui)         # both run the same compiled code: bit for bit
        assert_rows_equal(res, i, one)
    not_optimal = Status.RELAXED if mode == "relax" else Status.INFEASIBLE
    assert res.count("optimal") > 0 and res.count(not_optimal) > 0, "the batch must mix feasible and infeasible"
    assert res.count("optimal") + res.count(not_optimal) == len(X)
    np.testing.assert_array_equal(res.optimal, res.status == "optimal")


@pytest.mark.parametrize("model", MODELS)
def test_nan_states_are_flagged_one_by_one(model):
    sf, X, U, params = MODELS[model]("relax")
    X, U = X.copy(), U.copy()
    X[3, 1] = np.nan
    U[5, 0] = np.inf
    if params is not None:
        name = sf.param_names[-1]
        params = dict(params, **{name: np.where(np.arange(len(X)) == 7, np.nan, np.broadcast_to(params[name], len(X)))})
    flagged = [3, 5] + ([7] if params is not None else [])
    u, res = sf.filter_batch(X, U, params)
    for i in range(len(X)):
        if i in flagged:
            assert res.status[i] is Status.NONFINITE and np.isnan(u[i]).all() and np.isnan(res.margins[i]).all()
            assert not res.active[i].any() and not res.active_bounds[i].any()
        else:
            assert_rows_equal(res, i, sf.filter(X[i], U[i], param_row(params, i))[1])
    assert res.count(Status.NONFINITE) == len(flagged)


def test_rows_that_evaluate_to_nan_at_a_finite_state_are_flagged():
    """``sqrt(1 - p)`` has no value beyond the wall: filter raises there, filter_batch flags that state only."""
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a], name="di")
    sf = SafetyFilter(HOCBF(di, ca.sqrt(1 - p), penalties=[1.0, 1.0], name="sqrtwall"), u_min=-5, u_max=5)
    X = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 0.1]])
    with np.errstate(invalid="ignore"):
        u, res = sf.filter_batch(X, np.zeros((3, 1)))
    assert [str(s) for s in res.status] == ["optimal", "nonfinite", "optimal"]
    np.testing.assert_array_equal(u[[0, 2]], np.stack([sf(X[0], [0.0]), sf(X[2], [0.0])]))


def test_raise_mode_names_the_first_infeasible_state():
    sf, X, U, _ = acc("raise")
    infeasible = [i for i in range(len(X)) if acc("flag")[0].filter(X[i], U[i])[1].status == "infeasible"]
    with pytest.raises(InfeasibleQPError, match=f"filter_batch, state {infeasible[0]} of 40: SafetyFilter: no control"):
        sf.filter_batch(X, U)


def test_feasible_batch_is_one_compiled_call_with_no_per_state_path(monkeypatch):
    """Every state feasible: nothing goes through the per-state solve (which would be a Python loop)."""
    sf, X, U, params = vehicle("relax")
    u, res = sf.filter_batch(X, U, params)
    keep = np.nonzero(res.status == "optimal")[0]

    def per_state(*args, **kwargs):
        raise AssertionError("a feasible state went through the per-state path")

    monkeypatch.setattr(sf, "_solve", per_state)
    u2, res2 = sf.filter_batch(X[keep], U[keep], {"obs_s": params["obs_s"][keep]})
    np.testing.assert_array_equal(u2, u[keep])


@pytest.mark.parametrize("model", ["acc", "unicycle"])
def test_virtual_machine_map_equals_the_compiled_batch(model):
    sf, X, U, params = MODELS[model]("relax")
    vm = SafetyFilter(sf.constraints, sf.u_min, sf.u_max, H=sf.H, clf=sf.clfs, infeasible="relax", compile=False)
    assert not vm.compiled
    u_c, res_c = sf.filter_batch(X, U, params)
    u_v, res_v = vm.filter_batch(X, U, params)
    assert (res_c.status == res_v.status).all()
    np.testing.assert_allclose(u_v, u_c, rtol=1e-12, atol=1e-12 * np.abs(U).max())
    for i in range(0, len(X), 5):
        assert_rows_equal(res_v, i, vm.filter(X[i], U[i], param_row(params, i))[1], tol=1e-12)


def test_other_solvers_filter_the_batch_state_by_state():
    sf, X, U, params = vehicle("relax")
    cas = SafetyFilter(sf.constraints, sf.u_min, sf.u_max, solver="casadi", infeasible="relax")
    u, res = cas.filter_batch(X[:8], U[:8], {"obs_s": params["obs_s"][:8]})
    for i in range(8):
        assert_rows_equal(res, i, cas.filter(X[i], U[i], {"obs_s": params["obs_s"][i]})[1])


def test_params_by_name_by_array_and_shared():
    sf, X, U, params = vehicle("relax")
    by_name = sf.filter_batch(X, U, params)[0]
    by_array = sf.filter_batch(X, U, params["obs_s"][:, None])[0]
    np.testing.assert_array_equal(by_name, by_array)
    shared = sf.filter_batch(X, U[0], {"obs_s": 12.0})[0]           # one u_ref and one obstacle for all states
    np.testing.assert_array_equal(shared[4], sf(X[4], U[0], [12.0]))


def test_penalties_are_checked_at_finite_states():
    sf, X, U, params = unicycle("relax")
    params = dict(params, p1=np.where(np.arange(40) == 9, -1.0, 1.0))
    message = r"params\['p1'\] \(penalty p1 of barrier 'disk'\) must be a finite number > 0, got -1.0"
    with pytest.raises(PenaltyError, match=message):
        sf.filter_batch(X, U, params)


BATCH_ERRORS = [
    (lambda X, U, P: (X[0], U, P), ShapeError,
     CHECKS["rows_shape"].format(name="X", size=4, label=" (s, d, mu, v)", extra="", shape=(4,))),
    (lambda X, U, P: (X, U[:3], P), ShapeError, CHECKS["rows_batch"].format(name="U_ref", got=3, first="X", batch=40)),
    (lambda X, U, P: (X, U[:, :1], P), ShapeError,
     CHECKS["rows_shape"].format(name="U_ref", size=2, label=" (omega, a)", extra=" (or (2,) for all of them)",
                                 shape=(40, 1))),
    (lambda X, U, P: (X, U, None), NameMismatchError,
     CHECKS["params_missing"].format(arg="params", owner="this filter", names=["obs_s"])),
    (lambda X, U, P: (X, U, {"obs": 1.0}), NameMismatchError,
     CHECKS["params_names"].format(arg="params", owner="this filter", unknown=["obs"], missing=["obs_s"],
                                   names=["obs_s"])),
    (lambda X, U, P: (X, U, np.zeros((39, 1))), ShapeError,
     CHECKS["params_shape"].format(arg="params", expected="(40, 1) or (1,)", names=["obs_s"], shape=(39, 1))),
    (lambda X, U, P: (X, U, {"obs_s": np.zeros(3)}), ShapeError,
     CHECKS["params_entry"].format(arg="params", name="obs_s", entry=" or have shape (40,)", shape=(3,))),
]


@pytest.mark.parametrize("build, exc, message", BATCH_ERRORS, ids=[m[:40] for _, _, m in BATCH_ERRORS])
def test_every_batch_error_names_the_argument(build, exc, message):
    sf, X, U, params = vehicle("relax")
    with pytest.raises(exc, match=re.escape(message)):
        sf.filter_batch(*build(X, U, params))


def test_batch_messages_exist():
    assert MESSAGES["batch_entry"].format(index=2, batch=5, error="x") == "filter_batch, state 2 of 5: x"
