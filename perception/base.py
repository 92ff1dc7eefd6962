"""The estimator protocol and the data it consumes and produces.

An :class:`Estimator` maps an :class:`Observation` (privileged true state and/or camera images, batched over
``B`` episodes) to an :class:`Estimate` (named values ``(B, k)``, optional standard deviations ``(B, k)`` or
covariance ``(B, k, k)``). Controllers take any estimator, so swapping ground truth for a CNN is one argument.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from perception.errors import ObservationError

__all__ = ["Observation", "Estimate", "Estimator"]


def _names(arg: str, names) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TypeError(f"{arg} must be a sequence of str; got {type(names).__name__}")
    out = tuple(names)
    if not out or not all(isinstance(n, str) and n for n in out):
        raise TypeError(f"{arg} must be a non-empty sequence of non-empty str; got {out!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{arg} has duplicates: {out!r}")
    return out


def _finite(arg: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ObservationError(f"{arg} contains {bad} NaN or infinite entries")


@dataclass(frozen=True, eq=False)
class Observation:
    """What an estimator sees at one step, batched over ``B`` episodes.

    Parameters
    ----------
    state : ndarray, shape (B, n) or (n,), optional
        Privileged true state (SI units), columns named by ``state_names``; ``(n,)`` means ``B = 1``.
    state_names : sequence of str, optional
        Names of the ``state`` columns; required with ``state``.
    image : ndarray, shape (B, H, W, 3) or (H, W, 3), optional
        Camera images, RGB ``uint8`` (or float in ``[0, 1]``); ``(H, W, 3)`` means ``B = 1``.

    Attributes
    ----------
    _index : dict
        Column of each state name, ``{name: column}``; filled by the constructor (not an argument), empty
        without a state.

    Notes
    -----
    Arrays are validated for shape only here; finiteness is checked by the estimator that reads them, so an
    observation with a NaN in a column nobody reads is accepted.
    """

    state: np.ndarray | None = None
    state_names: tuple[str, ...] | None = None
    image: np.ndarray | None = None
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.state is None and self.image is None:
            raise ObservationError("an Observation needs a state or an image; got neither")
        index = {}
        if self.state is not None:
            st = np.asarray(self.state)
            if st.ndim == 1:
                st = st[None, :]
            if st.ndim != 2:
                raise ObservationError(f"state must have shape (B, n) or (n,); got {np.shape(self.state)}")
            if not np.issubdtype(st.dtype, np.number):
                raise ObservationError(f"state must be numeric; got dtype {st.dtype}")
            if self.state_names is None:
                raise ObservationError("state_names is required with state")
            names = _names("state_names", self.state_names)
            if len(names) != st.shape[1]:
                raise ObservationError(f"state has {st.shape[1]} columns but state_names has {len(names)}: {names!r}")
            object.__setattr__(self, "state", st.astype(float, copy=False))
            object.__setattr__(self, "state_names", names)
            index = {n: i for i, n in enumerate(names)}
        if self.image is not None:
            im = np.asarray(self.image)
            if im.ndim == 3:
                im = im[None]
            if im.ndim != 4 or im.shape[-1] != 3:
                raise ObservationError(f"image must have shape (B, H, W, 3) or (H, W, 3); got {np.shape(self.image)}")
            if im.dtype != np.uint8 and not np.issubdtype(im.dtype, np.floating):
                raise ObservationError(f"image must be uint8 or floating; got dtype {im.dtype}")
            object.__setattr__(self, "image", im)
        if self.state is not None and self.image is not None and self.state.shape[0] != self.image.shape[0]:
            raise ObservationError(
                f"state and image disagree on the batch size: {self.state.shape[0]} vs {self.image.shape[0]}"
            )
        object.__setattr__(self, "_index", index)

    @property
    def batch_size(self) -> int:
        """Number of episodes ``B``."""
        return (self.state if self.state is not None else self.image).shape[0]

    def columns(self, names: Sequence[str]) -> np.ndarray:
        """True state columns ``names`` -> (B, k), checked finite.

        Parameters
        ----------
        names : sequence of str
            The ``k`` state names to read, in the order of the returned columns.

        Returns
        -------
        numpy.ndarray, shape (B, k)
            The columns (SI units).

        Raises
        ------
        ObservationError
            If the observation has no state, lacks a requested name, or a requested column is not finite.
        """
        if self.state is None:
            raise ObservationError(f"this estimator needs a state observation with {list(names)!r}; got none")
        missing = [n for n in names if n not in self._index]
        if missing:
            raise ObservationError(f"state has no column(s) {missing!r}; it has {list(self.state_names)!r}")
        out = self.state[:, [self._index[n] for n in names]]
        _finite("state", out)
        return out


@dataclass(frozen=True, eq=False)
class Estimate:
    """Named state estimates for a batch of ``B`` episodes.

    Parameters
    ----------
    names : tuple of str
        Names of the ``k`` estimated quantities, in column order.
    values : ndarray, shape (B, k)
        Estimates (SI units).
    std : ndarray, shape (B, k), optional
        Standard deviation of each estimate (same units); ``None`` when unknown.
    cov : ndarray, shape (B, k, k), optional
        Full covariance; its diagonal must equal ``std**2`` when both are given.
    fresh : ndarray of bool, shape (B,), optional
        ``False`` where the estimate is a held (stale) value, e.g. a dropped frame.
    """

    names: tuple[str, ...]
    values: np.ndarray
    std: np.ndarray | None = None
    cov: np.ndarray | None = None
    fresh: np.ndarray | None = None

    def __post_init__(self):
        names = _names("names", self.names)
        values = np.array(self.values, dtype=float)
        if values.ndim != 2 or values.shape[1] != len(names):
            raise ValueError(f"values must have shape (B, {len(names)}); got {values.shape}")
        B, k = values.shape
        values.flags.writeable = False
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "values", values)
        if self.std is not None:
            std = np.array(np.broadcast_to(np.asarray(self.std, dtype=float), (B, k)))
            if np.any(std < 0):
                raise ValueError("std must be >= 0")
            std.flags.writeable = False
            object.__setattr__(self, "std", std)
        if self.cov is not None:
            cov = np.array(self.cov, dtype=float)
            if cov.shape != (B, k, k):
                raise ValueError(f"cov must have shape ({B}, {k}, {k}); got {cov.shape}")
            diag = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
            if self.std is None:
                object.__setattr__(self, "std", diag)
            elif not np.allclose(diag, self.std):
                raise ValueError("std must equal the square root of the diagonal of cov")
            cov.flags.writeable = False
            object.__setattr__(self, "cov", cov)
        if self.fresh is not None:
            fresh = np.array(np.broadcast_to(np.asarray(self.fresh, dtype=bool), (B,)))
            fresh.flags.writeable = False
            object.__setattr__(self, "fresh", fresh)

    @property
    def batch_size(self) -> int:
        """Number of episodes ``B``."""
        return self.values.shape[0]

    def __getitem__(self, name: str) -> np.ndarray:
        """Column ``name`` -> (B,)."""
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no estimate named {name!r}; have {list(self.names)!r}") from None

    def as_dict(self) -> dict[str, np.ndarray]:
        """``{name: (B,) values}`` in column order."""
        return {n: self.values[:, i] for i, n in enumerate(self.names)}

    def select(self, names: Sequence[str]) -> Estimate:
        """A new estimate with only ``names`` (in that order), keeping std/cov/fresh.

        Parameters
        ----------
        names : sequence of str
            The estimated quantities to keep, each one of :attr:`names`.

        Returns
        -------
        Estimate
            Values and std of shape (B, len(names)), cov of shape (B, len(names), len(names)), the same ``fresh``.

        Raises
        ------
        KeyError
            If a name is not estimated here (the message lists the names there are).
        """
        try:
            idx = [self.names.index(n) for n in names]
        except ValueError:
            missing = [n for n in names if n not in self.names]
            raise KeyError(f"no estimate named {missing!r}; have {list(self.names)!r}") from None
        return Estimate(
            tuple(names),
            self.values[:, idx],
            None if self.std is None else self.std[:, idx],
            None if self.cov is None else self.cov[:, idx][:, :, idx],
            self.fresh,
        )


@runtime_checkable
class Estimator(Protocol):
    """Anything that turns observations into named estimates.

    ``names`` lists the estimated quantities; ``reset()`` starts new episodes (clears recurrent state, held
    frames, and restarts seeded noise); calling it with an :class:`Observation` returns an :class:`Estimate`
    with ``estimate.names == names`` and ``values.shape == (B, len(names))``. Implementations raise
    :class:`perception.ObservationError` (a ``ValueError``) on observations of the wrong shape, missing fields,
    or NaN/infinity. A protocol is not instantiated: write a class with these members (subclassing ``Estimator``
    or not) and ``isinstance(obj, Estimator)`` checks them.
    """

    @property
    def names(self) -> tuple[str, ...]: ...

    def reset(self) -> None:
        """Start new episodes: clear recurrent state and held frames, restart seeded noise."""

    def __call__(self, observation: Observation) -> Estimate: ...
