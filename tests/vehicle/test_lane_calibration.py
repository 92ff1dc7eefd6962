"""Lane margins calibrated on closed-loop episodes: the edge error, the conformal bound, the file, the refusals."""

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from examples.vehicle.constants import LANE_THRESHOLD
from examples.vehicle.evaluation.commands import ASSETS
from examples.vehicle.evaluation.evaluate import (
    CALIBRATED_VARIANTS,
    FRESH_SEED,
    LANE_EDGE,
    TRUE_LANE_MARGIN,
    TUNING_SEED,
    edge_errors,
    lane_margins_of,
)
from examples.vehicle.evaluation.lane_calibration import (
    ALPHA,
    FILENAME,
    LaneCalibration,
    LaneCalibrationError,
    audit_lane,
    calibrate_lane,
    load_calibrations,
    merge_calibrations,
    min_episodes,
    resolve_margins,
    save_calibrations,
    sha256,
)
from perception.errors import CalibrationError

CNN = ("learned", "learned_filtered")   #: the estimator keys that read the CNN checkpoint


def _traj(d, d_hat):
    """A trajectory stand-in with the controller extras edge_errors reads: d and its estimate, (B, T)."""
    d, d_hat = np.asarray(d, float), np.asarray(d_hat, float)
    pad = np.zeros(d.shape + (4,))
    return SimpleNamespace(extras={"truth": np.concatenate([d[..., None], pad], -1),
                                   "estimates": np.concatenate([d_hat[..., None], pad], -1)})


def test_edge_error_is_the_worst_shortfall_towards_the_centre_near_either_edge():
    nan = np.nan
    d = [[0.5, 1.5, 1.9], [-1.5, -1.8, nan], [0.2, -0.3, 1.0], [1.6, 0.0, 0.0], [1.45, 1.7, 0.0]]
    d_hat = [[0.9, 1.3, 1.95], [-1.2, -1.9, nan], [1.9, 1.9, 0.1], [nan, 0.0, 0.0], [1.5, 1.8, 0.0]]
    # 1.5 read as 1.3 (0.2 short; 0.5 read as 0.9 is far from the edge); -1.5 read as -1.2 (0.3 short); never
    # near an edge; a NaN estimate near it; read beyond the truth (no shortfall)
    np.testing.assert_allclose(edge_errors(_traj(d, d_hat)), [0.2, 0.3, 0.0, np.inf, 0.0], atol=1e-12)
    assert edge_errors(_traj(d, d_hat), edge=1.0)[2] == pytest.approx(0.9)


def test_rows_on_the_estimate_keep_the_true_state_inside_the_expert_bound_within_the_bound():
    """The implication the margin stands for: |d_hat| <= 2 - m at every sample and edge error <= eps with
    m >= eps + 0.03 imply |d| <= 1.97 at every sample; here on random estimates that obey the rows, errors of
    every sign and size."""
    rng = np.random.default_rng(0)
    eps = 0.3
    m = eps + TRUE_LANE_MARGIN
    d_hat = rng.uniform(-(LANE_THRESHOLD - m), LANE_THRESHOLD - m, (4000, 20))
    d = d_hat + rng.normal(0.0, 0.1, d_hat.shape) + rng.choice([-1, 1], (4000, 1)) * 0.15
    inside = edge_errors(_traj(d, d_hat)) <= eps
    assert 0.2 < inside.mean() < 0.9                            # both kinds of episode occur
    assert np.abs(d[inside]).max() <= LANE_THRESHOLD - TRUE_LANE_MARGIN + 1e-12
    assert np.abs(d[~inside]).max() > LANE_THRESHOLD            # and the others do leave the lane


def test_the_bound_is_the_conformal_rank_of_the_episode_scores():
    scores = np.arange(1, 20) / 100                             # 19 episodes
    assert calibrate_lane(scores, 0.05).quantile == pytest.approx(0.19)    # rank ceil(20 * 0.95) = 19
    assert calibrate_lane(scores, 0.1).quantile == pytest.approx(0.18)     # rank 18
    bound = calibrate_lane(scores, 0.1)
    assert (bound.n, bound.rank, bound.per_episode) == (19, 18, True)
    assert (min_episodes(0.05), min_episodes(0.1), min_episodes(0.5)) == (19, 9, 1)
    with pytest.raises(CalibrationError, match="at least 19"):
        calibrate_lane(scores[:10], 0.05)
    with pytest.raises(CalibrationError, match="NaN or inf"):
        calibrate_lane(np.r_[scores, np.inf], 0.05)


