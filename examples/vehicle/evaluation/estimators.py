"""Estimators of the rows' inputs for :class:`~examples.vehicle.evaluation.vision.VisionController`.

Each is a :class:`perception.Estimator` with names :data:`ROW_INPUTS` read
from the controller's Observation (columns :data:`OBSERVED`):

- :class:`perception.GroundTruthEstimator` on the true columns (the paper's "ground-truth states" row);
- :func:`noisy` -- :class:`perception.NoisyEstimator` on the true columns, the error-level sweep;
- :class:`HeadEstimator` -- the end-to-end policy's own state head (the paper's setting);
- :class:`FilteredHead` -- the state head fused with the applied controls through the vehicle model
  (:class:`perception.FilteredEstimator` on the layer model with the obstacle's lateral offset as a static state);
- :class:`LearnedRows` -- the standalone CNN state estimator (:class:`perception.LearnedEstimator`) on the frames.
"""

from __future__ import annotations

import numpy as np

from examples.vehicle.constants import DT
from examples.vehicle.learn.estimator import PRESENT_THRESHOLD
from perception import Estimate, FilteredEstimator, NoisyEstimator, Observation
from perception.errors import ObservationError

__all__ = ["ROW_INPUTS", "OBSERVED", "HEAD_COLUMNS", "NOISE_UNIT", "HEAD_STD", "PROCESS_STD", "PRESENCE_SOURCES",
           "HeadEstimator", "FilteredHead", "LearnedRows", "noisy", "relative_model"]

ROW_INPUTS = ("d", "mu", "ds", "d_obs", "kappa", "present")   #: what the rows read from the estimator (m, rad, 1/m)
HEAD_COLUMNS = tuple(f"net_{n}" for n in ROW_INPUTS)    #: the policy state head's columns of the Observation
#: columns of the controller's Observation.state: truth, the policy's state head, odometry, previous control
OBSERVED = ROW_INPUTS + HEAD_COLUMNS + ("v", "delta", "a", "omega")
#: Noise of :func:`noisy` at level 1, per row input: the policy head's typical closed-loop error scale
#: (m, rad, m, m, 1/m; presence is never corrupted).
NOISE_UNIT = (0.2, 0.03, 2.0, 0.3, 0.002, 0.0)
#: RMS error of the previous (speed-holding) policy's head in closed loop (d, mu, ds, d_obs: m, rad, m, m),
#: measured on 50 episodes of the tuning seed 2000 (``ds``, ``d_obs`` while the obstacle is in view): the
#: filter's measurement std
HEAD_STD = (0.25, 0.035, 2.5, 0.3)
#: process noise of the filter per step for (s, d, mu, v, delta, d_obs) (m, m, rad, m/s, rad, m): the model is
#: driven by the estimated curvature, whose error moves mu and d; chosen on the tuning seed 2000
PROCESS_STD = (0.05, 0.02, 0.005, 0.01, 0.005, 0.01)
#: who may say an obstacle is near for :class:`LearnedRows`
PRESENCE_SOURCES = ("head", "estimator", "either")
ODOMETRY_STD = 1e-3             #: v (m/s) and delta (rad) are measured; a small std keeps the filter well posed


class _RowsEstimator:
    """What the estimators of the rows' inputs share: their names, :data:`ROW_INPUTS`, and the check that they
    are given a :class:`perception.Observation`."""

    @property
    def names(self) -> tuple[str, ...]:
        """The row inputs, :data:`ROW_INPUTS`."""
        return ROW_INPUTS

    @staticmethod
    def _checked(observation) -> Observation:
        if not isinstance(observation, Observation):
            raise ObservationError(f"observation must be a perception.Observation; got {type(observation).__name__}")
        return observation


class HeadEstimator(_RowsEstimator):
    """The policy's state head as an estimator: the ``net_*`` columns, renamed to the row inputs.

    Parameters
    ----------
    std : array_like, shape (6,), optional
        Standard deviation reported per row input (e.g. the head's calibrated error); None: unknown.
    """

    def __init__(self, std=None):
        self._std = None if std is None else np.asarray(std, dtype=float)

    def __repr__(self) -> str:
        return f"HeadEstimator(std={None if self._std is None else self._std.tolist()})"

    def reset(self) -> None:
        """Stateless: the head's recurrent state lives in the policy."""

    def __call__(self, observation: Observation) -> Estimate:
        """The head's columns -> :class:`perception.Estimate` (B, 6)."""
        self._checked(observation)
        return Estimate(ROW_INPUTS, observation.columns(HEAD_COLUMNS), std=self._std)


