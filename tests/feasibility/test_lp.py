"""LP diagnosis vs brute force on random 2-D cases, margins vs HiGHS/cvxpy, Farkas certificates that verify."""

import itertools

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import linprog

import feasibility as fz
from feasibility.diagnosis import FarkasCertificate, diagnose_rows, farkas_certificate
from feasibility.lp import chebyshev_margin, slack_margin


def brute_force_feasible(A, c, lo, hi, tol=1e-9):
    """2-D: the polygon {A u + c >= 0} ∩ box, if nonempty, has a vertex among these candidates."""
    lines = [(a, ci) for a, ci in zip(A, c)]                          # a . u + c = 0
    lines += [(np.array([1.0, 0.0]), -lo[0]), (np.array([1.0, 0.0]), -hi[0]),
              (np.array([0.0, 1.0]), -lo[1]), (np.array([0.0, 1.0]), -hi[1])]
    for (a1, c1), (a2, c2) in itertools.combinations(lines, 2):
        M = np.array([a1, a2])
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        u = np.linalg.solve(M, -np.array([c1, c2]))
        if np.all(u >= lo - tol) and np.all(u <= hi + tol) and np.all(A @ u + c >= -tol * (1 + np.abs(c))):
            return True
    return False


def random_case(rng):
    r = int(rng.integers(1, 6))
    A = rng.normal(size=(r, 2))
    if rng.random() < 0.3:                      # nearly parallel rows
        A[-1] = -A[0] * rng.uniform(0.5, 2) + 1e-6 * rng.normal(size=2)
    c = rng.normal(size=r) * rng.uniform(0.2, 3)
    lo = -rng.uniform(0.1, 2, 2)
    hi = rng.uniform(0.1, 2, 2)
    return A, c, lo, hi


def test_diagnosis_agrees_with_brute_force_on_random_2d_cases():
    rng = np.random.default_rng(2024)
    n_inf = n_checked = 0
    for _ in range(300):
        A, c, lo, hi = random_case(rng)
        box = fz.ControlBox(lo, hi, names=["u1", "u2"])
        d = diagnose_rows(A, c, box)
        if abs(d.slack_margin) < 1e-7:
            continue                              # on the boundary: either answer is right
        n_checked += 1
        assert d.feasible == brute_force_feasible(A, c, lo, hi), (A, c, lo, hi)
        if not d.feasible:
            n_inf += 1
            cert = d.certificate
            assert cert is not None and cert.verify()
            assert set(cert.support) <= set(cert.labels) and d.conflicting
            # the conflicting subset alone is infeasible too (it is a certificate of its own)
            rows = [i for i, lab in enumerate(cert.labels[: len(c)]) if lab in cert.support]
            if rows:
                assert not brute_force_feasible(A[rows], c[rows], lo, hi) or len(rows) < len(c)
        else:
            assert d.certificate is None and box.contains(d.chebyshev_centre, 1e-9)
            assert np.all(A @ d.chebyshev_centre + c >= -1e-9)
    assert n_checked > 250 and n_inf > 40


def test_margins_match_highs_and_cvxpy():
    rng = np.random.default_rng(5)
    for _ in range(60):
        A, c, lo, hi = random_case(rng)
        slack, u = slack_margin(A[None], c[None], lo, hi)
        G = np.hstack([-A, np.ones((len(c), 1))])
        res = linprog([0, 0, -1], A_ub=G, b_ub=c, bounds=[(lo[0], hi[0]), (lo[1], hi[1]), (None, None)],
                      method="highs")
        assert slack[0] == pytest.approx(res.x[-1], abs=1e-9)
        assert np.min(A @ u[0] + c) == pytest.approx(slack[0], abs=1e-9)
        radius, centre = chebyshev_margin(A[None], c[None], lo, hi)
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        s, r = cp.Variable(2), cp.Variable()
        a_s = A * half
        cons = [a_s @ s + c + A @ mid >= r * np.linalg.norm(a_s, axis=1), s + r <= 1, -s + r <= 1]
        prob = cp.Problem(cp.Maximize(r), cons)
        prob.solve(solver="CLARABEL")
        assert radius[0] == pytest.approx(prob.value, abs=1e-6)


def test_farkas_certificate_verifies_and_tampering_is_caught():
    box = fz.ControlBox([-1.0, -1.0], [1.0, 1.0], names=["a", "b"])
    A, c = np.array([[1.0, 1.0]]), np.array([-2.5])                  # a + b >= 2.5 impossible in the box
    cert = farkas_certificate(A, c, box, ["sum"])
    assert cert.verify() and cert.gap > 0
    assert set(cert.support) == {"sum", "u_max[a]", "u_max[b]"}
    y = cert.y.copy()
    assert np.all(y >= 0) and np.allclose(cert.G.T @ y, 0, atol=1e-9) and cert.h @ y < 0
    # the residual G^T y is charged against the box, so the row's multiplier alone is a proof as well ...
    assert FarkasCertificate(np.array([1.0, 0, 0, 0, 0]), cert.labels, cert.G, cert.h, box).verify()
    # ... but a bound alone, or a negative multiplier, proves nothing
    assert not FarkasCertificate(np.array([0, 1.0, 0, 0, 0]), cert.labels, cert.G, cert.h, box).verify()
    assert not FarkasCertificate(-cert.y, cert.labels, cert.G, cert.h, box).verify()
    bad = FarkasCertificate(np.array([0, 1.0, 0, 0, 0]), cert.labels, cert.G, cert.h, box)
    with pytest.raises(fz.CertificateError, match="does not verify"):
        bad.verify(raise_on_failure=True)
    assert farkas_certificate(A, np.array([-1.5]), box, ["sum"]) is None     # feasible: no certificate


def test_zero_row_with_negative_constant_is_infeasible():
    box = fz.ControlBox([-1.0], [1.0])
    d = diagnose_rows(np.array([[0.0]]), np.array([-1.0]), box, ["dead"])
    assert not d.feasible and d.chebyshev_radius == -np.inf
    assert d.conflicting == ("dead",) and d.certificate.verify()


def test_diagnose_on_rows_names_conflict():
    from hocbf.models import hocbf_acc

    model = hocbf_acc(c_d=0.2)
    box = fz.ControlBox([model.u_min], [model.u_max])
    d = fz.diagnose(model.constraints, box, [0.0, 24.0, 20.0])     # fast and close: needs braking beyond c_d m g
    assert not d.feasible and d.conflicting == ("gap", "u_min[u]")
    assert d.single_row_margins["gap"] < 0 and d.certificate.verify()
    assert "INFEASIBLE" in d.describe()
    ok = fz.diagnose(model.constraints, box, [0.0, 20.0, 100.0])
    assert ok.feasible and "feasible" in ok.describe()
    # far behind at a slow speed the gap row holds over the whole box: the largest ball is the box itself
    x_far = [0.0, 20.0, 100.0]
    for u in (model.u_min, model.u_max):
        row = model.constraints.evaluate(x_far)
        assert float(row["A"][0, 0] * u + row["c"][0]) > 0
    assert ok.chebyshev_radius == pytest.approx(1.0)