def _calibration(**kw):
    fields = dict(variant="dcbf_learned", estimator="learned", margin=0.45, eps=0.4, edge=LANE_EDGE,
                  sampled_margin=TRUE_LANE_MARGIN, alpha=0.05, n=200, rank=191, seed=TUNING_SEED, start=200,
                  steps=200, policy_sha256="ab", estimator_sha256="cd")
    return LaneCalibration(**{**fields, **kw})


def test_audit_counts_episodes_within_eps_and_flags_a_shift():
    cal = _calibration(eps=0.4)
    a = audit_lane(cal, np.r_[np.zeros(95), np.full(5, 0.5)])
    assert (a.n, a.covered, a.rate, a.shifted) == (100, 95, 0.95, False)
    assert a.interval[0] < 0.95 < a.interval[1]
    assert audit_lane(cal, np.r_[np.zeros(70), np.full(30, 0.5)]).shifted      # 70 % covered: not exchangeable
    a = audit_lane(cal, np.r_[np.zeros(99), np.inf])                           # a NaN estimate near an edge
    assert (a.n, a.covered) == (100, 99)


def test_calibration_file_round_trips_and_refuses_malformed_entries(tmp_path):
    path = save_calibrations(tmp_path / FILENAME, {"dcbf_learned": _calibration()}, {"command": "test"})
    assert load_calibrations(path) == {"dcbf_learned": _calibration()}
    good = json.loads(path.read_text())

    def refused(mutate, match):
        payload = json.loads(json.dumps(good))
        mutate(payload)
        path.write_text(json.dumps(payload))
        with pytest.raises(LaneCalibrationError, match=match):
            load_calibrations(path)

    entry = lambda p: p["calibrations"]["dcbf_learned"]         # noqa: E731
    refused(lambda p: p.update(format="examples.vehicle.LaneCalibration/1"), "is not a")
    refused(lambda p: entry(p).update(extra=1), "exactly the fields")
    refused(lambda p: entry(p).pop("eps"), "exactly the fields")
    refused(lambda p: entry(p).update(n=True), "'n' must be a finite int")
    refused(lambda p: entry(p).update(eps="0.4"), "'eps' must be a finite float")
    refused(lambda p: entry(p).update(eps=float("nan")), "'eps' must be a finite float")
    refused(lambda p: entry(p).update(eps=-0.1), "eps < 0")
    refused(lambda p: entry(p).update(eps=0.43), r"margin < eps \+ sampled_margin")     # does not certify
    refused(lambda p: entry(p).update(sampled_margin=-0.5, eps=0.6), "sampled_margin is not")
    refused(lambda p: entry(p).update(margin=2.0), "margin >= 2")
    refused(lambda p: entry(p).update(edge=0.0), "edge is not LANE_EDGE")
    refused(lambda p: entry(p).update(n=0), "too few episodes")
    refused(lambda p: entry(p).update(rank=999), "a wrong rank")
    refused(lambda p: entry(p).update(alpha=1.0), r"alpha outside \(0, 1\)")
    refused(lambda p: entry(p).update(start=-1), "start < 0")
    refused(lambda p: p["calibrations"].update(dcbf=p["calibrations"].pop("dcbf_learned")), "variant is not the key")
    path.write_text("{not json")
    with pytest.raises(LaneCalibrationError, match="not a readable"):
        load_calibrations(path)
    with pytest.raises(LaneCalibrationError, match="not a readable"):
        load_calibrations(tmp_path / "missing.json")


def _checkpoints(tmp_path):
    policy, estimator = tmp_path / "policy_dcbf.pt", tmp_path / "estimator.pt"
    policy.write_bytes(b"policy")
    estimator.write_bytes(b"estimator")
    learned = _calibration(policy_sha256=sha256(policy), estimator_sha256=sha256(estimator))
    head = _calibration(variant="dcbf", estimator="head", margin=0.75, eps=0.7, policy_sha256=sha256(policy),
                        estimator_sha256="")
    return policy, estimator, learned, head


