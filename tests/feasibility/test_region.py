"""Region verification, certified cells (soundness), regularity, Theorem 1, monitor, report, plots, public surface."""


import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.plots import slice_grid
from feasibility.report import FeasibilityReport
from feasibility.signs import analyze_signs
from hocbf import HOCBF, ControlAffineSystem
from hocbf.errors import NameMismatchError
from hocbf.models import hocbf_acc


def acc(c_d=0.3):
    model = hocbf_acc(c_d=c_d)
    return model, fz.ControlBox([model.u_min], [model.u_max])


REGION = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)})


def test_verify_region_matches_the_closed_form_bF():
    model, box = acc()
    ver = fz.verify_region(model.constraints, box, REGION, n_samples=3000, rng=1)
    fc = fz.feasibility_constraint(model.cbf, box)
    bF = np.array([fc.evaluate(z[:3])[0] for z in ver.points])
    assert np.allclose(ver.margin, bF, rtol=1e-10, atol=1e-9)       # one row: slack margin == b_F
    assert np.array_equal(ver.feasible, bF >= 0)
    safe = ver.in_scope
    assert ver.fraction_feasible == pytest.approx((bF[safe] >= 0).mean())
    assert ver.worst_margin == pytest.approx(bF[safe].min())
    for d in ver.counterexamples:
        assert not d.feasible and d.certificate.verify() and d.conflicting == ("gap", "u_min[u]")
    assert "counterexample" in ver.describe()
    grid = fz.verify_region(model.constraints, box, REGION, grid=11, scope="all")
    assert grid.n_points == 121 and grid.n_in_scope == 121


def test_certified_cells_are_sound():
    """Every certified leaf is feasible (closed-form b_F at random points of it), every refuted leaf holds an
    infeasible counterexample inside the safe set, and the leaves tile the region."""
    model, box = acc()
    ver = fz.verify_region(model.constraints, box, REGION, n_samples=10, certify=True, divisions=4, max_cells=6000)
    cert = ver.certificate
    assert cert.certified > 0.9 and cert.refuted > 0 and cert.status == "refuted"
    assert cert.certified + cert.refuted + cert.unknown == pytest.approx(1.0, abs=1e-12)
    assert cert.volumes().sum() == pytest.approx(1.0, abs=1e-12)
    fc = fz.feasibility_constraint(model.cbf, box)
    rng = np.random.default_rng(3)
    lo, hi = cert.leaf_boxes()
    good = np.repeat(np.flatnonzero((cert.verdict == 0) & (cert.kind == 2)), 60)     # certified by a control
    pts = lo[good] + (hi[good] - lo[good]) * rng.random(lo[good].shape)
    inside = [z for z in pts[:3000] if np.all(model.cbf.evaluate(z[:3])[2] >= 0)]   # the claim's scope
    assert len(inside) > 1000 and all(fc.evaluate(z[:3])[1] >= 0 for z in inside)
    out = (cert.verdict == 0) & (cert.kind == 1)                       # certified: outside the safe set
    pts = lo[out] + (hi[out] - lo[out]) * rng.random(lo[out].shape)
    psi = np.array([model.cbf.evaluate(z[:3])[2] for z in pts[:500]])
    assert np.all(np.any(psi < 0, axis=1))
    for c in cert.counterexamples[:20]:
        assert fc.evaluate(c.point[:3])[1] < 0 and np.all(model.cbf.evaluate(c.point[:3])[2] >= 0)
        assert c.filter_status == "infeasible" and c.filter_agrees
    assert "refuted" in ver.describe().lower()


def test_certified_cells_for_two_controls_are_sound():
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    s = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    disk = HOCBF(s, (x - 1) ** 2 + y**2 - 1.0, penalties=1.0, name="disk")
    wall = HOCBF(s, 2.0 - x - 0.3 * y, penalties=0.5, name="wall")
    box = fz.ControlBox([-0.5, -0.5], [0.5, 0.5])
    region = fz.Region({"x": (-3, 3), "y": (-3, 3)})
    ver = fz.verify_region([disk, wall], box, region, n_samples=500, certify=True, max_cells=8000)
    cert = ver.certificate
    lo, hi = cert.leaf_boxes()
    good = np.repeat(np.flatnonzero((cert.verdict == 0) & (cert.kind == 2)), 30)
    assert good.size > 0
    rng = np.random.default_rng(0)
    pts = lo[good] + (hi[good] - lo[good]) * rng.random(lo[good].shape)
    inside = [z for z in pts[:600] if np.all(disk.evaluate(z)[2] >= 0) and np.all(wall.evaluate(z)[2] >= 0)]
    assert len(inside) > 100
    for z in inside[:300]:
        assert fz.diagnose([disk, wall], box, z).feasible


def test_regularity_and_initial_conditions():
    model, box = acc()
    reg = fz.check_regularity(model.cbf, REGION, n_samples=2000)
    assert reg.regular and reg.n_boundary > 100 and reg.min_norm == pytest.approx(1 / 1650)
    assert "relative degree 2" in reg.describe()
    init = fz.check_initial_conditions(model.constraints, model.x0)
    assert init.ok and "lies in every C_i" in init.describe()
    bad = fz.check_initial_conditions(model.constraints, [0.0, 30.0, 12.0])    # in C_1, not in C_2
    assert not bad.ok and bad.violations[0][:2] == ("gap", 2)
    assert "not in C_2" in bad.describe()


def test_regularity_flags_a_vanishing_row():
    x, ux = ca.SX.sym("x"), ca.SX.sym("ux")
    s = ControlAffineSystem.from_dynamics([x], [ux], [x * ux], name="bilinear")    # the control vanishes at x = 0
    row = HOCBF(s, x, penalties=1.0, name="half")
    reg = fz.check_regularity(row, fz.Region({"x": (-1, 1)}), n_samples=200, tol=1e-6)
    assert not reg.regular and reg.singular_points.shape[0] > 0
    assert "singular at" in reg.describe()


def test_report_and_plots(tmp_path):
    pytest.importorskip("matplotlib")
    model, box = acc(0.2)
    rep = FeasibilityReport("ACC")
    rep.add("signs", analyze_signs(model.cbf)).add("text", "hello")
    p = tmp_path / "slice.png"
    fz.plot_region_slice(model.constraints, box, REGION, ("v", "z"), p, resolution=(31, 21),
                         trajectory=np.array([[20, 100], [24, 30]]), mark=np.array([24, 30]))
    rep.add_figure(p, "a slice")
    assert p.stat().st_size > 1000
    text = rep.summary()
    assert text.startswith("# ACC") and "## signs" in text and "slice.png" in text
    assert rep.save(tmp_path / "r.md").read_text().startswith("# ACC")
    data = slice_grid(model.constraints, box, REGION, ("v", "z"), (5, 4))
    assert data["margin"].shape == (4, 5) and data["safe"].dtype == bool
    with pytest.raises(ValueError, match="must both have a range"):
        slice_grid(model.constraints, box, REGION, ("p", "z"))
    with pytest.raises(NameMismatchError):
        slice_grid(model.constraints, box, REGION, ("q", "z"))
    with pytest.raises(TypeError, match="describe"):
        rep.add("bad", 3)
