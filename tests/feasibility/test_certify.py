"""feasibility.certify: verdicts against closed forms, counterexamples checked by the filter, certificates that
replay and refuse tampering, the z3 cross-check, argument errors."""

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from benchmarks.certify import acc_braking_range, check_candidate, planted_suite
from feasibility.certificate import MESSAGES as CERT_MESSAGES
from feasibility.certificate import Counterexample
from feasibility.certify import MESSAGES
from feasibility.errors import CertificateError
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import NameMismatchError, NotPolynomialError
from hocbf.models import hocbf_acc, unicycle_system

ACC_REGION = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)})


@pytest.fixture(scope="module")
def acc_certificate():
    model = hocbf_acc(c_d=0.3)
    box = fz.ControlBox([model.u_min], [model.u_max])
    return model, box, fz.certify(model.constraints, ACC_REGION, box=box, refute_depth=10, time_limit=30)


def test_acc_verdicts_match_the_closed_form(acc_certificate):
    """Refuted leaves hold an infeasible safe state (b_F < 0, every psi >= 0) that the filter flags; random points
    of leaves certified by a control, inside the safe set, have b_F >= 0; the leaves tile the region."""
    model, box, cert = acc_certificate
    assert cert.status == "refuted" and cert.unknown == 0.0
    assert cert.certified + cert.refuted == pytest.approx(1.0, abs=1e-12)
    fc = fz.feasibility_constraint(model.cbf, box)
    for c in cert.counterexamples:
        assert fc.evaluate(c.point[:3])[1] < 0 and np.all(model.cbf.evaluate(c.point[:3])[2] >= 0)
        assert c.filter_status == "infeasible" and c.filter_agrees
        assert c.evidence["farkas_sup_upper_bound"] < 0
    lo, hi = cert.leaf_boxes()
    rng = np.random.default_rng(1)
    leaves = np.repeat(np.flatnonzero((cert.verdict == 0) & (cert.kind == 2)), 80)
    pts = lo[leaves] + (hi[leaves] - lo[leaves]) * rng.random((leaves.size, 3))
    inside = [z for z in pts if np.all(model.cbf.evaluate(z[:3])[2] >= 0)]
    assert len(inside) > 1000 and all(fc.evaluate(z[:3])[1] >= 0 for z in inside)
    ref_lo, ref_hi = lo[cert.verdict == 1], hi[cert.verdict == 1]
    pts = np.array([cert.counterexamples[i].point for i in cert.index[cert.verdict == 1]])
    assert np.all((pts >= ref_lo) & (pts <= ref_hi))                     # each refuted leaf holds its point
    assert cert.refuted < 0.06                                            # resolved at 2^-10 cells


def test_certificate_json_round_trip_and_replay(acc_certificate, tmp_path):
    model, box, cert = acc_certificate
    path = cert.to_json(tmp_path / "acc.json")
    back = fz.Certificate.from_json(path)
    assert back.fingerprint == cert.fingerprint and np.array_equal(back.tree, cert.tree)
    assert back.certified == cert.certified and back.refuted == cert.refuted and len(back.counterexamples) == len(
        cert.counterexamples)
    report = back.replay(model.constraints)
    assert report["certified_leaves"] == int((cert.verdict == 0).sum())
    assert report["counterexamples"] == len(cert.counterexamples)
    d = json.loads(path.read_text())
    assert d["provenance"]["versions"]["numpy"] and d["seed"] == 0 and d["budget"]["refute_depth"] == 10
    assert d["assumptions"] and d["method"]["enclosures"]


