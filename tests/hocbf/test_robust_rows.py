"""Measurement-robust rows: the robust row at x_hat implies the nominal row over the error set (unicycle, ACC, vehicle).

Every claim is checked against something the implementation does not compute: the nominal rows at sampled states
and box vertices, worst-case states found by a local optimiser, branch-and-bound interval certificates of the
nominal row itself, finite-difference Jacobians, an independent QP formulation (auxiliary variables, interior
point), the nominal safety filter, and Monte Carlo rates with Wilson intervals.
"""

import re

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize

from benchmarks.robust_rows import UNI_U_MAX, UNI_U_MIN
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import (
    EnclosureError,
    NameMismatchError,
    NonFiniteInputError,
    NotPositiveDefiniteError,
    ShapeError,
    UncertaintyError,
)
from hocbf.filter import SafetyFilter
from hocbf.interval import IntervalFunction
from hocbf.robust import MESSAGES, RobustRows
from hocbf.uncertainty import MESSAGES as UNC_MESSAGES
from hocbf.uncertainty import BoxError, GaussianError, estimate_states
from perception import Estimate, NoisyEstimator, Observation
from perception.conformal import wilson_interval
from tests.hocbf._systems import ROBUST_SYSTEMS, acc_case, robust_system, unicycle_case


class Nominal:
    """The nominal rows psi(x, u) = A(x) u + c(x) and their state gradients, evaluated independently."""

    def __init__(self, cs):
        x, theta = cs.system.x, cs.theta
        u = ca.SX.sym("u", cs.n_controls)
        psi = ca.mtimes(cs.A, u) + cs.c
        self.fn = ca.Function("psi", [x, u, theta], [psi])
        self.grad = ca.Function("grad", [x, u, theta], [ca.jacobian(psi, x)])
        self.boxes = IntervalFunction(ca.Function("psi_box", [x, u, theta], [psi, ca.vec(ca.jacobian(psi, x))]))
        self.n, self.r = cs.n_states, cs.n_rows

    def value(self, x, u, theta):
        """psi at states x (M, n) for one (u, theta): (M, r)."""
        M = x.shape[0]
        return np.asarray(self.fn.map(M)(x.T, np.tile(u, (M, 1)).T, np.tile(theta, (M, 1)).T)).T

    def worst(self, lo, hi, u, theta, k, starts):
        """The smallest psi_k found by L-BFGS-B over the box from ``starts`` (M, n) states."""
        best = np.inf
        for x0 in starts:
            res = minimize(lambda z: float(self.fn(z, u, theta)[k]), x0,
                           jac=lambda z: np.asarray(self.grad(z, u, theta))[k], bounds=list(zip(lo, hi)),
                           method="L-BFGS-B")
            best = min(best, float(res.fun))
        return best

    def certify(self, lo, hi, u, theta, max_cells=4000):
        """Branch and bound: True when the centred interval form proves psi >= 0 on the whole box, False with a
        concrete state where psi < 0, None when undecided within ``max_cells``."""
        cells_lo, cells_hi, used = lo[None].copy(), hi[None].copy(), 0
        while cells_lo.shape[0]:
            M = cells_lo.shape[0]
            used += M
            if used > max_cells:
                return None
            mid = 0.5 * (cells_lo + cells_hi)
            us, ts = np.tile(u, (M, 1)), np.tile(theta, (M, 1))
            (p_lo, _), (g_lo, g_hi) = self.boxes([cells_lo, us, ts], [cells_hi, us, ts])
            g_max = np.maximum(np.abs(g_lo), np.abs(g_hi)).reshape(M, self.n, self.r).transpose(0, 2, 1)
            centred = self.value(mid, u, theta) - np.einsum("mrn,mn->mr", g_max, 0.5 * (cells_hi - cells_lo))
            lower = np.maximum(p_lo, centred - 1e-12 * (1 + np.abs(centred)))
            if (self.value(mid, u, theta) < 0).any():
                return False
            open_ = (lower < 0).any(axis=1)
            cells_lo, cells_hi = cells_lo[open_], cells_hi[open_]
            if not cells_lo.shape[0]:
                return True
            width = (cells_hi - cells_lo) / np.maximum(hi - lo, 1e-300)
            j = np.argmax(width, axis=1)
            rows = np.arange(cells_lo.shape[0])
            split = 0.5 * (cells_lo[rows, j] + cells_hi[rows, j])
            left_hi, right_lo = cells_hi.copy(), cells_lo.copy()
            left_hi[rows, j], right_lo[rows, j] = split, split
            cells_lo, cells_hi = np.r_[cells_lo, right_lo], np.r_[left_hi, cells_hi]
        return True


