"""Regularity of HOCBF rows and the initial-condition check of Theorem 1.

* **Regularity**: the HOCBF condition can only be enforced on the boundary of the safe set if the control
  enters there, i.e. ``L_g L_f^{m-1} b != 0`` on the boundary of ``C = C_1 ∩ ... ∩ C_m``. Boundary states are found
  by bisection on segments between sampled states inside and outside ``C`` (on ``min_i psi_{i-1} = 0``); the
  norm of the row there is reported, with the relative degree (uniform or mixed, structural) and the sign
  analysis of each entry.
* **Theorem 1**: forward invariance of ``C`` needs the initial state in every ``C_i = {psi_{i-1} >= 0}``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from feasibility._rows import as_constraint_set
from feasibility.region import Region
from feasibility.signs import SignAnalysis, analyze_signs
from hocbf import _symbols as sym
from hocbf.backends import evaluator
from hocbf.barrier import HOCBF
from hocbf.lie import RelativeDegree

__all__ = ["RegularityReport", "check_regularity", "InitialConditionReport", "check_initial_conditions"]


@dataclass(frozen=True)
class RegularityReport:
    """Regularity of one HOCBF row over a region (see :func:`check_regularity`).

    Attributes
    ----------
    row : str
    relative_degree : hocbf.RelativeDegree
    signs : SignAnalysis
    boundary_points : numpy.ndarray, shape (K, n + k)
        States/parameters on the boundary of ``C`` found by bisection.
    norms : numpy.ndarray, shape (K,)
        ``||L_g L_f^{m-1} b||_2`` at those points.
    tol : float
        Norms at or below ``tol`` count as singular.
    names : tuple of str
        Coordinate names of the points.
    """

    row: str
    relative_degree: RelativeDegree
    signs: SignAnalysis
    boundary_points: np.ndarray
    norms: np.ndarray
    tol: float
    names: tuple[str, ...]

    @property
    def n_boundary(self) -> int:
        return int(self.norms.size)

    @property
    def min_norm(self) -> float:
        return float(self.norms.min()) if self.norms.size else float("nan")

    @property
    def singular_points(self) -> np.ndarray:
        """Boundary points where the row's control coefficients vanish (``norm <= tol``)."""
        return self.boundary_points[self.norms <= self.tol]

    @property
    def regular(self) -> bool:
        """True when boundary points were found and the row is nonzero at every one, with a uniform degree."""
        return self.n_boundary > 0 and self.min_norm > self.tol and self.relative_degree.is_uniform

    def describe(self) -> str:
        """The relative degree, ``||L_g L_f^(m-1) b||`` on the boundary states, a singular point, the signs."""
        lines = [f"regularity of {self.row!r}: {self.relative_degree.describe()}"]
        if not self.n_boundary:
            lines.append("  no boundary state of C found in the region (C covers it, or misses it)")
        else:
            sing = self.singular_points
            lines.append(f"  ||L_g L_f^(m-1) b|| on {self.n_boundary} boundary states of C: min {self.min_norm:.4g} "
                         f"(singular below {self.tol:.3g}: {sing.shape[0]} states)")
            if sing.shape[0]:
                pt = ", ".join(f"{n}={v:.4g}" for n, v in zip(self.names, sing[0]))
                lines.append(f"  e.g. singular at ({pt})")
        lines += ["  " + line for line in self.signs.describe().splitlines()]
        return "\n".join(lines)