def test_replay_refuses_tampered_certificates_and_other_rows(acc_certificate, tmp_path):
    model, box, cert = acc_certificate
    rows, cols, vals = (a.copy() for a in cert.witness)
    ctl = np.flatnonzero((cert.verdict == 0) & (cert.kind == 2))
    keep = ~np.isin(rows, ctl) | (cols != 0)
    rows, cols, vals = (np.concatenate([a[keep], b]) for a, b in
                        ((rows, ctl), (cols, np.zeros(ctl.size, np.int16)), (vals, np.full(ctl.size, box.u_max[0]))))
    forged = dataclasses.replace(cert, witness=(rows, cols, vals))  # full acceleration cannot certify braking cells
    assert np.all(forged.witness_rows(ctl)[:, 0] == box.u_max[0])
    with pytest.raises(CertificateError, match=r"certified leaf \d+ no longer proved"):
        forged.replay(model.constraints)
    verdict = cert.verdict.copy()
    cell = int(np.flatnonzero(cert.verdict == 1)[0])
    verdict[cell] = 0                                  # a refuted leaf claimed certified (it has no witness)
    with pytest.raises(CertificateError, match=f"certified leaf {cell} no longer proved"):
        dataclasses.replace(cert, verdict=verdict).replay(model.constraints)
    moved = tuple(Counterexample(c.point + np.array([0.0, -5.0, 40.0]), c.names, c.reason, c.evidence,
                                    c.filter_status) for c in cert.counterexamples)
    with pytest.raises(CertificateError, match="does not contain its counterexample"):
        dataclasses.replace(cert, counterexamples=moved).replay(model.constraints)
    other = hocbf_acc(c_d=0.25)
    with pytest.raises(CertificateError, match=CERT_MESSAGES["rows"][:40]):
        cert.replay(other.constraints, box=([other.u_min], [other.u_max]))
    with pytest.raises(CertificateError, match="tree is malformed"):
        dataclasses.replace(cert, tree=cert.tree[:-1]).replay(model.constraints)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(CertificateError, match="is not a region certificate"):
        fz.Certificate.from_json(bad)


@pytest.mark.parametrize("family", ["bound too tight for the row", "initial set outside C_2", "wrong-sign class-K",
                                    "L_g b vanishes inside the region", "ACC braking bound"])
def test_planted_candidates(family):
    """Two invalid and two valid planted candidates per family: every invalid one refuted with counterexamples the
    closed form confirms and the filter agrees with, every valid one <= 5 % unknown and never refuted, and no
    sampled point of a certified leaf violates the closed form."""
    suite = [c for c in planted_suite(0) if c.family == family]
    picked = [c for c in suite if not c.valid][:2] + [c for c in suite if c.valid][:2]
    for cand in picked:
        r = check_candidate(cand)
        assert r["false_certified"] == 0, cand.name
        if cand.valid:
            assert r["status"] != "refuted" and r["unknown"] <= 0.05, (cand.name, r)
        else:
            assert r["status"] == "refuted" and r["counterexamples"] > 0, (cand.name, r)
            assert r["counterexamples_confirmed"] == r["counterexamples"], cand.name


def test_planted_suite_sizes():
    suite = planted_suite(0)
    assert sum(not c.valid for c in suite) >= 50 and sum(c.valid for c in suite) >= 50
    assert len({c.name for c in suite}) == len(suite)


def test_negative_penalty_counterexample_is_refused_by_the_filter():
    cand = next(c for c in planted_suite(0) if c.family == "wrong-sign class-K" and not c.valid
                and "wall_p1" in c.constraints.param_names)
    cert = fz.certify(cand.constraints, cand.region, cand.claim, box=cand.box, time_limit=10)
    c = cert.counterexamples[0]
    assert c.point[cert.names.index("wall_p1")] <= 0
    assert c.filter_status.startswith("PenaltyError") and c.filter_agrees


def test_regularity_counterexample_brackets_a_zero_and_replays(tmp_path):
    cand = next(c for c in planted_suite(0) if c.family == "L_g b vanishes inside the region" and not c.valid)
    cert = fz.certify(cand.constraints, cand.region, cand.claim, box=cand.box, time_limit=10)
    c = cert.counterexamples[0]
    a, b = np.array(c.evidence["bracket"])
    ends = c.evidence["entry_at_ends"]
    assert ends[0] * ends[1] < 0 and 0.5 <= a[0] <= 1.0 and c.evidence["c_upper_on_segment"] <= 0
    back = fz.Certificate.from_json(cert.to_json(tmp_path / "reg.json"))
    assert back.replay(cand.constraints)["counterexamples"] == len(cert.counterexamples)


