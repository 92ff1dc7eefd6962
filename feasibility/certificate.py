"""The region certificate: per-cell verdicts of a claim over a box, as an object and as a JSON file, and its replay.

A :class:`Certificate` records what :func:`feasibility.certify` proved: the claim (its statement, options and
assumptions), the rows (a SHA-256 fingerprint of their CasADi instruction streams), the control box, the region,
the method, the budget and seed, the package versions, and the **cells**: a binary tree of bisections of the
region, stored as its pre-order code, whose leaves are

* ``certified``: the claim holds on the whole cell, with the witness that proves it (a control, multipliers, the
  index of a set the cell lies outside of), re-checkable with outward-rounded interval arithmetic;
* ``refuted``: the cell contains a counterexample (a point where the claim fails, proved by interval arithmetic
  at that point and checked against the rows and the safety filter there);
* ``unknown``: neither, when the depth or time budget ran out.

Volume fractions are of the region's varying coordinates. :meth:`Certificate.replay` rebuilds the claim from
the rows the caller passes, refuses a certificate made for other rows, and re-checks every certified leaf and
every counterexample; nothing in a certificate file is trusted or executed (JSON with base64 arrays, no pickle).
"""

from __future__ import annotations

import base64
import json
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from feasibility.errors import CertificateError

__all__ = ["Certificate", "Counterexample", "VERDICTS", "FORMAT", "MESSAGES"]

#: leaf verdict codes
VERDICTS = ("certified", "refuted", "unknown")
CERTIFIED, REFUTED, UNKNOWN = 0, 1, 2
#: file format name and version
FORMAT = ("hocbf-region-certificate", 1)
LEAF = 255                                  # tree code of a leaf; other codes are the split axis

MESSAGES = {
    "format": "{path} is not a region certificate (format {got!r}, expected {want!r})",
    "field": "certificate file {path}: field {field!r} {why}",
    "rows": ("the certificate was made for other rows (fingerprint {want}, these rows give {got}); replay it with "
             "the constraints, box and claim options it names"),
    "replay": "certificate replay failed: {failures}",
    "tree": "certificate tree is malformed: {why}",
}


@dataclass(frozen=True)
class Counterexample:
    """A point where the claim fails, with the evidence that proves and checks it.

    Attributes
    ----------
    point : numpy.ndarray, shape (n + k,)
        The stacked coordinates ``z = (x, theta)``.
    names : tuple of str
        Coordinate names of ``point``.
    reason : str
        What fails there, in words.
    evidence : dict
        JSON-ready numbers: interval bounds at the point, the LP margin and Farkas multipliers, ...
    filter_status : str or None
        What :class:`hocbf.filter.SafetyFilter` (``infeasible="flag"``) answers at the point, or the error it raises.
    filter_agrees : bool
        Whether the filter's answer agrees with the refutation (a disagreement is reported loudly: one of the two
        is wrong).
    """

    point: np.ndarray
    names: tuple[str, ...]
    reason: str
    evidence: dict = field(default_factory=dict)
    filter_status: str | None = None
    filter_agrees: bool = True

    def as_dict(self) -> dict:
        """The counterexample as JSON-ready data."""
        return {"point": [float(v) for v in self.point], "names": list(self.names), "reason": self.reason,
                "evidence": self.evidence, "filter_status": self.filter_status, "filter_agrees": self.filter_agrees}

    @classmethod
    def from_dict(cls, d: dict, path: str = "<dict>") -> Counterexample:
        """A counterexample from :meth:`as_dict` data, validated.

        Parameters
        ----------
        d : dict
        path : str
            Where the data came from (for messages).
        """
        point = _float_list(d.get("point"), f"{path}: counterexample point")
        names = d.get("names")
        if not (isinstance(names, list) and all(isinstance(n, str) for n in names) and len(names) == len(point)):
            raise CertificateError(MESSAGES["field"].format(path=path, field="counterexample names",
                                                            why="must list one name per coordinate"))
        return cls(np.array(point), tuple(names), str(d.get("reason", "")), dict(d.get("evidence") or {}),
                   d.get("filter_status"), bool(d.get("filter_agrees", True)))

    def describe(self) -> str:
        """One line: the point, what fails there, the filter's answer."""
        pt = ", ".join(f"{n}={v:.5g}" for n, v in zip(self.names, self.point))
        agree = "" if self.filter_agrees else " -- THE FILTER DISAGREES"
        return f"({pt}): {self.reason}; filter: {self.filter_status}{agree}"


