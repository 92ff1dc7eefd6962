"""LearnedEstimator: a tiny fit on a synthetic image regression, calibration, save/load, sequences."""

import numpy as np
import pytest

from perception import LearnedEstimator, NotFittedError, Observation, ObservationError

torch = pytest.importorskip("torch")

H, W = 16, 32
SMALL = {"channels": (8, 8, 16, 16, 16), "head": (16,), "dropout": 0.0}


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny networks: one thread is faster and immune to oversubscription on shared CI cores."""
    torch = pytest.importorskip("torch")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _synthetic(n: int, seed: int, T: int | None = None):
    """A bright bar at column x; targets (x in pixels / W, bar brightness)."""
    rng = np.random.default_rng(seed)
    shape = (n,) if T is None else (n, T)
    x = rng.uniform(0.1, 0.9, shape)
    bright = rng.uniform(0.5, 1.0, shape)
    cols = np.arange(W) / W
    bar = np.exp(-(((cols - x[..., None]) * W / 1.5) ** 2))  # (..., W)
    img = 0.1 * rng.random(shape + (H, W, 1)) + (bright[..., None] * bar)[..., None, :, None]
    img = np.clip(np.repeat(img, 3, axis=-1) * 255, 0, 255).astype(np.uint8)
    return img, np.stack([x, bright], axis=-1)


def test_fit_reduces_error_and_calibration_is_honest(tmp_path):
    train, val, test = _synthetic(512, 0), _synthetic(128, 1), _synthetic(256, 2)
    est = LearnedEstimator(["x", "bright"], (H, W), seed=0, **SMALL)
    with pytest.raises(NotFittedError, match="call fit"):
        est.validate(*test)
    hist = est.fit(*train, val=val, epochs=8, batch_size=32, lr=3e-3)
    assert len(hist["train_loss"]) == 8 and len(hist["val_loss"]) == 8
    assert hist["train_loss"][-1] < hist["train_loss"][0]
    after = est.validate(*test)
    baseline = np.mean(np.abs(test[1][:, 0] - train[1][:, 0].mean()))  # predict the mean
    assert after["mae"]["x"] < 0.5 * baseline
    std = est.calibrate(*val)
    assert std.shape == (2,)
    # calibrated std ~ RMS error on other held-out data
    assert std[0] == pytest.approx(after["rmse"]["x"], rel=0.5)
    obs = Observation(image=test[0][:5])
    out = est(obs)
    np.testing.assert_allclose(out.std, np.tile(std, (5, 1)))
    # save / load round trip
    path = tmp_path / "est.pt"
    est.save(path)
    back = LearnedEstimator.load(path)
    np.testing.assert_array_equal(back(obs).values, out.values)
    np.testing.assert_array_equal(back.calibrated_std, std)
    assert "fitted=True" in repr(back)


def test_mask_excludes_entries_from_loss_and_metrics():
    imgs, tgt = _synthetic(64, 3)
    mask = np.ones_like(tgt, dtype=bool)
    mask[:, 1] = False
    tgt = tgt.copy()
    tgt[:, 1] = np.nan  # masked entries may be NaN
    est = LearnedEstimator(["x", "bright"], (H, W), **SMALL)
    est.fit(imgs, tgt, mask, epochs=1, batch_size=32)
    res = est.validate(imgs, tgt, mask)
    assert res["count"] == {"x": 64, "bright": 0} and np.isnan(res["mae"]["bright"])
    with pytest.raises(ValueError, match="no unmasked samples"):
        est.calibrate(imgs, tgt, mask)
    with pytest.raises(ValueError, match="NaN or infinity where mask is True"):
        est.fit(imgs, tgt, epochs=1)


def test_recurrent_sequences_and_state():
    imgs, tgt = _synthetic(16, 4, T=6)
    est = LearnedEstimator(["x", "bright"], (H, W), recurrent=True, hidden=16, **SMALL)
    hist = est.fit(imgs, tgt, epochs=2, batch_size=8)
    assert len(hist["train_loss"]) == 2
    pred = est.predict(imgs)
    assert pred.shape == (16, 6, 2)
    # stepping the estimator frame by frame reproduces the sequence prediction
    est.reset()
    steps = np.stack([est(Observation(image=imgs[:, t])).values for t in range(6)], axis=1)
    np.testing.assert_allclose(steps, pred, atol=1e-5)
    with pytest.raises(ObservationError, match=r"shape \(N, T, H, W, 3\)"):
        est.predict(imgs[:, 0])


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda: LearnedEstimator(["x"], (H,)), ValueError, "image_size"),
        (lambda: LearnedEstimator(["x"], (H, W), width=3), TypeError, "unknown network keyword"),
        (lambda: LearnedEstimator("x", (H, W)), TypeError, "names must be a sequence"),
        (
            lambda: LearnedEstimator(["x"], (H, W)).fit(np.zeros((4, H, W, 3), np.uint8), np.zeros((4, 2))),
            ValueError,
            r"targets must have shape \(4, 1\)",
        ),
        (
            lambda: LearnedEstimator(["x"], (H, W)).predict(np.zeros((4, H, W, 3), np.int32)),
            ObservationError,
            "uint8 or floating",
        ),
    ],
)
def test_bad_arguments(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_load_rejects_foreign_file(tmp_path):
    path = tmp_path / "x.pt"
    torch.save({"hello": 1}, path)
    with pytest.raises(ValueError, match="is not a perception.LearnedEstimator"):
        LearnedEstimator.load(path)


def test_bad_grid_is_rejected():
    with pytest.raises(ValueError, match="grid must be two positive integers"):
        LearnedEstimator(["x"], (H, W), grid=(0, 4))
