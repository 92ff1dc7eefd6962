"""SafetyFilter.filter_batch solves the relaxed states of a batch together and gives what filter gives one by one.

The vehicle's 3-row QP (off-centre obstacle disk with run-time dCBF penalties and two lane rows, bounds
``|a| <= 7``, ``|omega| <= 1``), built here from :mod:`hocbf.models` as the case study builds it, on states drawn as
the safety-filter benchmark draws them: about a third of them are infeasible and relaxed. The reference is
:meth:`SafetyFilter.filter` at each state, whose relaxation is the conic solve (daqp, polished on its active set);
the relaxed points are also checked against an independent Clarabel solve of the relaxed QP and against its KKT
conditions, and the ACC's filter (a CLF row, one control, a badly scaled ``H``) is checked the same way.
"""

import casadi as ca
import numpy as np
import pytest

from hocbf import CLF, HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter, models
from hocbf.filter import MAX_RELAX_RATIO, _ConicQP
from hocbf.qp import _general_c
from hocbf.qp.status import Status

clarabel = pytest.importorskip("clarabel")
sp = pytest.importorskip("scipy.sparse")

TOL = 1e-12      #: agreement of u, slack and margins with the one-by-one path (m/s^2, rad/s; |u| <= 7)
N_STATES = 600


def vehicle_filter(mode: str = "relax", relax_weight: float = 1e6) -> SafetyFilter:
    """``examples.vehicle``'s ``driving_constraints()`` and bounds, from the library's models."""
    system = models.bicycle_system()
    rows = [models.obstacle_barrier(system, 0), *models.lane_barriers(system)]
    return SafetyFilter(ConstraintSet(rows, name="driving"), models.BICYCLE_U_MIN, models.BICYCLE_U_MAX,
                        infeasible=mode, relax_weight=relax_weight)


def vehicle_states(n: int, seed: int = 0):
    """``(X, U_ref, theta)``: ego near an obstacle on a gently curved road, as ``benchmarks.safety_filter``."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([0, -1.5, -0.3, 2, -0.3], [30, 1.5, 0.3, 12, 0.3], size=(n, 5))       # s, d, mu, v, delta
    theta = rng.uniform([-0.01, 15, -6.5, 0.5, 0.5], [0.01, 40, 6.5, 3, 3], size=(n, 5))  # kappa, obs s, d, p1, p2
    return X, rng.normal(size=(n, 2)) * [3.0, 0.5], theta


def one_by_one(make, X, U, theta):
    """:meth:`SafetyFilter.filter` at each state of the filter ``make()`` builds without the compiled kernel: its
    relaxation the one-state conic solve."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(_general_c, "available", lambda *tensors: False)
        sf = make()
    assert sf._kernel is None
    return [sf.filter(x, u, th)[1] for x, u, th in zip(X, U, theta)]


def assert_same_as_one_by_one(res, singles):
    assert [str(s) for s in res.status] == [str(one.status) for one in singles]
    for name in ("u", "slack", "margins", "b", "clf_slack", "bound_slack", "u_ref"):
        np.testing.assert_allclose(getattr(res, name), np.array([getattr(one, name) for one in singles]),
                                   rtol=0, atol=TOL, err_msg=name)
    for name in ("active", "active_bounds"):
        np.testing.assert_array_equal(getattr(res, name), np.array([getattr(one, name) for one in singles]),
                                      err_msg=name)


def relaxed_reference(A, c, u_ref, lo, hi, H, weights, clf_w=()):
    """Clarabel on ``min 1/2 |u - u_ref|_H^2 + sum w_j/2 delta_j^2 + sum W_i/2 s_i^2`` s.t. ``A_i u + c_i + s_i >=
    0`` (hard rows), ``A_j u + c_j + delta_j >= 0`` (CLF rows), ``lo <= u <= hi``: ``(u, s)``."""
    q, r, k = len(u_ref), len(weights), len(clf_w)
    nz = q + k + r
    P = np.zeros((nz, nz))
    P[:q, :q] = H
    P[q:, q:] = np.diag(np.concatenate([clf_w, weights]))
    f = np.concatenate([-H @ u_ref, np.zeros(k + r)])
    rows = np.hstack([-A, -np.eye(r + k)[:, np.r_[r:r + k, 0:r]]])      # -(A u + c + slack) <= 0
    G = np.vstack([rows, np.hstack([np.eye(q), np.zeros((q, k + r))]), np.hstack([-np.eye(q), np.zeros((q, k + r))])])
    g = np.concatenate([c, hi, -lo])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    settings.tol_ktratio = 1e-12
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P)).tocsc(), f, sp.csc_matrix(G), g,
                                 [clarabel.NonnegativeConeT(G.shape[0])], settings).solve()
    z = np.array(sol.x)
    return z[:q], z[q + k:]


