"""The true state corrupted by seeded Gaussian noise, bias and dropped frames.

Used to study how estimation error drives the crash rate (the paper's crash rate vs. state-error figure).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from perception.base import Estimate, Observation, _names
from perception.errors import ObservationError

__all__ = ["NoisyEstimator"]


def _per_name(arg: str, value, k: int, *, nonneg: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    try:
        arr = np.array(np.broadcast_to(arr, (k,)))
    except ValueError:
        raise ValueError(f"{arg} must be a scalar or have one entry per name ({k}); got shape {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{arg} must be finite")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{arg} must be >= 0; got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


class NoisyEstimator:
    """``estimate = true + bias + std * N(0, 1)``, with frames dropped at random (the last estimate is held).

    Parameters
    ----------
    names : sequence of str
        Quantities to estimate, looked up in ``Observation.state_names``.
    std : float or array_like, shape (k,)
        Noise standard deviation per name (units of the quantity).
    bias : float or array_like, shape (k,)
        Constant offset per name.
    drop_prob : float
        Probability in ``[0, 1)`` that an episode's frame is dropped at a step; then that episode's previous
        estimate is returned (``fresh`` is ``False``). The first frame after :meth:`reset` is never dropped.
    seed : int or None
        Seed of the noise; :meth:`reset` restarts the same sequence, so runs are reproducible.

    Notes
    -----
    The reported ``std`` is the noise ``std`` (the bias is not included: an honest estimator cannot know it).
    The batch size is fixed between resets, since dropped frames hold per-episode estimates.
    """

    def __init__(self, names: Sequence[str], std=0.0, bias=0.0, drop_prob: float = 0.0, seed: int | None = None):
        self._names = _names("names", names)
        k = len(self._names)
        self._std = _per_name("std", std, k, nonneg=True)
        self._bias = _per_name("bias", bias, k, nonneg=False)
        if not 0.0 <= drop_prob < 1.0:
            raise ValueError(f"drop_prob must be in [0, 1); got {drop_prob}")
        self._drop = float(drop_prob)
        self._seed = seed
        self.reset()

    @property
    def names(self) -> tuple[str, ...]:
        """Estimated quantities, in column order."""
        return self._names

    @property
    def std(self) -> np.ndarray:
        """Noise standard deviation per name, shape (k,)."""
        return self._std

    @property
    def bias(self) -> np.ndarray:
        """Bias per name, shape (k,)."""
        return self._bias

    @property
    def drop_prob(self) -> float:
        """Probability of a dropped frame per episode and step."""
        return self._drop

    def __repr__(self) -> str:
        return (
            f"NoisyEstimator(names={list(self._names)!r}, std={self._std.tolist()}, "
            f"bias={self._bias.tolist()}, drop_prob={self._drop}, seed={self._seed})"
        )

    def reset(self) -> None:
        """Restart the seeded noise and forget held estimates."""
        self._rng = np.random.default_rng(self._seed)
        self._last: np.ndarray | None = None

    def __call__(self, observation: Observation) -> Estimate:
        """Noisy true state -> :class:`Estimate`; shapes (B, k)."""
        if not isinstance(observation, Observation):
            raise ObservationError(f"observation must be a perception.Observation; got {type(observation).__name__}")
        true = observation.columns(self._names)
        B = true.shape[0]
        if self._last is not None and self._last.shape[0] != B:
            raise ObservationError(
                f"batch size changed from {self._last.shape[0]} to {B} without reset(); call reset() first"
            )
        noise = self._rng.standard_normal(true.shape)
        u = self._rng.random(B)
        values = true + self._bias + self._std * noise
        fresh = np.ones(B, dtype=bool)
        if self._last is not None and self._drop > 0.0:
            fresh = u >= self._drop
            values = np.where(fresh[:, None], values, self._last)
        self._last = values
        return Estimate(self._names, values, std=self._std, fresh=fresh)
