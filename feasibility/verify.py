"""Feasibility of the CBF-QP over a region of states and parameters: sampled or gridded, optionally certified."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import ControlBox, as_box
from feasibility.certificate import Certificate
from feasibility.certify import certify as certify_region
from feasibility.diagnosis import Diagnosis, diagnose_rows
from feasibility.lp import chebyshev_margin, slack_margin
from feasibility.region import Region, ResolvedRegion

__all__ = ["RegionVerification", "verify_region", "evaluate_margins"]


@dataclass(frozen=True)
class RegionVerification:
    """Feasibility of the QP over a region (see :func:`verify_region`).

    Attributes
    ----------
    row_names : tuple of str
    box : ControlBox
    region : ResolvedRegion
    points : numpy.ndarray, shape (N, n + k)
        The sampled/gridded points ``z = (x, theta)``.
    margin : numpy.ndarray, shape (N,)
        Slack margin (row units): >= 0 iff the QP is feasible there.
    chebyshev : numpy.ndarray, shape (N,)
        Box-normalised Chebyshev radius.
    single_row : numpy.ndarray, shape (N, R)
        ``b_F`` of each row alone with the box.
    in_scope : numpy.ndarray, shape (N,), bool
        Points counted: inside the safe set ``{psi_i >= 0 for every row and i}`` (or the user's mask).
    counterexamples : tuple of Diagnosis
        Diagnoses (with Farkas certificates) of the worst infeasible points in scope.
    counterexample_points : numpy.ndarray, shape (K, n + k)
    certificate : Certificate or None
        Cell-by-cell proof of feasibility (``certify=True``).
    scope : str
        Which points count (``"safe"``, ``"all"``, or the callable's name).
    """

    row_names: tuple[str, ...]
    box: ControlBox
    region: ResolvedRegion
    points: np.ndarray
    margin: np.ndarray
    chebyshev: np.ndarray
    single_row: np.ndarray
    in_scope: np.ndarray
    counterexamples: tuple[Diagnosis, ...]
    counterexample_points: np.ndarray
    certificate: Certificate | None
    scope: str

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_in_scope(self) -> int:
        return int(self.in_scope.sum())

    @property
    def feasible(self) -> np.ndarray:
        return self.margin >= 0

    @property
    def fraction_feasible(self) -> float:
        """Fraction of the points in scope where the QP is feasible (NaN if none is in scope)."""
        n = self.n_in_scope
        return float(self.feasible[self.in_scope].mean()) if n else float("nan")

    @property
    def fraction_feasible_all(self) -> float:
        """Fraction of all points (in scope or not) where the QP is feasible."""
        return float(self.feasible.mean())

    @property
    def worst_margin(self) -> float:
        """Smallest slack margin over the points in scope (row units)."""
        return float(self.margin[self.in_scope].min()) if self.n_in_scope else float("nan")

    @property
    def worst_point(self) -> dict:
        """The point in scope with the smallest margin, by name."""
        if not self.n_in_scope:
            return {}
        idx = np.flatnonzero(self.in_scope)[np.argmin(self.margin[self.in_scope])]
        return self.point(idx)

    def point(self, index: int) -> dict:
        """A sampled point as ``{name: value}`` over the varying coordinates.

        Parameters
        ----------
        index : int
        """
        return {self.region.names[i]: float(self.points[index, i]) for i in self.region.varying}

    def row_fraction_feasible(self) -> dict:
        """Per row: fraction of points in scope where that row alone is feasible with the box."""
        if not self.n_in_scope:
            return dict.fromkeys(self.row_names, float("nan"))
        ok = (self.single_row[self.in_scope] >= 0).mean(axis=0)
        return {n: float(v) for n, v in zip(self.row_names, ok)}

    def describe(self) -> str:
        """Fractions, worst margin, per-row fractions, counterexamples and the certificate, in a few lines."""
        lines = [
            f"QP feasibility over {self.region!r} with rows {list(self.row_names)} and {self.box!r}:",
            f"  {self.n_points} points, {self.n_in_scope} in scope ({self.scope}); feasible: "
            f"{100 * self.fraction_feasible:.2f}% in scope, {100 * self.fraction_feasible_all:.2f}% of all",
            f"  worst margin {self.worst_margin:.4g} at {_fmt(self.worst_point)}",
            "  each row alone: " + ", ".join(f"{k} {100 * v:.2f}%" for k, v in self.row_fraction_feasible().items()),
        ]
        for d, z in zip(self.counterexamples, self.counterexample_points):
            pt = {self.region.names[i]: float(z[i]) for i in self.region.varying}
            lines.append(f"  counterexample {_fmt(pt)}: {d.describe()}")
        if self.certificate is not None:
            lines.append("  " + self.certificate.describe())
        return "\n".join(lines)


def evaluate_margins(rows: CompiledRows, box: ControlBox, points: np.ndarray) -> dict[str, np.ndarray]:
    """The QP's margins at points.

    Parameters
    ----------
    rows : CompiledRows
    box : ControlBox
    points : numpy.ndarray, shape (N, n + k)

    Returns
    -------
    dict
        ``margin``, ``chebyshev`` (N,), ``single_row`` (N, R), ``psi`` (N, P), ``A`` (N, R, q), ``c`` (N, R).
    """
    ev = rows.evaluate(points)
    margin, _ = slack_margin(ev["A"], ev["c"], box.u_min, box.u_max)
    radius, _ = chebyshev_margin(ev["A"], ev["c"], box.u_min, box.u_max)
    single = ev["c"] + box.support(ev["A"])
    return {"margin": margin, "chebyshev": radius, "single_row": single, "psi": ev["psi"], "A": ev["A"],
            "c": ev["c"]}


def verify_region(constraints, box, region: Region, *, n_samples: int = 20000,
                  grid: int | dict | None = None, rng: int | None = 0, scope: str | Callable = "safe",
                  n_counterexamples: int = 3, certify: bool = False, divisions: int = 4,
                  max_cells: int = 20000, time_limit: float = 60.0) -> RegionVerification:
    """Check feasibility of the CBF-QP (all rows + box) over a region.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max)
        The bounds (control units).
    region : Region
        Ranges of every state and parameter of the rows.
    n_samples : int
        Uniform random samples (plus the corners of the region); ignored when ``grid`` is given.
    grid : int or dict, optional
        Points per varying coordinate of a tensor grid instead of random samples.
    rng : int, optional
        Seed.
    scope : {"safe", "all"} or callable
        Which points count: ``"safe"`` = inside every ``C_i`` of every row (where an HOCBF needs the QP
        feasible), ``"all"``, or ``scope(points (N, n+k), psi (N, P)) -> mask (N,)``.
    n_counterexamples : int
        Number of worst infeasible points diagnosed (with Farkas certificates).
    certify : bool
        Also prove feasibility cell by cell (:func:`feasibility.certify`, claim ``"feasible"``; scope
        ``"safe"`` unless ``scope="all"``).
    divisions, max_cells : int
        Initial cells per varying coordinate and the cell budget of the certificate.
    time_limit : float
        Wall-clock budget of the certificate (s).

    Returns
    -------
    RegionVerification
    """
    cs = as_constraint_set(constraints, "constraints")
    box = as_box(box, names=cs.system.control_names, n_controls=cs.n_controls)
    if not isinstance(region, Region):
        raise TypeError(f"region must be a Region, got {type(region).__name__}")
    resolved = region.resolve(cs.system.state_names, cs.param_names)
    rows = CompiledRows(cs)
    points = resolved.grid(grid) if grid is not None else resolved.sample(n_samples, rng)
    out = evaluate_margins(rows, box, points)
    if scope == "safe":
        mask = np.all(out["psi"] >= 0, axis=1)
    elif scope == "all":
        mask = np.ones(points.shape[0], bool)
    elif callable(scope):
        mask = np.asarray(scope(points, out["psi"]), dtype=bool).reshape(-1)
        if mask.shape != (points.shape[0],):
            raise ValueError(f"scope(points, psi) must return a mask of shape ({points.shape[0]},), got {mask.shape}")
        scope = getattr(scope, "__name__", "custom")
    else:
        raise ValueError(f"scope must be 'safe', 'all' or a callable, got {scope!r}")
    bad = np.flatnonzero(mask & (out["margin"] < 0))
    worst = bad[np.argsort(out["margin"][bad])][: int(n_counterexamples)]
    diags = tuple(diagnose_rows(out["A"][i], out["c"][i], box, cs.row_names) for i in worst)
    certificate = None
    if certify:
        certificate = certify_region(cs, region, "feasible", box=box, scope="all" if scope == "all" else "safe",
                                     divisions=divisions, max_cells=max_cells, time_limit=time_limit)
    return RegionVerification(cs.row_names, box, resolved, points, out["margin"], out["chebyshev"],
                              out["single_row"], mask, diags, points[worst], certificate, str(scope))


def _fmt(point: dict) -> str:
    return "(" + ", ".join(f"{k}={v:.4g}" for k, v in point.items()) + ")"