@pytest.fixture(scope="module")
def vehicle_batch():
    sf = vehicle_filter()
    X, U, theta = vehicle_states(N_STATES)
    return sf, X, U, theta, one_by_one(vehicle_filter, X, U, theta)


def test_the_batch_gives_the_one_by_one_statuses_controls_and_slacks(vehicle_batch):
    sf, X, U, theta, singles = vehicle_batch
    _, res = sf.filter_batch(X, U, theta)
    assert_same_as_one_by_one(res, singles)
    assert 150 <= res.count(Status.RELAXED) <= 300 and res.count(Status.OPTIMAL) >= 300
    relaxed = res.status == Status.RELAXED
    assert (res.slack[relaxed].max(axis=1) > 1e-6).all() and not res.slack[~relaxed].any()


def test_the_relaxed_states_are_solved_together_not_one_by_one(vehicle_batch, monkeypatch):
    """No relaxed state of the batch, nor a single relaxed call, reaches the one-state conic relaxation (~2 ms)."""
    sf, X, U, theta, singles = vehicle_batch

    def refuse(*args, **kwargs):
        raise AssertionError("a relaxed state went through the one-state relaxation")

    monkeypatch.setattr(_ConicQP, "solve", refuse)
    _, res = sf.filter_batch(X, U, theta)
    assert res.count(Status.RELAXED) >= 150
    np.testing.assert_allclose(res.u, np.array([one.u for one in singles]), rtol=0, atol=TOL)
    i = int(np.argmax(res.status == Status.RELAXED))
    assert sf.filter(X[i], U[i], theta[i])[1].status == Status.RELAXED


def test_the_kernel_is_loaded_at_construction_not_at_the_first_relaxed_call(monkeypatch):
    """A deployed filter's first infeasible state must not pay for importing torch and loading the library."""
    sf = vehicle_filter()
    assert sf._kernel is _general_c

    def refuse(*tensors):
        raise AssertionError("the kernel was looked up during a call")

    monkeypatch.setattr(_general_c, "available", refuse)
    X, U, theta = vehicle_states(20, seed=4)
    _, res = sf.filter_batch(X, U, theta)
    assert res.count(Status.RELAXED) >= 3


def test_the_relaxed_controls_are_the_relaxed_qps_solution(vehicle_batch):
    """Against Clarabel on the relaxed QP (weights capped as documented) and its KKT conditions."""
    sf, X, U, theta, _ = vehicle_batch
    _, res = sf.filter_batch(X, U, theta)
    rows = sf.constraints.evaluator("numpy")(X, theta)
    lo, hi = models.BICYCLE_U_MIN, models.BICYCLE_U_MAX
    for i in np.nonzero(res.status == Status.RELAXED)[0][:40]:
        A, c = rows["A"][i], rows["c"][i]
        weights = 1e6 / np.maximum(1e6 * (A**2).sum(1) / MAX_RELAX_RATIO, 1.0)
        u, s = relaxed_reference(A, c, U[i], lo, hi, np.eye(2), weights)
        np.testing.assert_allclose(res.u[i], u, rtol=0, atol=1e-6)
        np.testing.assert_allclose(res.slack[i], s, rtol=0, atol=1e-6)
        # KKT: u_ref - u + sum_i W_i s_i A_i is in the bounds' normal cone at u
        # (to the rounding of the slacks, A u + c computed at |A| |u| + |c|, amplified by their weights)
        grad = res.u[i] - U[i] - (weights * res.slack[i]) @ A
        tol = 1e-13 * (weights * (np.abs(A) @ np.abs(res.u[i]) + np.abs(c))) @ np.abs(A) + 1e-12
        free = (res.u[i] > lo + 1e-12) & (res.u[i] < hi - 1e-12)
        assert (np.abs(grad) <= tol)[free].all(), (grad, tol)
        assert (grad <= tol)[res.u[i] >= hi - 1e-12].all() and (grad >= -tol)[res.u[i] <= lo + 1e-12].all()


