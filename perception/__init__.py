"""Pluggable state estimators behind one protocol: ground truth, noisy, and learned from images.

``import perception`` needs only NumPy; :class:`LearnedEstimator` needs torch and is imported at its first use
(``perception.LearnedEstimator`` or ``from perception import LearnedEstimator``), which without torch raises
:class:`hocbf.errors.MissingExtraError` naming ``pip install "hocbf[torch]"``.

Example
-------
>>> import numpy as np
>>> from perception import NoisyEstimator, Observation
>>> est = NoisyEstimator(["d", "mu"], std=[0.1, 0.02], seed=0)
>>> obs = Observation(state=np.zeros((4, 2)), state_names=("d", "mu"))
>>> est(obs).values.shape
(4, 2)
"""

from typing import TYPE_CHECKING

from perception.base import Estimate, Estimator, Observation
from perception.conformal import (
    ConformalBound,
    CoverageAudit,
    audit,
    audit_episodes,
    calibrate,
    calibrate_episodes,
    wilson_interval,
)
from perception.errors import CalibrationError, NotFittedError, ObservationError, PerceptionError
from perception.filtered import FilteredEstimator
from perception.ground_truth import GroundTruthEstimator
from perception.noisy import NoisyEstimator

if TYPE_CHECKING:
    from perception.learned import LearnedEstimator

__all__ = [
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
]


def __getattr__(name: str):
    """``LearnedEstimator`` on first use, after checking that torch is installed."""
    if name == "LearnedEstimator":
        from hocbf._extras import require

        require("torch", feature="perception.LearnedEstimator")
        from perception.learned import LearnedEstimator

        globals()["LearnedEstimator"] = LearnedEstimator     # later uses skip this function
        return LearnedEstimator
    raise AttributeError(f"module 'perception' has no attribute {name!r}")
