"""A CNN that regresses named state quantities from camera images, with training and honest uncertainty.

torch is imported when a :class:`LearnedEstimator` is built or loaded, never at ``import perception``.
"""

from __future__ import annotations

import copy
import math
import os
import re
from collections.abc import Sequence

import numpy as np

from perception.base import Estimate, Observation, _finite, _names
from perception.errors import NotFittedError, ObservationError

__all__ = ["LearnedEstimator"]

_FORMAT = "perception.LearnedEstimator/1"
_MESSAGES = {   # errors of LearnedEstimator.load, each naming the file
    "not_file": "{path!r} is not an estimator file (missing or a directory); give the path of an estimator.pt",
    "unsafe": "{path!r} was refused: it holds {what}, which an estimator file never contains and which would run "
              "code if loaded; use only files written by LearnedEstimator.save",
    "unreadable": "{path!r} is not a readable torch.save file ({why}): it is truncated or corrupt; delete it and "
                  "train the estimator again",
    "format": "{path!r} is not a " + _FORMAT + " file (format {found!r})",
    "entries": "{path!r} has malformed entries ({why}); delete it and train the estimator again",
}


class LearnedEstimator:
    """Image -> state regressor (:class:`perception._cnn.ImageRegressor`) behind the :class:`Estimator` protocol.

    Parameters
    ----------
    names : sequence of str
        Regressed quantities (e.g. ``("d", "mu", "ds", "d_obs", "v", "delta")``), in SI units.
    image_size : (int, int)
        Image height and width ``(H, W)`` in pixels; observations must match.
    recurrent : bool
        Use an LSTM over time; then :meth:`fit` takes sequences and calls carry the state until :meth:`reset`.
    seed : int
        Seed of the weight initialisation (and the default training seed).
    device : str
        torch device.
    **network
        Passed to :class:`perception._cnn.ImageRegressor` (``channels``, ``kernels``, ``strides``, ``dropout``,
        ``grid``, ``hidden``, ``head``).

    Notes
    -----
    Estimating (calling it, :meth:`predict`, :meth:`validate`) before :meth:`fit` or :meth:`load` raises
    :class:`perception.NotFittedError`, so an untrained network never drives a controller by accident.
    Targets are standardised per output from the training data (kept as buffers in the network, saved with it).
    :meth:`calibrate` sets the per-output ``std`` reported in every :class:`Estimate` to the root-mean-square
    error on held-out data; before calibration ``std`` is ``None``.
    """

    def __init__(
        self,
        names: Sequence[str],
        image_size: tuple[int, int],
        *,
        recurrent: bool = False,
        seed: int = 0,
        device: str = "cpu",
        **network,
    ):
        import torch

        from perception._cnn import ImageRegressor

        self._names = _names("names", names)
        size = tuple(int(v) for v in image_size)
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"image_size must be (H, W) with positive entries; got {image_size!r}")
        unknown = set(network) - {"channels", "kernels", "strides", "grid", "dropout", "hidden", "head"}
        if unknown:
            raise TypeError(f"unknown network keyword(s) {sorted(unknown)!r}")
        self._config = {
            "names": list(self._names),
            "image_size": list(size),
            "recurrent": bool(recurrent),
            "seed": int(seed),
            "network": {k: (list(v) if isinstance(v, (tuple, list)) else v) for k, v in network.items()},
        }
        self._device = torch.device(device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self._net = ImageRegressor(len(self._names), recurrent=recurrent, **network).to(self._device)
        self._net.eval()
        self._fitted = False
        self._calibrated_std: np.ndarray | None = None
        self._state = None
        self._batch: int | None = None

    # ------------------------------------------------------------------ properties
    @property
    def names(self) -> tuple[str, ...]:
        """Estimated quantities, in column order."""
        return self._names

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)`` in pixels."""
        return tuple(self._config["image_size"])

    @property
    def recurrent(self) -> bool:
        """Whether the network carries an LSTM state over time."""
        return self._config["recurrent"]

    @property
    def network(self):
        """The underlying ``torch.nn.Module``."""
        return self._net

    @property
    def calibrated_std(self) -> np.ndarray | None:
        """Per-output standard deviation from :meth:`calibrate`, shape (k,), or ``None``."""
        return None if self._calibrated_std is None else self._calibrated_std.copy()

    def __repr__(self) -> str:
        return (
            f"LearnedEstimator(names={list(self._names)!r}, image_size={self.image_size}, "
            f"recurrent={self.recurrent}, fitted={self._fitted}, calibrated={self._calibrated_std is not None})"
        )

    # ------------------------------------------------------------------ protocol
    def reset(self) -> None:
        """Forget the recurrent state (new episodes)."""
        self._state = None
        self._batch = None

    def __call__(self, observation: Observation) -> Estimate:
        """Images ``(B, H, W, 3)`` -> :class:`Estimate` ``(B, k)``; recurrent state carried between calls."""
        import torch

        if not isinstance(observation, Observation):
            raise ObservationError(f"observation must be a perception.Observation; got {type(observation).__name__}")
        if observation.image is None:
            raise ObservationError("LearnedEstimator needs an image observation; got none")
        self._require_fitted()
        x = self._images("observation.image", observation.image, time=False)
        B = x.shape[0]
        if self.recurrent and self._batch is not None and self._batch != B:
            raise ObservationError(f"batch size changed from {self._batch} to {B} without reset(); call reset()")
        self._net.eval()
        with torch.no_grad():
            if self.recurrent:
                y, self._state = self._net(x[:, None], self._state)
                y = y[:, 0]
                self._batch = B
            else:
                y = self._net(x)
        values = self._denormalise(y).cpu().numpy()
        std = None if self._calibrated_std is None else self._calibrated_std
        return Estimate(self._names, values, std=std)

    # ------------------------------------------------------------------ offline use
    def predict(self, images, batch_size: int = 256) -> np.ndarray:
        """Images ``(N, H, W, 3)`` (or, recurrent, sequences ``(N, T, H, W, 3)``) -> ``(N, k)`` / ``(N, T, k)``.

        Parameters
        ----------
        images : ndarray, shape (N, H, W, 3) or, recurrent, (N, T, H, W, 3)
            uint8 RGB (or float in ``[0, 1]``) of the estimator's :attr:`image_size`.
        batch_size : int
            Images (or sequences) per forward pass (memory only; the result does not depend on it).

        Returns
        -------
        ndarray, shape (N, k) or (N, T, k)
            Estimates in column order :attr:`names` (SI units).

        Raises
        ------
        NotFittedError
            Before :meth:`fit` or :meth:`load`.
        """
        import torch

        imgs = self._check_images("images", images)
        self._require_fitted()
        out = []
        self._net.eval()
        with torch.no_grad():
            for i in range(0, imgs.shape[0], batch_size):
                y = self._forward(self._images("images", imgs[i : i + batch_size], time=self.recurrent))
                out.append(self._denormalise(y).cpu().numpy())
        return np.concatenate(out, axis=0)

    def fit(
        self,
        images,
        targets,
        mask=None,
        *,
        val: tuple | None = None,
        epochs: int = 10,
        batch_size: int = 64,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        seed: int | None = None,
        progress: bool = False,
    ) -> dict[str, list[float]]:
        """Train with Adam on the (masked) mean-squared error of the standardised targets.

        Parameters
        ----------
        images : ndarray, shape (N, H, W, 3) or, recurrent, (N, T, H, W, 3)
            uint8 RGB (or float in ``[0, 1]``).
        targets : ndarray, shape (N, k) or (N, T, k)
            Labels in column order :attr:`names` (SI units).
        mask : ndarray of bool, shape of ``targets``, optional
            ``False`` entries carry no loss (e.g. ``ds``, ``d_obs`` when no obstacle is near).
        val : (images, targets) or (images, targets, mask), optional
            Held-out data; when given, the weights of the epoch with the lowest validation loss are kept.
        epochs, batch_size, lr, weight_decay : number
            Optimiser settings (the reference uses Adam, lr 1e-3, batch 64).
        seed : int, optional
            Shuffling and dropout seed; default the constructor's seed.
        progress : bool
            Show a tqdm progress bar over epochs.

        Returns
        -------
        dict
            ``{"train_loss": [...], "val_loss": [...]}`` per epoch (standardised units).
        """
        import torch

        imgs, tgt, msk = self._dataset("", images, targets, mask)
        if val is not None:
            if not isinstance(val, (tuple, list)) or len(val) not in (2, 3):
                raise TypeError("val must be (images, targets) or (images, targets, mask)")
            val = self._dataset("val ", *val) if len(val) == 3 else self._dataset("val ", val[0], val[1], None)
        if epochs < 1 or batch_size < 1:
            raise ValueError(f"epochs and batch_size must be >= 1; got {epochs}, {batch_size}")
        if not self._fitted:
            m = np.where(msk, tgt, 0.0).reshape(-1, len(self._names))
            w = msk.reshape(-1, len(self._names))
            n = np.maximum(w.sum(0), 1)
            mean = m.sum(0) / n
            var = (np.where(w, tgt.reshape(-1, len(self._names)) - mean, 0.0) ** 2).sum(0) / n
            self._net.target_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            self._net.target_scale.copy_(torch.as_tensor(np.sqrt(var) + 1e-6, dtype=torch.float32))
        seed = self._config["seed"] if seed is None else int(seed)
        rng = np.random.default_rng(seed)
        opt = torch.optim.Adam(self._net.parameters(), lr=lr, weight_decay=weight_decay)
        history: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
        best = (math.inf, None)
        epochs_iter = range(epochs)
        if progress:
            from tqdm import tqdm

            epochs_iter = tqdm(epochs_iter, desc="fit", unit="epoch")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for _ in epochs_iter:
                self._net.train()
                order = rng.permutation(imgs.shape[0])
                total, count = 0.0, 0
                for i in range(0, order.size, batch_size):
                    idx = order[i : i + batch_size]
                    if idx.size < 2 and order.size >= 2:
                        continue  # batch-norm needs two samples
                    loss = self._loss(imgs[idx], tgt[idx], msk[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * idx.size
                    count += idx.size
                history["train_loss"].append(total / max(count, 1))
                if val is not None:
                    vloss = self._eval_loss(*val, batch_size=max(batch_size, 256))
                    history["val_loss"].append(vloss)
                    if vloss < best[0]:
                        best = (vloss, copy.deepcopy(self._net.state_dict()))
        if best[1] is not None:
            self._net.load_state_dict(best[1])
        self._net.eval()
        self._fitted = True
        self._calibrated_std = None  # weights changed: the old calibration no longer holds
        return history

    def validate(self, images, targets, mask=None, batch_size: int = 256) -> dict[str, dict[str, float]]:
        """Errors on held-out data, per name, in SI units.

        Parameters
        ----------
        images : ndarray, shape (N, H, W, 3) or, recurrent, (N, T, H, W, 3)
            uint8 RGB (or float in ``[0, 1]``) of the estimator's :attr:`image_size`.
        targets : ndarray, shape (N, k) or (N, T, k)
            True values in column order :attr:`names` (SI units).
        mask : ndarray of bool, shape of ``targets``, optional
            ``False`` entries are left out of the errors (default: every entry counts).
        batch_size : int
            Images per forward pass (memory only; the result does not depend on it).

        Returns
        -------
        dict
            ``{"mae": {name: float}, "rmse": {...}, "bias": {...}, "count": {name: int}}``.
        """
        imgs, tgt, msk = self._dataset("", images, targets, mask)
        err = self.predict(imgs, batch_size=batch_size) - tgt
        err = err.reshape(-1, len(self._names))
        w = msk.reshape(-1, len(self._names))
        out: dict[str, dict] = {"mae": {}, "rmse": {}, "bias": {}, "count": {}}
        for j, name in enumerate(self._names):
            e = err[w[:, j], j]
            out["count"][name] = int(e.size)
            out["mae"][name] = float(np.mean(np.abs(e))) if e.size else math.nan
            out["rmse"][name] = float(np.sqrt(np.mean(e * e))) if e.size else math.nan
            out["bias"][name] = float(np.mean(e)) if e.size else math.nan
        return out

    def calibrate(self, images, targets, mask=None, batch_size: int = 256) -> np.ndarray:
        """Set the reported ``std`` per output to the RMS error on held-out data; returns it, shape (k,).

        Parameters
        ----------
        images : ndarray, shape (N, H, W, 3) or, recurrent, (N, T, H, W, 3)
            uint8 RGB (or float in ``[0, 1]``) of the estimator's :attr:`image_size`.
        targets : ndarray, shape (N, k) or (N, T, k)
            True values in column order :attr:`names` (SI units).
        mask : ndarray of bool, shape of ``targets``, optional
            ``False`` entries are left out of the errors (default: every entry counts).
        batch_size : int
            Images per forward pass (memory only; the result does not depend on it).

        Returns
        -------
        ndarray, shape (k,)
            The new per-output ``std`` (SI units), in column order :attr:`names`.

        Raises
        ------
        ValueError
            If some output has no unmasked sample (its RMS error is undefined).
        """
        rmse = self.validate(images, targets, mask, batch_size)["rmse"]
        std = np.array([rmse[n] for n in self._names])
        if not np.all(np.isfinite(std)):
            missing = [n for n in self._names if not np.isfinite(rmse[n])]
            raise ValueError(f"calibration data has no unmasked samples for {missing!r}")
        self._calibrated_std = std
        return std.copy()

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> None:
        """Write config, weights, normalisation and calibration to ``path`` (atomically).

        Parameters
        ----------
        path : str or os.PathLike
            The file to write (conventionally ``estimator.pt``); an existing file is replaced in one step.
        """
        import torch

        payload = {
            "format": _FORMAT,
            "config": self._config,
            "state_dict": self._net.state_dict(),
            "fitted": self._fitted,
            "calibrated_std": None if self._calibrated_std is None else self._calibrated_std.tolist(),
        }
        path = os.fspath(path)
        tmp = f"{path}.tmp{os.getpid()}"
        torch.save(payload, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str = "cpu") -> LearnedEstimator:
        """Read an estimator written by :meth:`save`; never runs code from the file.

        ``torch.load(weights_only=True)`` rebuilds tensors, containers and numbers only. A missing file, a
        directory, truncated or crafted bytes, another format or malformed entries raise ``ValueError`` naming
        ``path``.

        Parameters
        ----------
        path : str or os.PathLike
            A file written by :meth:`save`.
        device : str
            torch device to load the weights onto.

        Returns
        -------
        LearnedEstimator
            Fitted (and calibrated) as it was saved.
        """
        import pickle

        import torch

        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ValueError(_MESSAGES["not_file"].format(path=path))
        try:
            payload = torch.load(path, map_location=device, weights_only=True)
        except (pickle.UnpicklingError, OSError, EOFError, RuntimeError, ValueError, TypeError, KeyError,
                IndexError) as exc:
            refused = re.search(r"GLOBAL (\S+)", str(exc)) if isinstance(exc, pickle.UnpicklingError) else None
            if refused:                             # the restricted unpickler stopped an import of code
                raise ValueError(_MESSAGES["unsafe"].format(path=path, what=f"the global {refused.group(1)}")) from None
            detail = ("bytes that are not a pickle of tensors and plain values"
                      if isinstance(exc, pickle.UnpicklingError) else (str(exc).splitlines() or ["no data"])[0])
            raise ValueError(_MESSAGES["unreadable"].format(path=path, why=f"{type(exc).__name__}: {detail}")) from None
        if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
            found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
            raise ValueError(_MESSAGES["format"].format(path=path, found=found))
        try:
            cfg = payload["config"]
            est = cls(
                cfg["names"],
                tuple(cfg["image_size"]),
                recurrent=cfg["recurrent"],
                seed=cfg["seed"],
                device=device,
                **cfg["network"],
            )
            est._net.load_state_dict(payload["state_dict"])
            fitted, std = bool(payload["fitted"]), payload["calibrated_std"]
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            why = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
            raise ValueError(_MESSAGES["entries"].format(path=path, why=why)) from None
        est._net.eval()
        est._fitted = fitted
        if std is not None:
            est._calibrated_std = np.asarray(std, dtype=float)
        return est

    # ------------------------------------------------------------------ private
    def _require_fitted(self) -> None:
        if not self._fitted:
            raise NotFittedError("this LearnedEstimator has not been trained: call fit() or load() first")

    def _forward(self, x):
        return self._net(x)[0] if self.recurrent else self._net(x)

    def _denormalise(self, y):
        return (y * self._net.target_scale + self._net.target_mean).double()

    def _loss(self, imgs, tgt, msk):
        import torch

        y = self._forward(self._images("images", imgs, time=self.recurrent))
        t = torch.as_tensor(tgt, dtype=torch.float32, device=self._device)
        m = torch.as_tensor(msk, dtype=torch.float32, device=self._device)
        z = (t - self._net.target_mean) / self._net.target_scale
        return (m * (y - z) ** 2).sum() / m.sum().clamp_min(1.0)

    def _eval_loss(self, imgs, tgt, msk, batch_size: int) -> float:
        import torch

        self._net.eval()
        total, weight = 0.0, 0.0
        with torch.no_grad():
            for i in range(0, imgs.shape[0], batch_size):
                sl = slice(i, i + batch_size)
                w = float(msk[sl].sum())
                total += float(self._loss(imgs[sl], tgt[sl], msk[sl])) * w
                weight += w
        return total / max(weight, 1.0)

    def _check_images(self, arg: str, images) -> np.ndarray:
        imgs = np.asarray(images)
        H, W = self.image_size
        lead = 2 if self.recurrent else 1
        expected = "(N, T, H, W, 3)" if self.recurrent else "(N, H, W, 3)"
        if imgs.ndim != lead + 3 or imgs.shape[-3:] != (H, W, 3):
            raise ObservationError(f"{arg} must have shape {expected} with (H, W) = {(H, W)}; got {imgs.shape}")
        if imgs.dtype != np.uint8:
            if not np.issubdtype(imgs.dtype, np.floating):
                raise ObservationError(f"{arg} must be uint8 or floating in [0, 1]; got dtype {imgs.dtype}")
            _finite(arg, imgs)
        return imgs

    def _images(self, arg: str, images: np.ndarray, *, time: bool):
        """Validated ``(..., H, W, 3)`` images -> float tensor ``(..., 3, H, W)`` in ``[0, 1]``."""
        import torch

        imgs = np.asarray(images)
        H, W = self.image_size
        if imgs.shape[-3:] != (H, W, 3) or imgs.ndim != (5 if time else 4):
            expected = "(B, T, H, W, 3)" if time else "(B, H, W, 3)"
            raise ObservationError(f"{arg} must have shape {expected} with (H, W) = {(H, W)}; got {imgs.shape}")
        if imgs.dtype == np.uint8:
            x = torch.from_numpy(np.ascontiguousarray(imgs)).to(self._device, torch.float32) / 255.0
        elif np.issubdtype(imgs.dtype, np.floating):
            _finite(arg, imgs)
            x = torch.as_tensor(imgs, dtype=torch.float32, device=self._device)
        else:
            raise ObservationError(f"{arg} must be uint8 or floating in [0, 1]; got dtype {imgs.dtype}")
        return x.movedim(-1, -3)

    def _dataset(self, prefix: str, images, targets, mask):
        imgs = self._check_images(f"{prefix}images", images)
        tgt = np.asarray(targets, dtype=float)
        if tgt.shape != imgs.shape[: imgs.ndim - 3] + (len(self._names),):
            raise ValueError(
                f"{prefix}targets must have shape {imgs.shape[: imgs.ndim - 3] + (len(self._names),)}; got {tgt.shape}"
            )
        msk = np.ones(tgt.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if msk.shape != tgt.shape:
            raise ValueError(f"{prefix}mask must have the shape of targets {tgt.shape}; got {msk.shape}")
        if not np.all(np.isfinite(tgt[msk])):
            raise ValueError(f"{prefix}targets contain NaN or infinity where mask is True")
        return imgs, np.where(msk, tgt, 0.0), msk
