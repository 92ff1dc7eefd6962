"""Feasibility diagnosis of the CBF-QP at one state: LP margins, conflicting rows, Farkas certificate.

The QP's constraints ``A u + c >= 0, u_min <= u <= u_max`` are written ``G u <= h`` with
``G = [-A; I; -I]``, ``h = [c; u_max; -u_min]``. By Farkas' lemma they are infeasible iff some ``y >= 0`` has
``G^T y = 0`` and ``h^T y < 0``; such a ``y`` is found by the LP ``min h^T y s.t. G^T y = 0, y >= 0, sum y = 1``
(cvxpy, a simplex solver so ``y`` is a vertex and its support a small conflicting subset). The certificate is
verified in exact terms of the original data: with the residual ``r = G^T y``, every ``u`` of the box has
``y^T (G u - h) >= -h^T y - support_box(-r)``, so ``gap = -h^T y - support_box(-r) > 0`` proves infeasibility
even though ``r`` is not exactly zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import ControlBox, as_box
from feasibility.errors import CertificateError
from feasibility.lp import chebyshev_margin, slack_margin
from hocbf.errors import SolverError

__all__ = ["FarkasCertificate", "Diagnosis", "diagnose", "diagnose_rows", "farkas_certificate"]

_LP_SOLVERS = ("HIGHS", "CLARABEL")


@dataclass(frozen=True)
class FarkasCertificate:
    """A proof that ``G u <= h`` has no solution: ``y >= 0``, ``G^T y ~ 0``, ``h^T y < 0``.

    Attributes
    ----------
    y : numpy.ndarray, shape (R + 2 q,)
        Multipliers of ``[rows; u <= u_max; -u <= -u_min]`` (original scaling).
    labels : tuple of str
        One label per entry of ``y``: row names, ``"u_max[name]"``, ``"u_min[name]"``.
    G : numpy.ndarray, shape (R + 2 q, q)
    h : numpy.ndarray, shape (R + 2 q,)
    box : ControlBox
    """

    y: np.ndarray
    labels: tuple[str, ...]
    G: np.ndarray
    h: np.ndarray
    box: ControlBox

    @property
    def residual(self) -> np.ndarray:
        """``G^T y`` (q,), zero for an exact certificate."""
        return self.G.T @ self.y

    @property
    def gap(self) -> float:
        """``-h^T y - support_box(-G^T y)``; positive proves infeasibility (units of the scaled rows)."""
        r = self.residual
        return float(-self.h @ self.y - self.box.support(-r))

    @property
    def support(self) -> tuple[str, ...]:
        """Labels of the constraints in the certificate (``y_i > 0``): a conflicting subset."""
        ymax = float(np.max(self.y)) if self.y.size else 0.0
        return tuple(lab for lab, yi in zip(self.labels, self.y) if yi > 1e-9 * ymax)

    def verify(self, tol: float = 1e-12, raise_on_failure: bool = False) -> bool:
        """Check ``y >= 0`` and ``gap > tol * scale``; optionally raise :class:`CertificateError`.

        Parameters
        ----------
        tol : float
            Relative tolerance (dimensionless): the gap must exceed ``tol * |h|^T |y|``.
        raise_on_failure : bool
            Raise :class:`CertificateError` (naming the smallest ``y`` and the gap) instead of returning False.

        Returns
        -------
        bool
            True when the certificate proves infeasibility.
        """
        scale = float(np.abs(self.h) @ np.abs(self.y)) + 1e-300
        ok = bool(np.all(self.y >= 0) and np.all(np.isfinite(self.y)) and self.gap > tol * scale)
        if not ok and raise_on_failure:
            raise CertificateError(
                f"Farkas certificate does not verify: min y = {np.min(self.y):.3g}, gap = {self.gap:.3g} "
                f"(needs > {tol * scale:.3g})"
            )
        return ok


@dataclass(frozen=True)
class Diagnosis:
    """Feasibility of the CBF-QP at one state (see :func:`diagnose`).

    Attributes
    ----------
    feasible : bool
    chebyshev_radius : float
        Box-normalised Chebyshev radius (dimensionless, <= 1; < 0 or -inf when infeasible).
    chebyshev_centre : numpy.ndarray, shape (q,)
        Centre of that ball (control units); NaN when the LP has no point.
    slack_margin : float
        ``max_{u in box} min_i (a_i u + c_i)`` (row units); >= 0 iff feasible.
    single_row_margins : dict
        ``b_F`` of each row alone with the box (row units); a negative one conflicts with the bounds by itself.
    conflicting : tuple of str
        When infeasible: the support of the Farkas certificate (rows and bounds in conflict).
    binding : tuple of str
        When feasible: rows and bounds that touch the Chebyshev ball.
    certificate : FarkasCertificate or None
    row_names, control_names : tuple of str
    """

    feasible: bool
    chebyshev_radius: float
    chebyshev_centre: np.ndarray
    slack_margin: float
    single_row_margins: dict
    conflicting: tuple[str, ...]
    binding: tuple[str, ...]
    certificate: FarkasCertificate | None
    row_names: tuple[str, ...]
    control_names: tuple[str, ...]

    def describe(self) -> str:
        """One line: feasible or not, the margins, the binding or conflicting rows and bounds, the certificate."""
        singles = ", ".join(f"{k}: {v:.4g}" for k, v in self.single_row_margins.items())
        if self.feasible:
            centre = ", ".join(f"{n}={u:.4g}" for n, u in zip(self.control_names, self.chebyshev_centre))
            return (f"feasible: Chebyshev radius {self.chebyshev_radius:.4g} of the box at ({centre}), slack margin "
                    f"{self.slack_margin:.4g}; binding {list(self.binding)}; single-row b_F {{{singles}}}")
        cert = self.certificate
        proof = "no certificate" if cert is None else (
            f"Farkas certificate {'verified' if cert.verify() else 'NOT verified'} (gap {cert.gap:.3g})")
        return (f"INFEASIBLE: slack margin {self.slack_margin:.4g}; conflicting {list(self.conflicting)}; {proof}; "
                f"single-row b_F {{{singles}}}")


def _system(A, c, box):
    q = box.n_controls
    G = np.vstack([-A, np.eye(q), -np.eye(q)])
    h = np.concatenate([c, box.u_max, -box.u_min])
    return G, h


def _labels(row_names, box):
    return tuple(row_names) + tuple(f"u_max[{n}]" for n in box.names) + tuple(f"u_min[{n}]" for n in box.names)


def _solve(problem):
    import cvxpy as cp

    last = None
    for name in _LP_SOLVERS:
        if name not in cp.installed_solvers():
            continue
        try:
            problem.solve(solver=name)
        except cp.SolverError as err:  # try the next solver
            last = err
            continue
        if problem.status in ("optimal", "optimal_inaccurate", "infeasible", "unbounded"):
            return problem.status
    raise SolverError(f"no LP solver among {_LP_SOLVERS} solved the diagnosis LP ({last})")


def farkas_certificate(A, c, box: ControlBox, row_names=None) -> FarkasCertificate | None:
    """A verified Farkas certificate of ``A u + c >= 0, u in box`` or None if the system is feasible.

    Parameters
    ----------
    A : array_like, shape (R, q)
    c : array_like, shape (R,)
    box : ControlBox
    row_names : sequence of str, optional
    """
    import cvxpy as cp

    A, c = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(c, dtype=float).reshape(-1)
    row_names = tuple(row_names) if row_names is not None else tuple(f"row{i}" for i in range(A.shape[0]))
    G, h = _system(A, c, box)
    norms = np.linalg.norm(G, axis=1)
    scale = np.where(norms > 0, norms, np.maximum(np.abs(h), 1.0))
    Gs, hs = G / scale[:, None], h / scale
    y = cp.Variable(G.shape[0], nonneg=True)
    prob = cp.Problem(cp.Minimize(hs @ y), [Gs.T @ y == 0, cp.sum(y) == 1])
    status = _solve(prob)
    if status != "optimal" and status != "optimal_inaccurate":
        return None
    if prob.value >= 0:
        return None
    y_orig = np.maximum(np.asarray(y.value).reshape(-1), 0.0) / scale
    cert = FarkasCertificate(y_orig, _labels(row_names, box), G, h, box)
    return cert if cert.verify() else None


def diagnose_rows(A, c, box: ControlBox, row_names=None, tol: float = 1e-9) -> Diagnosis:
    """Diagnose numeric rows ``A u + c >= 0`` with the box.

    Uses the exact vertex LPs of :mod:`feasibility.lp` for the margins (cvxpy only for the Chebyshev centre
    when ``q > 3``) and cvxpy for the Farkas certificate.

    Parameters
    ----------
    A : array_like, shape (R, q)
        Row coefficients (row units per control unit).
    c : array_like, shape (R,)
        Row offsets (row units).
    box : ControlBox
        The bounds ``u_min <= u <= u_max`` (control units).
    row_names : sequence of str, optional
        One name per row (default ``row0, row1, ...``), used in the labels of the binding and conflicting sets.
    tol : float
        Relative feasibility tolerance (dimensionless): feasible when the slack margin is
        ``>= -tol * (1 + max_i |c_i|)``.

    Returns
    -------
    Diagnosis
    """
    A, c = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(c, dtype=float).reshape(-1)
    if A.shape != (c.size, box.n_controls):
        raise ValueError(f"A must have shape ({c.size}, {box.n_controls}), got {A.shape}")
    row_names = tuple(row_names) if row_names is not None else tuple(f"row{i}" for i in range(A.shape[0]))
    radius, centre = chebyshev_margin(A[None], c[None], box.u_min, box.u_max)
    margin, _ = slack_margin(A[None], c[None], box.u_min, box.u_max)
    radius, centre, margin = float(radius[0]), centre[0], float(margin[0])
    singles = {n: float(ci + box.support(ai)) for n, ai, ci in zip(row_names, A, c)}
    feasible = margin >= -tol * (1.0 + float(np.abs(c).max(initial=0.0)))
    certificate, conflicting, binding = None, (), ()
    if feasible:
        if np.all(np.isfinite(centre)):
            s = (centre - box.mid) / np.where(box.half_width > 0, box.half_width, 1.0)
            a_s = A * box.half_width
            slack_rows = (a_s @ s + c + A @ box.mid) - radius * np.linalg.norm(a_s, axis=1)
            slack_box = np.concatenate([1 - s - radius, 1 + s - radius])
            labels = _labels(row_names, box)
            slack_all = np.concatenate([slack_rows / np.maximum(np.linalg.norm(a_s, axis=1), 1e-300), slack_box])
            binding = tuple(lab for lab, sl in zip(labels, slack_all) if abs(sl) <= 1e-7)
    else:
        certificate = farkas_certificate(A, c, box, row_names)
        if certificate is not None:
            conflicting = certificate.support
    return Diagnosis(bool(feasible), radius, centre, margin, singles, conflicting, binding, certificate,
                     row_names, box.names)


def diagnose(constraints, box, x, params=None) -> Diagnosis:
    """Is the CBF-QP (every row of ``constraints`` and the box) feasible at state ``x``?

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max)
        The bounds (control units).
    x : array_like, shape (n,)
        State (state units).
    params : mapping or array_like, optional
        Parameter values of the rows (a mapping must name each one).

    Returns
    -------
    Diagnosis
        LP margins, per-row feasibility, and when infeasible the conflicting rows with a verified Farkas
        certificate.

    Examples
    --------
    >>> d = diagnose(cs, ([-7, -1], [7, 1]), x, params)    # doctest: +SKIP
    >>> d.feasible, d.conflicting                          # doctest: +SKIP
    (False, ('obs0', 'u_min[a]'))
    """
    cs = as_constraint_set(constraints, "constraints")
    box = as_box(box, names=cs.system.control_names, n_controls=cs.n_controls)
    ev = CompiledRows(cs).evaluate(CompiledRows(cs).stack(x, params)[None])
    return diagnose_rows(ev["A"][0], ev["c"][0], box, cs.row_names)