def noisy(level: float, seed: int = 0) -> NoisyEstimator:
    """True row inputs plus Gaussian noise of ``level`` x :data:`NOISE_UNIT` (seeded)."""
    return NoisyEstimator(ROW_INPUTS, std=float(level) * np.asarray(NOISE_UNIT), seed=seed)


def relative_model():
    """The layer model in the obstacle's frame plus its lateral offset: states ``(s, d, mu, v, delta, d_obs)``
    with ``s = s_ego - s_obs = -ds`` (m) and ``d_obs' = 0``; controls ``(a, omega)``; parameter ``kappa``."""
    import casadi as ca

    from examples.vehicle.model import layer_model
    from hocbf import ControlAffineSystem

    system = layer_model()
    d_obs = ca.SX.sym("d_obs")
    states = [system.x[i] for i in range(system.n_states)] + [d_obs]
    x_dot = ca.vertcat(system.x_dot, 0.0)
    return ControlAffineSystem.from_dynamics(states, [system.u[i] for i in range(system.n_controls)], x_dot,
                                             params=[system.theta[0]], name="vehicle_relative")


class FilteredHead(_RowsEstimator):
    """The policy's state head (or another estimator of the rows' inputs) fused with the applied controls and
    odometry by an EKF on :func:`relative_model`.

    ``d``, ``mu`` are measured every step, ``ds`` and ``d_obs`` while an obstacle is seen (a new one restarts
    them), ``v`` and ``delta`` by odometry; the curvature and presence pass through from the measurements.
    The reported ``std`` is the filter's posterior (``kappa``: 0.002 1/m, presence 0).

    Parameters
    ----------
    head_std : array_like, shape (4,)
        Measurement std of the measured ``d, mu, ds, d_obs`` (:data:`HEAD_STD` for the head).
    process_std : array_like, shape (6,)
        :data:`PROCESS_STD`.
    source : estimator of :data:`ROW_INPUTS`, optional
        Where the measurements come from (e.g. :class:`LearnedRows`, with its calibrated std as ``head_std``);
        default the head's ``net_*`` columns of the Observation.
    """

    _COLUMNS = ("z_s", "net_d", "net_mu", "v", "delta", "net_d_obs", "a", "omega", "net_kappa", "net_present")
    #: where a source's d, mu, d_obs, kappa, present go among the columns read (_COLUMNS[1:])
    _SOURCE_PLACES = list(map(_COLUMNS[1:].index, ("net_d", "net_mu", "net_d_obs", "net_kappa", "net_present")))

    def __init__(self, head_std=HEAD_STD, process_std=PROCESS_STD, source=None):
        self._source = source
        std = np.asarray(head_std, dtype=float)
        measured = {"s": "z_s", "d": "net_d", "mu": "net_mu", "v": "v", "delta": "delta", "d_obs": "net_d_obs"}
        self._ekf = FilteredEstimator(
            relative_model(), DT, measured, controls=["a", "omega"], process_std=process_std,
            measurement_std=[std[2], std[0], std[1], ODOMETRY_STD, ODOMETRY_STD, std[3]], params=["net_kappa"],
            available={"s": "net_present", "d_obs": "net_present"})

    def __repr__(self) -> str:
        return f"FilteredHead({self._ekf!r}, source={self._source!r})"

    def reset(self) -> None:
        """Forget the filter's posterior (and the source's state)."""
        self._ekf.reset()
        if self._source is not None:
            self._source.reset()

    def __call__(self, observation: Observation) -> Estimate:
        """Filter the measured row inputs; returns them (B, 6) with the posterior std."""
        self._checked(observation)
        cols = observation.columns(self._COLUMNS[1:])
        ds = observation.columns(["net_ds"])[:, 0]
        if self._source is not None:                # its d, mu, ds, d_obs, kappa, present in the head's places
            values = self._source(observation).values
            ds, cols = values[:, 2], cols.copy()
            cols[:, self._SOURCE_PLACES] = values[:, [0, 1, 3, 4, 5]]
        derived = Observation(state=np.column_stack([-ds, cols]), state_names=self._COLUMNS)
        est = self._ekf(derived)
        s, d, mu, _, _, d_obs = est.values.T
        kappa, present = cols[:, -2], cols[:, -1]
        values = np.column_stack([d, mu, -s, d_obs, kappa, present])
        sd = est.std
        std = np.column_stack([sd[:, 1], sd[:, 2], sd[:, 0], sd[:, 5], np.full_like(d, 0.002), np.zeros_like(d)])
        return Estimate(ROW_INPUTS, values, std=std)


