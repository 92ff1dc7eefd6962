"""Box control bounds ``u_min <= u <= u_max`` and their support function."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from feasibility.errors import BoundsError
from hocbf.errors import NameMismatchError, ShapeError

__all__ = ["ControlBox", "as_box"]


class ControlBox:
    """Finite box bounds on the controls, ``u_min <= u <= u_max``.

    Parameters
    ----------
    u_min, u_max : array_like, shape (q,)
        Lower and upper bounds in the controls' units (e.g. N, m/s^2, rad/s). Finite, ``u_min <= u_max``.
    names : sequence of str, optional
        Control names, used in messages and reports.

    Raises
    ------
    BoundsError
        If a bound is not finite or ``u_min[j] > u_max[j]`` (the message names the control).
    ShapeError
        If the bounds are not vectors of equal length.

    Examples
    --------
    >>> box = ControlBox([-1.0, -2.0], [1.0, 3.0], names=["a", "omega"])
    >>> float(box.support([2.0, -1.0]))   # max over the box of 2 a - omega
    4.0
    """

    def __init__(self, u_min, u_max, names: Sequence[str] | None = None):
        lo = np.atleast_1d(np.asarray(u_min, dtype=float))
        hi = np.atleast_1d(np.asarray(u_max, dtype=float))
        if lo.ndim != 1 or hi.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
            raise ShapeError(f"u_min and u_max must be vectors of equal length, got shapes {lo.shape} and {hi.shape}")
        names = tuple(f"u{j}" for j in range(lo.size)) if names is None else tuple(str(n) for n in names)
        if len(names) != lo.size:
            raise ShapeError(f"names has {len(names)} entries but the bounds have {lo.size}")
        for j, name in enumerate(names):
            if not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
                raise BoundsError(
                    f"bounds of control {name!r} must be finite, got [{lo[j]}, {hi[j]}]; use a large finite bound "
                    "for an unbounded control"
                )
            if lo[j] > hi[j]:
                raise BoundsError(
                    f"u_min[{j}] = {lo[j]} > u_max[{j}] = {hi[j]} for control {name!r}: the lower bound must not "
                    "exceed the upper bound"
                )
        lo.flags.writeable = False
        hi.flags.writeable = False
        self._lo, self._hi, self._names = lo, hi, names

    @property
    def u_min(self) -> np.ndarray:
        """Lower bounds, shape (q,)."""
        return self._lo

    @property
    def u_max(self) -> np.ndarray:
        """Upper bounds, shape (q,)."""
        return self._hi

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    @property
    def n_controls(self) -> int:
        return self._lo.size

    @property
    def mid(self) -> np.ndarray:
        """Centre ``(u_min + u_max) / 2``, shape (q,)."""
        return 0.5 * (self._lo + self._hi)

    @property
    def half_width(self) -> np.ndarray:
        """``(u_max - u_min) / 2``, shape (q,), >= 0."""
        return 0.5 * (self._hi - self._lo)

    def corner(self, signs) -> np.ndarray:
        """The corner that maximises ``a u`` for a row whose entries have the given signs.

        Parameters
        ----------
        signs : array_like, shape (q,)
            ``+1`` picks ``u_max[j]``, ``-1`` picks ``u_min[j]``, ``0`` (entry identically zero) picks ``u_min[j]``.
        """
        signs = np.asarray(signs)
        if signs.shape != self._lo.shape:
            raise ShapeError(f"signs must have shape {self._lo.shape}, got {signs.shape}")
        return np.where(signs > 0, self._hi, self._lo)

    def support(self, a) -> np.ndarray:
        """Support function ``sum_j max(a_j u_min_j, a_j u_max_j)`` of the box.

        Parameters
        ----------
        a : array_like, shape (..., q)
            Row coefficients (row units per control unit).

        Returns
        -------
        numpy.ndarray, shape (...)
        """
        a = np.asarray(a, dtype=float)
        if a.shape[-1:] != self._lo.shape:
            raise ShapeError(f"a must have {self.n_controls} entries on its last axis, got shape {a.shape}")
        return np.maximum(a * self._lo, a * self._hi).sum(axis=-1)

    def contains(self, u, tol: float = 0.0) -> np.ndarray:
        """Whether controls lie in the box up to ``tol``.

        Parameters
        ----------
        u : array_like, shape (..., q)
        tol : float
            Slack allowed beyond each bound (control units).

        Returns
        -------
        numpy.ndarray, shape (...), bool
        """
        u = np.asarray(u, dtype=float)
        return np.all((u >= self._lo - tol) & (u <= self._hi + tol), axis=-1)

    def __repr__(self) -> str:
        parts = ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, lo, hi in zip(self._names, self._lo, self._hi))
        return f"ControlBox({parts})"


def as_box(box, names: Sequence[str] | None = None, n_controls: int | None = None) -> ControlBox:
    """Normalise a :class:`ControlBox` or a pair ``(u_min, u_max)`` into a :class:`ControlBox`.

    Parameters
    ----------
    box : ControlBox or (array_like, array_like)
        The bounds (control units).
    names : sequence of str, optional
        Control names (the system's), used when building a new box; a ControlBox with other, non-default names
        raises NameMismatchError.
    n_controls : int, optional
        Expected number of controls; a mismatch raises ShapeError naming the box.
    """
    if isinstance(box, ControlBox):
        out = box
        if names is not None and tuple(names) != out.names:
            if out.names != tuple(f"u{j}" for j in range(out.n_controls)):
                raise NameMismatchError(
                    f"the control box names {list(out.names)} differ from the controls {list(names)}"
                )
            out = ControlBox(out.u_min, out.u_max, names=names)
    elif isinstance(box, (tuple, list)) and len(box) == 2:
        size = np.atleast_1d(np.asarray(box[0], dtype=float)).size
        if n_controls is not None and size != n_controls:
            raise ShapeError(f"the control box has {size} entries but the system has {n_controls} controls")
        out = ControlBox(box[0], box[1], names=names)
    else:
        raise TypeError(f"box must be a ControlBox or a pair (u_min, u_max), got {type(box).__name__}")
    if n_controls is not None and out.n_controls != n_controls:
        raise ShapeError(f"the control box has {out.n_controls} entries but the system has {n_controls} controls")
    return out
