"""One contract for every Estimator: protocol, shapes, names, determinism, bad observations rejected."""

import numpy as np
import pytest

import perception
from perception import (
    Estimate,
    Estimator,
    FilteredEstimator,
    GroundTruthEstimator,
    LearnedEstimator,
    NoisyEstimator,
    Observation,
    ObservationError,
)

NAMES = ("d", "mu", "v")
STATE_NAMES = ("s", "d", "mu", "v", "delta")
B, H, W = 3, 16, 24


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny networks: one thread is faster and immune to oversubscription on shared CI cores."""
    try:
        import torch
    except ImportError:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _observation(seed: int = 0, batch: int = B) -> Observation:
    rng = np.random.default_rng(seed)
    return Observation(
        state=rng.normal(size=(batch, len(STATE_NAMES))),
        state_names=STATE_NAMES,
        image=rng.integers(0, 256, size=(batch, H, W, 3), dtype=np.uint8),
    )


def _learned(recurrent: bool) -> LearnedEstimator:
    tiny = {"channels": (4, 4, 4, 4, 4), "head": (8,), "hidden": 8}
    est = LearnedEstimator(NAMES, (H, W), recurrent=recurrent, seed=1, **tiny)
    rng = np.random.default_rng(0)
    lead = (4, 2) if recurrent else (4,)
    est.fit(rng.integers(0, 256, lead + (H, W, 3), dtype=np.uint8), rng.normal(size=lead + (3,)), epochs=1)
    return est


def _filtered() -> FilteredEstimator:
    """An EKF of a toy unicycle-like model on the three names, fed the columns s, delta as controls."""
    import casadi as ca

    from hocbf import ControlAffineSystem

    d, mu, v, omega, a = (ca.SX.sym(n) for n in ("d", "mu", "v", "omega", "a"))
    toy = ControlAffineSystem.from_dynamics([d, mu, v], [omega, a], [v * ca.sin(mu), omega, a])
    return FilteredEstimator(toy, 0.1, measured={n: n for n in NAMES}, controls=["s", "delta"],
                             process_std=0.1, measurement_std=[0.2, 0.05, 0.3])


FACTORIES = {
    "filtered": _filtered,
    "ground_truth": lambda: GroundTruthEstimator(NAMES),
    "noisy": lambda: NoisyEstimator(NAMES, std=[0.1, 0.01, 0.5], bias=0.05, drop_prob=0.3, seed=7),
    "learned": lambda: _learned(False),
    "learned_lstm": lambda: _learned(True),
}


@pytest.fixture(params=sorted(FACTORIES))
def make(request):
    return FACTORIES[request.param]


def test_public_surface():
    assert set(perception.__all__) == {
        "Estimate",
        "Estimator",
        "Observation",
        "GroundTruthEstimator",
        "NoisyEstimator",
        "FilteredEstimator",
        "LearnedEstimator",
        "PerceptionError",
        "ObservationError",
        "NotFittedError",
        "CalibrationError",
        "ConformalBound",
        "CoverageAudit",
        "calibrate",
        "calibrate_episodes",
        "audit",
        "audit_episodes",
        "wilson_interval",
    }
    for name in perception.__all__:
        assert getattr(perception, name).__doc__


def test_conforms_to_protocol(make):
    est = make()
    assert isinstance(est, Estimator)
    assert est.names == NAMES
    est.reset()
    out = est(_observation())
    assert isinstance(out, Estimate)
    assert out.names == NAMES
    assert out.values.shape == (B, len(NAMES)) and out.values.dtype == np.float64
    assert np.all(np.isfinite(out.values))
    if out.std is not None:
        assert out.std.shape == (B, len(NAMES)) and np.all(out.std >= 0)
    assert out["mu"].shape == (B,)
    for step in range(1, 4):  # stateful estimators keep working over steps
        assert est(_observation(step)).values.shape == (B, len(NAMES))


def test_deterministic_by_seed(make):
    a, b = make(), make()
    obs = [_observation(i) for i in range(4)]
    ya = [a(o).values for o in obs]
    yb = [b(o).values for o in obs]
    np.testing.assert_array_equal(np.stack(ya), np.stack(yb))
    a.reset()  # reset restarts the same sequence
    np.testing.assert_array_equal(np.stack([a(o).values for o in obs]), np.stack(ya))


@pytest.mark.parametrize(
    "bad, match",
    [
        ("nan_state", "NaN"),
        ("nan_image", "NaN"),
        ("wrong_image_size", "shape"),
        ("not_an_observation", "perception.Observation"),
    ],
)
def test_bad_observation_rejected(make, bad, match):
    est = make()
    learned = isinstance(est, LearnedEstimator)
    obs = _observation()
    if bad == "nan_state":
        if learned:
            pytest.skip("image estimator does not read the state")
        state = obs.state.copy()
        state[1, 1] = np.nan
        obs = Observation(state=state, state_names=STATE_NAMES)
    elif bad == "nan_image":
        if not learned:
            pytest.skip("state estimators do not read the image")
        img = obs.image.astype(np.float32) / 255
        img[0, 0, 0, 0] = np.nan
        obs = Observation(image=img)
    elif bad == "wrong_image_size":
        if not learned:
            pytest.skip("state estimators do not read the image")
        obs = Observation(image=np.zeros((B, H + 1, W, 3), np.uint8))
    else:
        obs = obs.state
    with pytest.raises(ObservationError, match=match):
        est(obs)


def test_missing_field_rejected(make):
    est = make()
    if isinstance(est, LearnedEstimator):
        obs = Observation(state=np.zeros((B, 5)), state_names=STATE_NAMES)
        match = "needs an image"
    else:
        obs = Observation(image=np.zeros((B, H, W, 3), np.uint8))
        match = "needs a state"
    with pytest.raises(ObservationError, match=match):
        est(obs)


def test_unbatched_observation_is_batch_of_one(make):
    est = make()
    obs = _observation(batch=1)
    single = Observation(state=obs.state[0], state_names=STATE_NAMES, image=obs.image[0])
    assert est(single).values.shape == (1, len(NAMES))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({}, "needs a state or an image"),
        ({"state": np.zeros((2, 3))}, "state_names is required"),
        ({"state": np.zeros((2, 3)), "state_names": ("a", "b")}, "3 columns"),
        ({"state": np.zeros((2, 2)), "state_names": ("a", "a")}, "duplicates"),
        ({"state": np.zeros((2, 2, 2)), "state_names": ("a", "b")}, r"shape \(B, n\)"),
        ({"image": np.zeros((2, 4, 4))}, r"shape \(B, H, W, 3\)"),
        ({"image": np.zeros((2, 4, 4, 3), dtype=np.int64)}, "uint8 or floating"),
        ({"state": np.zeros((2, 1)), "state_names": ("a",), "image": np.zeros((3, 4, 4, 3))}, "batch size"),
    ],
)
def test_observation_validation(kwargs, match):
    with pytest.raises((ObservationError, ValueError), match=match):
        Observation(**kwargs)


def test_ground_truth_selects_by_name():
    obs = _observation()
    out = GroundTruthEstimator(["v", "d"])(obs)
    np.testing.assert_array_equal(out.values, obs.state[:, [3, 1]])
    np.testing.assert_array_equal(out.std, 0.0)
    with pytest.raises(ObservationError, match="no column"):
        GroundTruthEstimator(["kappa"])(obs)


def test_noisy_statistics_bias_and_dropped_frames():
    n = 20000
    obs = Observation(state=np.zeros((n, 2)), state_names=("d", "mu"))
    est = NoisyEstimator(["d", "mu"], std=[0.2, 0.05], bias=[0.1, -0.02], seed=3)
    v = est(obs).values
    np.testing.assert_allclose(v.mean(0), [0.1, -0.02], atol=0.01)
    np.testing.assert_allclose(v.std(0), [0.2, 0.05], rtol=0.03)
    est = NoisyEstimator(["d"], std=1.0, drop_prob=0.25, seed=0)
    first = est(Observation(state=np.zeros((n, 1)), state_names=("d",)))
    assert first.fresh.all()  # nothing to hold on the first frame
    second = est(Observation(state=np.zeros((n, 1)), state_names=("d",)))
    assert abs((~second.fresh).mean() - 0.25) < 0.02
    np.testing.assert_array_equal(second.values[~second.fresh], first.values[~second.fresh])
    with pytest.raises(ObservationError, match="reset"):
        est(Observation(state=np.zeros((3, 1)), state_names=("d",)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"std": [0.1, 0.2]}, "one entry per name"),
        ({"std": -1.0}, "std must be >= 0"),
        ({"bias": np.nan}, "bias must be finite"),
        ({"drop_prob": 1.0}, "drop_prob"),
    ],
)
def test_noisy_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NoisyEstimator(["d", "mu", "v"], **kwargs)


def test_estimate_validation_and_select():
    e = Estimate(("a", "b"), np.arange(6.0).reshape(3, 2), cov=np.tile(np.diag([4.0, 9.0]), (3, 1, 1)))
    np.testing.assert_array_equal(e.std, [[2.0, 3.0]] * 3)
    s = e.select(["b"])
    assert s.names == ("b",) and s.cov.shape == (3, 1, 1)
    with pytest.raises(KeyError, match="no estimate named"):
        e["c"]
    with pytest.raises(ValueError, match=r"shape \(B, 2\)"):
        Estimate(("a", "b"), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="square root of the diagonal"):
        Estimate(("a",), np.zeros((1, 1)), std=[[1.0]], cov=[[[2.0]]])
