"""Regions of states and parameters: boxes (some coordinates fixed) to sample, grid and certify over."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from feasibility.errors import BoundsError
from hocbf.errors import NameMismatchError, ShapeError

__all__ = ["Region", "ResolvedRegion"]

RangeLike = float | tuple[float, float] | Sequence[float]


class Region:
    """A box of states and parameter ranges, by name.

    Parameters
    ----------
    states : mapping str -> float or (lo, hi)
        A range (state units, e.g. m, m/s, rad) or a fixed value for every state.
    params : mapping str -> float or (lo, hi), optional
        A range or a fixed value for every parameter of the rows analysed (system parameters, obstacle data,
        symbolic penalties).

    Notes
    -----
    Names are checked against the rows when the region is used (:meth:`resolve`): an unknown or a missing name
    raises :class:`hocbf.errors.NameMismatchError`; a range with ``lo > hi`` raises :class:`BoundsError`.

    Examples
    --------
    >>> r = Region(states={"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 120.0)}, params={"k": (0.5, 2.0)})
    >>> r.resolve(("p", "v", "z"), ("k",)).varying_names
    ('v', 'z', 'k')
    """

    def __init__(self, states: Mapping[str, RangeLike], params: Mapping[str, RangeLike] | None = None):
        if not isinstance(states, Mapping):
            raise TypeError(f"states must be a mapping name -> value or (lo, hi), got {type(states).__name__}")
        if params is not None and not isinstance(params, Mapping):
            raise TypeError(f"params must be a mapping name -> value or (lo, hi), got {type(params).__name__}")
        self._states = {str(k): _as_range(v, f"states[{k!r}]") for k, v in states.items()}
        self._params = {str(k): _as_range(v, f"params[{k!r}]") for k, v in (params or {}).items()}

    @property
    def states(self) -> dict[str, tuple[float, float]]:
        return dict(self._states)

    @property
    def params(self) -> dict[str, tuple[float, float]]:
        return dict(self._params)

    def with_ranges(self, states: Mapping[str, RangeLike] | None = None,
                    params: Mapping[str, RangeLike] | None = None) -> Region:
        """A copy with some ranges replaced (names must already exist).

        Parameters
        ----------
        states, params : mapping str -> float or (lo, hi), optional
        """
        new_s, new_p = dict(self._states), dict(self._params)
        for src, dst, what in ((states or {}, new_s, "state"), (params or {}, new_p, "parameter")):
            for k, v in src.items():
                if k not in dst:
                    raise NameMismatchError(f"unknown {what} {k!r} in with_ranges; known: {list(dst)}")
                dst[k] = v
        return Region(new_s, new_p)

    def resolve(self, state_names: Sequence[str], param_names: Sequence[str]) -> ResolvedRegion:
        """Order the ranges like ``(states, params)`` of the rows, checking every name.

        Parameters
        ----------
        state_names, param_names : sequence of str
            The rows' states and parameters.

        Returns
        -------
        ResolvedRegion
        """
        state_names, param_names = tuple(state_names), tuple(param_names)
        _check_names(self._states, state_names, "states", "state")
        _check_names(self._params, param_names, "params", "parameter")
        lo = np.array([self._states[n][0] for n in state_names] + [self._params[n][0] for n in param_names])
        hi = np.array([self._states[n][1] for n in state_names] + [self._params[n][1] for n in param_names])
        return ResolvedRegion(lo, hi, state_names, param_names)

    def __repr__(self) -> str:
        def fmt(d):
            return ", ".join(f"{k}={v[0]:g}" if v[0] == v[1] else f"{k}=[{v[0]:g}, {v[1]:g}]" for k, v in d.items())

        params = f"; params: {fmt(self._params)}" if self._params else ""
        return f"Region(states: {fmt(self._states)}{params})"


class ResolvedRegion:
    """A region as arrays over the stacked coordinates ``z = (x, theta)`` of a set of rows.

    Parameters
    ----------
    lo, hi : numpy.ndarray, shape (n + k,)
        Bounds of ``z``; equal where a coordinate is fixed.
    state_names, param_names : tuple of str
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray, state_names: tuple[str, ...], param_names: tuple[str, ...]):
        self.lo, self.hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.state_names, self.param_names = state_names, param_names

    @property
    def names(self) -> tuple[str, ...]:
        return self.state_names + self.param_names

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def varying(self) -> np.ndarray:
        """Indices of the coordinates with a non-degenerate range."""
        return np.flatnonzero(self.hi > self.lo)

    @property
    def varying_names(self) -> tuple[str, ...]:
        return tuple(self.names[i] for i in self.varying)

    def index(self, name: str) -> int:
        """Position of coordinate ``name`` in ``z``.

        Parameters
        ----------
        name : str
        """
        if name not in self.names:
            raise NameMismatchError(f"unknown coordinate {name!r}; known: {list(self.names)}")
        return self.names.index(name)

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States and parameters of stacked points.

        Parameters
        ----------
        z : numpy.ndarray, shape (..., n + k)

        Returns
        -------
        x : numpy.ndarray, shape (..., n)
        theta : numpy.ndarray, shape (..., k)
        """
        return z[..., : self.n_states], z[..., self.n_states:]

    def sample(self, n: int, rng: np.random.Generator | int | None = 0, include_corners: bool = True) -> np.ndarray:
        """Uniform random points of the box (plus its corners when few coordinates vary).

        Parameters
        ----------
        n : int
            Random points.
        rng : numpy.random.Generator or int, optional
        include_corners : bool
            Prepend the ``2^v`` corners when ``v <= 10`` coordinates vary.

        Returns
        -------
        numpy.ndarray, shape (N, n + k)
        """
        if int(n) < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        rng = np.random.default_rng(rng)
        z = self.lo + (self.hi - self.lo) * rng.random((int(n), self.lo.size))
        var = self.varying
        if include_corners and 0 < var.size <= 10:
            bits = (np.arange(2**var.size)[:, None] >> np.arange(var.size)) & 1
            corners = np.tile(self.lo, (bits.shape[0], 1))
            corners[:, var] = np.where(bits == 1, self.hi[var], self.lo[var])
            z = np.vstack([corners, z])
        return z

    def grid(self, points: int | Mapping[str, int]) -> np.ndarray:
        """A tensor grid over the varying coordinates.

        Parameters
        ----------
        points : int or mapping str -> int
            Points per varying coordinate (an int, or per name; 1 for names not given).

        Returns
        -------
        numpy.ndarray, shape (N, n + k)
        """
        var = self.varying
        counts = []
        for i in var:
            k = points.get(self.names[i], 1) if isinstance(points, Mapping) else points
            if int(k) < 1:
                raise ValueError(f"grid points for {self.names[i]!r} must be >= 1, got {k}")
            counts.append(int(k))
        axes = [np.linspace(self.lo[i], self.hi[i], k) if k > 1 else np.array([0.5 * (self.lo[i] + self.hi[i])])
                for i, k in zip(var, counts)]
        mesh = np.meshgrid(*axes, indexing="ij") if axes else []
        z = np.tile(self.lo, (int(np.prod(counts)) if counts else 1, 1))
        for col, m in zip(var, mesh):
            z[:, col] = m.ravel()
        return z

    def cells(self, divisions: int | Mapping[str, int]) -> tuple[np.ndarray, np.ndarray]:
        """Split the box into cells.

        Parameters
        ----------
        divisions : int or mapping str -> int
            Cells per varying coordinate.

        Returns
        -------
        lo, hi : numpy.ndarray, shape (C, n + k)
        """
        var = self.varying
        edges = []
        for i in var:
            k = divisions.get(self.names[i], 1) if isinstance(divisions, Mapping) else divisions
            if int(k) < 1:
                raise ValueError(f"divisions for {self.names[i]!r} must be >= 1, got {k}")
            edges.append(np.linspace(self.lo[i], self.hi[i], int(k) + 1))
        idx = np.meshgrid(*[np.arange(e.size - 1) for e in edges], indexing="ij") if edges else []
        n_cells = int(np.prod([e.size - 1 for e in edges])) if edges else 1
        lo, hi = np.tile(self.lo, (n_cells, 1)), np.tile(self.hi, (n_cells, 1))
        for col, e, ii in zip(var, edges, idx):
            lo[:, col], hi[:, col] = e[ii.ravel()], e[ii.ravel() + 1]
        return lo, hi

    def __repr__(self) -> str:
        parts = [f"{n}=[{a:g}, {b:g}]" if b > a else f"{n}={a:g}" for n, a, b in zip(self.names, self.lo, self.hi)]
        return f"ResolvedRegion({', '.join(parts)})"


def _as_range(value, what: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        lo = hi = float(arr)
    elif arr.shape == (2,):
        lo, hi = float(arr[0]), float(arr[1])
    else:
        raise ShapeError(f"{what} must be a number or a (lo, hi) pair, got {value!r}")
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise BoundsError(f"{what} must be finite, got ({lo}, {hi})")
    if lo > hi:
        raise BoundsError(f"{what} = ({lo}, {hi}) has lo > hi: the lower end must not exceed the upper end")
    return lo, hi


def _check_names(given: Mapping[str, object], names: Sequence[str], arg: str, kind: str) -> None:
    unknown = sorted(set(given) - set(names))
    missing = [n for n in names if n not in given]
    if unknown or missing:
        raise NameMismatchError(
            f"region {arg}: unknown {kind} names {unknown}, missing {kind} names {missing}; the rows use "
            f"{list(names)} (give each a value or a (lo, hi) range)"
        )
