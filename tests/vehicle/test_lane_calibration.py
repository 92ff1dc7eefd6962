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
    lane_margins,
    load_calibrations,
    save_calibrations,
    sha256,
)
from perception.errors import CalibrationError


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


def test_rows_on_the_estimate_keep_the_true_lane_in_every_episode_within_the_bound():
    """The implication the margin stands for: |d_hat| <= 2 - m at every sample and edge error <= eps < m
    imply |d| < 2 at every sample; here on random estimates that obey the rows, errors of every sign and size."""
    rng = np.random.default_rng(0)
    eps, m = 0.3, 0.3 + TRUE_LANE_MARGIN
    d_hat = rng.uniform(-(LANE_THRESHOLD - m), LANE_THRESHOLD - m, (4000, 20))
    d = d_hat + rng.normal(0.0, 0.1, d_hat.shape) + rng.choice([-1, 1], (4000, 1)) * 0.15
    inside = edge_errors(_traj(d, d_hat)) <= eps
    assert 0.2 < inside.mean() < 0.9                            # both kinds of episode occur
    assert np.all(np.abs(d[inside]) < LANE_THRESHOLD)
    assert np.any(np.abs(d[~inside]) >= LANE_THRESHOLD)         # and the others do leave the lane


def test_the_bound_is_the_conformal_rank_of_the_episode_scores():
    scores = np.arange(1, 20) / 100                             # 19 episodes
    assert calibrate_lane(scores, 0.05, LANE_EDGE).quantile == pytest.approx(0.19)   # rank ceil(20 * 0.95) = 19
    assert calibrate_lane(scores, 0.1, LANE_EDGE).quantile == pytest.approx(0.18)    # rank 18
    bound = calibrate_lane(scores, 0.1, LANE_EDGE)
    assert (bound.n, bound.rank, bound.per_episode) == (19, 18, True)
    with pytest.raises(CalibrationError, match="at least 19"):
        calibrate_lane(scores[:10], 0.05, LANE_EDGE)
    with pytest.raises(CalibrationError, match="NaN or inf"):
        calibrate_lane(np.r_[scores, np.inf], 0.05, LANE_EDGE)
    with pytest.raises(CalibrationError, match="edge"):
        calibrate_lane(scores, 0.05, LANE_THRESHOLD + 0.1)


def _calibration(**kw):
    fields = dict(estimator="learned", variant="dcbf_learned", eps=0.4, edge=LANE_EDGE, sampled_margin=0.03,
                  alpha=0.05, n=200, rank=191, seed=TUNING_SEED, deployed_margin=0.45, policy_sha256="ab",
                  estimator_sha256="cd")
    return LaneCalibration(**{**fields, **kw})


def test_audit_counts_episodes_within_eps_and_flags_a_shift():
    cal = _calibration(eps=0.4)
    a = audit_lane(cal, np.r_[np.zeros(95), np.full(5, 0.5)])
    assert (a.n, a.covered, a.rate, a.shifted) == (100, 95, 0.95, False)
    assert a.interval[0] < 0.95 < a.interval[1]
    assert audit_lane(cal, np.r_[np.zeros(70), np.full(30, 0.5)]).shifted      # 70 % covered: not exchangeable


def test_calibration_file_round_trips_and_refuses_malformed_entries(tmp_path):
    path = save_calibrations(tmp_path / FILENAME, {"learned": _calibration()}, {"command": "test"})
    assert load_calibrations(path) == {"learned": _calibration()}
    assert load_calibrations(path)["learned"].margin == pytest.approx(0.43)
    good = json.loads(path.read_text())

    def refused(mutate, match):
        payload = json.loads(json.dumps(good))
        mutate(payload)
        path.write_text(json.dumps(payload))
        with pytest.raises(LaneCalibrationError, match=match):
            load_calibrations(path)

    entry = lambda p: p["calibrations"]["learned"]              # noqa: E731
    refused(lambda p: p.update(format="other/1"), "is not a")
    refused(lambda p: entry(p).update(extra=1), "exactly the fields")
    refused(lambda p: entry(p).pop("eps"), "exactly the fields")
    refused(lambda p: entry(p).update(n=True), "'n' must be a finite int")
    refused(lambda p: entry(p).update(eps="0.4"), "'eps' must be a finite float")
    refused(lambda p: entry(p).update(eps=float("nan")), "'eps' must be a finite float")
    refused(lambda p: entry(p).update(eps=-0.1), "inconsistent")
    refused(lambda p: entry(p).update(eps=2.0), "inconsistent")
    refused(lambda p: entry(p).update(estimator="head"), "inconsistent")
    path.write_text("{not json")
    with pytest.raises(LaneCalibrationError, match="not a readable"):
        load_calibrations(path)
    with pytest.raises(LaneCalibrationError, match="not a readable"):
        load_calibrations(tmp_path / "missing.json")