def _vertices(lo, hi):
    n = lo.size
    corners = (np.arange(2**n)[:, None] >> np.arange(n)) & 1
    return lo + corners * (hi - lo)


# --- the generated Jacobians ------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(ROBUST_SYSTEMS))
def test_jacobians_match_finite_differences(name):
    cs, rr, *_, case = robust_system(name)
    x, theta, _, _ = case(np.random.default_rng(1), 4)
    fn = cs.function
    r, n, q = cs.n_rows, cs.n_states, cs.n_controls
    for b in range(4):
        A, c, gc, gA = (np.asarray(v).ravel() for v in rr.jacobian_function(x[b], theta[b]))
        h = 1e-6 * (1 + np.abs(x[b]))
        fd_c = np.zeros((r, n))
        fd_A = np.zeros((r, n, q))
        for i in range(n):
            e = np.zeros(n)
            e[i] = h[i]
            plus, minus = fn(x[b] + e, theta[b]), fn(x[b] - e, theta[b])
            fd_c[:, i] = (np.asarray(plus[1]).ravel() - np.asarray(minus[1]).ravel()) / (2 * h[i])
            fd_A[:, i, :] = (np.asarray(plus[0]) - np.asarray(minus[0])) / (2 * h[i])
        scale = 1 + np.abs(fd_c).max()
        assert np.allclose(A.reshape(r, q), np.asarray(fn(x[b], theta[b])[0]), atol=1e-12)
        assert np.allclose(gc.reshape(r, n), fd_c, atol=1e-6 * scale)
        assert np.allclose(gA.reshape(r, n, q), fd_A, atol=1e-6 * (1 + np.abs(fd_A).max()))


# --- the theorem: robust row at x_hat => nominal row over the box ------------------------------------
@pytest.mark.parametrize("form", ["tight", "lipschitz"])
@pytest.mark.parametrize("name", list(ROBUST_SYSTEMS))
def test_robust_row_implies_nominal_row_over_the_box(name, form):
    cs, rr, *_, case = robust_system(name)
    rng = np.random.default_rng(7)
    x, theta, eps, u_ref = case(rng, 24)
    res = rr.filter(x, u_ref, BoxError(eps), theta, form=form)
    nominal = Nominal(cs)
    checked = certified = 0
    for b in np.nonzero(res.optimal)[0][:8]:
        lo, hi = x[b] - eps, x[b] + eps
        samples = np.r_[_vertices(lo, hi), lo + (hi - lo) * rng.random((300, cs.n_states))]
        values = nominal.value(samples, res.u[b], theta[b])
        scale = 1e-9 * (1 + np.abs(values).max())
        assert values.min() >= -scale, (b, values.min())
        assert (values.min(axis=0) >= res.lower[b] - scale).all()           # L is a lower bound
        for k in range(cs.n_rows):
            starts = samples[np.argsort(values[:, k])[:3]]
            assert nominal.worst(lo, hi, res.u[b], theta[b], k, starts) >= res.lower[b, k] - scale
        verdict = nominal.certify(lo, hi, res.u[b], theta[b])
        assert verdict is not False
        certified += verdict is True
        checked += 1
    assert checked >= 6 and certified >= checked - 1


