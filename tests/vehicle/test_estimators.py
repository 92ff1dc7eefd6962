"""The vehicle's estimators and deployment inputs: the policy-head estimator, the EKF on the vehicle model (it
beats the raw per-frame measurements it fuses), the rows' parameters, and the controller's estimator check."""

import numpy as np
import pytest

pytest.importorskip("torch")

from examples.vehicle.constants import DISK_SHIFT  # noqa: E402
from examples.vehicle.evaluation.estimators import (  # noqa: E402
    HEAD_STD,
    OBSERVED,
    ROW_INPUTS,
    FilteredHead,
    HeadEstimator,
    relative_model,
)
from examples.vehicle.evaluation.vision import PARKED_FOOTPRINT_D, row_inputs  # noqa: E402
from perception import NoisyEstimator, Observation  # noqa: E402


def _observed(**columns):
    B = len(next(iter(columns.values())))
    state = np.zeros((B, len(OBSERVED)))
    for name, value in columns.items():
        state[:, OBSERVED.index(name)] = value
    return Observation(state=state, state_names=OBSERVED)


def test_head_estimator_reads_the_policy_head_columns():
    obs = _observed(d=[9.0], net_d=[0.4], net_mu=[0.1], net_ds=[12.0], net_d_obs=[1.2], net_kappa=[0.01],
                    net_present=[1.0])
    est = HeadEstimator(std=[0.2, 0.03, 2.0, 0.3, 0.002, 0.0])(obs)
    assert est.names == ROW_INPUTS
    np.testing.assert_allclose(est.values, [[0.4, 0.1, 12.0, 1.2, 0.01, 1.0]])
    np.testing.assert_allclose(est.std[0, :2], [0.2, 0.03])


def test_filtered_head_beats_the_raw_head_on_model_trajectories():
    """200 episodes x 40 steps of the relative model under random held controls; the head's measurements are
    truth plus white noise of HEAD_STD. The EKF's RMS error of d, mu and ds is below the raw measurements'."""
    rng = np.random.default_rng(0)
    system, B, T, dt = relative_model(), 200, 40, 0.1
    x = np.column_stack([rng.uniform(-25, -15, B), rng.uniform(-1, 1, B), rng.uniform(-0.1, 0.1, B),
                         rng.uniform(5, 7, B), np.zeros(B), rng.uniform(1, 1.5, B)])
    kappa = rng.uniform(-0.02, 0.02, B)
    filt, raw_err, filt_err = FilteredHead(), [], []
    u = np.zeros((B, 2))
    for t in range(T):
        noise = rng.normal(size=(B, 4)) * HEAD_STD
        z = {"net_d": x[:, 1] + noise[:, 0], "net_mu": x[:, 2] + noise[:, 1], "net_ds": -x[:, 0] + noise[:, 2],
             "net_d_obs": x[:, 5] + noise[:, 3]}
        est = filt(_observed(**z, v=x[:, 3], delta=x[:, 4], a=u[:, 0], omega=u[:, 1], net_kappa=kappa,
                             net_present=np.ones(B)))
        truth = np.column_stack([x[:, 1], x[:, 2], -x[:, 0]])
        if t >= 10:
            raw_err.append(np.column_stack([z["net_d"], z["net_mu"], z["net_ds"]]) - truth)
            filt_err.append(est.values[:, :3] - truth)
        u = np.column_stack([rng.uniform(-1, 1, B), rng.uniform(-0.2, 0.2, B)])
        x = np.stack([system.step(x[b], u[b], dt, [kappa[b]]) for b in range(B)])
    raw = np.sqrt(np.mean(np.concatenate(raw_err) ** 2, axis=0))
    filtered = np.sqrt(np.mean(np.concatenate(filt_err) ** 2, axis=0))
    assert np.all(filtered < 0.7 * raw), (filtered, raw)


