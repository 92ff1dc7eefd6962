"""The ideal estimator: returns the privileged true state (the paper's "ground-truth states" row)."""

from __future__ import annotations

from collections.abc import Sequence

from perception.base import Estimate, Observation, _names
from perception.errors import ObservationError

__all__ = ["GroundTruthEstimator"]


class GroundTruthEstimator:
    """Pass the true state through, selecting and ordering the columns ``names``.

    Parameters
    ----------
    names : sequence of str
        Quantities to return, looked up by name in ``Observation.state_names``.

    Examples
    --------
    >>> import numpy as np
    >>> est = GroundTruthEstimator(["mu", "d"])
    >>> est(Observation(state=np.array([[0.5, 0.1]]), state_names=("d", "mu"))).values
    array([[0.1, 0.5]])
    """

    def __init__(self, names: Sequence[str]):
        self._names = _names("names", names)

    @property
    def names(self) -> tuple[str, ...]:
        """Estimated quantities, in column order."""
        return self._names

    def __repr__(self) -> str:
        return f"GroundTruthEstimator(names={list(self._names)!r})"

    def reset(self) -> None:
        """Nothing to reset (stateless)."""

    def __call__(self, observation: Observation) -> Estimate:
        """True state columns -> :class:`Estimate` with zero ``std``; shapes (B, k)."""
        if not isinstance(observation, Observation):
            raise ObservationError(f"observation must be a perception.Observation; got {type(observation).__name__}")
        values = observation.columns(self._names)
        return Estimate(self._names, values, std=0.0)