@pytest.mark.parametrize("name", list(ROBUST_SYSTEMS))
def test_lower_bound_holds_for_any_control(name):
    """L_k(u) <= min over the box of psi_k(x, u) for random u, not only the optimum."""
    cs, rr, *_, case = robust_system(name)
    rng = np.random.default_rng(3)
    x, theta, eps, u = case(rng, 10)
    bounds = rr.bounds(x, BoxError(eps), theta)
    lower = rr.lower_bound(bounds, u)
    nominal = Nominal(cs)
    for b in range(10):
        lo, hi = x[b] - eps, x[b] + eps
        samples = np.r_[_vertices(lo, hi), lo + (hi - lo) * rng.random((200, cs.n_states))]
        values = nominal.value(samples, u[b], theta[b])
        assert (values.min(axis=0) >= lower[b] - 1e-9 * (1 + np.abs(values).max())).all()
    # the Lipschitz margin dominates psi(x_hat, u) - L(u) over the control box
    gap = (bounds.A @ u[..., None])[..., 0] + bounds.c - lower
    assert (rr.lipschitz_margin(bounds) >= gap - 1e-9).all()


def test_the_nominal_filter_is_not_robust():
    """Without the robust terms the optimum sits on psi(x_hat, u) = 0 and some state of the box breaks the row."""
    cs, rr, *_ = robust_system("unicycle")
    rng = np.random.default_rng(7)
    x, theta, eps, u_ref = unicycle_case(rng, 24)
    plain = rr.filter(x, u_ref, BoxError(np.zeros(4)))
    exact = SafetyFilter(cs, UNI_U_MIN, UNI_U_MAX, infeasible="flag")
    nominal = Nominal(cs)
    broken = 0
    for b in range(24):
        u, info = exact.filter(x[b], u_ref[b])
        assert info.optimal == plain.optimal[b]
        if not info.optimal:
            continue
        assert np.allclose(plain.u[b], u, atol=1e-7)                        # eps = 0 is the nominal filter
        if info.active.any():
            samples = _vertices(x[b] - eps, x[b] + eps)
            broken += nominal.value(samples, u, theta[b]).min() < 0
    assert broken >= 3


@pytest.mark.parametrize("name", ["unicycle", "vehicle"])
def test_cutting_planes_match_the_auxiliary_variable_qp(name):
    """The exact cutting-plane solution equals the auxiliary-variable QP solved by the interior point method."""
    from hocbf.qp import solve_qp

    cs, rr, *_, case = robust_system(name)
    x, theta, eps, u_ref = case(np.random.default_rng(11), 16)
    res = rr.filter(x, u_ref, BoxError(eps), theta)
    prob = rr.qp(rr.bounds(x, BoxError(eps), theta), u_ref)
    aux = solve_qp(prob["H"], prob["F"], prob["G"], prob["h"], lo=prob["lo"], hi=prob["hi"], method="general",
                   infeasible="flag", max_iter=200)
    both = res.optimal & (aux.status.numpy() == 0)
    assert both.sum() >= 12
    assert np.abs(res.u[both] - aux.u[both, : cs.n_controls].numpy()).max() < 1e-4   # aux weight 1e-6


def test_acc_forms_coincide_when_A_does_not_depend_on_the_state():
    cs, rr, *_ = robust_system("acc")
    x, theta, eps, u_ref = acc_case(np.random.default_rng(5), 32)
    tight = rr.filter(x, u_ref, BoxError(eps), form="tight")
    lip = rr.filter(x, u_ref, BoxError(eps), form="lipschitz")
    assert np.allclose(tight.u, lip.u, atol=1e-9) and (tight.status == lip.status).all()
    # the margin is eps_v |dc/dv| + eps_z |dc/dz| (+ the enclosure radius), by hand for this row
    v = x[:, 1]
    p1, p2 = 0.5, 0.5
    hand = eps[1] * np.abs((5 + 0.5 * v) / 1650 - (p1 + p2)) + eps[2] * p1 * p2
    margin = rr.lipschitz_margin(rr.bounds(x, BoxError(eps)))[:, 0]
    assert (margin >= hand - 1e-12).all() and (margin <= hand + eps[1] ** 2 * 0.5 / 1650 + 1e-9).all()


