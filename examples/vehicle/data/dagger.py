"""Learner-driven data (DAgger, Ross, Gordon and Bagnell 2011): a deployed vision policy drives, the expert labels.

Imitation data from the expert alone shows only the states the expert visits. The deployed policy (its dCBF QP
included) visits others: behind an obstacle after the filter has braked, slow, near the lane edge. Here the
learner's control is applied (with probability ``1 - beta`` per step; the expert's otherwise) while the expert
still solves its NMPC at every visited state, and its intended control is recorded as the label (``expert_u``,
as :class:`~examples.vehicle.data.dart.NoisyExpert` records it). The learner drives the layer model
(acceleration, steering rate); its command is applied to the expert's third-order model as the jerk and steering
acceleration that reach it in one step.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from examples.vehicle.constants import DT
from examples.vehicle.data.config import DRIVER_STREAM

__all__ = ["LearnerDriven", "checkpoint_digest", "learner"]


def checkpoint_digest(path: str | Path) -> str:
    """SHA-256 of a policy checkpoint file (hex): the dataset key names the learner by its content."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def learner(checkpoint: str | Path, digest: str, variant: str, lane_margin: float):
    """The deployed controller of evaluation ``variant`` on ``checkpoint``, after checking that the file is the one
    the dataset was configured with (``digest``, :func:`checkpoint_digest`)."""
    from examples.vehicle.evaluation.evaluate import make_controller

    found = checkpoint_digest(checkpoint)
    if found != digest:
        raise ValueError(f"the driver checkpoint {checkpoint} has SHA-256 {found[:16]}..., the dataset was configured "
                         f"with {digest[:16]}...: it changed since; start a new dataset directory")
    return make_controller(variant, checkpoint, lane_margin)


class LearnerDriven:
    """The expert's controller with the learner's controls applied; the expert's intended ones recorded.

    Parameters
    ----------
    expert : Controller
        The NMPC expert (third-order model: jerk, steering acceleration).
    learned : Controller
        A deployed controller on the layer model (acceleration, steering rate), e.g. a
        :class:`~examples.vehicle.evaluation.vision.VisionController`.
    beta : float
        Probability per step that the expert's control is applied instead (DAgger's mixing), in [0, 1].
    seed : int
        Dataset seed; episode ``e`` draws its mixing from ``default_rng([seed, e, DRIVER_STREAM])``.
    episodes : ndarray of int
        Episode indices of the batch.
    """

    def __init__(self, expert, learned, beta: float, seed: int, episodes: np.ndarray):
        self._expert, self._learned, self._beta = expert, learned, float(beta)
        self._rngs = [np.random.default_rng([seed, int(e), DRIVER_STREAM]) for e in episodes]
        self.name, self.status_names = expert.name, expert.status_names

    @property
    def system(self):
        return self._expert.system

    def reset(self, scenarios) -> None:
        self._expert.reset(scenarios)
        self._learned.reset(scenarios)

    def __call__(self, x, ctx, active):
        label = self._expert(x, ctx, active)
        command = np.asarray(self._learned(x, ctx, active).u, dtype=float)     # (a, omega) of the layer model
        applied = (command - x[:, 5:7]) / DT                                   # jerk, steering acceleration
        expert_steps = np.array([self._rngs[e].random() < self._beta for e in active], dtype=bool)
        u = np.where(expert_steps[:, None], label.u, applied)
        return label._replace(u=u, extras={**label.extras, "expert_u": label.u.copy()})