class LearnedRows(_RowsEstimator):
    """The standalone CNN state estimator on the camera frames as the rows' estimator.

    ``d``, ``mu``, ``ds``, ``d_obs`` and their calibrated std come from a fitted
    :class:`perception.LearnedEstimator` (trained by ``python -m examples.vehicle train-estimator``) on the frames
    of the Observation. The curvature comes from the policy's head (``net_kappa``, std 0.002 1/m); whether an
    obstacle is near from the head (``net_present``: ``ds`` in the dataset's ``PRESENT_WINDOW``, from 10 m
    behind), from the CNN's own ``ds_mask`` output (``ds`` in ``MASK_WINDOW``, where it localises obstacles:
    from 5 m behind, when the ego has passed, to 40 m ahead; above
    :data:`~examples.vehicle.learn.estimator.PRESENT_THRESHOLD`, NaN counts as present), or from either (std 0).

    Parameters
    ----------
    estimator : perception.LearnedEstimator
        Fitted, with at least the names ``d``, ``mu``, ``ds``, ``d_obs`` (and ``ds_mask`` for ``presence``
        ``"estimator"`` or ``"either"``).
    presence : {"head", "estimator", "either"}
        Who says an obstacle is near: ``"either"`` counts it as present when the head or the CNN does. A
        missed obstacle parks the rows; a phantom one puts a disk where the CNN's ``ds``, ``d_obs`` say, which
        are trained only on frames with an obstacle (it may brake the ego or relax the QP).
    """

    _OWN = ("d", "mu", "ds", "d_obs")

    def __init__(self, estimator, presence: str = "head"):
        names = tuple(estimator.names)
        if presence not in PRESENCE_SOURCES:
            raise ValueError(f"presence must be one of {PRESENCE_SOURCES}, got {presence!r}")
        needed = self._OWN + (("ds_mask",) if presence != "head" else ())
        missing = [n for n in needed if n not in names]
        if missing:
            raise ValueError(f"the estimator must estimate {list(needed)}; it lacks {missing}")
        self._estimator = estimator
        self._presence = presence
        self._columns = [names.index(n) for n in self._OWN]
        self._present_column = names.index("ds_mask") if presence != "head" else None

    @property
    def calibrated_std(self) -> np.ndarray:
        """The CNN's calibrated std of ``d``, ``mu``, ``ds``, ``d_obs`` (4,) (its held-out RMS error)."""
        std = self._estimator.calibrated_std
        if std is None:
            raise ValueError("the estimator is not calibrated: run its calibrate() on held-out data first")
        return np.asarray(std, dtype=float)[self._columns]

    def __repr__(self) -> str:
        return f"LearnedRows({self._estimator!r}, presence={self._presence!r})"

    def reset(self) -> None:
        """Reset the CNN's recurrent state, if it has one."""
        self._estimator.reset()

    def __call__(self, observation: Observation) -> Estimate:
        """The CNN's estimates on ``observation.image`` (B, H, W, 3), the head's curvature and the presence."""
        self._checked(observation)
        est = self._estimator(Observation(image=observation.image))
        kappa, present = observation.columns(["net_kappa", "net_present"]).T
        if self._presence != "head":
            seen = ~(est.values[:, self._present_column] <= PRESENT_THRESHOLD)      # NaN: present
            present = seen | (present > 0.5) if self._presence == "either" else seen
        values = np.column_stack([est.values[:, self._columns], kappa, present.astype(float)])
        if est.std is None:
            return Estimate(ROW_INPUTS, values)
        B = len(values)
        return Estimate(ROW_INPUTS, values, std=np.column_stack([est.std[:, self._columns], np.full(B, 0.002),
                                                                 np.zeros(B)]))