def test_row_inputs_centres_and_parks_the_obstacle_rows():
    est = np.array([[0.5, 0.1, 12.0, 1.2, 0.01, 1.0], [0.0, 0.0, 30.0, -1.1, 0.0, 0.0]])
    x, theta = row_inputs(est, np.array([6.0, 5.0]), np.array([0.0, 0.1]), np.array([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_allclose(x[:, 0], 0.0)
    np.testing.assert_allclose(theta[0], [0.01, 12.0, 1.2 + DISK_SHIFT, 1.0, 2.0, 12.0, 1.2, 1.0, 2.0])
    assert theta[1, 1] == 0.0 and theta[1, 6] == PARKED_FOOTPRINT_D       # absent: parked rows
    _, foot = row_inputs(est, np.array([6.0, 5.0]), np.zeros(2), np.ones((2, 2)), obstacle="footprint")
    assert foot.shape == (2, 5) and foot[0, 2] == 1.2


def test_controller_refuses_an_estimator_of_other_quantities():
    from examples.vehicle.evaluation.vision import VisionController
    from examples.vehicle.learn.policy import DrivingPolicy

    with pytest.raises(TypeError, match="estimator must be a perception.Estimator estimating"):
        VisionController(DrivingPolicy("dcbf"), NoisyEstimator(["d", "mu"]), feasibility=False)


class _Regressor:
    """A stand-in for a fitted perception.LearnedEstimator: fixed estimates and std, in its own column order."""

    names = ("v", "d_obs", "d", "delta", "ds", "mu")

    def __init__(self):
        self.resets, self.seen = 0, None

    def reset(self):
        self.resets += 1

    def __call__(self, observation):
        from perception import Estimate

        self.seen = observation.image
        B = len(observation.image)
        values = np.tile([[7.0, 1.5, 0.3, 0.01, 20.0, 0.05]], (B, 1))
        return Estimate(self.names, values, std=np.tile([[0.1, 0.3, 0.2, 0.05, 2.5, 0.03]], (B, 1)))


def test_learned_rows_take_the_cnn_on_the_frames_and_the_heads_curvature_and_presence():
    from examples.vehicle.evaluation.estimators import LearnedRows

    cnn = _Regressor()
    rows = LearnedRows(cnn)
    frames = np.zeros((2, 8, 10, 3), np.uint8)
    obs = Observation(state=_observed(net_kappa=[0.01, -0.02], net_present=[1.0, 0.0], d=[9.0, 9.0]).state,
                      state_names=OBSERVED, image=frames)
    est = rows(obs)
    assert est.names == ROW_INPUTS and cnn.seen is frames
    np.testing.assert_allclose(est.values, [[0.3, 0.05, 20.0, 1.5, 0.01, 1.0], [0.3, 0.05, 20.0, 1.5, -0.02, 0.0]])
    np.testing.assert_allclose(est.std[0], [0.2, 0.03, 2.5, 0.3, 0.002, 0.0])
    rows.reset()
    assert cnn.resets == 1
    cnn.names = ("d", "mu", "v")
    with pytest.raises(ValueError, match=r"lacks \['ds', 'd_obs'\]"):
        LearnedRows(cnn)


def test_the_filter_on_another_source_measures_its_estimates_not_the_heads():
    """FilteredHead on LearnedRows: the EKF's d and d_obs follow the CNN's (0.3 m, 1.5 m), not the head's
    columns (2.0 m, -1.0 m); curvature and presence pass through; reset reaches the source."""
    from examples.vehicle.evaluation.estimators import LearnedRows

    cnn = _Regressor()
    cnn.calibrated_std = np.array([0.1, 0.3, 0.2, 0.05, 2.5, 0.03])
    rows = LearnedRows(cnn)
    np.testing.assert_allclose(rows.calibrated_std, [0.2, 0.03, 2.5, 0.3])
    filt = FilteredHead(head_std=rows.calibrated_std, source=rows)
    for _ in range(5):
        obs = Observation(state=_observed(net_d=[2.0], net_mu=[0.2], net_ds=[5.0], net_d_obs=[-1.0], net_kappa=[0.01],
                                          net_present=[1.0], v=[7.0]).state,
                          state_names=OBSERVED, image=np.zeros((1, 8, 10, 3), np.uint8))
        est = filt(obs)
    assert abs(est.values[0, 0] - 0.3) < 0.15 and abs(est.values[0, 3] - 1.5) < 0.15     # the head: 2.0, -1.0
    np.testing.assert_allclose(est.values[0, 4:], [0.01, 1.0])
    filt.reset()
    assert cnn.resets == 1


class _Detector(_Regressor):
    """A stand-in CNN that also regresses whether an obstacle is near (one value per frame)."""

    names = (*_Regressor.names, "ds_mask")

    def __init__(self, present):
        super().__init__()
        self.present = np.asarray(present, dtype=float)

    def __call__(self, observation):
        from perception import Estimate

        B = len(observation.image)
        return Estimate(self.names, np.column_stack([np.tile([[7.0, 1.5, 0.3, 0.01, 20.0, 0.05]], (B, 1)),
                                                     self.present]))


@pytest.mark.parametrize(("presence", "expected"), [("head", [1, 1, 0, 0]), ("estimator", [1, 0, 1, 0]),
                                                    ("either", [1, 1, 1, 0])])
def test_learned_rows_take_presence_from_the_head_the_cnn_or_either(presence, expected):
    """Head says (1, 1, 0, 0), the CNN's regressed presence (0.9, 0.2, 0.7, 0.4) reads (1, 0, 1, 0) above 0.5."""
    from examples.vehicle.evaluation.estimators import LearnedRows

    rows = LearnedRows(_Detector([0.9, 0.2, 0.7, 0.4]), presence=presence)
    obs = Observation(state=_observed(net_kappa=[0.0] * 4, net_present=[1.0, 1.0, 0.0, 0.0]).state,
                      state_names=OBSERVED, image=np.zeros((4, 8, 10, 3), np.uint8))
    est = rows(obs)
    np.testing.assert_array_equal(est.values[:, 5], expected)
    np.testing.assert_allclose(est.values[:, :4], [[0.3, 0.05, 20.0, 1.5]] * 4)   # the CNN's, unchanged
    assert repr(rows).endswith(f"presence={presence!r})")


def test_learned_rows_refuse_a_presence_the_cnn_does_not_estimate():
    from examples.vehicle.evaluation.estimators import LearnedRows

    with pytest.raises(ValueError, match=r"lacks \['ds_mask'\]"):
        LearnedRows(_Regressor(), presence="either")
    with pytest.raises(ValueError, match="presence must be one of"):
        LearnedRows(_Detector([1.0]), presence="both")


def test_a_nan_presence_from_the_cnn_counts_as_an_obstacle():
    from examples.vehicle.evaluation.estimators import LearnedRows

    obs = Observation(state=_observed(net_kappa=[0.0], net_present=[0.0]).state, state_names=OBSERVED,
                      image=np.zeros((1, 8, 10, 3), np.uint8))
    assert LearnedRows(_Detector([np.nan]), presence="estimator")(obs).values[0, 5] == 1.0


def test_the_learned_estimator_comes_from_the_given_checkpoint_and_sees_obstacles_by_what_it_estimates(tmp_path):
    """make_estimator("learned", path): a CNN that regresses ``ds_mask`` is asked by LEARNED_PRESENCE, one that
    does not by the policy's head; the EKF variant wraps the same CNN."""
    from examples.vehicle.evaluation.evaluate import LEARNED_PRESENCE, make_estimator
    from perception import LearnedEstimator

    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(8, 8, 10, 3), dtype=np.uint8)
    tiny = {"channels": (4,), "kernels": (3,), "strides": (4,)}
    rows_inputs = ("d", "mu", "ds", "d_obs")
    for names, presence in (((*rows_inputs, "ds_mask"), LEARNED_PRESENCE), (rows_inputs, "head")):
        cnn = LearnedEstimator(names, (8, 10), seed=1, **tiny)
        targets = rng.normal(size=(8, len(names)))
        cnn.fit(images, targets, epochs=1)
        cnn.calibrate(images, targets)
        path = tmp_path / f"{len(names)}.pt"
        cnn.save(path)
        rows = make_estimator("learned", path)
        assert repr(rows).endswith(f"presence={presence!r})") and rows.calibrated_std.shape == (4,)
        assert f"presence={presence!r}" in repr(make_estimator("learned_filtered", path))


def test_evaluate_refuses_a_cnn_that_lacks_a_row_input_before_any_work(tmp_path):
    """A CNN checkpoint without ``d_obs`` stops ``evaluate_all`` for a learned variant before the output folder
    exists or an episode runs; variants that do not read the CNN do not load it."""
    from examples.vehicle.evaluation.commands import ASSETS
    from examples.vehicle.evaluation.evaluate import READS_CNN, VARIANT_SPECS
    from examples.vehicle.evaluation.report import evaluate_all
    from perception import LearnedEstimator

    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(8, 8, 10, 3), dtype=np.uint8)
    cnn = LearnedEstimator(("d", "mu", "ds"), (8, 10), seed=1, channels=(4,), kernels=(3,), strides=(4,))
    cnn.fit(images, rng.normal(size=(8, 3)), epochs=1)
    cnn.save(tmp_path / "partial.pt")
    assert VARIANT_SPECS["dcbf_learned"][3] in READS_CNN and VARIANT_SPECS["dcbf_gt"][3] not in READS_CNN
    with pytest.raises(ValueError, match=r"lacks \['d_obs'\]"):
        evaluate_all(ASSETS, ["dcbf_learned"], 1, 1, 2000, 1, tmp_path / "out", estimator=tmp_path / "partial.pt")
    assert not (tmp_path / "out").exists()