# --- Gaussian -------------------------------------------------------------------------------------------
def _wall():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    return ConstraintSet([HOCBF(di, 1 - p, penalties=[1.0, 2.0], name="wall")])     # psi linear in x


def test_gaussian_rate_is_exact_for_a_row_linear_in_the_state():
    """psi = -a - 3 v + 2 (1 - p): with the row active, P(psi(x, u*) >= 0 | x_hat) = confidence exactly."""
    rr = RobustRows(_wall(), -5.0, 5.0)
    x_hat = np.array([0.2, 0.5])
    cov = np.array([[0.02, 0.004], [0.004, 0.01]])
    conf = 0.9
    res = rr.filter(x_hat, [3.0], GaussianError(cov, conf))
    assert res.optimal[0]
    g = np.array([-2.0, -3.0])
    assert np.isclose(res.nominal[0, 0], 1.2815515655446004 * np.sqrt(g @ cov @ g), rtol=1e-9)   # z_0.9 ||S g||
    rng = np.random.default_rng(0)
    x = rng.multivariate_normal(x_hat, cov, 40000)
    ok = int(((-res.u[0, 0] - 3 * x[:, 1] + 2 * (1 - x[:, 0])) >= 0).sum())
    lo, hi = wilson_interval(ok, x.shape[0], 0.999)
    assert lo <= conf <= hi


def test_gaussian_rate_holds_on_the_unicycle():
    cs, rr, *_ = robust_system("unicycle")
    rng = np.random.default_rng(2)
    x_hat, _, _, u_ref = unicycle_case(rng, 6)
    cov = np.diag([0.03, 0.03, 0.02, 0.03]) ** 2
    conf = 0.95
    res = rr.filter(x_hat, u_ref, GaussianError(cov, conf))
    nominal = Nominal(cs)
    for b in np.nonzero(res.optimal)[0]:
        x = rng.multivariate_normal(x_hat[b], cov, 20000)
        values = nominal.value(x, res.u[b], np.zeros(0))
        ok = int((values >= 0).all(axis=1).sum())
        lo, hi = wilson_interval(ok, x.shape[0], 0.999)
        assert hi >= conf, (b, ok / x.shape[0])


# --- Theorem 1, robustly ----------------------------------------------------------------------------------
def test_initial_conditions_are_bounded_over_the_box():
    cs, rr, *_ = robust_system("unicycle")
    rng = np.random.default_rng(4)
    x, _, eps, _ = unicycle_case(rng, 40)
    report = rr.initial_conditions(x, BoxError(eps))
    assert report.labels == ("disk0.psi0", "disk0.psi1", "disk1.psi0", "disk1.psi1")
    psi = ca.Function("psi", [cs.system.x], [ca.vertcat(*[p for row in cs.constraints for p in row.psi])])
    for b in range(40):
        samples = np.r_[_vertices(x[b] - eps, x[b] + eps), x[b] - eps + 2 * eps * rng.random((200, 4))]
        values = np.asarray(psi.map(samples.shape[0])(samples.T)).T
        assert (values.min(axis=0) >= report.lower[b] - 1e-9).all()
    # a state whose psi_1 is positive at x_hat but not over the box is refused
    x0 = np.array([[1.4, 0.35, 0.0, 0.5]])             # heading at disk0 at 0.5 m/s
    nominal = rr.initial_conditions(x0, BoxError(np.zeros(4)))
    robust = rr.initial_conditions(x0, BoxError([0.2, 0.2, 0.1, 0.3]))
    assert nominal.holds[0, 1] and not robust.holds[0, 1] and not robust.all[0]
    gauss = rr.initial_conditions(x0, GaussianError(np.diag([0.2, 0.2, 0.1, 0.3]) ** 2, 0.99))
    assert gauss.lower[0, 1] < nominal.lower[0, 1]


