"""Estimators of the rows' inputs for :class:`~examples.vehicle.evaluation.vision.VisionController`.

Each is a :class:`perception.Estimator` with names :data:`~examples.vehicle.evaluation.vision.ROW_INPUTS` read
from the controller's Observation (columns :data:`~examples.vehicle.evaluation.vision.OBSERVED`):

- :class:`perception.GroundTruthEstimator` on the true columns (the paper's "ground-truth states" row);
- :func:`noisy` -- :class:`perception.NoisyEstimator` on the true columns, the error-level sweep;
- :class:`HeadEstimator` -- the end-to-end policy's own state head (the paper's setting);
- :func:`filtered_head` -- the state head fused with the applied controls through the vehicle model
  (:class:`perception.FilteredEstimator`).
"""

from __future__ import annotations

import numpy as np

from examples.vehicle.evaluation.vision import ROW_INPUTS
from perception import Estimate, NoisyEstimator, Observation
from perception.errors import ObservationError

__all__ = ["HEAD_COLUMNS", "NOISE_UNIT", "HeadEstimator", "noisy"]

HEAD_COLUMNS = tuple(f"net_{n}" for n in ROW_INPUTS)    #: the policy state head's columns of the Observation
#: Noise of :func:`noisy` at level 1, per row input: the policy head's typical closed-loop error scale
#: (m, rad, m, m, 1/m; presence is never corrupted).
NOISE_UNIT = (0.2, 0.03, 2.0, 0.3, 0.002, 0.0)


class HeadEstimator:
    """The policy's state head as an estimator: the ``net_*`` columns, renamed to the row inputs.

    Parameters
    ----------
    std : array_like, shape (6,), optional
        Standard deviation reported per row input (e.g. the head's calibrated error); None: unknown.
    """

    def __init__(self, std=None):
        self._std = None if std is None else np.asarray(std, dtype=float)

    @property
    def names(self) -> tuple[str, ...]:
        """The row inputs, :data:`~examples.vehicle.evaluation.vision.ROW_INPUTS`."""
        return ROW_INPUTS

    def __repr__(self) -> str:
        return f"HeadEstimator(std={None if self._std is None else self._std.tolist()})"

    def reset(self) -> None:
        """Stateless: the head's recurrent state lives in the policy."""

    def __call__(self, observation: Observation) -> Estimate:
        """The head's columns -> :class:`perception.Estimate` (B, 6)."""
        if not isinstance(observation, Observation):
            raise ObservationError(f"observation must be a perception.Observation; got {type(observation).__name__}")
        return Estimate(ROW_INPUTS, observation.columns(HEAD_COLUMNS), std=self._std)


def noisy(level: float, seed: int = 0) -> NoisyEstimator:
    """True row inputs plus Gaussian noise of ``level`` x :data:`NOISE_UNIT` (seeded)."""
    return NoisyEstimator(ROW_INPUTS, std=float(level) * np.asarray(NOISE_UNIT), seed=seed)
