"""The symbolic vehicle rows equal the closed-form formulas of the reference BarrierNet driving code.

The obstacle row is checked against the BarrierNet reference code's hand-derived
``bdot``, ``Lf2b``, ``LgLfb``; the lane rows against their hand derivation
(``b = 2 -/+ d``, ``bdot = -/+ v S``, ``Lf2b = -/+ v C mu'``, ``LgLfb = -/+ [S, v C dbeta/ddelta]``).
All on random states, to 1e-10.
"""

import numpy as np
import pytest

from examples.vehicle.constants import DISK_RADIUS, L_F, L_R, LANE_THRESHOLD
from examples.vehicle.model import driving_constraints, layer_model

N_SAMPLES = 200
TOL = 1e-10


def _random_states(rng, n):
    """States (s, d, mu, v, delta), curvature, obstacle centre and penalties, each shape (n,)."""
    return {
        "s": rng.uniform(0.0, 100.0, n),
        "d": rng.uniform(-2.5, 2.5, n),
        "mu": rng.uniform(-0.6, 0.6, n),
        "v": rng.uniform(0.0, 15.0, n),
        "delta": rng.uniform(-0.75, 0.75, n),
        "kappa": rng.uniform(-0.05, 0.05, n),
        "s_obs": rng.uniform(0.0, 100.0, n),
        "d_obs": rng.uniform(-7.0, 7.0, n),
        "p1": rng.uniform(0.1, 4.0, n),
        "p2": rng.uniform(0.1, 4.0, n),
    }


def _kinematics(z):
    """Shared closed-form pieces: C, S, D, mu' and dbeta/ddelta (reference-code notation)."""
    lrf = L_R / (L_R + L_F)
    beta = np.arctan(lrf * np.tan(z["delta"]))
    C, S = np.cos(z["mu"] + beta), np.sin(z["mu"] + beta)
    D = 1.0 - z["d"] * z["kappa"]
    mu_dot = z["v"] / L_R * np.sin(beta) - z["kappa"] * z["v"] * C / D
    dbeta = lrf / np.cos(z["delta"]) ** 2 / (1.0 + (lrf * np.tan(z["delta"])) ** 2)
    return C, S, D, mu_dot, dbeta


def _reference_obstacle_row(z):
    """Reference-code obstacle row: ``A`` (n, 2), ``c`` (n,), ``b`` (n,)."""
    C, S, D, mu_dot, dbeta = _kinematics(z)
    v, kappa = z["v"], z["kappa"]
    ds, dd = z["s"] - z["s_obs"], z["d"] - z["d_obs"]
    b = ds**2 + dd**2 - DISK_RADIUS**2
    bdot = 2 * ds * v * C / D + 2 * dd * v * S
    lf2b = (2 * (v * C / D) ** 2 + 2 * (v * S) ** 2 - 2 * ds * v * S * mu_dot / D
            + 2 * ds * kappa * v**2 * S * C / D**2 + 2 * dd * v * C * mu_dot)
    lglfb = np.stack([2 * ds * C / D + 2 * dd * S, (-2 * ds * v * S / D + 2 * dd * v * C) * dbeta], axis=-1)
    p1, p2 = z["p1"], z["p2"]
    return lglfb, lf2b + (p1 + p2) * bdot + p1 * p2 * b, b


def _reference_lane_rows(z):
    """Hand-derived lane rows (fixed penalties 1, 1): ``A`` (n, 2, 2), ``c`` (n, 2), ``b`` (n, 2)."""
    C, S, _, mu_dot, dbeta = _kinematics(z)
    v, d = z["v"], z["d"]
    rows_A, rows_c, rows_b = [], [], []
    for sign in (-1.0, 1.0):  # left: b = L - d, right: b = L + d
        b = LANE_THRESHOLD + sign * d
        bdot = sign * v * S
        lf2b = sign * v * C * mu_dot
        rows_A.append(sign * np.stack([S, v * C * dbeta], axis=-1))
        rows_c.append(lf2b + 2 * bdot + b)
        rows_b.append(b)
    return np.stack(rows_A, axis=1), np.stack(rows_c, axis=1), np.stack(rows_b, axis=1)