def test_chain_guarantee_of_the_acc_with_braking_range():
    """The feasibility-CBF chain's guarantee (claim "feasible" on the enlarged rows, whose safe set holds every
    b_F >= 0): one level leaves a thin infeasible band, two levels nearly none; c_d is a region coordinate."""
    gap, box = acc_braking_range()
    region = fz.Region({"p": 0.0, "v": (10.0, 25.0), "z": (0.0, 120.0)}, {"c_d": (0.25, 0.4)})
    enl = fz.enlarge([gap], box, max_depth=2, region=region, stop_when_conflict_free=False, n_samples=2000)
    cert = fz.certify(enl.constraints, region, box=box, time_limit=40, tolerance=0.005, refute_depth=14)
    assert cert.certified >= 0.98 and cert.unknown <= 0.005
    for c in cert.counterexamples:
        assert c.filter_status == "infeasible"


def test_z3_cross_check_agrees_on_polynomial_rows(acc_certificate):
    """z3 (an independent solver) on the exact negated claim per leaf: certified leaves unsat, refuted leaves sat.
    A disagreement is a failure of one of the two."""
    pytest.importorskip("z3")
    from feasibility.smt import cross_check

    model, box, cert = acc_certificate
    out = cross_check(cert, model.constraints, max_leaves=80, timeout_ms=20000)
    assert out["disagreements"] == [] and out["agree"] == out["checked"] - out["unknown"] and out["checked"] == 80
    cand = next(c for c in planted_suite(0) if c.family == "bound too tight for the row" and not c.valid)
    cert2 = fz.certify(cand.constraints, cand.region, box=cand.box, time_limit=10, refute_depth=8)
    out = cross_check(cert2, cand.constraints, max_leaves=60)
    assert out["disagreements"] == [] and out["agree"] == out["checked"] - out["unknown"] >= 20
    ic = next(c for c in planted_suite(0) if c.family == "initial set outside C_2" and not c.valid)
    cert3 = fz.certify(ic.constraints, ic.region, "initial", time_limit=10)
    assert cross_check(cert3, ic.constraints, max_leaves=40)["disagreements"] == []


def _unicycle_disk() -> ConstraintSet:
    """A disk HOCBF on the unicycle with dCBF penalties: its psi chain has ``cos(theta)`` (not polynomial)."""
    uni = unicycle_system()
    px, py = uni.state("px"), uni.state("py")
    return ConstraintSet([HOCBF(uni, (px - 4.5) ** 2 + (py - 3.8) ** 2 - 1.5**2, penalties=None, name="obstacle")])


def test_smt_export_is_exact_and_refuses_non_polynomial_rows():
    from feasibility.smt import smtlib_query

    model = hocbf_acc()
    text = smtlib_query(model.constraints, "feasible", [0, 0, 0], [0, 30, 120], box=([model.u_min], [model.u_max]))
    assert "(declare-const z1 Real)" in text and "(/ t10 1650.0)" in text and text.rstrip().endswith("(check-sat)")
    assert "(/ 977421856627753.0 70368744177664.0)" in text            # 13.89 as its exact binary value
    with pytest.raises(NotPolynomialError, match="OP_COS"):
        smtlib_query(_unicycle_disk(), "initial", np.zeros(6), np.ones(6))
    with pytest.raises(ValueError, match="claim must be one of"):
        smtlib_query(model.constraints, "class_k", [0, 0, 0], [1, 1, 1])


@pytest.mark.parametrize("kwargs, exc, message", [
    ({"region": {"p": 0}}, TypeError, MESSAGES["region"].format(got="dict")),
    ({"divisions": 0}, ValueError, MESSAGES["positive_int"].format(name="divisions", got=0)),
    ({"max_cells": 2.5}, ValueError, MESSAGES["positive_int"].format(name="max_cells", got=2.5)),
    ({"time_limit": float("nan")}, ValueError, MESSAGES["time_limit"].format(got=float("nan"))),
    ({"tolerance": 1.0}, ValueError, MESSAGES["tolerance"].format(got=1.0)),
    ({"claim": "initial", "scope": "all"}, ValueError, MESSAGES["scope"].format(claim="initial")),
    ({"claim": "safe"}, ValueError, "claim must be one of ('feasible', 'initial', 'regular', 'class_k'), got 'safe'"),
    ({"box": None}, TypeError, "claim 'feasible' needs the control box"),
])
def test_certify_arguments_are_checked(kwargs, exc, message):
    model = hocbf_acc()
    args = {"region": ACC_REGION, "box": ([model.u_min], [model.u_max]), **kwargs}
    with pytest.raises(exc) as info:
        fz.certify(model.constraints, **args)
    assert message in str(info.value)


