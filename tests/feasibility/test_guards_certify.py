"""certify on a line (x' = u): the default budget, the smallest budgets accepted, focus refused, volume by witness."""

import math

import pytest

import feasibility as fz
from feasibility.certify import MESSAGES
from tests.feasibility._lines import LINE_REGION, line_row


def test_the_default_refuted_leaves_are_2_to_the_minus_12_of_the_region():
    """b = x - 2^-20 >= 0 fails on [0, 2^-20) only: the one refuted leaf is the cell [0, 2^-12] at the default
    refute depth 12, and the rest of [0, 1] is certified inside C_1 (in well under the time limit)."""
    cert = fz.certify(line_row(lambda x: x - 2.0**-20, "near"), LINE_REGION, "initial", time_limit=5.0)
    assert cert.status == "refuted" and cert.unknown == 0.0 and cert.budget["stopped"] == "every cell decided"
    assert cert.refuted == 2.0**-12 and cert.certified == 1.0 - 2.0**-12
    lo, hi = cert.leaf_boxes()
    refuted = cert.verdict == 1
    assert lo[refuted, 0].tolist() == [0.0] and hi[refuted, 0].tolist() == [2.0**-12]
    assert cert.stats["by_kind"] == {"inside every C_i": 1.0 - 2.0**-12}


def test_the_default_time_budget_is_a_minute():
    cert = fz.certify(line_row(lambda x: x, "wall"), LINE_REGION, "initial")
    assert cert.budget["time_limit_s"] == 60.0 and cert.budget["stopped"] == "every cell decided"


def test_a_budget_of_one_is_accepted_everywhere():
    """divisions = max_cells = max_depth = refute_depth = batch = 1 on b = 1 - 2^-20 - x (fails near x = 1): the
    root is assessed (the whole budget), its counterexample x = 1 refutes the right half, the left half stays
    unknown."""
    cert = fz.certify(line_row(lambda x: 1.0 - 2.0**-20 - x, "far"), LINE_REGION, "initial", divisions=1,
                      max_cells=1, max_depth=1, refute_depth=1, batch=1)
    assert cert.refuted == 0.5 and cert.unknown == 0.5 and cert.budget["stopped"] == "cell budget"
    assert cert.counterexamples[0].point.tolist() == [1.0]


@pytest.mark.parametrize("focus", [-1.0, math.nan, math.inf, True, "2"])
def test_focus_must_be_a_finite_number_at_least_zero(focus):
    with pytest.raises(ValueError) as err:
        fz.certify(line_row(lambda x: x, "wall"), LINE_REGION, "initial", focus=focus)
    assert str(err.value) == MESSAGES["focus"].format(got=focus)


def test_the_certified_volume_is_split_by_witness_kind():
    """Row u + x >= 0 on x in [-3, 1], two initial cells: [-3, -1] lies outside the safe set x >= 0 (psi < 0 on
    the whole cell), [-1, 1] is proved by a control: half the region each."""
    cert = fz.certify(line_row(lambda x: x, "wall"), fz.Region({"x": (-3.0, 1.0)}), box=([-1.0], [1.0]))
    assert cert.holds and cert.n_leaves == 2
    assert cert.stats["by_kind"] == {"outside the safe set": 0.5, "fixed control": 0.5}
    assert "(outside the safe set 50.00%, fixed control 50.00%)" in cert.describe()


def test_the_volumes_by_witness_kind_are_the_certificates_own():
    """``stats["by_kind"]`` (from the search's leaf depths) equals the volumes the certificate decodes, per kind."""
    import numpy as np

    from feasibility.claims import KINDS
    from hocbf.models import hocbf_acc

    model = hocbf_acc(c_d=0.3)
    region = fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)})
    cert = fz.certify(model.constraints, region, box=([model.u_min], [model.u_max]), max_cells=3000)
    volumes, certified = cert.volumes(), cert.verdict == 0
    want = {KINDS[k]: float(volumes[certified & (cert.kind == k)].sum()) for k in set(cert.kind[certified].tolist())}
    assert len(want) == 2 and cert.stats["by_kind"] == want
    assert math.isclose(sum(want.values()), cert.certified) and np.isclose(volumes.sum(), 1.0)
