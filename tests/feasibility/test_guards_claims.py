"""The claims behind certify on small closed-form rows: what replay re-checks, tight psi bounds, affine witnesses,
counterexample evidence."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.certificate import MESSAGES as CERT_MESSAGES
from feasibility.certificate import Counterexample
from feasibility.errors import CertificateError
from hocbf import HOCBF, ControlAffineSystem
from tests.feasibility._lines import line

BOX = ([-1.0], [1.0])


def _moved(cert, k, point):
    """``cert`` with counterexample ``k`` moved to ``point`` (its evidence kept)."""
    ces = list(cert.counterexamples)
    c = ces[k]
    ces[k] = Counterexample(np.array(point, dtype=float), c.names, c.reason, c.evidence, c.filter_status,
                            c.filter_agrees)
    return dataclasses.replace(cert, counterexamples=tuple(ces))


def _replay_failure(failures):
    return CERT_MESSAGES["replay"].format(failures=failures)


@pytest.fixture(scope="module")
def near():
    """Claim "initial" for b = x - 2^-20 on x in [0, 1]: refuted only on the leaf [0, 2^-12], at x = 0."""
    system, x = line(lambda x: 0 * x, "line")
    row = HOCBF(system, x - 2.0**-20, penalties=1.0, name="near")
    return row, fz.certify(row, fz.Region({"x": (0.0, 1.0)}), "initial", time_limit=5.0)


def test_an_initial_certificate_replays(near):
    row, cert = near
    report = cert.replay(row)
    assert report["certified_leaves"] == int((cert.verdict == 0).sum()) == 12
    assert report["counterexamples"] == 1 and report["refuted"] == 2.0**-12


def test_replay_refuses_an_initial_leaf_claimed_certified_over_the_failing_set(near):
    row, cert = near
    leaf = int(np.flatnonzero(cert.verdict == 1)[0])
    verdict, kind = cert.verdict.copy(), cert.kind.copy()
    verdict[leaf], kind[leaf] = 0, 3                     # "inside every C_i" on [0, 2^-12], where b < 0 at 0
    with pytest.raises(CertificateError) as err:
        dataclasses.replace(cert, verdict=verdict, kind=kind).replay(row)
    assert str(err.value) == _replay_failure(f"certified leaf {leaf} no longer proved")


def test_replay_rechecks_each_counterexample_at_its_point(near):
    """Moved to x = 2^-13 (still in its leaf, but b = 2^-13 - 2^-20 > 0 there) the counterexample proves nothing."""
    row, cert = near
    with pytest.raises(CertificateError) as err:
        _moved(cert, 0, [2.0**-13]).replay(row)
    assert str(err.value) == _replay_failure("counterexample 0 no longer checks")


def test_a_cell_outside_the_safe_set_is_proved_whole_by_the_monotone_face():
    """psi = x - x^2 on [1.5, 2.5]: the natural bound [1.5, 2.5] - [2.25, 6.25] reaches 0.25, but psi decreases
    (psi' = 1 - 2x < 0) so its largest value is psi(1.5) = -0.75 < 0: one cell, certified outside. The drift 10 makes
    the row unsatisfiable there (L_f b + L_g b u <= -16), so nothing else could certify it."""
    system, x = line(lambda x: 10 + 0 * x, "drift")
    row = HOCBF(system, x - x**2, penalties=1.0, name="hump")
    cert = fz.certify(row, fz.Region({"x": (1.5, 2.5)}), box=BOX, divisions=1)
    assert cert.holds and cert.n_leaves == 1 and cert.stats["cells_assessed"] == 1
    assert cert.stats["by_kind"] == {"outside the safe set": 1.0}
    assert cert.replay(row)["certified_leaves"] == 1


def test_an_affine_control_law_certifies_a_band_no_fixed_control_can():
    """Rows u + x + eps >= 0 and -u - x + eps >= 0 (x' = u, eps = 0.01) leave u in [-x - eps, -x + eps]: no fixed
    control serves x in [-0.5, 0.5], the law u = -x does and stays in the box (|u| <= 0.5 <= 1): one cell, with
    the witness u_c = 0, K = -1."""
    system, x = line(lambda x: 0 * x, "line")
    eps = 0.01
    rows = [HOCBF(system, x + eps, penalties=1.0, name="lower"), HOCBF(system, eps - x, penalties=1.0, name="upper")]
    cert = fz.certify(rows, fz.Region({"x": (-0.5, 0.5)}), box=BOX, divisions=1, scope="all")
    assert cert.holds and cert.n_leaves == 1
    np.testing.assert_allclose(cert.witness_rows(np.array([0]))[0], [0.0, -1.0], atol=1e-9)


def test_affine_laws_are_tried_only_where_a_fixed_control_falls_short_by_at_most_affine_reach():
    """The band of the test above over ``x in [-h, h]``: the best fixed control (u = 0) falls short by ``h - eps``
    (box-normalised, the box half-width is 1). Within AFFINE_REACH one cell holds with the law; beyond it the root
    gets no law and is bisected (its halves are within reach), still certified."""
    from feasibility.claims import AFFINE_REACH

    system, x = line(lambda x: 0 * x, "line")
    eps = 0.01
    rows = [HOCBF(system, x + eps, penalties=1.0, name="lower"), HOCBF(system, eps - x, penalties=1.0, name="upper")]
    for h, leaves in ((AFFINE_REACH - 0.05, 1), (AFFINE_REACH + 0.05, 2)):
        cert = fz.certify(rows, fz.Region({"x": (-h, h)}), box=BOX, divisions=1, scope="all")
        assert cert.holds and cert.n_leaves == leaves, h


def test_a_feasibility_counterexample_records_the_smallest_psi_lower_bound():
    """x' = -2 + u, rows of b = x and b = 5 - x: u >= 2 - x cannot hold with u <= 1 for x < 1. At a
    counterexample x the psi are x and 5 - x; the evidence that x lies in the safe set is min(x, 5 - x) = x >= 0."""
    system, x = line(lambda x: -2 + 0 * x, "drift")
    rows = [HOCBF(system, x, penalties=1.0, name="low"), HOCBF(system, 5 - x, penalties=1.0, name="high")]
    cert = fz.certify(rows, fz.Region({"x": (0.0, 0.5)}), box=BOX, refute_depth=1)
    assert cert.status == "refuted" and cert.counterexamples
    for c in cert.counterexamples:
        assert c.filter_status == "infeasible"
        assert c.evidence["psi_lower_min"] == pytest.approx(c.point[0], abs=1e-12)


def test_a_regularity_counterexample_must_lie_on_its_bracket():
    """x' = 1 + (x - 0.3) u, y' = 0, b = 1 - x: L_g b = 0.3 - x vanishes at x = 0.3 with c = -x < 0 there. A
    counterexample moved off its bracket (the segment along x at the bracket's y), even inside its own leaf, no
    longer proves the zero."""
    x, y, u = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("u")
    turn = ControlAffineSystem.from_dynamics([x, y], [u], [1 + (x - 0.3) * u, 0 * x], name="turn")
    row = HOCBF(turn, 1 - x, penalties=1.0, name="edge")
    cert = fz.certify(row, fz.Region({"x": (0.0, 1.0), "y": (0.0, 1.0)}), "regular", refute_depth=4, time_limit=5.0)
    assert cert.status == "refuted" and cert.replay(row)["counterexamples"] == len(cert.counterexamples)
    c = cert.counterexamples[0]
    assert c.point[0] == pytest.approx(0.3, abs=1e-9)
    leaf = int(np.flatnonzero((cert.verdict == 1) & (cert.index == 0))[0])
    lo, hi = cert.leaf_boxes()
    y_ends = np.array(c.evidence["bracket"])[:, 1]
    assert y_ends[0] == y_ends[1] == c.point[1]
    # the midpoint of the leaf's y-range: inside the leaf, off the bracket's line
    y_off = 0.5 * (lo[leaf, 1] + hi[leaf, 1])
    assert y_off != c.point[1]
    with pytest.raises(CertificateError) as err:
        _moved(cert, 0, [c.point[0], y_off]).replay(row)
    assert str(err.value) == _replay_failure("counterexample 0 no longer checks")


def test_counterexamples_get_the_filters_status_from_one_batched_call(monkeypatch):
    """The filter statuses of a refuted ACC region's counterexamples, batched, are those of one call per point."""
    import numpy as np

    import feasibility as fz
    from feasibility.claims import Claim
    from hocbf.models import hocbf_acc

    model = hocbf_acc(c_d=0.3)
    region = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)})
    box = ([model.u_min], [model.u_max])
    batched = fz.certify(model.constraints, region, box=box, max_cells=1500)
    monkeypatch.setattr(Claim, "_filter_statuses", lambda self, pts: [self._filter_status(z)[0] for z in pts])
    single = fz.certify(model.constraints, region, box=box, max_cells=1500)
    assert len(batched.counterexamples) > 20
    assert [c.filter_status for c in batched.counterexamples] == [c.filter_status for c in single.counterexamples]
    assert all(c.filter_status == "infeasible" and c.filter_agrees for c in batched.counterexamples)
    np.testing.assert_array_equal([c.point for c in batched.counterexamples], [c.point for c in single.counterexamples])
