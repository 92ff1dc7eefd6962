"""Vector-valued and composed barriers: a polytope (or box) as one object producing its HOCBF rows, and smooth
min/max compositions of scalar barriers that keep a stated guarantee.

* :class:`Polytope` ``{x : H z(x) <= h}`` for an output ``z(x, theta)`` (m,): one HOCBF per face,
  ``b_i = h_i - H_i z``; :func:`box` is the axis-aligned case ``lower <= z <= upper``.
* :func:`smooth_min` ``-1/kappa log sum_i exp(-kappa b_i)`` lies in ``[min_i b_i - log(N) / kappa, min_i b_i]``: its
  safe set lies inside the intersection of the ``{b_i >= 0}`` and fills it as ``kappa`` grows (one smooth row for
  an AND of constraints).
* :func:`smooth_max` ``1/kappa log((1/N) sum_i exp(kappa b_i))`` lies in ``[max_i b_i - log(N) / kappa, max_i b_i]``:
  its safe set lies inside the union (an OR: pass an obstacle on either side), never outside it.

Both are computed around the exact min / max (no overflow for any scale of ``b``); the shift cancels exactly in
value and in every derivative, so the HOCBF chain of the composition is that of the smooth function.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf.barrier import HOCBF
from hocbf.errors import ShapeError
from hocbf.system import ControlAffineSystem

__all__ = ["smooth_min", "smooth_max", "Polytope", "box", "MESSAGES"]

MESSAGES = {
    "kappa": "kappa must be a finite number > 0 (the sharpness of the smooth min/max, 1/units of b), got {got!r}",
    "empty": "{what} needs at least one barrier, got none",
    "scalar": "{what}: barrier {i} must be a scalar expression, got shape {got}",
    "faces": (
        "polytope {name!r}: H must be (faces, m) and h (faces,) with m = {m} entries of z, got H {H} and h {h}"
    ),
    "finite": "polytope {name!r}: {what} must be finite (a face at infinity constrains nothing; leave it out)",
    "zero_face": "polytope {name!r}: row {i} of H is zero (a face needs a normal); remove it",
    "box": "box {name!r}: needs lower <= upper entrywise and at least one finite bound, got lower={lo}, upper={hi}",
}


def _barriers(barriers, kappa, what: str) -> tuple[list[ca.SX], float]:
    items = [ca.SX(b) for b in (barriers if isinstance(barriers, Sequence) else [barriers])]
    if not items:
        raise ShapeError(MESSAGES["empty"].format(what=what))
    for i, b in enumerate(items):
        if b.shape != (1, 1):
            raise ShapeError(MESSAGES["scalar"].format(what=what, i=i, got=b.shape))
    if isinstance(kappa, bool) or not isinstance(kappa, (int, float)) or not (math.isfinite(kappa) and kappa > 0):
        raise ValueError(MESSAGES["kappa"].format(got=kappa))
    return items, float(kappa)


def _log_mean_exp(values: list[ca.SX], kappa: float) -> ca.SX:
    """``1/kappa log((1/N) sum exp(kappa v_i))`` shifted by ``max v_i`` (no overflow)."""
    top = values[0]
    for v in values[1:]:
        top = ca.fmax(top, v)
    total = sum(ca.exp(kappa * (v - top)) for v in values)
    return top + ca.log(total / len(values)) / kappa


def smooth_min(barriers: Sequence, kappa: float) -> ca.SX:
    """``-1/kappa log sum_i exp(-kappa b_i)``: a smooth lower bound of ``min_i b_i``.

    ``min_i b_i - log(N) / kappa <= smooth_min <= min_i b_i``, so ``{smooth_min >= 0}`` is inside every
    ``{b_i >= 0}``.

    Parameters
    ----------
    barriers : sequence of casadi.SX
        Scalar barriers ``b_1..b_N`` (same units).
    kappa : float
        Sharpness (1/units of b), > 0; the gap to the true min is at most ``log(N) / kappa``.

    Returns
    -------
    casadi.SX
        Scalar.

    Raises
    ------
    ShapeError
        No barriers, or one is not scalar.
    ValueError
        ``kappa`` is not a finite number > 0.
    """
    items, kappa = _barriers(barriers, kappa, "smooth_min")
    return -(_log_mean_exp([-b for b in items], kappa) + math.log(len(items)) / kappa)


def smooth_max(barriers: Sequence, kappa: float) -> ca.SX:
    """``1/kappa log((1/N) sum_i exp(kappa b_i))``: a smooth lower bound of ``max_i b_i``.

    ``max_i b_i - log(N) / kappa <= smooth_max <= max_i b_i``, so ``{smooth_max >= 0}`` is inside the union of
    the ``{b_i >= 0}``.

    Parameters
    ----------
    barriers : sequence of casadi.SX
        Scalar barriers ``b_1..b_N`` (same units).
    kappa : float
        Sharpness (1/units of b), > 0.

    Returns
    -------
    casadi.SX
        Scalar.

    Raises
    ------
    ShapeError
        No barriers, or one is not scalar.
    ValueError
        ``kappa`` is not a finite number > 0.
    """
    items, kappa = _barriers(barriers, kappa, "smooth_max")
    return _log_mean_exp(items, kappa)


class Polytope:
    """The set ``{H z(x, theta) <= h}`` as one object producing one HOCBF row per face (``b_i = h_i - H_i z``).

    Parameters
    ----------
    system : ControlAffineSystem
    z : casadi.SX, shape (m,)
        The constrained output (e.g. a position), in the states and parameters.
    H : array_like, shape (faces, m)
        Face normals (finite, no zero row).
    h : array_like, shape (faces,)
        Offsets (finite; units of ``z`` times those of ``H``).
    class_k, penalties, params
        As in :class:`hocbf.HOCBF`, the same for every face (``penalties=None`` gives each face its own symbolic
        penalties ``{name}{i}_p{k}``).
    name : str
        Prefix of the row names ``{name}0, {name}1, ...``.

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem, ConstraintSet
    >>> x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    >>> si = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy])
    >>> tri = Polytope(si, ca.vertcat(x, y), [[-1, 0], [0, -1], [1, 1]], [0, 0, 1], penalties=2.0, name="tri")
    >>> len(tri), tri.row_names, bool(tri.contains([0.2, 0.2]))
    (3, ('tri0', 'tri1', 'tri2'), True)
    >>> cs = ConstraintSet(list(tri))
    """

    def __init__(self, system: ControlAffineSystem, z, H, h, class_k=None, penalties=1.0, params=None,
                 name: str = "face"):
        z = sym.as_column(z, "z")
        H = np.atleast_2d(np.asarray(H, dtype=float))
        h = np.asarray(h, dtype=float).ravel()
        if H.shape != (h.size, z.shape[0]) or h.size == 0:
            raise ShapeError(MESSAGES["faces"].format(name=name, m=z.shape[0], H=H.shape, h=h.shape))
        for what, arr in (("H", H), ("h", h)):
            if not np.isfinite(arr).all():
                raise ValueError(MESSAGES["finite"].format(name=name, what=what))
        for i, normal in enumerate(H):
            if not np.any(normal):
                raise ValueError(MESSAGES["zero_face"].format(name=name, i=i))
        self._H, self._h, self._z, self._name = H, h, z, str(name)
        self._rows = tuple(
            HOCBF(system, float(h[i]) - ca.mtimes(ca.DM(H[i : i + 1]), z), class_k=class_k, penalties=penalties,
                  params=params, name=f"{name}{i}")
            for i in range(h.size)
        )
        self._z_function = ca.Function(f"{name}_z", [system.x, self._rows[0].theta], [z])

    @property
    def rows(self) -> tuple[HOCBF, ...]:
        """One HOCBF per face."""
        return self._rows

    @property
    def row_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self._rows)

    @property
    def H(self) -> np.ndarray:
        """Face normals, shape (faces, m)."""
        return self._H.copy()

    @property
    def h(self) -> np.ndarray:
        """Offsets, shape (faces,)."""
        return self._h.copy()

    def __iter__(self):
        return iter(self._rows)

    def __len__(self) -> int:
        return len(self._rows)

    def __repr__(self) -> str:
        return f"Polytope({self._name!r}, faces={len(self._rows)}, z={self._z})"

    def contains(self, x, params=None, tol: float = 0.0) -> bool:
        """Whether ``H z(x) <= h + tol`` on every face.

        Parameters
        ----------
        x : array_like, shape (n,)
            One state.
        params : mapping or array_like, optional
            Values of the rows' parameters (those of the first face).
        tol : float
            Tolerance (units of ``h``).
        """
        x, theta = self._rows[0]._point(x, params)
        z = np.asarray(self._z_function(x, theta)).ravel()
        return bool(np.all(self._H @ z <= self._h + tol))


def box(system: ControlAffineSystem, z, lower, upper, class_k=None, penalties=1.0, params=None,
        name: str = "box") -> Polytope:
    """The box ``lower <= z <= upper`` as a :class:`Polytope` (an infinite bound gives no face).

    Parameters
    ----------
    system : ControlAffineSystem
    z : casadi.SX, shape (m,)
        The constrained output.
    lower, upper : array_like, shape (m,)
        Bounds (units of ``z``); ``-inf`` / ``+inf`` leave a side open.
    class_k, penalties, params, name
        As in :class:`Polytope`.

    Returns
    -------
    Polytope
        Faces ordered: the upper bounds of ``z_0..z_{m-1}`` (finite ones), then the lower bounds.
    """
    m = sym.as_column(z, "z").shape[0]
    lo = np.broadcast_to(np.asarray(lower, dtype=float), (m,))
    hi = np.broadcast_to(np.asarray(upper, dtype=float), (m,))
    finite_hi, finite_lo = np.isfinite(hi), np.isfinite(lo)
    if np.isnan(lo).any() or np.isnan(hi).any() or np.any(lo > hi) or not (finite_hi.any() or finite_lo.any()):
        raise ValueError(MESSAGES["box"].format(name=name, lo=lo.tolist(), hi=hi.tolist()))
    eye = np.eye(m)
    H = np.vstack([eye[finite_hi], -eye[finite_lo]])
    h = np.concatenate([hi[finite_hi], -lo[finite_lo]])
    return Polytope(system, z, H, h, class_k=class_k, penalties=penalties, params=params, name=name)
