"""The shipped CNN state estimator: it loads without running code from the file, its metrics sit beside it, and on
fresh frames of the project's own camera it estimates the lateral offset, the heading and the obstacle about as
well as its held-out metrics say."""

import json

import numpy as np
import pytest

pytest.importorskip("torch")

from examples.vehicle.evaluation.evaluate import ESTIMATOR, make_estimator  # noqa: E402
from perception import LearnedEstimator, Observation  # noqa: E402


def test_the_shipped_estimator_loads_with_its_metrics_beside_it():
    est = LearnedEstimator.load(ESTIMATOR)
    assert {"d", "mu", "ds", "d_obs"} <= set(est.names)
    metrics = json.loads((ESTIMATOR.parent / "metrics.json").read_text())
    mae = metrics["test"]["mae"]
    assert mae["d"] < 0.25 and mae["d_obs"] < 0.4                          # the held-out figures it ships with
    # its reported std is the calibrated one (RMSE on the validation episodes), in every estimate
    frames = np.zeros((1, *est.image_size, 3), np.uint8)
    std = est(Observation(image=frames)).std[0]
    np.testing.assert_allclose(std[list(est.names).index("d")], metrics["calibrated_std"]["d"], rtol=1e-6)


def test_on_fresh_frames_the_shipped_estimator_sees_the_offset_the_heading_and_the_obstacles_side():
    """The first frames of 40 scenarios of a seed used for nothing else (the obstacle 15-25 m ahead): d and mu
    near their held-out errors (0.12 m, 0.023 rad) and far below predicting the training mean (0.77 m, 0.074 rad);
    the obstacle 20 m ahead is harder than the held-out average (ds MAE 1.5 m over ds in [-5, 40] m): measured
    3.9 m and 0.41 m here, with the obstacle seen (``ds_mask``) and on the right side of the road in 37 of 40
    frames, and in 21 of the 24 where the ego starts on the obstacle's side. The previous estimator (the file at
    commit 5c7906a), trained without frames rendered off the expert's path, had the side right in 33 of 40 and 17
    of those 24: it had learned that the expert passes on the side away from the obstacle."""
    from examples.vehicle.camera.renderer import Camera
    from examples.vehicle.camera.scene import Scene
    from examples.vehicle.evaluation.vision import true_fields
    from examples.vehicle.sim.scenarios import ScenarioConfig, sample_scenarios

    sc = sample_scenarios(40, 5000, ScenarioConfig())
    x = sc.x0
    scenes = [Scene(sc.roads[i], tuple(x[i, :3]), sc.obstacles[i][sc.present[i]], seed=7 + i) for i in range(len(x))]
    truth, present = true_fields(sc, x)
    est = LearnedEstimator.load(ESTIMATOR)
    values = est(Observation(image=Camera().render(scenes))).values
    col = {name: values[:, i] for i, name in enumerate(est.names)}
    assert present.all()
    assert np.abs(col["d"] - truth[:, 0]).mean() < 0.3
    assert np.abs(col["mu"] - truth[:, 1]).mean() < 0.05
    assert np.abs(col["ds"] - truth[:, 2]).mean() < 6.0
    assert np.abs(col["d_obs"] - truth[:, 3]).mean() < 0.6
    side = np.sign(col["d_obs"]) == np.sign(truth[:, 3])
    ego_on_its_side = np.sign(x[:, 1]) == np.sign(truth[:, 3])
    assert side.mean() >= 0.85 and side[ego_on_its_side].mean() >= 0.8
    assert (col["ds_mask"] > 0.5).mean() >= 0.85
    assert make_estimator("learned").names[:4] == ("d", "mu", "ds", "d_obs")
