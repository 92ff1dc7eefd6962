"""Certificates of a small closed-form claim: the records, describe(), the JSON file and what reading it refuses."""

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.certificate import MESSAGES, Counterexample
from feasibility.errors import CertificateError
from hocbf import HOCBF, ControlAffineSystem


def _line_rows():
    """x' = -2 + u with |u| <= 1, y' = 0: the row of b = x needs u >= 2 - x, impossible for x < 1."""
    x, y, u = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("u")
    s = ControlAffineSystem.from_dynamics([x, y], [u], [-2 + u, 0 * y], name="drift")
    return [HOCBF(s, x, penalties=1.0, name="low"), HOCBF(s, 5 - x, penalties=1.0, name="high")]


@pytest.fixture(scope="module")
def refuted():
    """Claim "feasible" on x in [0, 1/2] (y fixed at 2): refuted at every point."""
    rows = _line_rows()
    cert = fz.certify(rows, fz.Region({"x": (0.0, 0.5), "y": 2.0}), box=([-1.0], [1.0]), refute_depth=3,
                      scope="all")
    return rows, cert


def test_the_varying_coordinates_leave_out_the_fixed_ones(refuted):
    _, cert = refuted
    assert cert.names == ("x", "y") and cert.varying.tolist() == [0]
    assert cert.volumes().sum() == 1.0 and cert.refuted == 1.0


def test_a_counterexample_is_a_frozen_record_that_describes_itself(refuted):
    _, cert = refuted
    c = cert.counterexamples[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.reason = "edited"
    pt = ", ".join(f"{n}={v:.5g}" for n, v in zip(c.names, c.point))
    assert c.describe() == f"({pt}): {c.reason}; filter: infeasible"
    assert dataclasses.replace(c, filter_agrees=False).describe().endswith("filter: infeasible -- THE FILTER DISAGREES")


def test_describe_warns_when_the_filter_disagrees(refuted):
    _, cert = refuted
    assert "WARNING" not in cert.describe()
    ces = (dataclasses.replace(cert.counterexamples[0], filter_agrees=False),) + cert.counterexamples[1:]
    lines = dataclasses.replace(cert, counterexamples=ces).describe().splitlines()
    assert "  WARNING: the safety filter disagrees with 1 proved counterexample(s)" in lines


def test_the_file_keeps_the_claim_options_and_replays(refuted, tmp_path):
    rows, cert = refuted
    back = fz.Certificate.from_json(cert.to_json(tmp_path / "all.json"))
    assert back.options == {"scope": "all"}
    assert back.replay(rows)["counterexamples"] == len(cert.counterexamples)


@pytest.mark.parametrize("names", [["x"], "xy", ["x", 2]])
def test_counterexample_names_must_be_one_string_per_coordinate(names):
    with pytest.raises(CertificateError) as err:
        Counterexample.from_dict({"point": [0.0, 1.0], "names": names, "reason": "r"}, "cert.json")
    assert str(err.value) == MESSAGES["field"].format(path="cert.json", field="counterexample names",
                                                      why="must list one name per coordinate")


def test_a_file_with_other_counterexample_names_is_refused(refuted, tmp_path):
    _, cert = refuted
    path = cert.to_json(tmp_path / "c.json")
    d = json.loads(path.read_text())
    d["counterexamples"][0]["names"] = ["x"]
    path.write_text(json.dumps(d))
    with pytest.raises(CertificateError, match="counterexample names"):
        fz.Certificate.from_json(path)
    assert Counterexample.from_dict(cert.counterexamples[0].as_dict()).names == ("x", "y")


@pytest.mark.parametrize("axis", [2, 3])
def test_a_split_axis_past_the_coordinates_is_a_malformed_tree(refuted, axis):
    """Two coordinates (x, y): a tree splitting axis 2 or beyond names no coordinate."""
    _, cert = refuted
    tree = np.array([axis, 255, 255], dtype=np.uint8)
    with pytest.raises(CertificateError) as err:
        dataclasses.replace(cert, tree=tree).leaf_boxes()
    assert str(err.value) == MESSAGES["tree"].format(why=f"split axis {axis} out of range at 0")


def test_replay_refuses_a_tree_with_another_number_of_leaves(refuted):
    rows, cert = refuted
    one_leaf = np.array([255], dtype=np.uint8)
    with pytest.raises(CertificateError) as err:
        dataclasses.replace(cert, tree=one_leaf).replay(rows)
    assert str(err.value) == MESSAGES["tree"].format(why=f"1 leaves for {cert.n_leaves} verdicts")


@pytest.mark.parametrize("point", [[True, 0.0], [0.0, "1"], "01"])
def test_a_counterexample_point_must_be_a_list_of_numbers(point):
    """Booleans and strings are not coordinates (a file could smuggle True in as 1.0)."""
    with pytest.raises(CertificateError) as err:
        Counterexample.from_dict({"point": point, "names": ["x", "y"], "reason": "r"}, "cert.json")
    assert str(err.value) == "cert.json: counterexample point must be a list of numbers"