# --- estimates plug in ----------------------------------------------------------------------------------
def test_perception_estimate_plugs_in():
    cs, rr, *_ = robust_system("unicycle")
    names = cs.system.state_names
    est = NoisyEstimator(list(reversed(names)), std=[0.05, 0.02, 0.03, 0.04], seed=0)   # columns in another order
    x = np.array([[1.0, 0.0, 0.1, 0.5], [0.8, -0.5, -0.1, 0.6]])
    estimate = est(Observation(state=x, state_names=names))
    x_hat = estimate_states(estimate, names)
    assert np.allclose(x_hat, estimate.values[:, ::-1])
    box = BoxError.from_estimate(estimate, names, scale=3.0, coverage=0.99)
    assert np.allclose(box.eps, 3.0 * np.array([0.04, 0.03, 0.02, 0.05])) and box.coverage == 0.99
    gauss = GaussianError.from_estimate(estimate, names, 0.9)
    assert np.allclose(gauss.cov[0], np.diag([0.04, 0.03, 0.02, 0.05]) ** 2)
    res = rr.filter(x_hat, np.zeros((2, 2)), box)
    assert res.optimal.all()
    full = Estimate(("px", "py", "theta", "v"), x, cov=np.tile(np.diag([0.01, 0.02, 0.03, 0.04]), (2, 1, 1)))
    assert np.allclose(GaussianError.from_estimate(full, names).cov, full.cov)
    with pytest.raises(NameMismatchError, match=re.escape("the estimate has no column(s) ['v']")):
        BoxError.from_estimate(estimate.select(["px", "py", "theta"]), names)
    with pytest.raises(UncertaintyError, match="has no std"):
        BoxError.from_estimate(Estimate(tuple(names), x), names)


# --- differentiable paths -------------------------------------------------------------------------------
def test_tightened_rows_in_barrier_layer_gradcheck():
    torch = pytest.importorskip("torch")
    from hocbf.nn import BarrierLayer

    cs, rr, *_ = robust_system("unicycle")
    tight = rr.lipschitz_rows([0.5, -0.5, -0.5, 0.0], [2.5, 1.0, 0.5, 1.5])
    layer = BarrierLayer.from_constraints(tight, penalty_names=[], u_min=torch.tensor(UNI_U_MIN),
                                          u_max=torch.tensor(UNI_U_MAX), solve_dtype=torch.float64)
    x = torch.tensor([[1.3, 0.2, 0.1, 0.6]], dtype=torch.float64, requires_grad=True)
    u_ref = torch.tensor([[0.3, 1.2]], dtype=torch.float64, requires_grad=True)
    eps = torch.tensor([[0.05, 0.04, 0.02, 0.03]], dtype=torch.float64, requires_grad=True)

    def forward(x, u_ref, eps):
        return layer(x, u_ref, params=eps).u

    out = layer(x, u_ref, params=eps)
    assert out.status[0] == 0 and out.active.any()                    # feasible, and the tightened row binds
    A, c = cs.evaluate(x[0].detach().numpy())["A"], cs.evaluate(x[0].detach().numpy())["c"]
    margin = tight.margin(eps.detach().numpy()[0])
    assert np.allclose(out.margins.detach().numpy()[0], A @ out.u.detach().numpy()[0] + c - margin)
    assert torch.autograd.gradcheck(forward, (x, u_ref, eps), eps=1e-6, atol=1e-6)
    # the weights dominate the local Lipschitz margin of every error box inside the region
    local = rr.lipschitz_margin(rr.bounds(x.detach().numpy(), BoxError(eps.detach().numpy()[0])))
    assert (margin >= local[0] - 1e-12).all()
    with pytest.raises(EnclosureError, match="leave the region"):
        layer(torch.tensor([[2.49, 0.2, 0.1, 0.6]], dtype=torch.float64), u_ref, params=eps)
    with pytest.raises(EnclosureError, match="leave the region"):
        layer(x, u_ref, params=-eps)