def test_region_names_are_checked():
    model = hocbf_acc()
    with pytest.raises(NameMismatchError, match="missing state names"):
        fz.certify(model.constraints, fz.Region({"p": 0.0, "v": (0, 1)}), box=([model.u_min], [model.u_max]))


def test_certificate_map(acc_certificate, tmp_path):
    model, box, cert = acc_certificate
    fig = fz.plot_certificate(cert, ("v", "z"), tmp_path / "map.png", labels=("v (m/s)", "z (m)"))
    assert (tmp_path / "map.png").stat().st_size > 5000 and fig is not None
    with pytest.raises(ValueError, match="axes must name two coordinates"):
        fz.plot_certificate(cert, ("v", "speed"))


def test_outward_rounding_is_what_makes_a_tight_claim_certified_honestly():
    """x' = u, |u| <= 1, b = 1 - x with penalty 1 over x in [0, 1]: the row 1 - x - u... holds with u = -1 exactly
    on the boundary; the certificate proves it (a witness control) without relying on rounding luck."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    system = ControlAffineSystem.from_dynamics([x], [u], [u], name="integrator")
    row = HOCBF(system, 1 - x, penalties=1.0, name="edge")
    cert = fz.certify([row], fz.Region({"x": (0.0, 1.0)}), box=([-1.0], [1.0]), time_limit=10)
    assert cert.status == "certified" and cert.certified == 1.0
    assert cert.replay([row])["certified_leaves"] == cert.n_leaves


def test_a_jumping_entry_is_not_taken_for_a_zero():
    """``x' = 1 + s(y) u`` with ``s = +-1`` jumping at ``y = 0.3``: the control always enters (|L_g b| = 1), so the
    regularity claim must not be refuted, although the entry changes sign across every cell holding the jump
    (the intermediate value theorem needs continuity, which the bracket now checks)."""
    x, y, u = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("u")
    jump = 2 * ca.if_else(y > 0.3, 1.0, 0.0) - 1
    system = ControlAffineSystem.from_dynamics([x, y], [u], [1 + jump * u, ca.SX(0)], name="jumping")
    row = HOCBF(system, 1 - x, penalties=2.0, name="edge")
    cert = fz.certify([row], fz.Region({"x": (-1.0, 1.5), "y": (-1.0, 1.0)}), "regular", box=([-1.0], [1.0]),
                      time_limit=5, max_depth=30)
    assert not cert.counterexamples and cert.status == "unknown" and cert.certified > 0.9


def test_exact_scaling_of_intervals_rounds_outward():
    from fractions import Fraction

    from hocbf import interval

    rng = np.random.default_rng(4)
    a = rng.uniform(-1e3, 1e3, 2000)
    x = rng.uniform(-1e3, 1e3, 2000)
    lo, hi = interval.scale((a, a), x)
    for ai, xi, l, h in zip(a, x, lo, hi):
        exact = Fraction(float(ai)) * Fraction(float(xi))
        assert Fraction(float(l)) <= exact <= Fraction(float(h))
    lo, hi = interval.scale((np.array([-1.0]), np.array([2.0])), np.array([-3.0]))
    assert lo[0] <= -6.0 <= -6.0 + 1e-12 and 3.0 <= hi[0] < 3.0 + 1e-12
    lo, hi = interval.scale((np.array([0.0]), np.array([0.0])), np.array([np.inf]))
    assert np.isnan(lo[0]) and np.isnan(hi[0])                        # 0 * inf: no enclosure
