"""Error models of a state estimate ``x_hat = x + e``: a box, a Gaussian, a calibrated (conformal) box.

An error model says where the true state ``x`` lies given the estimate ``x_hat``; the measurement-robust rows
of :mod:`hocbf.robust` turn it into rows whose satisfaction at ``x_hat`` implies the nominal rows at the true
state (for every state of a box, or with a stated probability for a Gaussian).

* :class:`BoxError`: ``|x_i - x_hat_i| <= eps_i`` for every state ``i``. ``coverage`` is the probability that
  the box holds: 1 for a hard bound (bounded noise), ``1 - alpha`` for a conformal bound
  (:mod:`perception.conformal` calibrates ``eps_i = q sigma_i``).
* :class:`GaussianError`: ``x - x_hat ~ N(0, cov)`` given the estimate (a Gaussian posterior, e.g. a Kalman
  filter's) and a confidence level ``1 - delta``.

Both are immutable, validate on construction (NaN, negative bounds, a covariance that is not symmetric positive
semidefinite, a level outside (0, 1) raise clear errors) and accept one set of parameters for all estimates,
shape (n,) / (n, n), or one per estimate, shape (B, n) / (B, n, n). ``from_estimate`` reads a
:class:`perception.Estimate` (any object with ``names``, ``values``, ``std`` and ``cov``), whose columns are
matched to the system's states by name.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from statistics import NormalDist

import numpy as np

from hocbf.errors import NameMismatchError, NonFiniteInputError, ShapeError, UncertaintyError

__all__ = ["BoxError", "GaussianError", "ErrorModel", "estimate_states", "MESSAGES"]

#: relative tolerance of the symmetry and positive-semidefiniteness checks of a covariance
PSD_TOL = 1e-10

MESSAGES = {
    "eps_shape": "eps must have shape (n,) or (B, n) (one bound per state), got shape {shape}",
    "eps_nan": "eps contains NaN or inf at entries {where}; a box bound must be a finite number >= 0",
    "eps_negative": "eps must be >= 0 (a half-width of the error box), got {value} at entry {where}",
    "coverage": "coverage must be a number in (0, 1] (the probability that the box holds), got {got!r}",
    "cov_shape": "cov must have shape (n, n) or (B, n, n) (square), got shape {shape}",
    "cov_nan": "cov contains NaN or inf; a covariance must be finite",
    "cov_symmetric": "cov must be symmetric: |cov - cov^T| reaches {asym:.3g} (relative to max |cov| = {scale:.3g})",
    "cov_psd": (
        "cov must be positive semidefinite: its smallest eigenvalue is {eig:.3g} (largest {top:.3g}); "
        "a variance cannot be negative"
    ),
    "confidence": "confidence must be a number strictly between 0 and 1 (the level 1 - delta), got {got!r}",
    "size": "the error model has {got} states but the system has {expected} ({names}); give one entry per state",
    "batch": "the error model has {got} sets of parameters but there are {expected} estimates; give 1 or {expected}",
    "estimate_type": "estimate must have names, values, std and cov (a perception.Estimate), got {got}",
    "estimate_names": (
        "the estimate has no column(s) {missing} of the system's states {names}; estimate every state (a state "
        "known exactly gets std 0)"
    ),
    "estimate_std": "the estimate has no std (uncertainty); pass an error model with explicit bounds instead",
    "scale": "scale must be a finite number >= 0 (eps = scale * std), got {got!r}",
}


def _level(value, key: str, upper_closed: bool) -> float:
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and 0.0 < value and (value <= 1.0 if upper_closed else value < 1.0)
    if not ok:
        raise UncertaintyError(MESSAGES[key].format(got=value))
    return float(value)


class ErrorModel:
    """Base of the error models: the number of states, the batch of parameters, and the size checks."""

    _n: int
    _batch: int | None

    @property
    def n_states(self) -> int:
        """``n``, the number of states the model describes."""
        return self._n

    @property
    def batch_size(self) -> int | None:
        """``B`` when the model holds one set of parameters per estimate, else None (one for all)."""
        return self._batch

    def check(self, n_states: int, batch: int, state_names: Sequence[str] = ()) -> None:
        """Raise :class:`~hocbf.errors.ShapeError` unless the model fits ``n_states`` states and ``batch`` estimates.

        Parameters
        ----------
        n_states : int
            States of the system.
        batch : int
            Number of estimates ``B``.
        state_names : sequence of str, optional
            Named in the message.
        """
        if self._n != n_states:
            raise ShapeError(MESSAGES["size"].format(got=self._n, expected=n_states, names=list(state_names)))
        if self._batch not in (None, 1, batch):
            raise ShapeError(MESSAGES["batch"].format(got=self._batch, expected=batch))


class BoxError(ErrorModel):
    """The true state lies in the box ``|x_i - x_hat_i| <= eps_i`` (with probability ``coverage``).

    Parameters
    ----------
    eps : array_like, shape (n,) or (B, n)
        Half-widths of the box (units of each state), finite and ``>= 0``; 0 marks a state known exactly.
    coverage : float
        Probability that the box contains the true state, in (0, 1]: 1 for a hard bound, ``1 - alpha`` for a
        conformal bound. The rows built on the box hold at the true state with (at least) this probability.

    Raises
    ------
    ShapeError
        ``eps`` is not (n,) or (B, n).
    NonFiniteInputError
        ``eps`` holds NaN or inf.
    UncertaintyError
        A negative bound, or ``coverage`` outside (0, 1].

    Examples
    --------
    >>> box = BoxError([0.1, 0.0, 0.05])
    >>> box.eps.tolist(), box.coverage
    ([0.1, 0.0, 0.05], 1.0)
    """

    def __init__(self, eps, coverage: float = 1.0):
        eps = np.array(eps, dtype=float)
        if eps.ndim not in (1, 2) or eps.shape[-1] == 0:
            raise ShapeError(MESSAGES["eps_shape"].format(shape=eps.shape))
        bad = ~np.isfinite(eps)
        if bad.any():
            raise NonFiniteInputError(MESSAGES["eps_nan"].format(where=np.argwhere(bad)[:5].tolist()))
        if (eps < 0).any():
            where = np.argwhere(eps < 0)[0].tolist()
            raise UncertaintyError(MESSAGES["eps_negative"].format(value=float(eps[tuple(where)]), where=where))
        eps.flags.writeable = False
        self._eps, self._n = eps, eps.shape[-1]
        self._batch = eps.shape[0] if eps.ndim == 2 else None
        self._coverage = _level(coverage, "coverage", upper_closed=True)

    @classmethod
    def from_estimate(cls, estimate, state_names: Sequence[str], scale: float = 1.0,
                      coverage: float = 1.0) -> BoxError:
        """The box ``eps_i = scale * std_i`` of an estimate, in the order of ``state_names``.

        Parameters
        ----------
        estimate : perception.Estimate
            Needs ``names`` and ``std`` (B, k) naming every state.
        state_names : sequence of str
            The system's states (``system.state_names``).
        scale : float
            Multiple of the standard deviation: a conformal quantile ``q`` (then ``coverage = 1 - alpha``), or
            a bound of the noise in units of its std.
        coverage : float
            Probability that the box holds (see the class).

        Returns
        -------
        BoxError
            ``eps`` of shape (B, n).
        """
        if not (isinstance(scale, (int, float, np.floating)) and math.isfinite(scale) and scale >= 0):
            raise UncertaintyError(MESSAGES["scale"].format(got=scale))
        std = _columns(estimate, state_names, "std")
        return cls(float(scale) * std, coverage=coverage)

    @property
    def eps(self) -> np.ndarray:
        """Half-widths, shape (n,) or (B, n) (read-only)."""
        return self._eps

    @property
    def coverage(self) -> float:
        """Probability that the box contains the true state."""
        return self._coverage

    def resolve(self, batch: int) -> np.ndarray:
        """Half-widths for ``batch`` estimates, shape (B, n).

        Parameters
        ----------
        batch : int
            Number of estimates ``B``.
        """
        return np.broadcast_to(self._eps, (batch, self._n))

    def __repr__(self) -> str:
        shape = "" if self._batch is None else f", batch={self._batch}"
        eps = np.array2string(self._eps if self._batch is None else self._eps[0], precision=4)
        return f"BoxError(eps={eps}{shape}, coverage={self._coverage:g})"


class GaussianError(ErrorModel):
    """The true state given the estimate is Gaussian: ``x - x_hat ~ N(0, cov)``, at level ``confidence``.

    Parameters
    ----------
    cov : array_like, shape (n, n) or (B, n, n)
        Covariance (squared state units), symmetric positive semidefinite (a zero row: a state known exactly).
    confidence : float
        ``1 - delta`` in (0, 1): the probability with which the (linearised) rows must hold.

    Raises
    ------
    ShapeError
        ``cov`` is not square.
    NonFiniteInputError
        ``cov`` holds NaN or inf.
    UncertaintyError
        ``cov`` is not symmetric or not positive semidefinite (relative tolerance :data:`PSD_TOL`), or
        ``confidence`` is outside (0, 1).

    Examples
    --------
    >>> g = GaussianError(np.diag([0.04, 0.01]), confidence=0.95)
    >>> round(g.quantile, 4)          # z_{0.95}
    1.6449
    """

    def __init__(self, cov, confidence: float = 0.95):
        cov = np.array(cov, dtype=float)
        if cov.ndim not in (2, 3) or cov.shape[-1] != cov.shape[-2] or cov.shape[-1] == 0:
            raise ShapeError(MESSAGES["cov_shape"].format(shape=cov.shape))
        if not np.isfinite(cov).all():
            raise NonFiniteInputError(MESSAGES["cov_nan"])
        scale = float(np.abs(cov).max())
        asym = float(np.abs(cov - np.swapaxes(cov, -1, -2)).max())
        if asym > PSD_TOL * scale:
            raise UncertaintyError(MESSAGES["cov_symmetric"].format(asym=asym, scale=scale))
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        w, V = np.linalg.eigh(cov)
        if w.min() < -PSD_TOL * max(scale, np.finfo(float).tiny):
            raise UncertaintyError(MESSAGES["cov_psd"].format(eig=float(w.min()), top=float(w.max())))
        root = (V * np.sqrt(np.maximum(w, 0.0))[..., None, :]) @ np.swapaxes(V, -1, -2)   # symmetric square root
        for arr in (cov, root):
            arr.flags.writeable = False
        self._cov, self._root, self._n = cov, root, cov.shape[-1]
        self._batch = cov.shape[0] if cov.ndim == 3 else None
        self._confidence = _level(confidence, "confidence", upper_closed=False)
        self._z = NormalDist().inv_cdf(self._confidence)

    @classmethod
    def from_estimate(cls, estimate, state_names: Sequence[str], confidence: float = 0.95) -> GaussianError:
        """The covariance of an estimate (``cov``, else ``diag(std**2)``) in the order of ``state_names``.

        Parameters
        ----------
        estimate : perception.Estimate
            Needs ``names`` and ``cov`` (B, k, k) or ``std`` (B, k), naming every state.
        state_names : sequence of str
            The system's states.
        confidence : float
            ``1 - delta``.

        Returns
        -------
        GaussianError
            ``cov`` of shape (B, n, n).
        """
        idx = _indices(estimate, state_names)
        cov = getattr(estimate, "cov", None)
        if cov is not None:
            cov = np.asarray(cov, dtype=float)[:, idx][:, :, idx]
        else:
            std = _columns(estimate, state_names, "std")
            cov = std[:, :, None] * np.eye(len(idx)) * std[:, None, :]
        return cls(cov, confidence=confidence)

    @property
    def cov(self) -> np.ndarray:
        """Covariance, shape (n, n) or (B, n, n) (read-only, symmetrised)."""
        return self._cov

    @property
    def root(self) -> np.ndarray:
        """The symmetric square root ``S`` with ``S S = cov``, shape like :attr:`cov` (read-only)."""
        return self._root

    @property
    def confidence(self) -> float:
        """``1 - delta``."""
        return self._confidence

    @property
    def quantile(self) -> float:
        """``z_{1 - delta}``, the standard normal quantile of :attr:`confidence`."""
        return self._z

    def resolve(self, batch: int) -> np.ndarray:
        """The square root :attr:`root` for ``batch`` estimates, shape (B, n, n).

        Parameters
        ----------
        batch : int
            Number of estimates ``B``.
        """
        return np.broadcast_to(self._root, (batch, self._n, self._n))

    def __repr__(self) -> str:
        shape = "" if self._batch is None else f", batch={self._batch}"
        return f"GaussianError(n={self._n}{shape}, confidence={self._confidence:g})"


def estimate_states(estimate, state_names: Sequence[str]) -> np.ndarray:
    """The estimated states of ``estimate`` in the order of ``state_names``, shape (B, n).

    Parameters
    ----------
    estimate : perception.Estimate
        Needs ``names`` and ``values`` (B, k) naming every state.
    state_names : sequence of str
        The system's states.
    """
    return _columns(estimate, state_names, "values")


def _indices(estimate, state_names: Sequence[str]) -> list[int]:
    if not all(hasattr(estimate, a) for a in ("names", "values", "std", "cov")):
        raise TypeError(MESSAGES["estimate_type"].format(got=type(estimate).__name__))
    names = tuple(estimate.names)
    missing = [s for s in state_names if s not in names]
    if missing:
        raise NameMismatchError(MESSAGES["estimate_names"].format(missing=missing, names=list(state_names)))
    return [names.index(s) for s in state_names]


def _columns(estimate, state_names: Sequence[str], field: str) -> np.ndarray:
    idx = _indices(estimate, state_names)
    data = getattr(estimate, field)
    if data is None:
        raise UncertaintyError(MESSAGES["estimate_std"])
    return np.asarray(data, dtype=float)[:, idx]