def test_tight_qp_gradcheck_through_the_margins():
    torch = pytest.importorskip("torch")
    from hocbf.qp import solve_qp

    cs, rr, *_ = robust_system("unicycle")
    x = np.array([[1.7, 0.2, 0.1, 0.9]])
    bounds = rr.bounds(x, BoxError([0.05, 0.04, 0.02, 0.03]), backend="torch")
    u_ref = torch.tensor([[0.3, 1.2]], dtype=torch.float64, requires_grad=True)
    c = bounds.c.clone().requires_grad_(True)
    const = bounds.const.clone().requires_grad_(True)

    def forward(u_ref, c, const):
        prob = rr.qp(bounds._replace(c=c, const=const), u_ref)
        return solve_qp(prob["H"], prob["F"], prob["G"], prob["h"], lo=prob["lo"], hi=prob["hi"],
                        method="general", max_iter=200).u[:, :2]

    base = forward(u_ref, c, const)
    assert not np.allclose(base.detach().numpy(), [[0.3, 1.2]])      # the robust row binds
    assert torch.autograd.gradcheck(forward, (u_ref, c, const), eps=1e-6, atol=1e-5)
    numpy_bounds = rr.bounds(x, BoxError([0.05, 0.04, 0.02, 0.03]))
    for field in ("A", "c", "proj_c", "proj_A", "const", "beta"):
        assert np.allclose(getattr(bounds, field).numpy(), getattr(numpy_bounds, field), atol=1e-12)


# --- bad input -----------------------------------------------------------------------------------------
def _msg(table, key, **fields):
    return re.escape(table[key].format(**fields))


@pytest.mark.parametrize("make, error, message", [
    (lambda: BoxError([0.1, -0.2]), UncertaintyError, _msg(UNC_MESSAGES, "eps_negative", value=-0.2, where=[1])),
    (lambda: BoxError([0.1, np.nan]), NonFiniteInputError, "eps contains NaN or inf"),
    (lambda: BoxError(0.1), ShapeError, _msg(UNC_MESSAGES, "eps_shape", shape=())),
    (lambda: BoxError([0.1], coverage=0.0), UncertaintyError, _msg(UNC_MESSAGES, "coverage", got=0.0)),
    (lambda: BoxError([0.1], coverage=1.5), UncertaintyError, _msg(UNC_MESSAGES, "coverage", got=1.5)),
    (lambda: GaussianError([[1.0, 2.0], [2.0, 1.0]]), UncertaintyError, "cov must be positive semidefinite"),
    (lambda: GaussianError([[1.0, 0.5], [0.0, 1.0]]), UncertaintyError, "cov must be symmetric"),
    (lambda: GaussianError([[1.0, np.nan], [np.nan, 1.0]]), NonFiniteInputError, "cov contains NaN"),
    (lambda: GaussianError(np.ones((2, 3))), ShapeError, _msg(UNC_MESSAGES, "cov_shape", shape=(2, 3))),
    (lambda: GaussianError(np.eye(2), 1.0), UncertaintyError, _msg(UNC_MESSAGES, "confidence", got=1.0)),
    (lambda: GaussianError(np.eye(2), 0.0), UncertaintyError, _msg(UNC_MESSAGES, "confidence", got=0.0)),
    (lambda: GaussianError(np.eye(2), float("nan")), UncertaintyError, "confidence must be a number"),
    (lambda: BoxError.from_estimate(Estimate(("a",), [[0.0]], std=[[1.0]]), ("a",), scale=-1.0),
     UncertaintyError, _msg(UNC_MESSAGES, "scale", got=-1.0)),
])
def test_bad_error_models(make, error, message):
    with pytest.raises(error, match=message):
        make()