@pytest.mark.parametrize("mode,relax_weight", [("flag", 1e6), ("relax", 1e3)])
def test_flag_mode_and_another_weight_agree_with_one_by_one(mode, relax_weight):
    sf = vehicle_filter(mode, relax_weight)
    X, U, theta = vehicle_states(200, seed=1)
    _, res = sf.filter_batch(X, U, theta)
    assert_same_as_one_by_one(res, one_by_one(lambda: vehicle_filter(mode, relax_weight), X, U, theta))
    relaxed = Status.INFEASIBLE if mode == "flag" else Status.RELAXED
    assert res.count(relaxed) >= 40 and res.count(Status.RELAXED if mode == "flag" else Status.INFEASIBLE) == 0


def test_nan_states_stay_flagged_beside_relaxed_ones(vehicle_batch):
    sf, X, U, theta, singles = vehicle_batch
    X = X[:60].copy()
    X[[3, 17], 1] = np.nan
    _, res = sf.filter_batch(X, U[:60], theta[:60])
    assert res.status[3] == Status.NONFINITE and res.status[17] == Status.NONFINITE
    keep = np.setdiff1d(np.arange(60), [3, 17])
    assert [str(s) for s in res.status[keep]] == [str(singles[i].status) for i in keep]
    np.testing.assert_allclose(res.u[keep], np.array([singles[i].u for i in keep]), rtol=0, atol=TOL)
    assert np.isnan(res.u[[3, 17]]).all()


def test_a_clf_row_and_a_badly_scaled_cost_agree_with_one_by_one():
    """Xiao & Belta's ACC: gap HOCBF (relative degree 2), speed CLF, ``H = 2 / m^2``, forces in newtons."""
    mass, g = 1650.0, 9.81
    p, v, z, u = (ca.SX.sym(n) for n in ("p", "v", "z", "u"))
    drag = 0.1 + 5 * v + 0.25 * v**2
    sys = ControlAffineSystem.from_dynamics([p, v, z], [u], [v, (u - drag) / mass, 13.89 - v], name="acc")
    gap = HOCBF(sys, z - 10, penalties=[1.0, 2.0], name="gap")
    speed = CLF(sys, (v - 24) ** 2, rate=5.0, slack_weight=2e-2, name="speed")
    def make():
        return SafetyFilter([gap], -0.3 * mass * g, 0.4 * mass * g, H=[2 / mass**2], clf=speed, infeasible="relax")

    rng = np.random.default_rng(1)
    X = np.column_stack([np.zeros(80), rng.uniform(10, 30, 80), rng.uniform(8, 80, 80)])
    U = rng.uniform(-5000, 8000, (80, 1))
    _, res = make().filter_batch(X, U)
    singles = one_by_one(make, X, U, [None] * 80)
    assert [str(s) for s in res.status] == [str(one.status) for one in singles]
    assert res.count(Status.RELAXED) >= 10
    scale = 0.4 * mass * g            # forces (N): agreement relative to the bound
    np.testing.assert_allclose(res.u, np.array([one.u for one in singles]), rtol=0, atol=TOL * scale)
    np.testing.assert_allclose(res.clf_slack, np.array([one.clf_slack for one in singles]), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(res.slack, np.array([one.slack for one in singles]), rtol=0, atol=TOL * scale)


def test_without_torch_the_relaxation_falls_back_to_the_conic_solves(vehicle_batch, monkeypatch):
    """torch is optional: where it cannot be imported, the relaxed states go one by one, with the same answers."""
    import sys

    _, X, U, theta, singles = vehicle_batch
    monkeypatch.setitem(sys.modules, "torch", None)          # "import torch" now raises ImportError
    sf = vehicle_filter()
    assert sf._kernel is None
    _, res = sf.filter_batch(X[:60], U[:60], theta[:60])
    assert res.count(Status.RELAXED) >= 10
    assert_same_as_one_by_one(res, singles[:60])


def test_compile_false_loads_no_kernel_and_relaxes_by_the_conic_solves():
    sf = SafetyFilter(vehicle_filter().constraints, models.BICYCLE_U_MIN, models.BICYCLE_U_MAX, infeasible="relax",
                      compile=False)
    assert sf._kernel is None
    X, U, theta = vehicle_states(30, seed=5)
    _, res = sf.filter_batch(X, U, theta)
    assert res.count(Status.RELAXED) >= 5