def _symbolic(z, backend):
    cs = driving_constraints(layer_model(), n_obstacles=1)
    assert cs.row_names == ("obs0", "lane_left", "lane_right")
    x = np.stack([z[k] for k in ("s", "d", "mu", "v", "delta")], axis=-1)
    theta = cs.params_vector({"kappa": z["kappa"], "obs0_s": z["s_obs"], "obs0_d": z["d_obs"],
                              "obs0_p1": z["p1"], "obs0_p2": z["p2"]})
    if backend == "function":
        outs = [cs.evaluate(xi, ti) for xi, ti in zip(x, theta)]
        return {k: np.stack([o[k] for o in outs]) for k in ("A", "c", "b")}
    out = cs.evaluator(backend)(x, theta)
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.parametrize("backend", ["function", "numpy"])
def test_obstacle_row_matches_reference_code(backend):
    z = _random_states(np.random.default_rng(0), N_SAMPLES)
    out = _symbolic(z, backend)
    A_ref, c_ref, b_ref = _reference_obstacle_row(z)
    np.testing.assert_allclose(out["b"][:, 0], b_ref, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(out["A"][:, 0, :], A_ref, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(out["c"][:, 0], c_ref, rtol=TOL, atol=TOL)


@pytest.mark.parametrize("backend", ["function", "numpy"])
def test_lane_rows_match_hand_derivation(backend):
    z = _random_states(np.random.default_rng(1), N_SAMPLES)
    out = _symbolic(z, backend)
    A_ref, c_ref, b_ref = _reference_lane_rows(z)
    np.testing.assert_allclose(out["b"][:, 1:], b_ref, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(out["A"][:, 1:, :], A_ref, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(out["c"][:, 1:], c_ref, rtol=TOL, atol=TOL)


def test_obstacle_terms_split_like_the_paper():
    """``HOCBFTerms``: ``L_f^2 b`` and ``L_g L_f b`` alone equal the reference ``Lf2b``, ``LgLfb``."""
    import casadi as ca

    cs = driving_constraints(layer_model(), n_obstacles=1)
    row = cs.constraints[0]
    terms = row.terms
    fn = ca.Function("terms", [cs.system.x, row.theta], [terms.lf_m_b, terms.lg_lf_b])
    z = _random_states(np.random.default_rng(2), 50)
    C, S, D, mu_dot, dbeta = _kinematics(z)
    for i in range(50):
        zi = {k: v[i] for k, v in z.items()}
        x = [zi[k] for k in ("s", "d", "mu", "v", "delta")]
        theta = row.params_vector({"kappa": zi["kappa"], "obs0_s": zi["s_obs"], "obs0_d": zi["d_obs"],
                                   "obs0_p1": zi["p1"], "obs0_p2": zi["p2"]})
        lf2b, lglfb = (np.asarray(o).ravel() for o in fn(x, theta))
        v, kappa = zi["v"], zi["kappa"]
        ds, dd = zi["s"] - zi["s_obs"], zi["d"] - zi["d_obs"]
        c_, s_, d_, m_, db = C[i], S[i], D[i], mu_dot[i], dbeta[i]
        lf2b_ref = (2 * (v * c_ / d_) ** 2 + 2 * (v * s_) ** 2 - 2 * ds * v * s_ * m_ / d_
                    + 2 * ds * kappa * v**2 * s_ * c_ / d_**2 + 2 * dd * v * c_ * m_)
        lglfb_ref = [2 * ds * c_ / d_ + 2 * dd * s_, (-2 * ds * v * s_ / d_ + 2 * dd * v * c_) * db]
        np.testing.assert_allclose(lf2b, lf2b_ref, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(lglfb, lglfb_ref, rtol=TOL, atol=TOL)