def test_margins_need_a_calibration_of_the_same_checkpoints(tmp_path):
    policy, estimator = tmp_path / "policy_dcbf.pt", tmp_path / "estimator.pt"
    policy.write_bytes(b"policy")
    estimator.write_bytes(b"estimator")
    cal = _calibration(policy_sha256=sha256(policy), estimator_sha256=sha256(estimator))
    head = _calibration(estimator="head", variant="dcbf", eps=0.7, policy_sha256=sha256(policy), estimator_sha256="")
    path = save_calibrations(tmp_path / FILENAME, {"learned": cal, "head": head}, {})
    margins = lane_margins(path, {"dcbf_learned": "learned", "dcbf": "head"}, policy, estimator)
    assert margins == pytest.approx({"dcbf_learned": 0.43, "dcbf": 0.73})
    with pytest.raises(LaneCalibrationError, match="no lane calibration for the estimator 'filtered'"):
        lane_margins(path, {"dcbf_filtered": "filtered"}, policy, estimator)
    estimator.write_bytes(b"another estimator")
    with pytest.raises(LaneCalibrationError, match="other checkpoints"):
        lane_margins(path, {"dcbf_learned": "learned"}, policy, estimator)
    assert lane_margins(path, {"dcbf": "head"}, policy, estimator) == pytest.approx({"dcbf": 0.73})  # head: no CNN
    policy.write_bytes(b"another policy")
    with pytest.raises(LaneCalibrationError, match="other checkpoints"):
        lane_margins(path, {"dcbf": "head"}, policy, estimator)


def test_evaluate_refuses_checkpoints_without_a_calibration(tmp_path, capsys):
    from examples.vehicle.cli import main

    for name in ("policy_none.pt", "policy_dcbf.pt"):
        shutil.copy(ASSETS / name, tmp_path / name)
    with pytest.raises(LaneCalibrationError, match="not a readable lane calibration"):
        lane_margins_of({"dcbf_learned": tmp_path / "policy_dcbf.pt"})
    # variants without lane rows on estimated states need none; a given margin needs none
    assert lane_margins_of({"dcbf_gt": tmp_path / "policy_dcbf.pt", "no_dcbf": tmp_path / "policy_none.pt",
                            "dcbf_no_lane": tmp_path / "policy_dcbf.pt"}) == {"dcbf_gt": 0.0, "no_dcbf": 0.0,
                                                                             "dcbf_no_lane": 0.0}
    assert lane_margins_of({"dcbf": tmp_path / "policy_dcbf.pt"}, 0.2) == {"dcbf": 0.2}
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--checkpoints", str(tmp_path), "--episodes", "1", "--out", str(tmp_path / "out")])
    assert exc.value.code == 1
    assert "python -m examples.vehicle calibrate" in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.json").exists()


def test_the_shipped_calibration_was_made_on_the_tuning_seed_with_the_shipped_checkpoints():
    calibrations = load_calibrations(ASSETS / FILENAME)
    assert set(calibrations) == {"head", "filtered", "learned", "learned_filtered"}
    for cal in calibrations.values():
        assert cal.seed == TUNING_SEED and cal.seed not in (1000, FRESH_SEED)
        assert (cal.alpha, cal.n, cal.edge, cal.sampled_margin) == (ALPHA, 200, LANE_EDGE, TRUE_LANE_MARGIN)
        assert cal.rank == 191                                  # ceil(201 * 0.95)
    margins = lane_margins_of(dict.fromkeys(CALIBRATED_VARIANTS, ASSETS / "policy_dcbf.pt"))
    assert margins == pytest.approx({v: calibrations[k].margin for v, k in
                                     zip(CALIBRATED_VARIANTS, ("head", "filtered", "learned", "learned_filtered"))})


def test_calibrate_command_deploys_each_round_s_margin_in_the_next(tmp_path):
    from examples.vehicle.cli import main

    shutil.copy(ASSETS / "policy_dcbf.pt", tmp_path / "policy_dcbf.pt")
    assert main(["calibrate", "--checkpoints", str(tmp_path), "--variants", "dcbf_learned", "--episodes", "3",
                 "--steps", "15", "--alpha", "0.5", "--iterations", "2", "--workers", "1"]) == 0
    payload = json.loads((tmp_path / FILENAME).read_text())
    first, second = payload["run"]["rounds"]
    assert first["deployed_margin_m"] == pytest.approx(TRUE_LANE_MARGIN)
    assert second["deployed_margin_m"] == pytest.approx(first["eps_m"] + TRUE_LANE_MARGIN)
    cal = load_calibrations(tmp_path / FILENAME)["learned"]
    assert (cal.eps, cal.deployed_margin, cal.n, cal.rank) == (second["eps_m"], second["deployed_margin_m"], 3, 2)
    assert lane_margins_of({"dcbf_learned": tmp_path / "policy_dcbf.pt"}) == {"dcbf_learned": cal.margin}