def test_margins_need_a_calibration_of_the_same_variant_checkpoints_and_horizon(tmp_path):
    policy, estimator, learned, head = _checkpoints(tmp_path)
    path = save_calibrations(tmp_path / FILENAME, {"dcbf_learned": learned, "dcbf": head}, {})
    both = {"dcbf_learned": "learned", "dcbf": "head"}
    assert resolve_margins(path, both, policy, estimator, 200, CNN) == {"dcbf_learned": learned, "dcbf": head}
    with pytest.raises(LaneCalibrationError, match="no lane calibration for 'dcbf_footprint'"):
        resolve_margins(path, {"dcbf_footprint": "head"}, policy, estimator, 200, CNN)   # another deployment
    with pytest.raises(LaneCalibrationError, match="at most 200 steps, not 400"):
        resolve_margins(path, {"dcbf": "head"}, policy, estimator, 400, CNN)
    estimator.write_bytes(b"another estimator")
    with pytest.raises(LaneCalibrationError, match="other checkpoints"):
        resolve_margins(path, {"dcbf_learned": "learned"}, policy, estimator, 200, CNN)
    assert resolve_margins(path, {"dcbf": "head"}, policy, estimator, 100, CNN) == {"dcbf": head}   # reads no CNN
    with pytest.raises(LaneCalibrationError, match="is for the estimator 'head', the variant reads 'filtered'"):
        resolve_margins(path, {"dcbf": "filtered"}, policy, estimator, 200, CNN)
    policy.write_bytes(b"another policy")
    with pytest.raises(LaneCalibrationError, match="other checkpoints"):
        resolve_margins(path, {"dcbf": "head"}, policy, estimator, 200, CNN)


def test_recalibrating_some_variants_keeps_the_others_made_with_the_same_checkpoints(tmp_path):
    policy, estimator, learned, head = _checkpoints(tmp_path)
    path = save_calibrations(tmp_path / FILENAME, {"dcbf_learned": learned, "dcbf": head}, {})
    newer = _calibration(variant="dcbf", estimator="head", margin=0.8, eps=0.7, policy_sha256=sha256(policy),
                         estimator_sha256="")
    assert merge_calibrations(path, {"dcbf": newer}, policy, estimator, CNN) == ({"dcbf_learned": learned,
                                                                            "dcbf": newer}, [])
    estimator.write_bytes(b"another estimator")          # the CNN's entry no longer holds
    assert merge_calibrations(path, {"dcbf": newer}, policy, estimator, CNN) == ({"dcbf": newer}, ["dcbf_learned"])
    assert merge_calibrations(tmp_path / "none.json", {"dcbf": newer}, policy, estimator, CNN) == ({"dcbf": newer}, [])


def test_lane_margins_of_gives_each_variant_what_it_deploys(tmp_path):
    for name in ("policy_none.pt", "policy_dcbf.pt"):
        shutil.copy(ASSETS / name, tmp_path / name)
    with pytest.raises(LaneCalibrationError, match="not a readable lane calibration"):
        lane_margins_of({"dcbf_learned": tmp_path / "policy_dcbf.pt"})
    given = lane_margins_of({"dcbf_gt": tmp_path / "policy_dcbf.pt", "no_dcbf": tmp_path / "policy_none.pt",
                             "dcbf_no_lane": tmp_path / "policy_dcbf.pt", "dcbf_noisy_1": tmp_path / "policy_dcbf.pt",
                             "dcbf": tmp_path / "policy_dcbf.pt"}, 0.2)
    assert {n: (m.value, m.source) for n, m in given.items()} == {
        "dcbf_gt": (TRUE_LANE_MARGIN, "truth"), "no_dcbf": (0.0, "no lane rows"), "dcbf_no_lane": (0.0, "no lane rows"),
        "dcbf_noisy_1": (TRUE_LANE_MARGIN, "truth"), "dcbf": (0.2, "argument")}
    shipped = lane_margins_of({"dcbf_learned": ASSETS / "policy_dcbf.pt"})["dcbf_learned"]
    assert shipped.source == "calibrated" and shipped.value == shipped.calibration.margin


def test_evaluate_refuses_checkpoints_without_a_calibration(tmp_path, capsys):
    from examples.vehicle.cli import main

    for name in ("policy_none.pt", "policy_dcbf.pt"):
        shutil.copy(ASSETS / name, tmp_path / name)
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--checkpoints", str(tmp_path), "--episodes", "1", "--out", str(tmp_path / "out")])
    assert exc.value.code == 1
    assert "python -m examples.vehicle calibrate" in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.json").exists()


def test_evaluate_deploys_the_calibrated_margin_and_audits_it(tmp_path):
    from examples.vehicle.evaluation.report import evaluate_all

    payload = evaluate_all(ASSETS, ["dcbf_learned"], episodes=2, steps=5, seed=1000, workers=1, out=tmp_path)
    cal = load_calibrations(ASSETS / FILENAME)["dcbf_learned"]
    summary = payload["variants"]["dcbf_learned"]
    assert summary["meta"]["lane_margin"] == cal.margin and summary["meta"]["lane_calibration"]["eps"] == cal.eps
    audit = summary["lane_audit"]
    assert (audit["episodes"], audit["margin_m"], audit["same_seed"]) == (2, cal.margin, False)
    assert "lane margin" in (tmp_path / "RESULTS.md").read_text()


