"""Feasibility CBFs: enforce ``b_F >= 0`` with further HOCBFs, iterate while the new rows conflict, report.

Level 1 turns the feasibility constraint ``b_F`` of each protected row (:mod:`feasibility.constraint`) into an
HOCBF of its own (relative degree decided structurally by :class:`hocbf.HOCBF`, class-K of the user's choice)
and adds it to the QP. The enlarged QP is **guaranteed** feasible at a state when one box corner ``u*``
satisfies every row there: when all rows share the sign pattern of ``L_g L_f^{m-1} b`` (same optimal corner) this
holds exactly where every row's own ``b_F`` is ``>= 0``. The new rows' ``b_F`` are not enforced by level 1, so
the new rows may themselves conflict with the bounds; level 2 then protects them in turn, and so on up to
``max_depth`` (an iterated, input-constrained CBF chain). What is left after the last level is reported.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import ControlBox, as_box
from feasibility.constraint import FeasibilityConstraint, feasibility_constraint
from feasibility.region import Region
from feasibility.signs import SignAnalysis, analyze_signs
from feasibility.verify import RegionVerification, verify_region
from hocbf.barrier import HOCBF
from hocbf.classk import ClassK
from hocbf.constraints import ConstraintSet
from hocbf.errors import NameMismatchError, RelativeDegreeError

__all__ = ["ChainLink", "LevelCheck", "Enlargement", "enlarge", "feasibility_cbf"]


@dataclass(frozen=True)
class ChainLink:
    """One feasibility CBF: ``constraint`` (``b_F`` of row ``source``) enforced by the HOCBF ``hocbf``.

    Attributes
    ----------
    level : int
        Level of the chain that added it (1 protects the original rows, 2 the rows of level 1, ...).
    source : str
        Name of the row whose feasibility constraint this is.
    constraint : FeasibilityConstraint
        ``b_F`` of row ``source`` under the box.
    hocbf : hocbf.HOCBF
        The new row that enforces ``b_F >= 0``.
    """

    level: int
    source: str
    constraint: FeasibilityConstraint
    hocbf: HOCBF


@dataclass(frozen=True)
class LevelCheck:
    """Feasibility of the QP with the rows up to one level, over the region's samples in the safe set.

    Attributes
    ----------
    level : int
        0 = the original rows only.
    verification : RegionVerification
    common_corner : numpy.ndarray or None
        The corner shared by every row's sign pattern (q,), None if the patterns differ.
    guaranteed : numpy.ndarray, shape (N,), bool
        Points where the common corner satisfies every row (the corner guarantee).
    """

    level: int
    verification: RegionVerification
    common_corner: np.ndarray | None
    guaranteed: np.ndarray

    @property
    def fraction_guaranteed(self) -> float:
        v = self.verification
        return float(self.guaranteed[v.in_scope].mean()) if v.n_in_scope else float("nan")

    @property
    def conflict_free(self) -> bool:
        """No sampled point in scope is infeasible."""
        v = self.verification
        return bool(np.all(v.margin[v.in_scope] >= 0))

    def describe(self) -> str:
        """One line: the level, its rows, the common corner, the guaranteed and feasible fractions, the worst margin."""
        v = self.verification
        corner = ("no common corner (sign patterns differ): guarantee only by the LP" if self.common_corner is None
                  else f"common corner {dict(zip(v.box.names, self.common_corner.tolist()))}")
        return (f"level {self.level} (rows {list(v.row_names)}): {corner}; guaranteed by the corner on "
                f"{100 * self.fraction_guaranteed:.2f}% of the {v.n_in_scope} safe samples, QP feasible on "
                f"{100 * v.fraction_feasible:.2f}%, worst margin {v.worst_margin:.4g}")


@dataclass(frozen=True)
class Enlargement:
    """The original rows plus their feasibility CBFs (see :func:`enlarge`).

    Attributes
    ----------
    base : hocbf.ConstraintSet
        The original rows.
    box : ControlBox
    links : tuple of ChainLink
        Every feasibility CBF added, level by level.
    constraints : hocbf.ConstraintSet
        Original rows followed by the new rows: give it to a SafetyFilter (or use :meth:`filter`).
    checks : tuple of LevelCheck
        Region checks after each level (empty without a region).
    stop_reason : str
    remaining : SignAnalysis or None
        Sign analysis of the last rows (what the next level would need).
    """

    base: ConstraintSet
    box: ControlBox
    links: tuple[ChainLink, ...]
    constraints: ConstraintSet
    checks: tuple[LevelCheck, ...]
    stop_reason: str
    remaining: tuple[SignAnalysis, ...] = field(default=())

    @property
    def depth(self) -> int:
        """Number of levels built."""
        return max((lk.level for lk in self.links), default=0)

    @property
    def new_rows(self) -> tuple[HOCBF, ...]:
        return tuple(lk.hocbf for lk in self.links)

    def filter(self, **kwargs):
        """A :class:`hocbf.filter.SafetyFilter` on :attr:`constraints` with this box.

        Parameters
        ----------
        **kwargs
            Further keyword arguments of :class:`hocbf.filter.SafetyFilter` (``u_min`` and ``u_max`` come from
            :attr:`box`).
        """
        try:
            from hocbf.filter import SafetyFilter
        except ImportError as err:  # the filter lives in the core package
            raise ImportError("hocbf.filter.SafetyFilter is not available in this installation") from err
        return SafetyFilter(self.constraints, u_min=self.box.u_min, u_max=self.box.u_max, **kwargs)

    def describe(self) -> str:
        """The chain level by level, the region checks, and what is left after the last level, in a few lines."""
        lines = [f"feasibility CBF chain on rows {list(self.base.row_names)} under {self.box!r}: "
                 f"{self.depth} level(s); stopped: {self.stop_reason}"]
        for lk in self.links:
            rd = lk.hocbf.relative_degree.describe()
            lines.append(f"  level {lk.level}: {lk.constraint.describe()}; enforced by HOCBF {lk.hocbf.name!r} "
                         f"({rd}, class-K {[a.name for a in lk.hocbf.class_k]})")
        lines += [f"  {chk.describe()}" for chk in self.checks]
        if self.checks and not self.checks[-1].conflict_free:
            ver = self.checks[-1].verification
            lines.append(f"  remaining after level {self.checks[-1].level}: QP infeasible on "
                         f"{100 * (1 - ver.fraction_feasible):.2f}% of the safe samples (worst margin "
                         f"{ver.worst_margin:.4g})")
            lines += [f"    e.g. {d.describe()}" for d in ver.counterexamples[:1]]
        for sa in self.remaining:
            if not sa.constant_signs:
                lines.append(f"  the next level would need the smooth form: {sa.describe().splitlines()[0]} "
                             f"changes sign for {list(sa.changing)}")
        return "\n".join(lines)


def feasibility_cbf(row: HOCBF, box, *, class_k: ClassK | Sequence[ClassK] | None = None, penalties=1.0,
                    region: Region | None = None, method: str = "corner", lse_tolerance: float | None = None,
                    name: str | None = None) -> HOCBF:
    """The HOCBF that enforces the feasibility constraint of ``row`` under ``box`` (one level).

    Parameters
    ----------
    row : hocbf.HOCBF
    box : ControlBox or (u_min, u_max)
    class_k, penalties
        Class-K functions and penalties of the new chain (as for :class:`hocbf.HOCBF`).
    region, method, lse_tolerance
        As for :func:`feasibility.feasibility_constraint`.
    name : str, optional
        Name of the new row (default ``"{row}_F"``).
    """
    fc = feasibility_constraint(row, box, region=region, method=method, lse_tolerance=lse_tolerance)
    return fc.to_hocbf(class_k=class_k, penalties=penalties, name=name)


def enlarge(constraints, box, *, rows: Sequence[str] | None = None, class_k: ClassK | Sequence[ClassK] | None = None,
            penalties=1.0, max_depth: int = 1, region: Region | None = None, method: str = "corner",
            lse_tolerance: float | None = None, stop_when_conflict_free: bool = True, n_samples: int = 20000,
            rng: int | None = 0, name: str | None = None) -> Enlargement:
    """Add feasibility CBFs to a set of rows, iterating while the new rows conflict with the bounds.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
        The original rows.
    box : ControlBox or (u_min, u_max)
    rows : sequence of str, optional
        Names of the rows to protect (default: all).
    class_k : ClassK or sequence, optional
        Class-K functions of every new chain (default linear).
    penalties : float, str, or sequence
        Penalties of every new chain.
    max_depth : int
        Largest number of levels (>= 1).
    region : Region, optional
        Needed for state-dependent signs and for the conflict checks; without it exactly ``max_depth`` levels
        are built, unchecked.
    method, lse_tolerance
        Form of each feasibility constraint (:func:`feasibility.feasibility_constraint`).
    stop_when_conflict_free : bool
        Stop as soon as no sampled safe state is infeasible.
    n_samples : int
        Samples of the region for the checks.
    rng : int, optional
    name : str, optional
        Name of the enlarged ConstraintSet.

    Returns
    -------
    Enlargement
    """
    base = as_constraint_set(constraints, "constraints")
    box = as_box(box, names=base.system.control_names, n_controls=base.n_controls)
    if int(max_depth) < 1:
        raise ValueError(f"max_depth must be >= 1, got {max_depth}")
    names = list(base.row_names) if rows is None else [str(r) for r in rows]
    unknown = sorted(set(names) - set(base.row_names))
    if unknown:
        raise NameMismatchError(f"rows: unknown row names {unknown}; the constraints have {list(base.row_names)}")
    all_rows = list(base.constraints)
    current = [r for r in base.constraints if r.name in names]
    origin = {r.name: r.name for r in current}
    links: list[ChainLink] = []
    checks: list[LevelCheck] = []
    if region is not None:
        checks.append(_check(all_rows, box, region, n_samples, rng, 0))
        if checks[-1].conflict_free and stop_when_conflict_free:
            return Enlargement(base, box, (), base, tuple(checks), "the original rows are conflict-free on the "
                               "region samples: nothing to add")
    reason = f"depth limit {max_depth} reached"
    for level in range(1, int(max_depth) + 1):
        new = []
        for r in current:
            fc = feasibility_constraint(r, box, region=region, method=method, lse_tolerance=lse_tolerance)
            try:
                h = fc.to_hocbf(class_k=class_k, penalties=penalties, name=f"{origin[r.name]}_F{level}")
            except RelativeDegreeError as err:
                reason = f"level {level}: the feasibility constraint of {r.name!r} cannot be enforced by a CBF ({err})"
                break
            new.append(ChainLink(level, r.name, fc, h))
            origin[h.name] = origin[r.name]
        else:
            links += new
            all_rows += [lk.hocbf for lk in new]
            current = [lk.hocbf for lk in new]
            if region is not None:
                checks.append(_check(all_rows, box, region, n_samples, rng, level))
                if checks[-1].conflict_free and stop_when_conflict_free:
                    reason = f"conflict-free on the region samples after level {level}"
                    break
            continue
        break
    remaining = ()
    if region is not None:
        remaining = tuple(analyze_signs(r, region) for r in current)
    cs = ConstraintSet(all_rows, name=name or f"{base.name}_enlarged")
    return Enlargement(base, box, tuple(links), cs, tuple(checks), reason, remaining)


def _check(rows: list[HOCBF], box: ControlBox, region: Region, n_samples: int, rng, level: int) -> LevelCheck:
    ver = verify_region(rows, box, region, n_samples=n_samples, rng=rng)
    corner = _common_corner(rows, box, region)
    if corner is None:
        guaranteed = np.zeros(ver.n_points, bool)
    else:
        ev = CompiledRows(as_constraint_set(rows)).evaluate(ver.points)
        vals = np.einsum("nrq,q->nr", ev["A"], corner) + ev["c"]
        guaranteed = np.all(vals >= 0, axis=1)
    return LevelCheck(level, ver, corner, guaranteed)


def _common_corner(rows: list[HOCBF], box: ControlBox, region: Region) -> np.ndarray | None:
    patterns = []
    for r in rows:
        sa = analyze_signs(r, region)
        if not sa.constant_signs:
            return None
        patterns.append(sa.signs)
    pat = np.array(patterns)
    pos, neg = np.any(pat > 0, axis=0), np.any(pat < 0, axis=0)
    if np.any(pos & neg):
        return None
    return np.where(pos, box.u_max, box.u_min)
