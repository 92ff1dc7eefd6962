"""Claims over regions, decided cell by cell with outward-rounded enclosures (the tests behind :func:`certify`).

Every claim is a statement ``for every z = (x, theta) in a cell Z: P(z)``; for a batch of cells it returns
certified cells with a **witness** (re-checked by :meth:`Claim.recheck` from the stored witness alone), proposes
candidate counterexample points, and **confirms** a candidate with interval arithmetic at that point and with the
safety filter. A "certified" verdict follows from interval bounds only, never from samples.

``feasible``: the QP ``A(z) u + c(z) >= 0, u in U`` has a solution at every ``z`` of the cell inside the scope
``S = {psi_i(z) >= 0 for every psi of every row}`` (or everywhere, ``scope="all"``). Witnesses:

* *outside*: the upper bound of some ``psi_i`` over the cell is ``< 0`` (the claim holds vacuously);
* *control*: one control ``u`` in the box and multipliers ``lambda >= 0`` with
  ``a_k(z) u + c_k(z) - sum_i lambda_ki psi_i(z) >= 0`` on the whole cell for every row ``k`` (lower bounds from the
  natural and the centred forms): inside ``S`` every ``psi_i >= 0``, so every row holds at ``u`` (an S-procedure;
  ``lambda = 0`` is the plain fixed-control test). The control comes from the LP at the cell centre and from the
  same LP shifted by each row's variation over the cell (an interval-linearised LP); only its check counts.

A counterexample is a point with every ``psi_i >= 0`` (interval lower bounds at the point) and a Farkas
certificate: multipliers ``y >= 0`` with ``sup_{u in U} y^T (A u + c) < 0`` in interval arithmetic, so no control
of the box satisfies the rows there; the safety filter (``infeasible="flag"``) must report the QP infeasible.

``initial`` (Theorem 1): every ``psi_i(z) >= 0`` on the cell (each ``C_i`` of every row contains it). A
counterexample has some ``psi_i < 0`` (interval upper bound at the point).

``regular``: for every row, at every point of ``C_row = {psi_0, ..., psi_{m-1} >= 0}`` either some entry of
``L_g L_f^{m-1} b`` is nonzero or ``c > 0`` (the control enters the row wherever the row does not already hold
strictly without it). Witness per row: a set ``C_i`` the cell lies outside of, an entry with a constant sign, or
``c > 0``. A counterexample lies on a segment inside the cell along which ``C_row`` holds, ``c <= 0``, every other
entry is zero structurally and the remaining entry changes sign strictly (so it vanishes on the segment).

``class_k``: every term ``p_i alpha_i(s)`` of the chains is non-decreasing in ``s`` over the values
``s = psi_{i-1}(z) >= 0`` the cell takes, vanishes at ``s = 0``, and its penalty is ``> 0``. A counterexample
has a penalty ``<= 0`` or a decreasing term at a point.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from feasibility import _witness_c
from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import as_box
from feasibility.certificate import Counterexample
from feasibility.enclosure import Enclosure, centred_sum, intersect
from feasibility.lp import slack_margin, slack_multipliers
from hocbf import interval
from hocbf.errors import HocbfError, NameMismatchError
from hocbf.interval import IntervalFunction, sum_in_order

__all__ = ["Claim", "Assessment", "Feasible", "InitialConditions", "Regularity", "ClassKCondition", "CLAIMS",
           "SCOPES", "KINDS", "SEARCH_POINTS", "build_claim", "MESSAGES"]

#: claim names of :func:`feasibility.certify`
CLAIMS = ("feasible", "initial", "regular", "class_k")
#: where ``feasible`` must hold
SCOPES = ("safe", "all")
#: witness kinds of certified cells (codes stored in certificates)
KINDS = {1: "outside the safe set", 2: "fixed control", 3: "inside every C_i", 4: "control enters every row",
         5: "class-K terms increasing"}
OUTSIDE, CONTROL, INSIDE, ENTERS, CLASS_K = 1, 2, 3, 4, 5
#: random candidates per cell of the counterexample search (:meth:`Claim.refute`)
SEARCH_POINTS = 6
#: box-normalised shortfall of a row beyond which assessment skips the monotonicity test on its cell (measured on
#: the vehicle: it keeps 99 % of the cells the test decides and a third of its work; replay tries every row)
FACE_REACH = 1.0
#: box-normalised shortfall of a cell's best fixed control beyond which assessment tries no affine control law on it
#: (measured on the vehicle: every cell that only an affine law certified fell short by less than 0.45 at a fixed
#: control; the laws are then computed on about half the cells; replay checks any stored law)
AFFINE_REACH = 0.5

MESSAGES = {
    "claim": "claim must be one of {choices}, got {got!r}",
    "scope": "scope must be one of {choices}, got {got!r}",
    "box": "claim {claim!r} needs the control box (box=ControlBox(...) or (u_min, u_max))",
    "names": "the region's coordinates {got} differ from the rows' states and parameters {want}",
    "tol": "{name} must be a finite number >= 0, got {got!r}",
}

_ASSUMPTIONS = (
    "IEEE-754 binary64 arithmetic, round to nearest; NumPy's elementary functions accurate to < 4 ulp "
    "(hocbf.interval rounds every operation outward under these)",
    "the rows, psi functions and barriers are the CasADi SX graphs fingerprinted here; a model error (dynamics, "
    "parameters outside their declared ranges) is outside the proof",
    "centred forms: the functions are locally Lipschitz on each cell where their Jacobian enclosure is finite "
    "(only smooth operations and fabs/fmin/fmax; discontinuous operations disable the centred form)",
)


@dataclass
class Assessment:
    """Per-cell result of :meth:`Claim.assess` for a batch of B cells.

    Attributes
    ----------
    certified : numpy.ndarray, shape (B,), bool
    kind : numpy.ndarray, shape (B,), int
        Witness kind (:data:`KINDS`) of certified cells.
    index : numpy.ndarray, shape (B,), int
        Witness index (e.g. of the ``psi`` the cell lies outside of).
    data : numpy.ndarray, shape (B, d)
        Witness numbers (e.g. the control and the multipliers).
    score : numpy.ndarray, shape (B, n + k)
        Split priority of each coordinate (the largest is bisected); 0 for fixed coordinates.
    aux : dict
        Claim-private values reused by :meth:`Claim.refute` (``feasible`` also keeps, on the cells its centred
        form reached, each row's lower bound at the picked witness ``"bounds"`` (B, R) and the rows'
        box-normalising ``"weights"`` (B, R), for diagnosis).
    """

    certified: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    data: np.ndarray
    score: np.ndarray
    aux: dict = field(default_factory=dict)

    @classmethod
    def empty(cls, batch: int, n: int, width: int) -> Assessment:
        """Nothing certified yet, for ``batch`` cells of ``n`` coordinates and ``width`` witness numbers.

        Parameters
        ----------
        batch, n, width : int
        """
        return cls(np.zeros(batch, bool), np.zeros(batch, np.uint8), np.zeros(batch, np.int64),
                   np.full((batch, width), np.nan), np.zeros((batch, n)))

    @classmethod
    def concatenate(cls, parts: list[Assessment]) -> Assessment:
        """One assessment of the batches of ``parts``, in order (as if assessed together).

        Per-cell ``aux`` arrays are stacked (NaN for the cells of a part that lacks the key); the sparse
        ``aux["grad"]`` ``(cells, gradients, columns)`` has its cell indices moved to the joined batch.

        Parameters
        ----------
        parts : list of Assessment
        """
        sizes = [p.certified.size for p in parts]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        joined = {f: np.concatenate([getattr(p, f) for p in parts]) for f in ("certified", "kind", "index", "data",
                                                                             "score")}
        aux: dict = {}
        for key in dict.fromkeys(k for p in parts for k in p.aux):
            have = [p.aux[key] for p in parts if key in p.aux]
            if key == "grad":
                grads = [(p.aux[key], s) for p, s in zip(parts, starts) if key in p.aux]
                aux[key] = (np.concatenate([g[0] + s for g, s in grads]), np.concatenate([g[1] for g, _ in grads]),
                            grads[0][0][2])
                continue
            tail = have[0].shape[1:]
            aux[key] = np.concatenate([p.aux[key] if key in p.aux else np.full((b,) + tail, np.nan)
                                       for p, b in zip(parts, sizes)])
        return cls(aux=aux, **joined)

    def take(self, sel: np.ndarray) -> Assessment:
        """The assessment of the cells ``sel`` (indices into the batch), aux included.

        Parameters
        ----------
        sel : numpy.ndarray of int
        """
        B = self.certified.size
        aux = {k: (v[sel] if isinstance(v, np.ndarray) and v.shape[:1] == (B,) else v) for k, v in self.aux.items()}
        grad = aux.get("grad")
        if grad is not None:
            rows, g, cols = grad
            pos = np.full(B, -1)
            pos[rows] = np.arange(rows.size)
            p = pos[sel]
            keep = p >= 0
            aux["grad"] = (np.flatnonzero(keep), g[p[keep]], cols)
        return Assessment(self.certified[sel], self.kind[sel], self.index[sel], self.data[sel], self.score[sel], aux)


class Claim:
    """A claim over a region of ``z = (x, theta)``, decided on cells (base class; see the module docstring).

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max) or None
    lo, hi : numpy.ndarray, shape (n + k,)
        The region (states then parameters, in the rows' order).
    """

    name = ""
    n_data = 0

    def __init__(self, constraints, box, lo: np.ndarray, hi: np.ndarray):
        self.cs = as_constraint_set(constraints, "constraints")
        sysm = self.cs.system
        self.box = None if box is None else as_box(box, names=sysm.control_names, n_controls=sysm.n_controls)
        self.rows = CompiledRows(self.cs)
        self.names = self.rows.names
        self.lo, self.hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.varying = np.flatnonzero(self.hi > self.lo)
        self.width = np.where(self.hi > self.lo, self.hi - self.lo, 1.0)
        self.n_states = self.rows.n_states

    # --- description -----------------------------------------------------------------------------
    @property
    def statement(self) -> str:
        raise NotImplementedError

    @property
    def options(self) -> dict:
        return {}

    @property
    def assumptions(self) -> tuple[str, ...]:
        return _ASSUMPTIONS

    @property
    def method(self) -> dict:
        return {"enclosures": "natural interval extension and centred (mean-value) form with interval Jacobians "
                              "of the CasADi graph, outward rounded, intersected",
                "centred_form": self.enclosure.has_centred_form,
                "operations": sorted(self.enclosure.operations)}

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of the rows' instruction streams, the box and the claim's name and options."""
        h = hashlib.sha256()
        h.update(repr((self.name, sorted(self.options.items()), self.names)).encode())
        h.update(_function_digest(self.rows.rows_function).encode())
        if self.box is not None:
            h.update(self.box.u_min.tobytes() + self.box.u_max.tobytes())
        return h.hexdigest()

    @cached_property
    def enclosure(self) -> Enclosure:
        """Enclosures of ``(A (R*q, row-major), c (R,), psi (P,))`` over cells."""
        return Enclosure(self.rows.rows_function, columns=self.varying)

    # --- cell tests (overridden) -----------------------------------------------------------------
    def assess(self, lo: np.ndarray, hi: np.ndarray) -> Assessment:
        """Certify what interval bounds prove in a batch of cells, with witnesses, and score the others' splits.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n + k)
            The cells.

        Returns
        -------
        Assessment
        """
        raise NotImplementedError

    def refute(self, lo: np.ndarray, hi: np.ndarray, assessment: Assessment, uniform: np.ndarray
               ) -> list[Counterexample | None]:
        """Look for a counterexample in each cell: cheap floating-point candidates, then :meth:`confirm`.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n + k)
            The open cells.
        assessment : Assessment
            Their assessment (its ``aux`` steers the search).
        uniform : numpy.ndarray, shape (B, SEARCH_POINTS, n + k)
            Numbers in [0, 1) that place the random candidates in each cell.

        Returns
        -------
        list of Counterexample or None
            One entry per cell.
        """
        return self._confirm_best(self._search_points(lo, hi, assessment, uniform), self._candidate_scores)

    def examine(self, lo: np.ndarray, hi: np.ndarray, uniform: np.ndarray
                ) -> tuple[Assessment, list[Counterexample | None]]:
        """:meth:`assess` the cells, then :meth:`refute` on those it does not certify.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n + k)
            The cells.
        uniform : numpy.ndarray, shape (B, SEARCH_POINTS, n + k)
            As :meth:`refute` takes them, one row per cell.

        Returns
        -------
        assessment : Assessment
        found : list of Counterexample or None
            One entry per cell (None on the certified ones).
        """
        a = self.assess(lo, hi)
        found: list[Counterexample | None] = [None] * lo.shape[0]
        open_ = np.flatnonzero(~a.certified)
        if open_.size:
            for cell, c in zip(open_.tolist(), self.refute(lo[open_], hi[open_], a.take(open_), uniform[open_])):
                found[cell] = c
        return a, found

    def confirm(self, points: np.ndarray) -> list[Counterexample | None]:
        """Prove the claim false at points with interval arithmetic there, and check it with the rows and the filter.

        Parameters
        ----------
        points : numpy.ndarray, shape (N, n + k)

        Returns
        -------
        list of Counterexample or None
            None where the claim is not proved false at the point.
        """
        raise NotImplementedError

    def reconfirm(self, counterexamples) -> list[bool]:
        """Whether each stored counterexample still proves the claim false (replay).

        Parameters
        ----------
        counterexamples : sequence of Counterexample

        Returns
        -------
        list of bool
        """
        if not counterexamples:
            return []
        return [c is not None for c in self.confirm(np.array([c.point for c in counterexamples]))]

    def recheck(self, lo, hi, kind, index, data) -> np.ndarray:
        """Re-prove certified cells from their stored witnesses alone.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n + k)
            The cells.
        kind, index : numpy.ndarray, shape (B,)
            Witness kinds (:data:`KINDS`) and indices.
        data : numpy.ndarray, shape (B, d)
            Witness numbers.

        Returns
        -------
        numpy.ndarray, shape (B,), bool
            True where the witness proves the claim on the cell.
        """
        raise NotImplementedError

    # --- shared helpers --------------------------------------------------------------------------
    def _candidate_scores(self, points: np.ndarray) -> np.ndarray:
        """How badly each point (N, n + k) seems to violate the claim in floating point (negative), NaN if not."""
        raise NotImplementedError

    def _search_points(self, lo, hi, assessment, uniform) -> np.ndarray:
        """Centre, random points (placed by ``uniform``), and the corner (and half-way point) downhill of the worst
        function, (B, K, n + k)."""
        centre = 0.5 * lo + 0.5 * hi
        pts = [centre] + [lo + (hi - lo) * uniform[:, j] for j in range(uniform.shape[1])]
        grad = assessment.aux.get("grad")
        if grad is not None:
            sel, g, cols = grad
            step = np.zeros_like(lo)
            step[np.ix_(sel, cols)] = -np.sign(g) * 0.5 * (hi - lo)[np.ix_(sel, cols)]
            pts += [np.clip(centre + step, lo, hi), centre + 0.5 * step]
        return np.stack(pts, axis=1)

    def _confirm_best(self, points: np.ndarray, scores) -> list[Counterexample | None]:
        """Confirm, per cell, its most violating candidate of ``points`` (B, K, n + k)."""
        B, K, n = points.shape
        val = scores(points.reshape(-1, n)).reshape(B, K)
        has = np.isfinite(val).any(axis=1)
        out: list[Counterexample | None] = [None] * B
        if has.any():
            cells = np.flatnonzero(has)
            best = np.nanargmin(np.where(np.isfinite(val[cells]), val[cells], np.inf), axis=1)
            for cell, c in zip(cells, self.confirm(points[cells, best])):
                out[cell] = c
        return out

    def _split_relative(self, lo, hi) -> np.ndarray:
        rel = (hi - lo) / self.width
        out = np.zeros_like(rel)
        out[:, self.varying] = rel[:, self.varying]
        return out

    def _unpack(self, out):
        """``(A (B, R, q), c (B, R), psi (B, P))`` pairs from the rows' enclosure outputs."""
        R, q = self.rows.n_rows, self.rows.n_controls
        (a_lo, a_hi), c, psi = out
        return (a_lo.reshape(-1, R, q), a_hi.reshape(-1, R, q)), c, psi

    def _faces(self, lo, hi, g_lo, g_hi, lowest: bool):
        """Monotonicity test: the sub-box of each cell (T, n + k) where a function whose gradient over the cell is
        ``[g_lo, g_hi]`` (T, k) (varying coordinates) takes its smallest (``lowest``) or largest values. Where a
        partial derivative has a constant sign, the extreme lies on a face, so that coordinate is fixed there."""
        cols = self.varying
        lo, hi = lo.copy(), hi.copy()
        inc, dec = g_lo >= 0, g_hi <= 0
        to_lo = (inc & lowest) | (dec & ~inc & ~lowest)            # extreme at the lower face
        to_hi = (dec & ~inc & lowest) | (inc & ~lowest)            # extreme at the upper face
        sub_lo, sub_hi = lo[:, cols], hi[:, cols]
        lo[:, cols] = np.where(to_hi, sub_hi, sub_lo)
        hi[:, cols] = np.where(to_lo, sub_lo, sub_hi)
        return lo, hi

    def _point_values(self, z):
        """Outward-rounded ``A, c, psi`` at points ``z`` (N, n + k)."""
        return self._unpack(self.enclosure.point(z))

    def prepare(self) -> None:
        """Build now what :meth:`examine` builds on first use (the enclosures and, with a control box, the filter the
        counterexamples are checked with), e.g. before worker processes are forked, so each does not build it
        again and a compiler warning reaches the calling process."""
        _ = self.enclosure
        if self.box is not None:
            _ = self.filter

    @cached_property
    def filter(self):
        """The deployed safety filter of these rows (``infeasible="flag"``), built on first use."""
        from hocbf.filter import SafetyFilter

        return SafetyFilter(self.cs, u_min=self.box.u_min, u_max=self.box.u_max, infeasible="flag")

    def _filter_status(self, z) -> tuple[str, object]:
        """The filter's status at ``z`` (or the error it raises) and the control it returns."""
        if self.box is None:
            return "no control box", None
        x, theta = z[: self.n_states], z[self.n_states:]
        try:
            u, info = self.filter.filter(x, self.box.mid, theta)
        except HocbfError as err:
            return f"{type(err).__name__}: {err}", None
        return info.status, u

    def _filter_statuses(self, points: np.ndarray) -> list:
        """:meth:`_filter_status`'s status at each of the points (N, n + k), from one batched call of the filter
        (the same status per point); one call per point where the batch cannot answer (a point it flags
        non-finite, or an error)."""
        from hocbf.qp.status import Status

        one = [lambda z=z: self._filter_status(z)[0] for z in points]
        if self.box is None or not len(points):
            return [f() for f in one]
        x, theta = points[:, : self.n_states], points[:, self.n_states:]
        try:
            _, res = self.filter.filter_batch(x, np.broadcast_to(self.box.mid, (len(points), self.box.mid.size)),
                                              theta)
        except HocbfError:
            return [f() for f in one]
        statuses = [Status(int(s)) for s in np.asarray(res.status).tolist()]
        return [f() if s == Status.NONFINITE else s for f, s in zip(one, statuses)]

    def _counterexample(self, z, reason, evidence, agrees_if, status=None) -> Counterexample:
        if status is None:
            status, _ = self._filter_status(z)
        return Counterexample(np.array(z, dtype=float), self.names, reason, evidence, status, agrees_if(status))


class Feasible(Claim):
    """QP feasibility on the cells (see the module docstring).

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max)
    lo, hi : numpy.ndarray, shape (n + k,)
        The region.
    scope : {"safe", "all"}
        Where the QP must be feasible: inside every ``C_i`` of every row, or everywhere.

    Notes
    -----
    Witness of a *control* cell: an affine control law ``u(z) = u_c + K (z - m)`` (``m`` the cell centre, ``K = 0``
    for a fixed control) inside the box on the whole cell, and multipliers ``lambda >= 0``, such that every row
    ``a_k(z) u(z) + c_k(z) - sum_i lambda_ki psi_i(z)`` is ``>= 0`` on the cell. ``K`` cancels the first-order
    variation of the tight rows (least squares at the centre), so near the edge of feasibility the enclosure's
    over-estimation shrinks quadratically with the cell. Data layout: ``u_c`` (q), ``K`` (q x k, row-major, k the
    region's varying coordinates), ``lambda`` (R x P, row-major).
    """

    name = "feasible"

    def __init__(self, constraints, box, lo, hi, scope: str = "safe"):
        super().__init__(constraints, box, lo, hi)
        if self.box is None:
            raise TypeError(MESSAGES["box"].format(claim=self.name))
        if scope not in SCOPES:
            raise ValueError(MESSAGES["scope"].format(choices=SCOPES, got=scope))
        self.scope = scope
        R, q = self.rows.n_rows, self.rows.n_controls
        self.P = self.rows.psi_expr.shape[0] if scope == "safe" else 0
        self.k = self.varying.size
        self.n_data = q + q * self.k + R * self.P

    @property
    def statement(self) -> str:
        where = "every point of the region inside every C_i of every row" if self.scope == "safe" else \
            "every point of the region"
        return f"the QP of rows {list(self.cs.row_names)} with {self.box!r} has a solution at {where}"

    @property
    def options(self) -> dict:
        return {"scope": self.scope}

    @property
    def method(self) -> dict:
        out = super().method
        out["expansion_points"] = ("the cell's centre; for the rows a witness does not yet prove, the point of the "
                                   "cell that maximises the centred form's lower bound, and for the tightest psi the "
                                   "one that minimises its upper bound (Baumann's optimal centres)")
        return out

    # --- enclosure data of a batch ---------------------------------------------------------------
    def _enclose(self, lo, hi) -> dict:
        """Natural bounds (with their trace) and outward-rounded centre values of a batch of cells."""
        e = self.enclosure
        nat, trace = e.natural(lo, hi, trace=True)
        nat_A, nat_c, nat_psi = self._unpack(nat)
        m = e.centre(lo, hi)
        pt_A, pt_c, pt_psi = self._point_values(m)
        D = np.zeros((lo.shape[0], 0))
        return {"nat_A": nat_A, "nat_c": nat_c, "nat_psi": nat_psi, "pt_A": pt_A, "pt_c": pt_c, "pt_psi": pt_psi,
                "m": m, "trace": trace, "lo": lo, "hi": hi, "D": (D, D), "jac": None}

    def _add_jacobian(self, E) -> dict:
        """Add the centred form's pieces to ``E`` (in place): values at the expansion point, interval Jacobians
        (B, R, q, K), (B, R, K), (B, P, K) and offsets (B, K) over the K = k + S columns (varying coordinates, then
        lifted discontinuous operations); returns ``E``."""
        ex = self.enclosure.expansion(E["lo"], E["hi"], E["trace"])
        if ex is not None:
            jA, jc, jpsi = ex.jacobian
            R, q = self.rows.n_rows, self.rows.n_controls
            width = jc[0].shape[-1]
            E["val_A"], E["val_c"], E["val_psi"] = self._unpack(ex.value)
            E["jac"] = ((jA[0].reshape(-1, R, q, width), jA[1].reshape(-1, R, q, width)), jc, jpsi)
            E["jac_mid"] = tuple(_mid(j) for j in E["jac"])             # the witness heuristics' gradients
            E["D"] = ex.offsets
            E["sigma"] = ex.sigma
        return E

    def _scope_bounds(self, E) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of every psi over the cells: natural, centred, and for the psi with the smallest upper bound the
        monotonicity test (its largest values lie on a face box)."""
        if E["jac"] is None:
            return E["nat_psi"]
        D = E["D"]
        jpsi = E["jac"][2]
        lo, hi = intersect(E["nat_psi"], centred_sum(E["val_psi"], jpsi, (D[0][:, None], D[1][:, None])))
        if not self.k:
            return lo, hi
        cells = np.flatnonzero(np.all(~(hi < 0), axis=1) & np.all(np.isfinite(jpsi[0][..., 0]), axis=1))
        if cells.size:
            i = np.argmin(np.where(np.isnan(hi[cells]), np.inf, hi[cells]), axis=1)
            g_lo, g_hi = jpsi[0][cells, i, :self.k], jpsi[1][cells, i, :self.k]
            f_lo, f_hi = self._faces(E["lo"][cells], E["hi"][cells], g_lo, g_hi, False)
            switches = (E["trace"][1][0][cells], E["trace"][1][1][cells])
            psi_only = ((), (), range(self.P))
            face = self.enclosure.lifted_natural(f_lo, f_hi, switches, psi_only)[2]
            hi = hi.copy()
            hi[cells, i] = np.fmin(hi[cells, i], face[1][np.arange(cells.size), i])
            # and the centred form expanded at the point that minimises its upper bound
            z = self._optimal_centre(E, cells, (jpsi[0][cells, i], jpsi[1][cells, i]), lowest=False)
            val = self.enclosure.lifted_point(z, E["sigma"][cells], psi_only)[2]
            rows = np.arange(cells.size)
            top = centred_sum((val[0][rows, i], val[1][rows, i]), (jpsi[0][cells, i], jpsi[1][cells, i]),
                              self._offsets(E, cells, z))[1]
            hi[cells, i] = np.fmin(hi[cells, i], top)
        return lo, hi

    def _optimal_centre(self, E, cells, grad, lowest: bool) -> np.ndarray:
        """Expansion points (T, n + k) inside the ``cells`` (indices into ``E``) that optimise the centred form's
        lower (``lowest``) or upper bound of functions with gradient enclosures ``grad`` (T, K) (Baumann's optimal
        centre): per varying coordinate over ``[l, h]`` with gradient ``[g_lo, g_hi]``, the face where the
        function is smallest (largest) if the sign is constant, else ``(g_hi l - g_lo h) / (g_hi - g_lo)`` (for the
        upper bound ``(g_hi h - g_lo l) / (g_hi - g_lo)``). Any point of the cell is a valid expansion point (the
        mean-value theorem), so rounding here never matters for soundness."""
        k, cols = self.k, self.varying
        g_lo, g_hi = grad[0][:, :k], grad[1][:, :k]
        lo, hi = E["lo"][cells][:, cols], E["hi"][cells][:, cols]
        first, second = (lo, hi) if lowest else (hi, lo)
        with np.errstate(all="ignore"):
            inner = np.nan_to_num((g_hi * first - g_lo * second) / (g_hi - g_lo))
        c = np.where(g_lo >= 0, first, np.where(g_hi <= 0, second, inner))
        z = E["m"][cells].copy()
        z[:, cols] = np.clip(c, lo, hi)
        return z

    def _offsets(self, E, cells, z):
        """``[Z - z, S - s]`` (T, K) of the ``cells`` about expansion points ``z`` (T, n + k), outward."""
        cols, k = self.varying, self.k
        off_z = interval.sub((E["lo"][cells][:, cols], E["hi"][cells][:, cols]), (z[:, cols], z[:, cols]))
        return tuple(np.concatenate([o, d[cells][:, k:]], axis=1) for o, d in zip(off_z, E["D"]))

    def _bounds(self, E, u: np.ndarray, K: np.ndarray, lam: np.ndarray, faces: bool = False,
                weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Lower bounds over the cells of ``a_k(z) u(z) + c_k(z) - sum_i lam_ki psi_i(z)`` (B, R), and the interval
        gradients of those functions over the cells (B, R, K) (None without Jacobians).

        ``u`` (B, q), ``K`` (B, q, k), ``lam`` (B, R, P) >= 0; cells where ``u(z)`` may leave the box get ``-inf``.
        The larger of the natural and the centred bound (see the class docstring) and, with ``faces``, of the
        monotonicity test's; given the row ``weights`` (B, R), the test is only tried on the cells whose every
        unproved row's weighted bound is within :data:`FACE_REACH` of 0 (elsewhere it would not decide the cell).
        """
        k = self.k
        uZ = (u, u)
        if k and np.any(K != 0):
            Dz = (E["D"][0][:, :k], E["D"][1][:, :k])                                          # Z - m, outward
            du = _sum_last(interval.mul((K, K), (Dz[0][:, None, :], Dz[1][:, None, :])))          # (B, q)
            moving = np.any(K != 0, axis=2)                  # a fixed control component stays exact
            uZ = tuple(np.where(moving, v, u) for v in interval.add((u, u), du))
        in_box = np.all((uZ[0] >= self.box.u_min) & (uZ[1] <= self.box.u_max), axis=1)
        # a cell's bound depends on its own witness only (not on the batch it is in): per cell, a fixed control
        # multiplies as numbers, a law as intervals
        nat = interval.add(_times_control(E["nat_A"], (uZ[0][:, None, :], uZ[1][:, None, :])), E["nat_c"])
        if self.P:
            psi = (E["nat_psi"][0][:, None], E["nat_psi"][1][:, None])
            nat = interval.sub(nat, interval.scaled_total(psi, lam))
        best, grad = nat[0], None
        if E["jac"] is not None:
            jA, jc, jpsi = E["jac"]
            D = E["D"]
            val = interval.add(interval.scaled_total(E["val_A"], u[:, None, :]), E["val_c"])
            grad = self._row_gradients(E, u)                                                   # (B, R, K)
            law_cells = np.any(K != 0, axis=(1, 2)) if k else np.zeros(u.shape[0], bool)
            if law_cells.any():
                uZ4 = (uZ[0][:, None, :, None], uZ[1][:, None, :, None])
                law = interval.add(jc, _sum_axis(interval.mul(jA, uZ4), 2))
                width = jc[0].shape[-1]
                Kf = np.concatenate([K, np.zeros(K.shape[:2] + (width - k,))], axis=2)[:, None]   # (B, 1, q, K)
                nA4 = (E["nat_A"][0][..., None], E["nat_A"][1][..., None])                      # (B, R, q, 1)
                law = interval.add(law, interval.scaled_total(nA4, Kf, 2))
                grad = tuple(np.where(law_cells[:, None, None], w, g) for w, g in zip(law, grad))
            if self.P:
                val = interval.sub(val, interval.scaled_total((E["val_psi"][0][:, None], E["val_psi"][1][:, None]),
                                                              lam))
                grad = interval.sub(grad, interval.scaled_total((jpsi[0][:, None], jpsi[1][:, None]),
                                                                lam[..., None], 2))
            cen = centred_sum(val, grad, (D[0][:, None, :], D[1][:, None, :]))
            best = np.fmax(best, cen[0])
            if faces:
                best = np.fmax(best, self._lower_centred_bounds(E, u, K, lam, grad, best))
                best = np.fmax(best, self._monotone_bounds(E, u, K, lam, grad, best, weights))
        best = np.where(np.isnan(nat[0]), np.nan, best)
        return np.where(in_box[:, None], best, -np.inf), grad

    def _lower_centred_bounds(self, E, u, K, lam, grad, best) -> np.ndarray:
        """Lower bounds (B, R; ``-inf`` where not tried) of the rows not yet proved at the control law
        ``u + K (z - m)`` with interval gradients ``grad`` (B, R, K) over the cells, from the centred form expanded
        at the point of the cell that maximises its lower bound (:meth:`_optimal_centre`); the lifted symbols stay
        at the expansion's."""
        out = np.full(best.shape, -np.inf)
        todo = np.argwhere(~(best >= 0) & np.all(np.isfinite(grad[0]) & np.isfinite(grad[1]), axis=2))
        if not todo.size or not self.k:
            return out
        for row in np.unique(todo[:, 1]).tolist():          # one row's outputs at a time: a smaller program
            b = todo[todo[:, 1] == row, 0]
            g = grad[0][b, row], grad[1][b, row]                                             # (T, K)
            z = self._optimal_centre(E, b, g, lowest=True)
            (a_lo, a_hi), c, psi = self.enclosure.lifted_point(z, E["sigma"][b], self._row_entries(row))
            uz = self._law_control(E, u, K, b, z, z)                    # the law's control at the expansion point
            val = interval.add(_times_control((a_lo, a_hi), uz), (c[0][:, 0], c[1][:, 0]))
            if self.P:
                val = interval.sub(val, interval.scaled_total(psi, lam[b, row]))
            low = centred_sum(val, g, self._offsets(E, b, z))[0]
            out[b, row] = np.where(np.isnan(low), -np.inf, low)
        return out

    def _law_control(self, E, u, K, cells, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Enclosure (T, q) of the control law ``u + K (z - m)`` of the ``cells`` (indices into ``E``) over boxes
        ``[lo, hi]`` (T, n + k) inside them (points where ``lo == hi``); a fixed control stays exact."""
        uZ = (u[cells], u[cells])
        if np.any(K[cells] != 0):
            m = E["m"][cells][:, self.varying]
            d = interval.sub((lo[:, self.varying], hi[:, self.varying]), (m, m))
            du = _sum_last(interval.mul((K[cells], K[cells]), (d[0][:, None, :], d[1][:, None, :])))
            moving = np.any(K[cells] != 0, axis=2)
            uZ = tuple(np.where(moving, v, u[cells]) for v in interval.add(uZ, du))
        return uZ

    def _row_entries(self, row: int) -> tuple[range, range, range]:
        """The entries of the rows' outputs ``(A, c, psi)`` that row ``row``'s bound reads: its ``A`` row, its
        ``c`` and (scope ``"safe"``) every psi."""
        q = self.rows.n_controls
        return range(row * q, (row + 1) * q), range(row, row + 1), range(self.P)

    def _row_gradients(self, E, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval gradients (B, R, K) over the cells of the rows ``a_k(z) u + c_k(z)`` at fixed controls ``u``
        (B, q)."""
        jA, jc, _ = E["jac"]
        return interval.add(jc, interval.scaled_total(jA, u[:, None, :, None], 2))

    def _monotone_bounds(self, E, u, K, lam, grad, best, weights=None) -> np.ndarray:
        """Lower bounds from the monotonicity test (:meth:`Claim._faces`) for the rows not yet proved: the natural
        enclosure of the lifted function over each row's face box, with the cell's switches (B, R; ``-inf``
        where not tried)."""
        out = np.full(best.shape, -np.inf)
        todo = ~(best >= 0) & np.isfinite(grad[0][..., 0])
        if weights is not None:
            todo &= np.all((best >= 0) | (best * weights >= -FACE_REACH), axis=1)[:, None]
        todo = np.argwhere(todo)
        if not todo.size or not self.k:
            return out
        for row in np.unique(todo[:, 1]).tolist():          # one row's outputs at a time: a smaller program
            b = todo[todo[:, 1] == row, 0]
            lo, hi = self._faces(E["lo"][b], E["hi"][b], grad[0][b, row, :self.k], grad[1][b, row, :self.k], True)
            switches = (E["trace"][1][0][b], E["trace"][1][1][b])
            (a_lo, a_hi), c, psi = self.enclosure.lifted_natural(lo, hi, switches, self._row_entries(row))
            uZ = self._law_control(E, u, K, b, lo, hi)
            val = interval.add(_times_control((a_lo, a_hi), uZ), (c[0][:, 0], c[1][:, 0]))
            if self.P:
                val = interval.sub(val, interval.scaled_total(psi, lam[b, row]))
            ok_box = np.all((uZ[0] >= self.box.u_min) & (uZ[1] <= self.box.u_max), axis=1)
            out[b, row] = np.where(ok_box & ~np.isnan(val[0]), val[0], -np.inf)
        return out

    # --- candidate witnesses ---------------------------------------------------------------------
    def _centre_lp(self, E, weights, shift=None) -> np.ndarray:
        """The control maximising the smallest weighted row at the centre (each row optionally lowered by
        ``shift``: the interval-linearised LP)."""
        c = _mid(E["pt_c"]) if shift is None else _mid(E["pt_c"]) - shift
        with np.errstate(all="ignore"):
            _, u = slack_margin(_mid(E["pt_A"]), c, self.box.u_min, self.box.u_max, weights)
        return np.clip(np.nan_to_num(u, nan=0.0), self.box.u_min, self.box.u_max)

    def _gains(self, E, u, weights, at_risk) -> np.ndarray:
        """``K`` (B, q, k): least-squares cancellation of the gradients of the rows ``at_risk`` (B, R) at the
        centre (the others weigh 1e-4), kept in the box."""
        B, q = u.shape
        if E["jac"] is None or not self.k:
            return np.zeros((B, q, self.k))
        k = self.k
        A_m = _mid(E["pt_A"])
        mA, mc, _ = E["jac_mid"]
        g = np.nan_to_num(mc[..., :k] + np.einsum("brqk,bq->brk", mA[..., :k], u))             # (B, R, k)
        omega = np.where(at_risk, 1.0, 1e-4) * np.nan_to_num(weights, nan=0.0) ** 2           # (B, R)
        A_m = np.nan_to_num(A_m)
        M = np.einsum("br,brq,brp->bqp", omega, A_m, A_m)
        M += (1e-9 * np.trace(M, axis1=1, axis2=2) + 1e-300)[:, None, None] * np.eye(q)
        rhs = -np.einsum("br,brq,brk->bqk", omega, A_m, g)
        K = np.linalg.solve(M, rhs)
        rad = 0.5 * (E["D"][1] - E["D"][0])[:, :k]
        spread = np.einsum("bqk,bk->bq", np.abs(K), rad)
        room = np.minimum(self.box.u_max - u, u - self.box.u_min) * (1.0 - 1e-9)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(spread > room, room / spread, 1.0)
        K = K * np.clip(np.nan_to_num(scale, nan=0.0), 0.0, 1.0)[..., None]
        return np.nan_to_num(K)

    def _multipliers(self, E, u, K) -> np.ndarray:
        """One multiplier per row on the psi that best cancels the row's variation over the cell, shape (B, R, P)
        (see :func:`_multipliers_numpy`)."""
        B = u.shape[0]
        R, P = self.rows.n_rows, self.P
        if not P or E["jac"] is None:
            return np.zeros((B, R, P))
        rad = 0.5 * (E["D"][1] - E["D"][0])                                                   # (B, k)
        A_m = np.nan_to_num(_mid(E["pt_A"]))
        Kf = np.concatenate([K, np.zeros(K.shape[:2] + (rad.shape[1] - self.k,))], axis=2)
        mA, mc, mpsi = E["jac_mid"]
        g_row = np.nan_to_num(mc + np.einsum("brqk,bq->brk", mA, u)) + np.einsum("brq,bqk->brk", A_m, Kf)
        g_psi = np.nan_to_num(mpsi)                                                           # (B, P, k)
        r_m = np.nan_to_num(np.einsum("brq,bq->br", A_m, u) + _mid(E["pt_c"]))
        psi_m = np.nan_to_num(_mid(E["pt_psi"]))
        done = _witness_c.multipliers(g_row, g_psi, rad, r_m, psi_m)
        return done if done is not None else _multipliers_numpy(g_row, g_psi, rad, r_m, psi_m)

    # --- assess ----------------------------------------------------------------------------------
    def assess(self, lo, hi):
        B, n = lo.shape
        R, q, P = self.rows.n_rows, self.rows.n_controls, self.P
        out = Assessment.empty(B, n, self.n_data)
        out.score = self._split_relative(lo, hi)
        E = self._enclose(lo, hi)
        if P:
            self._mark_outside(out, np.arange(B), E["nat_psi"][1] < 0)
        weights = _row_weights(_mid(E["pt_A"]), _mid(E["pt_c"]), self.box.half_width)
        u0 = self._centre_lp(E, weights)
        K0, lam0 = np.zeros((B, q, self.k)), np.zeros((B, R, P))
        b0, _ = self._bounds(E, u0, K0, lam0)
        self._mark_control(out, np.arange(B), np.all(b0 >= 0, axis=1), u0, K0, lam0)
        out.aux["u0"] = u0
        rest = np.flatnonzero(~out.certified)
        if rest.size and self.enclosure.has_centred_form:
            sub = {key: _take_cells(v, rest) for key, v in E.items()}
            self._assess_centred(self._add_jacobian(sub), rest, out, u0[rest], weights[rest])
        return out

    def _assess_centred(self, E, sel, out, u0, weights):
        B, q = u0.shape
        psi_hi = self._scope_bounds(E)[1] if self.P else np.zeros((B, 0))
        if self.P:
            self._mark_outside(out, sel, psi_hi < 0)
        K0 = np.zeros((B, q, self.k))
        lam0 = self._multipliers(E, u0, K0)
        b0, _ = self._bounds(E, u0, K0, lam0, faces=True, weights=weights)
        u, K, lam, bounds = u0.copy(), K0, lam0, b0.copy()
        todo = np.flatnonzero(~np.all(b0 >= 0, axis=1))     # the other candidates only where the first fails
        if todo.size:
            sub = {key: _take_cells(v, todo) for key, v in E.items()}
            pick = self._other_candidates(sub, u0[todo], weights[todo], b0[todo], lam0[todo])
            for whole, part in zip((u, K, lam, bounds), pick):
                whole[todo] = part
        self._mark_control(out, sel, np.all(bounds >= 0, axis=1), u, K, lam)
        out.aux.setdefault("shrink", np.full(out.certified.size, np.nan))[sel] = self._shrink(E, u, lam, bounds, psi_hi)
        R = self.rows.n_rows
        out.aux.setdefault("bounds", np.full((out.certified.size, R), np.nan))[sel] = bounds
        out.aux.setdefault("weights", np.full((out.certified.size, R), np.nan))[sel] = weights
        # split where the worst row (box-normalised) varies most at a fixed control; search downhill of it
        rows = np.arange(B)
        grad = self._row_gradients(E, u)                    # the rows' own variation at the witness's control
        mag = np.maximum(np.abs(grad[0]), np.abs(grad[1]))                                  # (B, R, k)
        worst = np.argmin(np.where(np.isnan(bounds), -np.inf, bounds * weights), axis=1)
        contrib = (mag[rows, worst] * (E["D"][1] - E["D"][0]))[:, :self.k]                  # (B, k)
        score = np.zeros((B, self.lo.size))
        score[:, self.enclosure.columns] = np.nan_to_num(contrib, nan=np.inf, posinf=np.inf)
        good = np.isfinite(score).all(axis=1) & (score.max(axis=1) > 0)
        out.score[sel] = np.where(good[:, None], score, out.score[sel])
        g = _mid(grad)[rows, worst][:, :self.k]
        out.aux["grad"] = (sel, np.nan_to_num(g), self.enclosure.columns)

    def _other_candidates(self, E, u0, weights, b0, lam0):
        """Witness candidates beyond the centre LP's control ``u0`` (with its bounds ``b0`` and multipliers
        ``lam0``) for cells it does not prove: the interval-linearised LP's control and affine laws around both;
        returns the best per cell (the largest worst weighted row bound) as ``(u, K, lam, bounds)``."""
        B, q = u0.shape
        K0 = np.zeros((B, q, self.k))
        cands = [(u0, K0, lam0, b0)]
        # interval-linearised LP: the centre LP with each row lowered by its variation over the cell at u0
        r0 = np.einsum("brq,bq->br", _mid(E["pt_A"]), u0) + _mid(E["pt_c"])
        shift = np.where(np.isfinite(b0), np.maximum(r0 - b0, 0.0), 0.0)
        u1 = self._centre_lp(E, weights, shift=shift)
        lam = self._multipliers(E, u1, K0)
        cands.append((u1, K0, lam, self._bounds(E, u1, K0, lam, faces=True, weights=weights)[0]))
        # affine control laws, cancelling the variation of the rows the fixed control does not prove, on the cells
        # whose best fixed control falls short by at most AFFINE_REACH (box-normalised)
        fixed = self._pick(cands, weights)
        near = np.flatnonzero(self._worth(fixed[3], weights) >= -AFFINE_REACH)
        if not near.size:
            return fixed
        sub = {key: _take_cells(v, near) for key, v in E.items()}
        at_risk = ~(b0[near] >= 0)
        laws = [tuple(part[near] for part in fixed)]
        for uc in (u0[near], u1[near]):
            K = self._gains(sub, uc, weights[near], at_risk)
            lam = self._multipliers(sub, uc, K)
            laws.append((uc, K, lam, self._bounds(sub, uc, K, lam, faces=True, weights=weights[near])[0]))
        best = self._pick(laws, weights[near])
        for whole, part in zip(fixed, best):
            whole[near] = part
        return fixed

    @staticmethod
    def _worth(bounds, weights) -> np.ndarray:
        """The worst box-normalised row bound of each cell (B,); NaN counts as ``-inf``."""
        return np.min(np.where(np.isnan(bounds), -np.inf, bounds * weights), axis=1)

    def _pick(self, cands, weights):
        """The candidate ``(u, K, lam, bounds)`` with the largest worth per cell, as fresh arrays."""
        worth = np.stack([self._worth(c[3], weights) for c in cands])
        pick, rows = np.argmax(worth, axis=0), np.arange(weights.shape[0])
        return tuple(np.stack([c[j] for c in cands])[pick, rows] for j in range(4))

    def _shrink(self, E, u, lam, bounds, psi_hi) -> np.ndarray:
        """Factor (B,) by which the enclosures of each cell must shrink before it is decided, estimated from its
        centre: ``max_k (v_k - b_k) / v_k`` over the rows whose lower bound ``b_k`` at the witness is negative
        (``v_k`` the row at the centre), or ``(p_hi - p) / -p`` for a psi negative at the centre (``p``) but not
        on the cell (``p_hi``), whichever is smaller; 1 where decided, ``inf`` where the centre decides nothing.
        Only orders the queue (:func:`feasibility.bnb.branch_and_bound`'s ``focus``)."""
        value = np.einsum("brq,bq->br", _mid(E["pt_A"]), u) + _mid(E["pt_c"])
        if self.P:
            value = value - np.einsum("brp,bp->br", lam, _mid(E["pt_psi"]))
        with np.errstate(invalid="ignore", divide="ignore"):
            need = np.where(bounds >= 0, 1.0, np.where(value > 0, (value - bounds) / value, np.inf))
            rows = np.max(np.nan_to_num(need, nan=np.inf), axis=1)
            if not self.P:
                return rows
            p = _mid(E["pt_psi"])
            out = np.where(p < 0, (psi_hi - p) / -p, np.inf)
            return np.minimum(rows, np.min(np.nan_to_num(out, nan=np.inf), axis=1))

    def _mark_outside(self, out, cells, outside):
        """Certify (kind outside) the ``cells`` (indices) where some ``psi`` is proved negative."""
        hit = np.any(outside, axis=1) & ~out.certified[cells]
        out.certified[cells[hit]] = True
        out.kind[cells[hit]] = OUTSIDE
        out.index[cells[hit]] = np.argmax(outside[hit], axis=1)

    def _mark_control(self, out, cells, ok, u, K, lam):
        """Certify (kind control) the ``cells`` (indices) where ``ok``, with their witness."""
        new = ok & ~out.certified[cells]
        c = cells[new]
        out.certified[c] = True
        out.kind[c] = CONTROL
        out.data[c] = np.concatenate([u[new], K[new].reshape(c.size, K[0].size), lam[new].reshape(c.size, lam[0].size)],
                                     axis=1)

    def _witness(self, data):
        B = data.shape[0]
        q, k, R, P = self.rows.n_controls, self.k, self.rows.n_rows, self.P
        return data[:, :q], data[:, q:q + q * k].reshape(B, q, k), data[:, q + q * k:].reshape(B, R, P)

    # --- recheck ---------------------------------------------------------------------------------
    def recheck(self, lo, hi, kind, index, data):
        B = lo.shape[0]
        E = self._add_jacobian(self._enclose(lo, hi))
        ok = np.zeros(B, bool)
        if self.P and np.any(kind == OUTSIDE):
            psi_hi = self._scope_bounds(E)[1]
            i = np.clip(index, 0, self.P - 1)
            ok |= (kind == OUTSIDE) & (index >= 0) & (index < self.P) & (psi_hi[np.arange(B), i] < 0)
        ctl = kind == CONTROL
        if ctl.any():
            u, K, lam = self._witness(data)
            valid = np.all(np.isfinite(data), axis=1) & np.all(lam >= 0, axis=(1, 2))
            u, K, lam = (np.where(valid.reshape((-1,) + (1,) * (a.ndim - 1)), a, 0.0) for a in (u, K, lam))
            u = np.where(valid[:, None], u, self.box.mid)
            bounds, _ = self._bounds(E, u, K, lam, faces=True)
            ok |= ctl & valid & np.all(bounds >= 0, axis=1)
        return ok

    # --- counterexamples -------------------------------------------------------------------------
    def refute(self, lo, hi, assessment, uniform):
        points = self._search_points(lo, hi, assessment, uniform)
        u0 = assessment.aux.get("u0")
        hint = None if u0 is None else np.repeat(u0, points.shape[1], axis=0)
        return self._confirm_best(points, lambda z: self._candidate_scores(z, hint))

    def _candidate_scores(self, points, controls=None):
        """The LP margin where a point looks infeasible in floating point (in scope, margin < 0), NaN elsewhere.

        ``controls`` (N, q), optional: a control per point (its cell's centre LP); where it meets every row the
        point is feasible and the LP is skipped."""
        ev = self.rows.evaluate(points)
        inside = np.all(ev["psi"] >= 0, axis=1) if self.P else np.ones(points.shape[0], bool)
        if controls is not None:
            inside &= ~np.all(np.einsum("nrq,nq->nr", ev["A"], controls) + ev["c"] >= 0, axis=1)
        margin = np.full(points.shape[0], np.nan)
        if inside.any():
            margin[inside], _ = slack_margin(ev["A"][inside], ev["c"][inside], self.box.u_min, self.box.u_max)
        return np.where(inside & np.isfinite(margin) & (margin < 0), margin, np.nan)

    def confirm(self, points):
        (A_lo, A_hi), (c_lo, c_hi), (p_lo, _) = self._point_values(points)
        A, c = _mid((A_lo, A_hi)), _mid((c_lo, c_hi))
        t, y = slack_multipliers(A, c, self.box.u_min, self.box.u_max)
        for i in np.flatnonzero(~np.isfinite(y[:, 0]) & (t < 0)):   # degenerate vertex: ask HiGHS for the duals
            y[i] = self._highs_multipliers(A[i], c[i])
        # sup_{u in box} y^T (A u + c), outward rounded: < 0 proves that no control of the box satisfies the rows
        yy = (np.nan_to_num(y)[..., None], np.nan_to_num(y)[..., None])
        ya = _sum_axis(interval.mul(yy, (A_lo, A_hi)), 1)                                   # (N, q)
        yc = _sum_axis(interval.mul((yy[0][..., 0], yy[1][..., 0]), (c_lo, c_hi)), 1)       # (N,)
        box = (np.broadcast_to(self.box.u_min, ya[0].shape), np.broadcast_to(self.box.u_max, ya[0].shape))
        sup = interval.add(_sum_last(interval.mul(ya, box)), yc)[1]
        inside = np.all(p_lo >= 0, axis=1) if self.P else np.ones(points.shape[0], bool)
        proved = inside & (t < 0) & np.all(np.isfinite(y), axis=1) & np.any(y > 0, axis=1) & (sup < 0)
        statuses = iter(self._filter_statuses(points[proved]))
        out = []
        for i, z in enumerate(points):
            if not proved[i]:
                out.append(None)
                continue
            evidence = {"lp_margin": float(t[i]), "farkas_y": y[i].tolist(), "farkas_sup_upper_bound": float(sup[i]),
                        "psi_lower_min": float(np.min(p_lo[i])) if self.P else None}
            reason = (f"no control in the box satisfies the rows: y^T (A u + c) <= {sup[i]:.4g} < 0 for every u "
                      f"(LP margin {t[i]:.4g})")
            out.append(self._counterexample(z, reason, evidence, lambda status: status == "infeasible",
                                            next(statuses)))
        return out

    def _highs_multipliers(self, A, c) -> np.ndarray:
        """Row duals of ``max t s.t. A u + c >= t, u in the box`` from HiGHS (NaN if it fails)."""
        from scipy.optimize import linprog

        R, q = A.shape
        bounds = [(a, b) for a, b in zip(self.box.u_min, self.box.u_max)] + [(None, None)]
        res = linprog(np.r_[np.zeros(q), -1.0], A_ub=np.c_[-A, np.ones(R)], b_ub=c, bounds=bounds, method="highs")
        if res.status != 0:
            return np.full(R, np.nan)
        return np.maximum(-np.asarray(res.ineqlin.marginals, dtype=float), 0.0)


class InitialConditions(Claim):
    """Theorem 1's initial condition: every point of the region lies in every ``C_i`` of every row.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max) or None
        Used by the filter check of counterexamples.
    lo, hi : numpy.ndarray, shape (n + k,)
        The region (of initial states).
    """

    name = "initial"

    @property
    def statement(self) -> str:
        return f"every point of the region lies in every C_i = {{psi_(i-1) >= 0}} of rows {list(self.cs.row_names)}"

    def _psi(self, lo, hi):
        """Bounds of every psi over the cells and, with a centred form, ``(jacobian, offsets)`` (B, P, K), (B, K)."""
        e = self.enclosure
        out, trace = e.natural(lo, hi, trace=True)
        nat = self._unpack(out)[2]
        ex = e.expansion(lo, hi, trace)
        if ex is None:
            return nat, None
        jpsi, D = ex.jacobian[2], ex.offsets
        psi = intersect(nat, centred_sum(ex.value[2], jpsi, (D[0][:, None], D[1][:, None])))
        return psi, (jpsi, D)

    def assess(self, lo, hi):
        B, n = lo.shape
        out = Assessment.empty(B, n, 0)
        psi, extra = self._psi(lo, hi)
        ok = np.all(psi[0] >= 0, axis=1)
        out.certified, out.kind[ok] = ok, INSIDE
        out.score = self._split_relative(lo, hi)
        if extra is not None:
            jpsi, D = extra
            worst = np.argmin(np.nan_to_num(psi[0], nan=-np.inf), axis=1)
            k = self.enclosure.columns.size
            mag = (np.maximum(np.abs(jpsi[0]), np.abs(jpsi[1]))[np.arange(B), worst] * (D[1] - D[0]))[:, :k]
            score = np.zeros((B, n))
            score[:, self.enclosure.columns] = mag
            good = np.isfinite(score).all(axis=1) & (score.max(axis=1) > 0)
            out.score = np.where(good[:, None], score, out.score)
            g = _mid(jpsi)[np.arange(B), worst][:, :k]
            out.aux["grad"] = (np.arange(B), np.nan_to_num(g), self.enclosure.columns)
        return out

    def recheck(self, lo, hi, kind, index, data):
        psi, _ = self._psi(lo, hi)
        return (kind == INSIDE) & np.all(psi[0] >= 0, axis=1)

    def _candidate_scores(self, points):
        worst = np.min(self.rows.evaluate(points)["psi"], axis=1)
        return np.where(worst < 0, worst, np.nan)

    def confirm(self, points):
        p_hi = self._point_values(points)[2][1]
        labels = self.rows.psi_labels
        out = []
        for i, z in enumerate(points):
            bad = np.flatnonzero(p_hi[i] < 0)
            if not bad.size:
                out.append(None)
                continue
            j = int(bad[np.argmin(p_hi[i][bad])])
            evidence = {"set": labels[j], "psi_upper_bounds": {labels[k]: float(p_hi[i][k]) for k in bad}}
            out.append(self._counterexample(z, f"outside {labels[j]}: psi <= {p_hi[i][j]:.4g} < 0", evidence,
                                            lambda status: True))
        return out


class Regularity(Claim):
    """``L_g L_f^{m-1} b != 0`` where needed (see the module docstring), row by row.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max) or None
        Used by the filter check of counterexamples.
    lo, hi : numpy.ndarray, shape (n + k,)
        The region.
    """

    name = "regular"

    def __init__(self, constraints, box, lo, hi):
        super().__init__(constraints, box, lo, hi)
        R, q = self.rows.n_rows, self.rows.n_controls
        self.n_data = R
        self._own = [np.flatnonzero(self.rows.psi_owner == r) for r in range(R)]
        A = ca.SX(self.cs.A)
        self._live = [np.flatnonzero([not A[r, j].is_zero() for j in range(q)]) for r in range(R)]

    @property
    def statement(self) -> str:
        return (f"inside each row's C_1..C_m, L_g L_f^(m-1) b != 0 or c > 0 for rows {list(self.cs.row_names)} "
                "(the control enters every row that the drift does not satisfy strictly)")

    def _bounds(self, lo, hi):
        """Bounds over the cells of ``A`` (B, R, q), ``c`` (B, R) and ``psi`` (B, P): natural and centred."""
        e = self.enclosure
        nat, trace = e.natural(lo, hi, trace=True)
        ex = e.expansion(lo, hi, trace)
        if ex is None:
            return self._unpack(nat)
        return self._unpack([intersect(n_, c_) for n_, c_ in zip(nat, ex.centred())])

    def _codes(self, A, c, psi) -> np.ndarray:
        """Witness per row: ``-1 - i`` (outside psi i), ``j`` (entry j sign-definite), ``q`` (c > 0), NaN (open)."""
        R, q = self.rows.n_rows, self.rows.n_controls
        codes = np.full(c[0].shape, np.nan)
        for r in range(R):
            codes[:, r] = np.where(c[0][:, r] > 0, q, codes[:, r])
            for j in range(q - 1, -1, -1):
                codes[:, r] = np.where((A[0][:, r, j] > 0) | (A[1][:, r, j] < 0), j, codes[:, r])
            for i in self._own[r][::-1]:
                codes[:, r] = np.where(psi[1][:, i] < 0, -1 - i, codes[:, r])
        return codes

    def _check_codes(self, A, c, psi, codes) -> np.ndarray:
        B = codes.shape[0]
        R, q = self.rows.n_rows, self.rows.n_controls
        ok = np.ones(B, bool)
        b = np.arange(B)
        for r in range(R):
            code = codes[:, r]
            ci = np.where(np.isfinite(code), code, q + 1).astype(int)
            i = np.clip(-1 - ci, 0, psi[1].shape[1] - 1)
            j = np.clip(ci, 0, q - 1)
            outside = (ci < 0) & np.isin(-1 - ci, self._own[r]) & (psi[1][b, i] < 0)
            enters = (ci >= 0) & (ci < q) & ((A[0][b, r, j] > 0) | (A[1][b, r, j] < 0))
            strict = (ci == q) & (c[0][:, r] > 0)
            ok &= outside | enters | strict
        return ok

    def assess(self, lo, hi):
        B, n = lo.shape
        out = Assessment.empty(B, n, self.n_data)
        codes = self._codes(*self._bounds(lo, hi))
        ok = np.all(np.isfinite(codes), axis=1)
        out.certified, out.kind[ok] = ok, ENTERS
        out.data[ok] = codes[ok]
        out.score = self._split_relative(lo, hi)
        return out

    def recheck(self, lo, hi, kind, index, data):
        return (kind == ENTERS) & self._check_codes(*self._bounds(lo, hi), data)

    def refute(self, lo, hi, assessment, uniform):
        """A segment through the centre along a coordinate, inside the cell, on which a row's only live entry
        changes sign strictly while the cell lies in the row's ``C`` with ``c <= 0`` throughout.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n + k)
            The open cells.
        assessment : Assessment
            Unused (the segments follow the coordinates).
        uniform : numpy.ndarray
            Unused.

        Returns
        -------
        list of Counterexample or None
        """
        A, c, psi = self._bounds(lo, hi)
        centre = 0.5 * lo + 0.5 * hi
        out = []
        for b in range(lo.shape[0]):
            found = None
            for r in range(self.rows.n_rows):
                if self._live[r].size != 1 or not (np.all(psi[0][b, self._own[r]] >= 0) and c[1][b, r] <= 0):
                    continue
                for col in self.varying:
                    ends = np.tile(centre[b], (2, 1))
                    ends[:, col] = lo[b, col], hi[b, col]
                    found = self._bracket(ends, r)
                    if found is not None:
                        break
                if found is not None:
                    break
            out.append(found)
        return out

    def _bracket(self, ends, r) -> Counterexample | None:
        """A counterexample from a segment ``ends`` (2, n + k) if it proves a zero of row ``r``'s live entry."""
        j = int(self._live[r][0])
        (A_lo, A_hi), _, _ = self._point_values(ends)
        lo_a, hi_a = A_lo[:, r, j], A_hi[:, r, j]
        if not ((lo_a[0] > 0 and hi_a[1] < 0) or (hi_a[0] < 0 and lo_a[1] > 0)):
            return None
        seg_lo, seg_hi = np.minimum(ends[0], ends[1])[None], np.maximum(ends[0], ends[1])[None]
        outs, (branch_free, _) = self.enclosure.natural(seg_lo, seg_hi, trace=True)
        (A_seg, _, _), branch_free = self._unpack(outs), bool(branch_free[0])
        entry = A_seg[0][0, r, j], A_seg[1][0, r, j]
        if not (branch_free and np.isfinite(entry[0]) and np.isfinite(entry[1])):
            return None                                    # the entry must be continuous on the segment (IVT)
        _, c, psi = self._bounds(seg_lo, seg_hi)
        if not (np.all(psi[0][0, self._own[r]] >= 0) and c[1][0, r] <= 0):
            return None
        a, b = ends
        s_a = np.sign(lo_a[0])
        for _ in range(60):                                # bisect towards the zero; the bracket is the proof
            m = 0.5 * a + 0.5 * b
            val = self.rows.evaluate(m[None])["A"][0, r, j]
            if not np.isfinite(val) or val == 0:
                break
            a, b = (m, b) if np.sign(val) == s_a else (a, m)
        z = 0.5 * a + 0.5 * b
        evidence = {"row": self.cs.row_names[r], "control": self.cs.system.control_names[j],
                    "bracket": [ends[0].tolist(), ends[1].tolist()],
                    "entry_at_ends": [float(_mid((lo_a[0], hi_a[0]))), float(_mid((lo_a[1], hi_a[1])))],
                    "c_upper_on_segment": float(c[1][0, r])}
        reason = (f"L_g L_f^(m-1) b of {self.cs.row_names[r]!r} ({self.cs.system.control_names[j]!r}) changes "
                  f"sign along the bracket, inside C with c <= {c[1][0, r]:.4g}: it vanishes where the row needs the "
                  "control")
        return self._counterexample(z, reason, evidence, lambda status: True)

    def reconfirm(self, counterexamples):
        out = []
        for cex in counterexamples:
            ends = np.array(cex.evidence.get("bracket", []), dtype=float)
            row = cex.evidence.get("row")
            if ends.shape != (2, self.lo.size) or row not in self.cs.row_names:
                out.append(False)
                continue
            r = self.cs.row_names.index(row)
            inside = np.all(cex.point >= ends.min(axis=0)) and np.all(cex.point <= ends.max(axis=0))
            out.append(bool(inside and self._live[r].size == 1 and self._bracket(ends, r) is not None))
        return out


class ClassKCondition(Claim):
    """The class-K terms ``p_i alpha_i(s)`` of every chain (see the module docstring).

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max) or None
        Used by the filter check of counterexamples.
    lo, hi : numpy.ndarray, shape (n + k,)
        The region.
    """

    name = "class_k"

    def __init__(self, constraints, box, lo, hi):
        super().__init__(constraints, box, lo, hi)
        s = ca.SX.sym("s")
        slopes, zeros, penalties, owners, labels = [], [], [], [], []
        first = 0
        for row in self.cs.constraints:
            for i, (p, alpha) in enumerate(zip(row.penalties, row.class_k)):
                term = p * alpha(s)
                slopes.append(ca.jacobian(term, s))
                zeros.append(ca.substitute(term, s, ca.SX(0.0)))
                penalties.append(ca.SX(p))
                owners.append(first + i)
                labels.append(f"{row.name}: p{i + 1} alpha{i + 1}")
            first += len(row.psi)
        self._owner, self._labels = np.array(owners), tuple(labels)
        fn = ca.Function("class_k_terms", [s, self.rows.z],
                         [ca.vertcat(*slopes), ca.vertcat(*zeros), ca.vertcat(*penalties)])
        self._terms = IntervalFunction(fn, domain="strict")

    @property
    def statement(self) -> str:
        return (f"every class-K term p_i alpha_i(s) of rows {list(self.cs.row_names)} is non-decreasing in "
                "s = psi_(i-1) >= 0, vanishes at s = 0, and has p_i > 0")

    def _terms_over(self, s_lo, s_hi, lo, hi):
        """Bounds of (slope, value at 0, penalty) of every term, each a (lo, hi) pair of shape (B, T)."""
        T = self._owner.size
        out = [(np.empty((lo.shape[0], T)), np.empty((lo.shape[0], T))) for _ in range(3)]
        for t in range(T):
            res = self._terms([s_lo[:, t:t + 1], lo], [s_hi[:, t:t + 1], hi])
            for k in range(3):
                out[k][0][:, t], out[k][1][:, t] = res[k][0][:, t], res[k][1][:, t]
        return out

    def _check(self, lo, hi) -> np.ndarray:
        psi = self._unpack(self.enclosure.natural(lo, hi))[2]
        s_hi = psi[1][:, self._owner]
        never = s_hi < 0                                   # the cell never has psi_(i-1) >= 0
        s_lo, s_hi = np.maximum(psi[0][:, self._owner], 0.0), np.maximum(s_hi, 0.0)
        slope, zero, pen = self._terms_over(s_lo, s_hi, lo, hi)
        return never | ((slope[0] >= 0) & (zero[0] == 0) & (zero[1] == 0) & (pen[0] > 0))

    def assess(self, lo, hi):
        B, n = lo.shape
        out = Assessment.empty(B, n, 0)
        ok = np.all(self._check(lo, hi), axis=1)
        out.certified, out.kind[ok] = ok, CLASS_K
        out.score = self._split_relative(lo, hi)
        return out

    def recheck(self, lo, hi, kind, index, data):
        return (kind == CLASS_K) & np.all(self._check(lo, hi), axis=1)

    def _candidate_scores(self, points):
        return np.zeros(points.shape[0])

    def confirm(self, points):
        p_lo, p_hi = self._point_values(points)[2]
        s_lo, s_hi = p_lo[:, self._owner], p_hi[:, self._owner]      # s = psi_(i-1) at the point, enclosed
        slope, zero, pen = self._terms_over(np.maximum(s_lo, 0.0), np.maximum(s_hi, 0.0), points, points)
        s0 = s_lo
        out = []
        for i, z in enumerate(points):
            found = None
            for t in range(self._owner.size):
                if pen[1][i, t] <= 0:
                    found = (t, f"the penalty of {self._labels[t]} is <= {pen[1][i, t]:.4g} <= 0",
                             {"penalty_upper_bound": float(pen[1][i, t])}, lambda status: "PenaltyError" in status)
                elif s_lo[i, t] >= 0 and slope[1][i, t] < 0:
                    found = (t, f"{self._labels[t]} decreases at s = {s0[i, t]:.4g} (slope <= {slope[1][i, t]:.4g})",
                             {"s": float(s0[i, t]), "slope_upper_bound": float(slope[1][i, t])}, lambda status: True)
                elif zero[0][i, t] > 0 or zero[1][i, t] < 0:
                    found = (t, f"{self._labels[t]} is not 0 at s = 0", {"value_at_0": float(zero[0][i, t])},
                             lambda status: True)
                if found:
                    break
            if found is None:
                out.append(None)
                continue
            t, reason, evidence, agrees = found
            evidence["term"] = self._labels[t]
            out.append(self._counterexample(z, reason, evidence, agrees))
        return out


def build_claim(name: str, constraints, box, names, lo, hi, options: dict | None = None) -> Claim:
    """The claim ``name`` over the box ``[lo, hi]`` of the rows' coordinates.

    Parameters
    ----------
    name : str
        One of :data:`CLAIMS`.
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max) or None
    names : sequence of str
        Coordinate names of ``lo``, ``hi``; must be the rows' states then parameters.
    lo, hi : numpy.ndarray, shape (n + k,)
    options : dict, optional
        The claim's options (``{"scope": ...}`` for ``"feasible"``).

    Returns
    -------
    Claim

    Raises
    ------
    NameMismatchError
        ``names`` differ from the rows' coordinates.
    """
    options = dict(options or {})
    cls = {"feasible": Feasible, "initial": InitialConditions, "regular": Regularity, "class_k": ClassKCondition}
    if name not in cls:
        raise ValueError(MESSAGES["claim"].format(choices=CLAIMS, got=name))
    claim = cls[name](constraints, box, lo, hi, **options)
    if tuple(names) != claim.names:
        raise NameMismatchError(MESSAGES["names"].format(got=list(names), want=list(claim.names)))
    return claim


def _multipliers_numpy(g_row, g_psi, rad, r_m, psi_m) -> np.ndarray:
    """The multipliers' heuristic (B, R, P): per row, the least-squares multiplier of each psi,
    ``max(0, <g_row, g_psi>_w / <g_psi, g_psi>_w)`` (``w = rad^2``), and the row's estimated lower bound after
    cancelling it, ``r_m - lam psi_m - sum_k |g_row - lam g_psi| rad``; the best psi is used where it beats the
    row's own estimate. Sums run left to right, as in the compiled twin (``witness_kernel.c``)."""
    B, R, _ = g_row.shape
    P = g_psi.shape[1]
    w = rad**2
    num = sum_in_order(g_row[:, :, None, :] * w[:, None, None, :] * g_psi[:, None, :, :])         # (B, R, P)
    den = sum_in_order(g_psi * g_psi * w[:, None, :])[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        cand = np.nan_to_num(np.where(den > 0, np.maximum(num / den, 0.0), 0.0), nan=0.0, posinf=0.0)
    base = r_m - sum_in_order(np.abs(g_row) * rad[:, None, :])
    est = np.empty((B, R, P))
    for p in range(P):          # the row's variation left after cancelling psi_p, one psi at a time (B, R, k)
        left = sum_in_order(np.abs(g_row - cand[:, :, p, None] * g_psi[:, None, p, :]) * rad[:, None, :])
        est[:, :, p] = r_m - cand[:, :, p] * psi_m[:, None, p] - left
    best = np.argmax(est, axis=2)                                                         # (B, R)
    use = np.take_along_axis(est, best[..., None], axis=2)[..., 0] > base
    b_idx, r_idx = np.nonzero(use)
    lam = np.zeros((B, R, P))
    lam[b_idx, r_idx, best[b_idx, r_idx]] = cand[b_idx, r_idx, best[b_idx, r_idx]]
    return lam


def _take_cells(value, sel):
    """Rows ``sel`` of an array or of every array in a (lo, hi) pair / nested tuple; None stays None."""
    if value is None:
        return None
    if isinstance(value, tuple):
        return tuple(_take_cells(v, sel) for v in value)
    return value[sel]


def _times_control(a, u):
    """``sum_j a_j u_j`` over the last axis of intervals ``a`` and control enclosures ``u`` (lo, hi), broadcast
    against each other, outward; per cell, a control that is exact (a fixed control: ``lo == hi``) multiplies as
    numbers (two products, not four), so a cell's result does not depend on the other cells."""
    exact = np.all(u[0] == u[1], axis=-1)
    scaled = interval.scaled_total(a, u[0])
    if exact.all():
        return scaled
    law = _sum_last(interval.mul(a, u))
    return np.where(exact, scaled[0], law[0]), np.where(exact, scaled[1], law[1])


def _mid(pair):
    return 0.5 * pair[0] + 0.5 * pair[1]


def _sum_last(pair):
    return interval.total(pair, -1)


def _sum_axis(pair, axis):
    return interval.total(pair, axis)


def _row_weights(A, c, half) -> np.ndarray:
    """Box-normalised row weights ``1 / sum_j |a_kj| h_j`` (capped), shape (B, R); only steer the LP."""
    scale = np.einsum("brq,q->br", np.abs(A), half)
    floor = 1e-12 * (1.0 + np.abs(c))
    return 1.0 / np.maximum(np.nan_to_num(scale, nan=1.0), floor)


def _function_digest(fn: ca.Function) -> str:
    """SHA-256 of a Function's input/output sizes and instruction stream (constants bit for bit)."""
    h = hashlib.sha256()
    h.update(repr([fn.sparsity_in(i).numel() for i in range(fn.n_in())]).encode())
    h.update(repr([fn.sparsity_out(i).size() for i in range(fn.n_out())]).encode())
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        const = float(fn.instruction_constant(k)).hex() if op == ca.OP_CONST else ""
        h.update(f"{op}:{list(fn.instruction_input(k))}:{list(fn.instruction_output(k))}:{const};".encode())
    return h.hexdigest()
