"""CLF rows: symbolic row vs hand derivation, errors, and the relaxed CLF-CBF-QP in every filter solver."""

import casadi as ca
import numpy as np
import pytest

from hocbf import HOCBF
from hocbf.clf import CLF
from hocbf.errors import NameMismatchError, PenaltyError, ShapeError
from hocbf.filter import SOLVERS, SafetyFilter
from hocbf.models import MASS, ames_acc, double_integrator_system, drag


def test_acc_speed_clf_row_matches_hand_derivation():
    mdl = ames_acc()
    clf = mdl.clf
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform([0, 5, 10], [100, 30, 120])
        A, c, V = clf.evaluate(x)
        e = x[1] - 24.0
        np.testing.assert_allclose(A, [-2 * e / MASS], rtol=1e-13)
        np.testing.assert_allclose(c, -(-2 * e * drag(x[1]) / MASS + 5.0 * e**2), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(V, e**2, rtol=1e-14)
    assert clf.rate == 5.0 and clf.slack_weight == 2e-2 and clf.name == "speed"
    assert "speed" in repr(clf) and clf.function.name_out() == ["A", "c", "V"]


def test_symbolic_rate_and_extra_parameters():
    di = double_integrator_system()
    target = ca.SX.sym("v_target")
    clf = CLF(di, (di.state("v") - target) ** 2, rate="lam", params=[target], name="track")
    assert clf.param_names == ("v_target", "lam")
    A, c, V = clf.evaluate([0.0, 1.0], {"v_target": 3.0, "lam": 0.5})
    np.testing.assert_allclose([A[0], c, V], [4.0, -0.5 * 4.0, 4.0])
    np.testing.assert_allclose(clf.params_vector({"lam": 2.0, "v_target": 1.0}), [1.0, 2.0])


CLF_ERRORS = [
    (lambda di: CLF(di, ca.vertcat(di.state("v"), di.state("p"))), ShapeError, "must be a scalar expression"),
    (lambda di: CLF(di, ca.SX.sym("w") ** 2), NameMismatchError, r"depends on unknown symbol\(s\) \['w'\]"),
    (lambda di: CLF(di, di.state("v") ** 2, rate=0.0), PenaltyError, "rate of CLF 'clf' must be a finite number > 0"),
    (lambda di: CLF(di, di.state("v") ** 2, rate=float("nan")), PenaltyError, "finite number > 0"),
    (lambda di: CLF(di, di.state("v") ** 2, rate=ca.SX(2.0) * 3), PenaltyError, "scalar symbol or a number"),
    (lambda di: CLF(di, di.state("v") ** 2, slack_weight=-1.0), ValueError, "slack_weight of CLF 'clf'"),
    (lambda di: CLF("di", di.state("v") ** 2), TypeError, "system must be a ControlAffineSystem"),
]


@pytest.mark.parametrize("build, exc, match", CLF_ERRORS)
def test_clf_errors(build, exc, match):
    with pytest.raises(exc, match=match):
        build(double_integrator_system())


@pytest.mark.parametrize("solver", SOLVERS)
def test_relaxed_clf_closed_form(solver):
    """Only a far-away wall (never active) and ``V = (v - 3)^2``: the 2-variable QP has a closed form."""
    di = double_integrator_system()
    wall = HOCBF(di, 100 - di.state("p"), penalties=[1.0, 1.0], name="wall")
    rate, w, H = 2.0, 0.5, 3.0
    clf = CLF(di, (di.state("v") - 3) ** 2, rate=rate, slack_weight=w, name="speed")
    sf = SafetyFilter(wall, H=[H], clf=clf, solver=solver)
    x = np.array([0.0, 1.0])                   # row: -2 (v - 3) a - rate (v - 3)^2 + delta >= 0, i.e. 4 a - 8 + delta
    a_row, c_row = 4.0, -8.0
    # u_ref = 3 satisfies the row (4 * 3 - 8 > 0): nothing to do
    u, res = sf.filter(x, [3.0])
    np.testing.assert_allclose(u, [3.0], atol=1e-7)
    np.testing.assert_allclose(res.clf_slack, [0.0], atol=1e-7)
    np.testing.assert_allclose(res.clf_values, [4.0])
    # u_ref = 0 violates it by 8: split between u and delta by the weights
    lam = 8.0 / (a_row**2 / H + 1.0 / w)
    u, res = sf.filter(x, [0.0])
    np.testing.assert_allclose(u, [lam * a_row / H], atol=1e-6)
    np.testing.assert_allclose(res.clf_slack, [lam / w], atol=1e-6)
    assert res.modified and res.status == "optimal"
    assert a_row * u[0] + c_row + res.clf_slack[0] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_cbf_wins_over_clf(solver):
    """Close behind the lead car the CLF wants speed, the CBF forbids it: the CBF row is active, delta > 0."""
    mdl = ames_acc()
    sf = SafetyFilter(mdl.constraints, mdl.u_min, mdl.u_max, H=mdl.H, clf=mdl.clf, solver=solver)
    x = np.array([0.0, 16.0, 30.0])            # h = 30 - 28.8 = 1.2
    u, res = sf.filter(x, mdl.nominal(x))
    assert res.active[0] and res.clf_slack[0] > 0
    A, c, _ = mdl.cbf.evaluate(x)
    np.testing.assert_allclose(A @ u + c, 0.0, atol=1e-9)
    assert sf.clf_names == ("speed",) and sf.clfs[0] is mdl.clf
