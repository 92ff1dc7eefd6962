"""Pluggable state estimators behind one protocol: ground truth, noisy, and learned from images.

``import perception`` needs only NumPy; :class:`LearnedEstimator` imports torch when it is constructed.

Example
-------
>>> import numpy as np
>>> from perception import NoisyEstimator, Observation
>>> est = NoisyEstimator(["d", "mu"], std=[0.1, 0.02], seed=0)
>>> obs = Observation(state=np.zeros((4, 2)), state_names=("d", "mu"))
>>> est(obs).values.shape
(4, 2)
"""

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
from perception.ground_truth import GroundTruthEstimator
from perception.learned import LearnedEstimator
from perception.noisy import NoisyEstimator

__all__ = [
    "Estimate",
    "Estimator",
    "Observation",
    "GroundTruthEstimator",
    "NoisyEstimator",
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