def check_regularity(row: HOCBF, region: Region, n_samples: int = 4096, tol: float | None = None,
                     rng: int | None = 0, bisection_steps: int = 40, max_boundary: int = 2000) -> RegularityReport:
    """Check ``L_g L_f^{m-1} b != 0`` on sampled boundary states of ``C`` and the sign of each entry.

    Parameters
    ----------
    row : hocbf.HOCBF
    region : Region
        Ranges of every state and parameter of the row.
    n_samples : int
        Samples used to find states inside and outside ``C``.
    tol : float, optional
        Singular threshold of the norm (row units per control unit); default ``1e-6`` times the median norm
        over the samples.
    rng : int, optional
    bisection_steps : int
        Bisection iterations per boundary point (each halves the segment).
    max_boundary : int
        Largest number of boundary points.
    """
    if not isinstance(row, HOCBF):
        raise TypeError(f"row must be an HOCBF, got {type(row).__name__}")
    sysm = row.system
    resolved = region.resolve(sysm.state_names, row.param_names)
    z = ca.vertcat(sysm.x, row.theta)
    fn = ca.Function(f"{row.name}_regularity", [z], [ca.mmin(ca.vertcat(*row.psi)), ca.densify(row.A).T],
                     ["z"], ["phi", "A"])
    ev = evaluator(fn, "numpy", {"phi": (), "A": (sysm.n_controls,)})
    rng = np.random.default_rng(rng)
    pts = resolved.sample(n_samples, rng)
    with np.errstate(all="ignore"):
        out = ev(pts)
    phi, norms_all = np.asarray(out["phi"]).reshape(-1), np.linalg.norm(np.asarray(out["A"]), axis=1)
    inside, outside = pts[phi > 0], pts[phi < 0]
    k = min(inside.shape[0], outside.shape[0], int(max_boundary))
    boundary = np.zeros((0, pts.shape[1]))
    if k:
        a = inside[rng.choice(inside.shape[0], k, replace=False)]
        b = outside[rng.choice(outside.shape[0], k, replace=False)]
        for _ in range(int(bisection_steps)):
            m = 0.5 * (a + b)
            with np.errstate(all="ignore"):
                pm = np.asarray(ev(m)["phi"]).reshape(-1)
            a = np.where((pm > 0)[:, None], m, a)
            b = np.where((pm > 0)[:, None], b, m)
        boundary = 0.5 * (a + b)
    with np.errstate(all="ignore"):
        norms = np.linalg.norm(np.asarray(ev(boundary)["A"]).reshape(-1, sysm.n_controls), axis=1) if k \
            else np.zeros(0)
    if tol is None:
        finite = norms_all[np.isfinite(norms_all)]
        tol = 1e-6 * float(np.median(finite)) if finite.size else 0.0
    signs = analyze_signs(row, region, rng=0)
    return RegularityReport(row.name, row.relative_degree, signs, boundary, norms, float(tol), resolved.names)


@dataclass(frozen=True)
class InitialConditionReport:
    """Theorem 1 check: is ``x0`` in every ``C_i = {psi_{i-1} >= 0}`` of every row?

    Attributes
    ----------
    values : dict
        ``{row: psi values (m,)}`` at ``x0``.
    tol : float
    """

    values: dict
    tol: float

    @property
    def ok(self) -> bool:
        return all(np.all(v >= -self.tol) for v in self.values.values())

    @property
    def violations(self) -> list[tuple[str, int, float]]:
        """``(row, i, psi_{i-1}(x0))`` for every set ``C_i`` that misses ``x0``."""
        return [(r, i + 1, float(p)) for r, v in self.values.items() for i, p in enumerate(v) if p < -self.tol]

    def describe(self) -> str:
        """One line: ``x0`` lies in every ``C_i`` (with the least ``psi`` per row), or which sets miss it."""
        if self.ok:
            return "Theorem 1 initial condition: x0 lies in every C_i of every row " + ", ".join(
                f"{r}: min psi {float(np.min(v)):.4g}" for r, v in self.values.items())
        bad = "; ".join(f"{r}: x0 not in C_{i} (psi_{i - 1} = {p:.4g})" for r, i, p in self.violations)
        return f"Theorem 1 initial condition FAILS: {bad} (forward invariance is not guaranteed from x0)"


def check_initial_conditions(constraints, x0, params=None, tol: float = 0.0) -> InitialConditionReport:
    """Check ``x0`` against every ``C_i`` of every row (Theorem 1).

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    x0 : array_like, shape (n,)
        Initial state.
    params : mapping or array_like, optional
        Parameter values of the rows (of the ConstraintSet; a mapping must name each one).
    tol : float
        ``psi >= -tol`` counts as inside.
    """
    cs = as_constraint_set(constraints, "constraints")
    x0 = sym.as_numeric(x0, cs.n_states, "x0", cs.system.state_names)
    theta = cs.params_vector(params)
    values = {}
    for row in cs.constraints:
        sub = {n: theta[cs.param_names.index(n)] for n in row.param_names}
        values[row.name] = row.evaluate(x0, sub)[2]
    return InitialConditionReport(values, float(tol))
