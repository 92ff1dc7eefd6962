"""Expert-action noise for the dataset (DART, Laskey et al. 2017): the expert's applied controls get an AR(1)
noise seeded per episode, its intended controls are recorded as the labels."""

from __future__ import annotations

import numpy as np

from examples.vehicle.data.config import NOISE_STREAM

__all__ = ["NOISE_CORRELATION", "NoisyExpert"]

NOISE_CORRELATION = 0.9              #: AR(1) coefficient of the expert-action noise per step (about 1 s)


class NoisyExpert:
    """The expert with AR(1) noise added to its applied controls; records the intended ones (``expert_u``)."""

    def __init__(self, expert, std, seed: int, episodes: np.ndarray):
        self._expert, self._std = expert, np.asarray(std, dtype=float)
        self._rngs = [np.random.default_rng([seed, int(e), NOISE_STREAM]) for e in episodes]
        self._noise = np.zeros((len(episodes), 2))
        self.name, self.status_names = expert.name, expert.status_names

    @property
    def system(self):
        return self._expert.system

    def reset(self, scenarios) -> None:
        self._expert.reset(scenarios)

    def __call__(self, x, ctx, active):
        out = self._expert(x, ctx, active)
        for e in active:
            eps = self._rngs[e].standard_normal(2)
            self._noise[e] = NOISE_CORRELATION * self._noise[e] + np.sqrt(1 - NOISE_CORRELATION**2) * eps
        return out._replace(u=out.u + self._noise[active] * self._std,
                            extras={**out.extras, "expert_u": out.u.copy()})
