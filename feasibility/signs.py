"""Sign analysis of the control coefficients ``L_g L_f^{m-1} b`` of an HOCBF row.

For each control ``u_j`` the entry ``a_j(x, theta)`` of the row ``a u + c >= 0`` is classified:

* ``"zero"``: structurally zero (the control does not enter the row);
* ``"constant"``: a number (no symbols), its sign exact;
* ``"certified"``: a rigorous interval enclosure over the region (after bisection) has one sign;
* ``"sampled"``: every sample has one sign but the enclosure could not prove it within the budget;
* ``"changes"``: samples of both strict signs were found (witness states are kept);
* ``"unknown"``: the entry depends on states or parameters and no region was given.

Only the first three justify the smooth corner form of the feasibility constraint without caveat.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from feasibility._rows import check_scalar_params
from feasibility.interval import IntervalFunction
from feasibility.region import Region, ResolvedRegion
from hocbf import _symbols as sym
from hocbf.backends import evaluator
from hocbf.barrier import HOCBF

__all__ = ["EntrySign", "SignAnalysis", "analyze_signs", "refine_sign"]

_CERTAIN = ("zero", "constant", "certified")


@dataclass(frozen=True)
class EntrySign:
    """Sign of one entry ``a_j`` of ``L_g L_f^{m-1} b`` over a region.

    Attributes
    ----------
    control : str
        Name of ``u_j``.
    sign : int or None
        ``+1`` (``a_j >= 0``), ``-1`` (``a_j <= 0``), ``0`` (identically zero), None (changes or unknown).
    status : str
        One of ``zero, constant, certified, sampled, changes, unknown`` (see the module docstring).
    depends_on : tuple of str
        Symbols the entry depends on.
    lower, upper : float
        Range of ``a_j``: the interval enclosure over the region when certified, else the sampled range.
    witnesses : dict
        For ``changes``: ``{"positive": {name: value}, "negative": {name: value}}`` (states and parameters).
    uncertified_fraction : float
        For ``sampled``: the fraction of the region volume the bisection could not prove.
    """

    control: str
    sign: int | None
    status: str
    depends_on: tuple[str, ...] = ()
    lower: float = float("nan")
    upper: float = float("nan")
    witnesses: dict = field(default_factory=dict)
    uncertified_fraction: float = 0.0

    @property
    def is_constant_sign(self) -> bool:
        """True when one box corner is optimal for this entry on the whole region (``sign`` is not None)."""
        return self.sign is not None

    @property
    def is_certain(self) -> bool:
        """True when the sign is proved (structurally, exactly, or by interval arithmetic)."""
        return self.status in _CERTAIN

    def describe(self) -> str:
        """One line: the control, the sign and how it is known (or the witnesses of a sign change)."""
        rng = "" if np.isnan(self.lower) else f" in [{self.lower:.4g}, {self.upper:.4g}]"
        if self.status == "zero":
            return f"{self.control}: identically zero (does not enter the row)"
        if self.status == "changes":
            pos, neg = self.witnesses.get("positive", {}), self.witnesses.get("negative", {})
            return (f"{self.control}: CHANGES SIGN{rng} (positive at {_fmt_point(pos)}, negative at "
                    f"{_fmt_point(neg)}); no single box corner is optimal")
        if self.status == "unknown":
            return f"{self.control}: sign unknown (depends on {list(self.depends_on)}; give a region)"
        word = "nonnegative" if self.sign > 0 else "nonpositive"
        how = {"constant": "exact constant", "certified": "proved by interval arithmetic",
               "sampled": f"sampled only, {100 * self.uncertified_fraction:.2g}% of the region unproved"}[self.status]
        return f"{self.control}: {word}{rng} ({how})"


@dataclass(frozen=True)
class SignAnalysis:
    """Signs of every entry of one row's ``L_g L_f^{m-1} b`` (see :func:`analyze_signs`).

    Attributes
    ----------
    row : str
        Name of the analysed row.
    entries : tuple of EntrySign
        One per control, in the order of the system's controls (q entries).
    region : Region or None
        The region the signs hold on; None when no region was given (only structural signs are known).
    """

    row: str
    entries: tuple[EntrySign, ...]
    region: Region | None = None

    @property
    def constant_signs(self) -> bool:
        """True when every entry keeps one sign on the region (the corner form is exact there)."""
        return all(e.is_constant_sign for e in self.entries)

    @property
    def certain(self) -> bool:
        """True when every sign is proved, not just sampled."""
        return all(e.is_certain for e in self.entries)

    @property
    def signs(self) -> np.ndarray:
        """Entry signs (q,) in {-1, 0, +1}; raises ValueError if some entry changes sign or is unknown."""
        bad = [e.control for e in self.entries if e.sign is None]
        if bad:
            raise ValueError(f"row {self.row!r}: the sign of the entries for {bad} is not constant/known")
        return np.array([e.sign for e in self.entries], dtype=int)

    @property
    def changing(self) -> tuple[str, ...]:
        """Controls whose entries change sign (or are unknown)."""
        return tuple(e.control for e in self.entries if e.sign is None)

    def describe(self) -> str:
        """The row, then one line per entry (:meth:`EntrySign.describe`)."""
        lines = [f"sign of L_g L_f^(m-1) b for row {self.row!r}:"]
        lines += [f"  {e.describe()}" for e in self.entries]
        return "\n".join(lines)


def analyze_signs(row: HOCBF, region: Region | None = None, n_samples: int = 4096, max_boxes: int = 20000,
                  rng: int | np.random.Generator | None = 0, entries=None) -> SignAnalysis:
    """Classify the sign of each entry of ``L_g L_f^{m-1} b`` of ``row``, symbolically and over ``region``.

    Parameters
    ----------
    row : hocbf.HOCBF
        The row ``A(x, theta) u + c(x, theta) >= 0``; its ``A`` (1, q) is analysed.
    region : Region, optional
        States and parameter ranges. Without it, only structural zeros and constants are decided.
    n_samples : int
        Random samples (plus the region's corners) used to look for a sign change.
    max_boxes : int
        Budget of interval evaluations for the bisection that proves a sampled sign.
    rng : int or numpy.random.Generator, optional
        Seed of the samples.
    entries : casadi.SX, optional
        Analyse this (1, q) row of coefficients instead of ``row.A`` (same symbols).

    Returns
    -------
    SignAnalysis
    """
    if not isinstance(row, HOCBF):
        raise TypeError(f"row must be an HOCBF, got {type(row).__name__}")
    sysm = row.system
    A = row.A if entries is None else ca.SX(entries)
    if region is not None:
        check_scalar_params(row, f"row {row.name!r}")
    resolved = region.resolve(sysm.state_names, row.param_names) if region is not None else None
    z = ca.vertcat(sysm.x, row.theta)
    samples = None
    out = []
    for j, cname in enumerate(sysm.control_names):
        a = A[0, j]
        deps = tuple(sorted(sym.free_symbol_names(a)))
        if sym.is_structural_zero(a):
            out.append(EntrySign(cname, 0, "zero"))
            continue
        if not deps:
            value = float(ca.evalf(a))
            out.append(EntrySign(cname, int(np.sign(value)), "constant", (), value, value))
            continue
        if resolved is None:
            out.append(EntrySign(cname, None, "unknown", deps))
            continue
        fn = ca.Function(f"{row.name}_a{j}", [z], [a])
        if samples is None:
            samples = resolved.sample(n_samples, rng)
        with np.errstate(all="ignore"):
            values = np.asarray(evaluator(fn, "numpy")(samples)[fn.name_out()[0]]).reshape(-1)
        out.append(_classify(cname, deps, fn, values, samples, resolved, max_boxes))
    return SignAnalysis(row.name, tuple(out), region)


def _classify(cname, deps, fn, values, samples, resolved: ResolvedRegion, max_boxes: int) -> EntrySign:
    finite = np.isfinite(values)
    pos, neg = finite & (values > 0), finite & (values < 0)
    names = resolved.names
    if pos.any() and neg.any():
        wit = {"positive": dict(zip(names, samples[np.argmax(np.where(pos, values, -np.inf))].tolist())),
               "negative": dict(zip(names, samples[np.argmin(np.where(neg, values, np.inf))].tolist()))}
        return EntrySign(cname, None, "changes", deps, float(values[finite].min()), float(values[finite].max()), wit)
    sign = 1 if pos.any() else -1 if neg.any() else 0
    if sign == 0:  # zero at every sample but not structurally: treat as sampled nonnegative
        sign = 1
    proved, frac, lo, hi, witness = refine_sign(fn, resolved, sign, max_boxes)
    if witness is not None:
        key = "negative" if sign > 0 else "positive"
        other = "positive" if sign > 0 else "negative"
        ref = samples[np.argmax(np.abs(values))]
        wit = {key: dict(zip(names, witness.tolist())), other: dict(zip(names, ref.tolist()))}
        return EntrySign(cname, None, "changes", deps, float(np.nanmin(values)), float(np.nanmax(values)), wit)
    if proved:
        return EntrySign(cname, sign, "certified", deps, lo, hi)
    return EntrySign(cname, sign, "sampled", deps, float(np.nanmin(values)), float(np.nanmax(values)),
                     uncertified_fraction=frac)


def refine_sign(fn: ca.Function, region: ResolvedRegion, sign: int, max_boxes: int = 20000
                ) -> tuple[bool, float, float, float, np.ndarray | None]:
    """Prove ``sign * fn(z) >= 0`` on the region by interval bisection.

    Parameters
    ----------
    fn : casadi.Function
        Scalar SX function of the stacked ``z`` (n + k,).
    region : ResolvedRegion
    sign : {+1, -1}
    max_boxes : int
        Budget of boxes evaluated.

    Returns
    -------
    proved : bool
    unproved_fraction : float
        Volume fraction of the region left undecided.
    lower, upper : float
        Hull of the enclosures over the final boxes.
    witness : numpy.ndarray or None
        A box centre where ``sign * fn < 0`` (a sign change), if one was found.
    """
    f_int = IntervalFunction(fn)
    f_num = evaluator(fn, "numpy")
    var = region.varying
    width = np.where(region.hi > region.lo, region.hi - region.lo, 1.0)
    lo, hi = region.lo[None, :].copy(), region.hi[None, :].copy()
    vol = np.ones(1)
    evaluated, unproved = 0, 0.0
    hull_lo, hull_hi = np.inf, -np.inf
    while lo.shape[0] and evaluated < max_boxes:
        evaluated += lo.shape[0]
        e_lo, e_hi = f_int([lo], [hi])[0]
        e_lo, e_hi = e_lo[:, 0], e_hi[:, 0]
        done = (sign * np.where(sign > 0, e_lo, e_hi) >= 0) & np.isfinite(e_lo) & np.isfinite(e_hi)
        hull_lo = min(hull_lo, float(np.min(e_lo[done], initial=np.inf)))
        hull_hi = max(hull_hi, float(np.max(e_hi[done], initial=-np.inf)))
        lo, hi, vol = lo[~done], hi[~done], vol[~done]
        if not lo.shape[0]:
            break
        centre = 0.5 * (lo + hi)
        with np.errstate(all="ignore"):
            cval = np.asarray(f_num(centre)[fn.name_out()[0]]).reshape(-1)
        bad = np.isfinite(cval) & (sign * cval < 0)
        if bad.any():
            return False, float(vol.sum()), hull_lo, hull_hi, centre[np.argmax(bad)]
        if var.size == 0 or evaluated + 2 * lo.shape[0] > max_boxes:
            unproved = float(vol.sum())
            break
        rel = (hi - lo)[:, var] / width[var]
        axis = var[np.argmax(rel, axis=1)]
        rows = np.arange(lo.shape[0])
        cut = centre[rows, axis]
        lo2, hi2 = lo.copy(), hi.copy()
        hi[rows, axis] = cut
        lo2[rows, axis] = cut
        lo, hi = np.vstack([lo, lo2]), np.vstack([hi, hi2])
        vol = np.concatenate([vol / 2, vol / 2])
    else:
        unproved = float(vol.sum())
    proved = unproved == 0.0 and lo.shape[0] == 0
    return proved, unproved, hull_lo, hull_hi, None


def _fmt_point(point: dict) -> str:
    return "(" + ", ".join(f"{k}={v:.3g}" for k, v in point.items()) + ")"