def test_bad_inputs_of_the_robust_rows():
    cs, rr, *_ = robust_system("unicycle")
    x = np.array([1.5, 0.0, 0.0, 0.5])
    names = list(cs.system.state_names)
    with pytest.raises(ShapeError, match=_msg(UNC_MESSAGES, "size", got=3, expected=4, names=names)):
        rr.filter(x, [0.0, 0.0], BoxError([0.1, 0.1, 0.1]))
    with pytest.raises(ShapeError, match=_msg(UNC_MESSAGES, "batch", got=3, expected=2)):
        rr.filter(np.tile(x, (2, 1)), [0.0, 0.0], BoxError(np.full((3, 4), 0.1)))
    with pytest.raises(ShapeError, match=re.escape("x_hat must have shape (n,) or (B, n) with n = 4")):
        rr.filter(x[:3], [0.0, 0.0], BoxError([0.1] * 4))
    with pytest.raises(NonFiniteInputError, match=_msg(MESSAGES, "x_nan", where=[0])):
        rr.filter([np.nan, 0, 0, 0], [0.0, 0.0], BoxError([0.1] * 4))
    with pytest.raises(TypeError, match=_msg(MESSAGES, "error_type", got="ndarray")):
        rr.filter(x, [0.0, 0.0], np.ones(4))
    with pytest.raises(ValueError, match=_msg(MESSAGES, "form", choices=("tight", "lipschitz"), got="cone")):
        rr.filter(x, [0.0, 0.0], BoxError([0.1] * 4), form="cone")
    with pytest.raises(UncertaintyError, match="margin must be finite and >= 0"):
        rr.filter(x, [0.0, 0.0], BoxError([0.1] * 4), margin=[-1.0, 0.0])
    with pytest.raises(ShapeError, match=_msg(MESSAGES, "u_ref_shape", q=2, controls=["omega", "a"], shape=(1, 3))):
        rr.filter(x, [0.0, 0.0, 0.0], BoxError([0.1] * 4))
    with pytest.raises(NotPositiveDefiniteError, match="H must be symmetric positive definite"):
        RobustRows(cs, UNI_U_MIN, UNI_U_MAX, H=[1.0, -1.0])
    with pytest.raises(TypeError, match=_msg(MESSAGES, "constraints", got="list")):
        RobustRows(list(cs.constraints))
    open_box = RobustRows(cs)          # no control box: the Lipschitz form cannot bound A(x) u
    with pytest.raises(EnclosureError, match=_msg(MESSAGES, "u_bar", row="disk0", control="omega")):
        open_box.filter(x, [0.0, 0.0], BoxError([0.1] * 4), form="lipschitz")
    assert open_box.filter(x, [0.0, 0.0], BoxError([0.1] * 4)).optimal[0]     # the tight form needs none
    with pytest.raises(NameMismatchError, match="param_lo/param_hi"):
        robust_system("vehicle")[1].lipschitz_rows(np.zeros(5), np.ones(5))


def test_enclosure_through_a_pole_fails_closed():
    p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    rows = ConstraintSet([HOCBF(di, 1 - 1 / p, penalties=[1.0, 1.0], name="pole")])
    rr = RobustRows(rows, -1.0, 1.0)
    assert rr.filter([2.0, 0.0], [0.0], BoxError([0.5, 0.1])).optimal[0]
    with pytest.raises(EnclosureError, match=_msg(MESSAGES, "enclosure", row="pole", state="p", where=[0])):
        rr.filter([2.0, 0.0], [0.0], BoxError([2.5, 0.1]))


def test_infeasible_robust_rows_are_never_optimal():
    from hocbf.errors import InfeasibleQPError

    rr = RobustRows(_wall(), -1.0, 1.0)
    x = np.array([[0.9, 1.0]])                      # psi = -a - 3 + 0.2 needs a <= -2.8: outside the box
    res = rr.filter(x, [0.0], BoxError([0.01, 0.01]))
    assert res.status[0] == 1 and res.lower[0, 0] < 0
    with pytest.raises(InfeasibleQPError, match=re.escape("1 of 1 robust QP instance(s) are infeasible")):
        rr.filter(x, [0.0], BoxError([0.01, 0.01]), infeasible="raise")