@dataclass(frozen=True)
class Certificate:
    """Verdicts of a claim over a region (see the module docstring); build it with :func:`feasibility.certify`.

    Attributes
    ----------
    claim : str
        The claim's name (``"feasible"``, ``"initial"``, ``"regular"``, ``"class_k"``).
    statement : str
        The claim in words, with its scope.
    options : dict
        The claim's options (scope, tolerances), enough to rebuild it.
    assumptions : tuple of str
        What the proof assumes.
    method : dict
        Enclosures and tests used.
    system : dict
        ``{"name", "states", "controls", "params"}`` of the rows.
    rows : tuple of str
        Row names.
    fingerprint : str
        SHA-256 of the rows' CasADi instruction streams (and the box).
    box : dict or None
        ``{"u_min": [...], "u_max": [...]}`` (control units).
    names : tuple of str
        Coordinate names of the region (states, then parameters).
    lo, hi : numpy.ndarray, shape (n + k,)
        The region.
    tree : numpy.ndarray, dtype uint8
        Pre-order code of the bisection tree: the split axis of each internal node, 255 for a leaf.
    verdict, kind, index : numpy.ndarray, shape (L,)
        Per leaf (pre-order): verdict code (0 certified, 1 refuted, 2 unknown), witness kind, witness index
        (the counterexample's position for refuted leaves).
    witness : (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        The certified leaves' witness numbers (the control, gains and multipliers), sparse: leaf positions, columns
        and values; entries left out are 0. :meth:`witness_rows` gives them dense.
    width : int
        Witness numbers per leaf.
    counterexamples : tuple of Counterexample
    budget : dict
        ``max_cells``, ``max_depth``, ``time_limit_s``, and what stopped the search.
    seed : int
    stats : dict
        Cells assessed, wall time (s), and the volume fractions by witness kind.
    provenance : dict
        Command, date, machine, versions (:func:`hocbf._provenance.run_info`).
    """

    claim: str
    statement: str
    options: dict
    assumptions: tuple[str, ...]
    method: dict
    system: dict
    rows: tuple[str, ...]
    fingerprint: str
    box: dict | None
    names: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    tree: np.ndarray
    verdict: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    witness: tuple
    width: int
    counterexamples: tuple[Counterexample, ...]
    budget: dict
    seed: int
    stats: dict
    provenance: dict

    # --- geometry --------------------------------------------------------------------------------
    @property
    def varying(self) -> np.ndarray:
        """Indices of the region's non-degenerate coordinates."""
        return np.flatnonzero(self.hi > self.lo)

    @property
    def n_leaves(self) -> int:
        return int(self.verdict.size)

    @cached_property
    def _coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        return decode_tree(self.tree, self.lo.size)

    def leaf_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """Dyadic leaf coordinates ``index``, ``level`` (L, n + k): cell ``[edge(i, l), edge(i + 1, l)]`` per axis."""
        idx, lev = self._coordinates
        return idx.copy(), lev.copy()

    def leaf_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """The leaves as boxes ``(lo, hi)``, each (L, n + k), in pre-order."""
        idx, lev = self.leaf_coordinates()
        return cell_boxes(self.lo, self.hi, idx, lev)

    def volumes(self) -> np.ndarray:
        """Volume of each leaf as a fraction of the region (exact powers of two), shape (L,)."""
        _, lev = self.leaf_coordinates()
        return np.ldexp(1.0, -lev[:, self.varying].sum(axis=1).astype(int)) if self.varying.size else \
            np.ones(self.n_leaves)

    def witness_rows(self, leaves: np.ndarray) -> np.ndarray:
        """The witness numbers of some leaves, dense.

        Parameters
        ----------
        leaves : numpy.ndarray, shape (m,)
            Leaf positions (pre-order), distinct.

        Returns
        -------
        numpy.ndarray, shape (m, width)
        """
        leaves = np.asarray(leaves, dtype=np.int64)
        out = np.zeros((leaves.size, self.width))
        where = np.full(self.n_leaves, -1, np.int64)
        where[leaves] = np.arange(leaves.size)
        rows = where[self.witness[0]]
        keep = rows >= 0
        out[rows[keep], self.witness[1][keep].astype(np.int64)] = self.witness[2][keep]
        return out

    # --- results ---------------------------------------------------------------------------------
    def fraction(self, verdict: str) -> float:
        """Volume fraction of the region with a verdict.

        Parameters
        ----------
        verdict : {"certified", "refuted", "unknown"}
        """
        code = VERDICTS.index(verdict)
        return float(self.volumes()[self.verdict == code].sum())

    @property
    def certified(self) -> float:
        return self.fraction("certified")

    @property
    def refuted(self) -> float:
        return self.fraction("refuted")

    @property
    def unknown(self) -> float:
        return self.fraction("unknown")

    @property
    def holds(self) -> bool:
        """True when the claim is proved on the whole region (every leaf certified)."""
        return bool(np.all(self.verdict == CERTIFIED))

    @property
    def status(self) -> str:
        """``"certified"`` (proved everywhere), ``"refuted"`` (a counterexample exists) or ``"unknown"``."""
        if self.counterexamples:
            return "refuted"
        return "certified" if self.holds else "unknown"

    def describe(self) -> str:
        """Status, statement, region, volume fractions and the first counterexamples, in a few lines."""
        by_kind = ", ".join(f"{k} {100 * v:.2f}%" for k, v in self.stats.get("by_kind", {}).items())
        lines = [
            f"{self.status.upper()}: {self.statement}",
            f"  region {_fmt_region(self.names, self.lo, self.hi)}",
            f"  {100 * self.certified:.2f}% of the volume certified ({by_kind}), {100 * self.refuted:.2f}% refuted "
            f"(cells holding a checked counterexample), {100 * self.unknown:.2f}% unknown; {self.n_leaves} leaves, "
            f"{self.stats.get('cells_assessed', 0)} cells assessed in {self.stats.get('wall_s', float('nan')):.1f} s "
            f"({self.budget.get('stopped', '')})",
        ]
        disagree = [c for c in self.counterexamples if not c.filter_agrees]
        if disagree:
            lines.append(f"  WARNING: the safety filter disagrees with {len(disagree)} proved counterexample(s)")
        for c in self.counterexamples[:3]:
            lines.append(f"  counterexample {c.describe()}")
        if len(self.counterexamples) > 3:
            lines.append(f"  ... {len(self.counterexamples) - 3} more counterexamples")
        return "\n".join(lines)

    # --- files -----------------------------------------------------------------------------------
    def as_dict(self) -> dict:
        """The certificate as JSON-ready data (leaf arrays as zlib-compressed base64)."""
        return {
            "format": FORMAT[0], "version": FORMAT[1],
            "claim": {"name": self.claim, "statement": self.statement, "options": self.options},
            "assumptions": list(self.assumptions), "method": self.method, "system": self.system,
            "rows": list(self.rows), "fingerprint": self.fingerprint, "box": self.box,
            "region": {"names": list(self.names), "lo": self.lo.tolist(), "hi": self.hi.tolist()},
            "cells": {"tree": _pack(self.tree, "u1"), "verdict": _pack(self.verdict, "u1"),
                      "kind": _pack(self.kind, "u1"), "index": _pack(self.index, "<i8"),
                      "witness_leaf": _pack(self.witness[0], "<i8"), "witness_column": _pack(self.witness[1], "<i2"),
                      "witness_value": _pack(self.witness[2], "<f8"), "witness_width": int(self.width)},
            "counterexamples": [c.as_dict() for c in self.counterexamples],
            "result": {"certified": self.certified, "refuted": self.refuted, "unknown": self.unknown,
                       "status": self.status},
            "budget": self.budget, "seed": self.seed, "stats": self.stats, "provenance": self.provenance,
        }

    def to_json(self, path: str | Path) -> Path:
        """Write the certificate as JSON (cells as zlib-compressed base64 arrays); returns the path.

        Parameters
        ----------
        path : str or Path
            The file (parent folders are created).
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.as_dict(), indent=1))
        return path

    @classmethod
    def from_json(cls, path: str | Path) -> Certificate:
        """Read a certificate written by :meth:`to_json`. Nothing is trusted: :meth:`replay` re-checks it.

        Parameters
        ----------
        path : str or Path

        Raises
        ------
        CertificateError
            Not a certificate file, or a malformed field (the message names it).
        """
        path = Path(path)
        d = json.loads(path.read_text())
        if not isinstance(d, dict) or (d.get("format"), d.get("version")) != FORMAT:
            got = (d.get("format"), d.get("version")) if isinstance(d, dict) else type(d).__name__
            raise CertificateError(MESSAGES["format"].format(path=path, got=got, want=FORMAT))
        try:
            region, cells, claim = d["region"], d["cells"], d["claim"]
            names = tuple(str(n) for n in region["names"])
            lo = np.array(_float_list(region["lo"], f"{path}: region lo"))
            hi = np.array(_float_list(region["hi"], f"{path}: region hi"))
            tree = _unpack(cells["tree"], "u1")
            verdict, kind = _unpack(cells["verdict"], "u1"), _unpack(cells["kind"], "u1")
            index = _unpack(cells["index"], "<i8")
            width = int(cells["witness_width"])
            witness = (_unpack(cells["witness_leaf"], "<i8"), _unpack(cells["witness_column"], "<i2"),
                       _unpack(cells["witness_value"], "<f8"))
        except (KeyError, TypeError, ValueError, zlib.error) as err:
            raise CertificateError(MESSAGES["field"].format(path=path, field="cells/region",
                                                            why=f"is invalid ({err})")) from None
        if not (lo.size == hi.size == len(names)) or np.any(lo > hi):
            raise CertificateError(MESSAGES["field"].format(path=path, field="region", why="has inconsistent bounds"))
        good = (witness[0].size == witness[1].size == witness[2].size and np.all((witness[0] >= 0)
                & (witness[0] < verdict.size)) and np.all((witness[1] >= 0) & (witness[1] < max(width, 1))))
        if not (verdict.size == kind.size == index.size and good) or np.any(verdict > UNKNOWN):
            raise CertificateError(MESSAGES["field"].format(path=path, field="cells", why="has inconsistent leaves"))
        ces = tuple(Counterexample.from_dict(c, str(path)) for c in d.get("counterexamples", []))
        return cls(str(claim["name"]), str(claim["statement"]), dict(claim.get("options") or {}),
                   tuple(str(a) for a in d.get("assumptions", [])), dict(d.get("method") or {}),
                   dict(d.get("system") or {}), tuple(str(r) for r in d.get("rows", [])), str(d["fingerprint"]),
                   d.get("box"), names, lo, hi, tree, verdict, kind, index, witness, width, ces,
                   dict(d.get("budget") or {}),
                   int(d.get("seed", 0)), dict(d.get("stats") or {}), dict(d.get("provenance") or {}))

    # --- replay ----------------------------------------------------------------------------------
    def replay(self, constraints, box=None, batch: int = 20000) -> dict:
        """Re-check every certified leaf and every counterexample against the given rows.

        Parameters
        ----------
        constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
            The rows the certificate was made for (their fingerprint must match).
        box : ControlBox or (u_min, u_max), optional
            The control box (default: the certificate's own).
        batch : int
            Leaves re-checked per interval evaluation.

        Returns
        -------
        dict
            ``certified_leaves``, ``counterexamples`` re-checked, the recomputed volume fractions.

        Raises
        ------
        CertificateError
            Other rows, a malformed tree, a certified leaf whose witness no longer proves it, a counterexample that
            no longer checks, or a refuted leaf that does not contain its counterexample.
        """
        from feasibility.claims import build_claim

        if box is None and self.box is not None:
            box = (np.array(self.box["u_min"]), np.array(self.box["u_max"]))
        claim = build_claim(self.claim, constraints, box, self.names, self.lo, self.hi, self.options)
        if claim.fingerprint != self.fingerprint:
            raise CertificateError(MESSAGES["rows"].format(want=self.fingerprint[:16], got=claim.fingerprint[:16]))
        lo, hi = self.leaf_boxes()
        if lo.shape[0] != self.n_leaves:
            raise CertificateError(MESSAGES["tree"].format(why=f"{lo.shape[0]} leaves for {self.n_leaves} verdicts"))
        failures = []
        cert = np.flatnonzero(self.verdict == CERTIFIED)
        for start in range(0, cert.size, int(batch)):
            sel = cert[start:start + int(batch)]
            ok = claim.recheck(lo[sel], hi[sel], self.kind[sel], self.index[sel], self.witness_rows(sel))
            failures += [f"certified leaf {int(i)} no longer proved" for i in sel[~ok][:5]]
        refuted = np.flatnonzero(self.verdict == REFUTED)
        if refuted.size:
            pos = self.index[refuted]
            if np.any((pos < 0) | (pos >= len(self.counterexamples))):
                failures.append("a refuted leaf names no counterexample")
            else:
                pts = np.array([self.counterexamples[p].point for p in pos])
                inside = np.all((pts >= lo[refuted]) & (pts <= hi[refuted]), axis=1)
                failures += [f"refuted leaf {int(i)} does not contain its counterexample" for i in refuted[~inside][:5]]
        if self.counterexamples:
            checked = claim.reconfirm(self.counterexamples)
            failures += [f"counterexample {k} no longer checks" for k, ok in enumerate(checked) if not ok][:5]
        if failures:
            raise CertificateError(MESSAGES["replay"].format(failures="; ".join(failures)))
        return {"certified_leaves": int(cert.size), "counterexamples": len(self.counterexamples),
                "certified": self.certified, "refuted": self.refuted, "unknown": self.unknown}


def edges(lo: float | np.ndarray, hi: float | np.ndarray, index: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Dyadic cell edges ``lo + (hi - lo) index / 2^level``, exactly ``lo`` and ``hi`` at the ends.

    The same formula everywhere (search, replay, plots) makes neighbouring cells share their edge bit for bit,
    so the leaves of a bisection tree tile the region with no gap.
    """
    t = np.ldexp(index.astype(float), -level.astype(int))
    with np.errstate(invalid="ignore"):
        out = lo + (hi - lo) * t
    return np.where(t <= 0, lo, np.where(t >= 1, hi, out))


def cell_boxes(lo: np.ndarray, hi: np.ndarray, index: np.ndarray, level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``(lo, hi)`` (C, n) of dyadic cells with coordinates ``index``, ``level`` (C, n)."""
    return edges(lo, hi, index, level), edges(lo, hi, index + 1, level)


def decode_tree(tree: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Leaf coordinates ``(index, level)`` (L, n) of a pre-order tree code (split axis per node, 255 per leaf)."""
    idx_out, lev_out = [], []
    stack = [(np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64))]
    for pos, code in enumerate(tree.tolist()):
        if not stack:
            raise CertificateError(MESSAGES["tree"].format(why=f"code continues after the tree closed (at {pos})"))
        idx, lev = stack.pop()
        if code == LEAF:
            idx_out.append(idx)
            lev_out.append(lev)
            continue
        if code >= n:
            raise CertificateError(MESSAGES["tree"].format(why=f"split axis {code} out of range at {pos}"))
        left_i, right_i = idx.copy(), idx.copy()
        left_i[code], right_i[code] = 2 * idx[code], 2 * idx[code] + 1
        lev2 = lev.copy()
        lev2[code] += 1
        stack += [(right_i, lev2), (left_i, lev2.copy())]
    if stack:
        raise CertificateError(MESSAGES["tree"].format(why="the code ends before every node is closed"))
    if not idx_out:
        return np.zeros((0, n), dtype=np.int64), np.zeros((0, n), dtype=np.int64)
    return np.array(idx_out), np.array(lev_out)


def _pack(arr: np.ndarray, dtype: str) -> str:
    return base64.b64encode(zlib.compress(np.ascontiguousarray(arr, dtype=dtype).tobytes(), 6)).decode("ascii")


def _unpack(text: str, dtype: str) -> np.ndarray:
    if not isinstance(text, str):
        raise TypeError("array fields must be base64 strings")
    return np.frombuffer(zlib.decompress(base64.b64decode(text.encode("ascii"), validate=True)), dtype=dtype).copy()


def _float_list(values, what: str) -> list[float]:
    if not (isinstance(values, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
        raise CertificateError(f"{what} must be a list of numbers")
    return [float(v) for v in values]


def _fmt_region(names, lo, hi) -> str:
    return "(" + ", ".join(f"{n}=[{a:.4g}, {b:.4g}]" if b > a else f"{n}={a:.4g}" for n, a, b in zip(names, lo, hi)) \
        + ")"