def test_the_shipped_calibration_was_made_on_the_tuning_seed_with_the_shipped_checkpoints():
    calibrations = load_calibrations(ASSETS / FILENAME)
    assert set(calibrations) == set(CALIBRATED_VARIANTS)
    for cal in calibrations.values():
        assert cal.seed == TUNING_SEED and cal.seed not in (1000, FRESH_SEED)
        assert (cal.alpha, cal.n, cal.rank, cal.steps) == (ALPHA, 200, 191, 200)   # rank ceil(201 * 0.95)
        assert cal.start % 200 == 0 and cal.margin >= cal.eps + TRUE_LANE_MARGIN
    margins = lane_margins_of(dict.fromkeys(CALIBRATED_VARIANTS, ASSETS / "policy_dcbf.pt"))
    assert {v: m.value for v, m in margins.items()} == {v: calibrations[v].margin for v in CALIBRATED_VARIANTS}


def test_calibrate_command_accepts_only_a_margin_its_own_episodes_certify(tmp_path):
    from examples.vehicle.cli import main

    shutil.copy(ASSETS / "policy_dcbf.pt", tmp_path / "policy_dcbf.pt")
    assert main(["calibrate", "--checkpoints", str(tmp_path), "--variants", "dcbf", "--episodes", "3",
                 "--steps", "15", "--alpha", "0.5", "--rounds", "3", "--workers", "1"]) == 0
    payload = json.loads((tmp_path / FILENAME).read_text())
    rounds = payload["run"]["rounds"]
    assert rounds[0]["margin_m"] == pytest.approx(TRUE_LANE_MARGIN) and rounds[0]["start"] == 0
    assert len(rounds) >= 2                             # these episodes reject the first margin
    for prev, nxt in zip(rounds, rounds[1:]):           # a rejected round raises the next round's margin
        assert not prev["accepted"]
        assert nxt["margin_m"] == pytest.approx(max(prev["margin_m"], prev["eps_m"] + TRUE_LANE_MARGIN))
        assert nxt["start"] == prev["start"] + 3        # on fresh scenarios
    cal = load_calibrations(tmp_path / FILENAME)["dcbf"]
    assert rounds[-1]["accepted"] and (cal.margin, cal.eps, cal.start) == (rounds[-1]["margin_m"],
                                                                           rounds[-1]["eps_m"], rounds[-1]["start"])
    assert lane_margins_of({"dcbf": tmp_path / "policy_dcbf.pt"}, steps=15)["dcbf"].value == cal.margin


def test_calibrate_gives_up_rather_than_certify_an_unsettled_margin(tmp_path, monkeypatch, capsys):
    from examples.vehicle.cli import main
    from examples.vehicle.evaluation import lane_calibration
    from examples.vehicle.evaluation.evaluate import calibrate_lanes

    shutil.copy(ASSETS / "policy_dcbf.pt", tmp_path / "policy_dcbf.pt")
    monkeypatch.setattr(lane_calibration, "calibrate_lane", lambda e, a: SimpleNamespace(quantile=1.0))
    with pytest.raises(LaneCalibrationError, match="no lane margin settled in 1 rounds"):
        calibrate_lanes(tmp_path, ["dcbf"], 1, TUNING_SEED, alpha=0.5, rounds=1, workers=1, steps=3, progress=False)
    monkeypatch.setattr(lane_calibration, "calibrate_lane", lambda e, a: SimpleNamespace(quantile=2.0))
    with pytest.raises(LaneCalibrationError, match="bound 2.000 m of round 0 leaves no lane"):
        calibrate_lanes(tmp_path, ["dcbf"], 1, TUNING_SEED, alpha=0.5, rounds=3, workers=1, steps=3, progress=False)

    def nan_scores(e, a):
        raise CalibrationError("edge_error contains NaN or inf at rows [0]")

    monkeypatch.setattr(lane_calibration, "calibrate_lane", nan_scores)     # a NaN estimate near the edge
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--checkpoints", str(tmp_path), "--variants", "dcbf", "--episodes", "1", "--steps", "3",
              "--alpha", "0.5", "--workers", "1"])
    assert exc.value.code == 1 and "NaN or inf" in capsys.readouterr().err
    assert not (tmp_path / FILENAME).exists()
