"""What a LearnedEstimator's user relies on, on a network of a few hundred weights: the reported training loss is
the masked MSE of the standardised targets (recomputed by hand), the standardisation itself, the default learning
rate learns, uint8 and float images mean the same picture, the refusals of bad sizes and shapes, and a file that
would run code is refused."""

import copy
import os
import re

import numpy as np
import pytest

from perception import LearnedEstimator, ObservationError

torch = pytest.importorskip("torch")

H, W = 8, 8
TINY = {"channels": (4, 4), "kernels": (3, 3), "strides": (2, 2), "grid": (1, 1), "head": (4,), "dropout": 0.0}


@pytest.fixture(autouse=True)
def _one_torch_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _data(n: int, seed: int = 0):
    """Random uint8 images (n, 8, 8, 3); targets (mean brightness, 10 x the red channel's mean), dimensionless."""
    rng = np.random.default_rng(seed)
    imgs = rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)
    x = imgs / 255.0
    return imgs, np.stack([x.mean(axis=(1, 2, 3)), 10.0 * x[..., 0].mean(axis=(1, 2))], axis=1)


def _estimator(**kw):
    return LearnedEstimator(["brightness", "red"], (H, W), seed=1, **TINY, **kw)


def test_first_epoch_loss_is_the_mse_of_the_standardised_targets():
    """One full batch, so epoch 0's loss is that of the untrained network in training mode (batch statistics):
    ``mean(((y - (t - mean) / (std + 1e-6)))^2)`` over every entry, with ``x = image / 255``."""
    imgs, tgt = _data(6)
    est = _estimator()
    net = copy.deepcopy(est.network).train()
    with torch.no_grad():
        y = net(torch.as_tensor(imgs / 255.0, dtype=torch.float32).movedim(-1, -3)).double().numpy()
    mean, scale = tgt.mean(axis=0), tgt.std(axis=0) + 1e-6
    expected = np.mean((y - (tgt - mean) / scale) ** 2)
    history = est.fit(imgs, tgt, epochs=1, batch_size=64)
    assert history["train_loss"][0] == pytest.approx(expected, rel=1e-5)
    np.testing.assert_allclose(est.network.target_mean.numpy(), mean, rtol=1e-6)
    np.testing.assert_allclose(est.network.target_scale.numpy(), scale, rtol=1e-6)


def test_a_quantity_labelled_once_is_centred_on_that_label():
    """Standardisation uses the unmasked labels only: one label gives mean = that label (and scale 1e-6)."""
    imgs, tgt = _data(6)
    mask = np.ones_like(tgt, dtype=bool)
    mask[1:, 1] = False
    est = _estimator()
    est.fit(imgs, tgt, mask, epochs=1, batch_size=64)
    assert est.network.target_mean[1].item() == pytest.approx(tgt[0, 1], rel=1e-6)
    assert est.network.target_scale[1].item() == pytest.approx(1e-6, rel=1e-3)


def test_the_default_learning_rate_learns():
    """Full-batch Adam at the default rate: the training loss falls every epoch (a zero rate would repeat it)."""
    imgs, tgt = _data(16)
    history = _estimator().fit(imgs, tgt, epochs=4, batch_size=64)
    loss = history["train_loss"]
    assert all(b < a for a, b in zip(loss, loss[1:], strict=False)), loss


def test_uint8_images_and_the_same_images_in_floats_give_the_same_estimates():
    imgs, tgt = _data(6)
    est = _estimator()
    est.fit(imgs, tgt, epochs=1, batch_size=64)
    np.testing.assert_allclose(est.predict(imgs), est.predict(imgs / 255.0), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("size", [(0, 8), (8,), (8, 8, 8)])
def test_an_image_size_that_is_not_two_positive_entries_is_refused(size):
    with pytest.raises(ValueError, match=re.escape(f"image_size must be (H, W) with positive entries; got {size!r}")):
        LearnedEstimator(["x"], size, **TINY)


def test_images_of_the_wrong_size_are_refused_before_anything_else():
    """The size check comes first: an unfitted estimator names the bad shape, not its missing training."""
    est = _estimator()
    message = "images must have shape (N, H, W, 3) with (H, W) = (8, 8); got (2, 8, 9, 3)"
    for call in (lambda imgs: est.predict(imgs), lambda imgs: est.fit(imgs, np.zeros((2, 2)))):
        with pytest.raises(ObservationError, match=re.escape(message)):
            call(np.zeros((2, 8, 9, 3), np.uint8))


class _RunsCode:
    """Pickles as a call of ``os.getcwd`` (harmless here; a crafted file could call anything)."""

    def __reduce__(self):
        return os.getcwd, ()


def test_a_file_that_would_run_code_is_refused(tmp_path):
    path = tmp_path / "estimator.pt"
    torch.save({"format": "perception.LearnedEstimator/1", "config": _RunsCode()}, path)
    with pytest.raises(ValueError, match=re.escape(f"was refused: it holds the global {os.getcwd.__module__}.getcwd")):
        LearnedEstimator.load(path)


def test_a_leftover_batch_of_one_image_is_skipped():
    """On 2 x 2 images the one stride-2 layer leaves 1 x 1 feature maps, where batch norm in training needs two
    images; 3 images in batches of 2 leave one over, which is skipped: training runs and reports the loss of the
    batch of 2."""
    rng = np.random.default_rng(4)
    imgs = rng.integers(0, 256, size=(3, 2, 2, 3), dtype=np.uint8)
    est = LearnedEstimator(["x"], (2, 2), seed=0, channels=(2,), kernels=(3,), strides=(2,), grid=(1, 1), head=(),
                           dropout=0.0)
    history = est.fit(imgs, rng.normal(size=(3, 1)), epochs=2, batch_size=2)
    assert len(history["train_loss"]) == 2 and all(np.isfinite(v) and v > 0 for v in history["train_loss"])
