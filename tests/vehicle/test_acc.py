"""ACC examples: Ames' CLF-CBF-QP keeps h >= 0 for 20 s; Xiao-Belta's HOCBF terms and infeasibility times."""

import numpy as np
import pytest

from examples import acc, acc_hocbf
from hocbf.filter import SafetyFilter
from hocbf.models import GRAVITY, LEAD_SPEED, MASS, ames_acc, drag, hocbf_acc


def test_ames_acc_barrier_stays_nonnegative_for_20_s():
    mdl = ames_acc()
    sf = SafetyFilter(mdl.constraints, mdl.u_min, mdl.u_max, H=mdl.H, clf=mdl.clf)
    run = acc.simulate(mdl, sf)
    assert run["t"][-1] == pytest.approx(20.0)
    assert run["h"].min() >= 0.0
    assert all(s == "optimal" for s in run["status"])
    assert np.all(np.abs(run["u"]) <= 0.3 * MASS * GRAVITY * (1 + 1e-12))
    assert run["x"][:, 1].max() > 22.0                          # it does speed up towards 24 m/s first
    assert run["x"][-1, 1] == pytest.approx(LEAD_SPEED, abs=0.05)   # then follows the lead car
    assert run["x"][-1, 2] == pytest.approx(1.8 * LEAD_SPEED, abs=0.2)


def test_acc_main_prints_terms_and_saves_the_plot(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "acc.png"
    acc.main(["--out", str(out), "--duration", "4"])
    text = capsys.readouterr().out
    assert out.exists() and out.stat().st_size > 10_000
    for key in ("L_f^m b", "L_g L_f^(m-1) b", "O(b)", "p_m alpha_m", "min h"):
        assert key in text


def test_hocbf_acc_terms_match_design_formula():
    """Hand derivation: the row is F_r/M - u/M + (p1 + p2)(v0 - v) + p1 p2 (z - l0) >= 0."""
    import casadi as ca

    p1, p2 = 0.7, 1.3
    mdl = hocbf_acc(penalties=(p1, p2))
    terms = mdl.cbf.terms
    fn = ca.Function("t", [mdl.system.x], [terms.lf_m_b, terms.lg_lf_b, terms.lower_order, terms.class_k])
    for x in np.random.default_rng(0).uniform([0, 5, 10], [100, 30, 120], size=(10, 3)):
        lf2, lg, low, ck = (float(v) for v in fn(x))
        v, z = x[1], x[2]
        assert lf2 == pytest.approx(drag(v) / MASS, rel=1e-12)
        assert lg == pytest.approx(-1.0 / MASS, rel=1e-12)
        assert low == pytest.approx(p1 * (LEAD_SPEED - v), rel=1e-12)
        assert ck == pytest.approx(p2 * ((LEAD_SPEED - v) + p1 * (z - 10.0)), rel=1e-12)
        A, c, _ = mdl.cbf.evaluate(x)
        assert c == pytest.approx(lf2 + low + ck, rel=1e-12) and A[0] == pytest.approx(lg)


@pytest.mark.parametrize("c_d, window", [(0.2, (7.3, 8.0)), (0.3, (7.3, 8.0)), (0.35, (7.3, 8.0)), (0.4, None)])
def test_hocbf_acc_infeasibility_times(c_d, window):
    """Published (Xiao et al. 2022): the plain HOCBF-QP turns infeasible at about 7.5-7.9 s for c_d in [0.20, 0.35]."""
    run = acc_hocbf.simulate(hocbf_acc(c_d=c_d))
    if window is None:
        assert run["first_infeasible"] is None and run["b"].min() >= 0.0
    else:
        assert window[0] <= run["first_infeasible"] <= window[1]


def test_acc_hocbf_main_prints_a_table(capsys):
    acc_hocbf.main(["--cd", "0.3", "0.4"])
    text = capsys.readouterr().out
    assert "first infeasible" in text and "never" in text and "L_g L_f^(m-1) b" in text
