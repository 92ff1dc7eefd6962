"""The feasibility constraint ``b_F(x, theta) >= 0`` of an HOCBF row.

After Xiao, Belta and Cassandras (Automatica 2022), under box control bounds.

For a row ``a(x) u + c(x) >= 0`` and a box ``[u_min, u_max]`` a feasible ``u`` exists iff

``b_F(x) = c(x) + sum_j max(a_j u_min_j, a_j u_max_j) >= 0``        (support function of the box).

Where every ``a_j`` keeps its sign on the region, the maximum is attained at one corner ``u*``
(``u*_j = u_max_j`` if ``a_j >= 0``, else ``u_min_j``) and ``b_F = c + a u* = psi_m(x, u*)`` is as smooth as the
row: the **corner form**. Where some ``a_j`` changes sign the corner form would be wrong (it under- or
over-states feasibility on part of the region); this module then refuses (:class:`SignChangeError`) unless the
documented smooth under-approximation is asked for:

**log-sum-exp form** (``method="lse"``): for a sign-changing entry,
``max(a u_min, a u_max) = a m + |a| h >= a m + (1/k) log cosh(k h a)``, ``m, h`` the box centre and half-width,
with error in ``[0, log(2)/k]``. ``k = log(2) / lse_tolerance``, so ``lse_tolerance`` is the largest
under-approximation per entry, in the units of the row. The result ``b_F^lse <= b_F`` is smooth (analytic), so
``b_F^lse >= 0`` implies feasibility (sound, slightly conservative).
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np

from feasibility.box import ControlBox, as_box
from feasibility.errors import FeasibilityWarning, SignChangeError, SignUndeterminedError
from feasibility.region import Region
from feasibility.signs import SignAnalysis, analyze_signs
from hocbf.barrier import HOCBF
from hocbf.classk import ClassK
from hocbf.row import Row

__all__ = ["FeasibilityConstraint", "feasibility_constraint", "METHODS"]

METHODS = ("corner", "lse")


class FeasibilityConstraint(Row):
    """``b_F(x, theta) >= 0``: the row of ``row`` has a solution inside ``box``.

    Build it with :func:`feasibility_constraint`. Immutable; the expressions and the Function are built once.
    As a hard :class:`~hocbf.row.Row` it reads ``0 u + b_F >= 0`` (a condition on the state alone, so
    :meth:`margin` is ``b_F``), with the parameters of the source row; to enforce it through the controls, turn
    it into an HOCBF with :meth:`to_hocbf`. Each parameter is kept as the read-only property of the same name.

    Parameters
    ----------
    row : hocbf.HOCBF
        The source row ``A u + c >= 0`` (one row, ``A`` of shape (1, q)).
    box : ControlBox
        The control bounds ``u_min <= u <= u_max`` (q controls, control units).
    signs : SignAnalysis
        Sign of each entry of ``A = L_g L_f^{m-1} b`` on the region (from :func:`feasibility.analyze_signs`).
    method : {"corner", "lse"}
        ``"corner"``: the exact support function at the optimal corner (every sign constant); ``"lse"``: a smooth
        log-sum-exp under-approximation for the sign-changing entries.
    lse_tolerance : float or None
        Largest under-approximation per sign-changing entry (row units); None for the corner form.
    """

    kind = "feasibility constraint"

    def __init__(self, row: HOCBF, box: ControlBox, signs: SignAnalysis, method: str, lse_tolerance: float | None):
        super().__init__(row.system, f"{row.name}_F")
        self._set_params(list(row.param_symbols), row.positive_params)
        self._row, self._box, self._signs = row, box, signs
        self._method, self._tol = method, lse_tolerance
        A, c = row.A, row.c
        lo, hi, mid, half = box.u_min, box.u_max, box.mid, box.half_width
        terms = []
        corner = np.full(box.n_controls, np.nan)
        for j, entry in enumerate(signs.entries):
            a = A[0, j]
            if entry.sign is not None:
                corner[j] = hi[j] if entry.sign > 0 else lo[j]
                if entry.sign != 0:
                    terms.append(a * float(corner[j]))
            else:  # method == "lse"
                k = np.log(2.0) / float(lse_tolerance)
                s = k * float(half[j]) * a
                terms.append(a * float(mid[j]) + (ca.fabs(s) + ca.log1p(ca.exp(-2 * ca.fabs(s))) - np.log(2.0)) / k)
        self._corner = corner
        self._expr = ca.simplify(c + sum(terms)) if terms else ca.simplify(c)
        exact = [ca.fmax(A[0, j] * float(lo[j]), A[0, j] * float(hi[j])) for j in range(box.n_controls)]
        self._exact = c + sum(exact)

    # --- structure -------------------------------------------------------------------------------
    @property
    def row(self) -> HOCBF:
        return self._row

    @property
    def box(self) -> ControlBox:
        return self._box

    @property
    def signs(self) -> SignAnalysis:
        return self._signs

    @property
    def method(self) -> str:
        return self._method

    @property
    def lse_tolerance(self) -> float | None:
        return self._tol

    @property
    def A(self) -> ca.SX:
        """Zeros, shape (1, q): ``b_F >= 0`` does not involve the controls."""
        return ca.SX.zeros(1, self._box.n_controls)

    @property
    def c(self) -> ca.SX:
        """``b_F`` (:attr:`expr`)."""
        return self._expr

    @property
    def value(self) -> ca.SX:
        """``b_F`` (:attr:`expr`)."""
        return self._expr

    @property
    def expr(self) -> ca.SX:
        """``b_F(x, theta)`` used as a barrier (corner form, or the smooth under-approximation), scalar SX."""
        return self._expr

    @property
    def exact_expr(self) -> ca.SX:
        """The exact support function ``c + sum_j fmax(a_j u_min_j, a_j u_max_j)`` (nonsmooth where signs change)."""
        return self._exact

    @property
    def corner(self) -> np.ndarray:
        """The optimal corner ``u*`` (q,); NaN for sign-changing entries (lse form)."""
        return self._corner.copy()

    @property
    def is_exact(self) -> bool:
        """True for the corner form (``expr`` equals the support function on the region)."""
        return bool(np.all(np.isfinite(self._corner)))

    @property
    def max_error(self) -> float:
        """Upper bound of ``b_F_exact - expr`` on the region (0 for the corner form; row units)."""
        return 0.0 if self.is_exact else float(np.isnan(self._corner).sum() * self._tol)

    def _outputs(self) -> tuple[tuple[str, ca.SX, str], ...]:
        """:attr:`function` is ``(x, theta) -> (b_F, b_F_exact)``; :meth:`evaluate` gives both (row units)."""
        return (("b_F", self._expr, "scalar"), ("b_F_exact", self._exact, "scalar"))

    def to_hocbf(self, class_k: ClassK | list[ClassK] | None = None, penalties=1.0, name: str | None = None) -> HOCBF:
        """``b_F >= 0`` as an HOCBF of its own (relative degree decided structurally by :class:`hocbf.HOCBF`).

        Parameters
        ----------
        class_k : ClassK or sequence, optional
            Class-K functions of the new chain (default linear).
        penalties : float, str, SX, None, or a sequence
            Penalties of the new chain, as for :class:`hocbf.HOCBF`.
        name : str, optional
            Row name (default ``"{row}_F"``).

        Notes
        -----
        The new row treats every parameter (including the source row's penalties) as constant in time,
        like every HOCBF; with penalties that vary (dCBF), the guarantee holds between their changes.
        """
        params = list(self._row.param_symbols)
        return HOCBF(self._row.system, self._expr, class_k=class_k, penalties=penalties, params=params or None,
                     name=name or self.name)

    def describe(self) -> str:
        """One line: the source row and the form of ``b_F`` (the corner, or the smoothed entries and their error)."""
        if self.is_exact:
            form = f"corner form, u* = {dict(zip(self._box.names, self._corner.tolist()))}"
        else:
            form = (f"smooth log-sum-exp under-approximation for {list(self._signs.changing)} "
                    f"(error <= {self.max_error:.3g} row units)")
        return f"feasibility constraint b_F[{self._row.name}] >= 0: {form}"

    def __repr__(self) -> str:
        return f"FeasibilityConstraint({self.name!r}, method={self._method!r}, b_F={self._expr})"


def feasibility_constraint(row: HOCBF, box, *, region: Region | None = None, method: str = "corner",
                           lse_tolerance: float | None = None, require_certified: bool = False,
                           signs: SignAnalysis | None = None, n_samples: int = 4096,
                           max_boxes: int = 20000) -> FeasibilityConstraint:
    """Derive the feasibility constraint ``b_F(x, theta) >= 0`` of ``row`` under box bounds.

    Parameters
    ----------
    row : hocbf.HOCBF
        Row ``A(x, theta) u + c(x, theta) >= 0``, ``A`` of shape (1, q).
    box : ControlBox or (u_min, u_max)
        The bounds (control units), each of shape (q,).
    region : Region, optional
        States and parameter ranges on which the sign of each ``A_j`` is analysed. Needed when ``A`` depends on
        states or parameters; not needed when it is constant (e.g. ``-1/M`` for the ACC).
    method : {"corner", "lse"}
        ``corner``: exact smooth corner form, refused (SignChangeError) if an entry changes sign.
        ``lse``: corner for the constant-sign entries and a smooth log-sum-exp lower bound for the others.
    lse_tolerance : float, optional
        Required for ``lse``: largest under-approximation per sign-changing entry (units of the row).
    require_certified : bool
        Refuse (SignUndeterminedError) a sign seen on samples but not proved by interval arithmetic; otherwise
        such a sign gives a :class:`FeasibilityWarning`.
    signs : SignAnalysis, optional
        A precomputed sign analysis (skips :func:`analyze_signs`).
    n_samples, max_boxes : int
        Passed to :func:`analyze_signs`.

    Returns
    -------
    FeasibilityConstraint

    Raises
    ------
    SignChangeError
        ``method="corner"`` and some ``A_j`` changes sign on the region (the message shows where).
    SignUndeterminedError
        An entry depends on states/parameters and no region was given (corner form), or ``require_certified``.
    BoundsError, ShapeError
        Invalid bounds.

    Examples
    --------
    >>> fc = feasibility_constraint(acc_row, [-0.3 * M * g], [0.4 * M * g])   # doctest: +SKIP
    >>> fc.expr        # F_r/M + c_d g + (p1 + p2)(v_p - v) + p1 p2 (z - l_0)   # doctest: +SKIP
    """
    if not isinstance(row, HOCBF):
        raise TypeError(f"row must be an HOCBF, got {type(row).__name__}")
    box = as_box(box, names=row.system.control_names, n_controls=row.system.n_controls)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "lse":
        if lse_tolerance is None:
            raise TypeError("method='lse' needs lse_tolerance: the largest under-approximation per sign-changing "
                            "entry, in the units of the row (e.g. 0.1)")
        if not (np.isfinite(lse_tolerance) and lse_tolerance > 0):
            raise ValueError(f"lse_tolerance must be a finite number > 0, got {lse_tolerance}")
        lse_tolerance = float(lse_tolerance)
    elif lse_tolerance is not None:
        raise TypeError("lse_tolerance is only used with method='lse'")
    if signs is None:
        signs = analyze_signs(row, region, n_samples=n_samples, max_boxes=max_boxes)
    elif not isinstance(signs, SignAnalysis) or signs.row != row.name:
        raise TypeError(f"signs must be the SignAnalysis of row {row.name!r}")
    if method == "corner":
        changing = [e for e in signs.entries if e.status == "changes"]
        if changing:
            raise SignChangeError(
                f"row {row.name!r}: the corner form of the feasibility constraint would be wrong because "
                + "; ".join(e.describe() for e in changing)
                + ". Use method='lse' with lse_tolerance=... (a smooth under-approximation, sound but "
                "conservative), or shrink the region so the sign is constant"
            )
        unknown = [e for e in signs.entries if e.status == "unknown"]
        if unknown:
            raise SignUndeterminedError(
                f"row {row.name!r}: cannot decide the sign of "
                + "; ".join(e.describe() for e in unknown)
                + ". Pass region=Region(states=..., params=...) to analyse it, or use method='lse'"
            )
    sampled = [e for e in signs.entries if e.status == "sampled"]
    if sampled:
        text = f"row {row.name!r}: sign seen on samples but not proved for " + "; ".join(e.describe() for e in sampled)
        if require_certified:
            raise SignUndeterminedError(text + " (require_certified=True); raise max_boxes or shrink the region")
        warnings.warn(text, FeasibilityWarning, stacklevel=2)
    return FeasibilityConstraint(row, box, signs, method, lse_tolerance)
