"""Sound enclosures of a CasADi function over boxes: natural interval extension and the centred (mean-value) form.

For ``f : R^n -> R^m`` given as one SX ``Function`` of a stacked vector ``z`` and a box ``Z = [lo, hi]`` with
centre ``m``:

* **natural form** ``F(Z)``: the function's instructions replayed on outward-rounded intervals
  (:class:`hocbf.interval.IntervalFunction`, ``domain="strict"``);
* **centred form** ``F(m) + J(Z) (Z - m)``: the value at the centre (a point interval, also outward rounded)
  plus the interval Jacobian over the box (the exact symbolic Jacobian ``casadi.jacobian`` of the same graph,
  enclosed the same way) times the box's offsets from the centre. Its over-estimation shrinks quadratically with
  the box (the natural form's only linearly), so it wins on small boxes;
* :meth:`Enclosure.bounds`: the intersection of both (each is sound, so is their intersection).

**Discontinuous operations are lifted.** The graph is rebuilt with the output of every discontinuous operation
(``sign``, ``floor``, ``ceil``, comparisons, logic, ``if_else``; :data:`hocbf.interval.SWITCHING`) replaced by a
free variable ``sigma_j``: ``f(z) = G(z, sigma(z))`` where ``G`` has only smooth operations and the Lipschitz
``fabs``, ``fmin``, ``fmax``. On a box, the natural evaluation of ``f`` encloses each ``sigma_j(z)`` in an interval
``S_j``, so every point ``(z, sigma(z))`` lies in the box ``Z x S``, and the centred form of ``G`` there,

``G(m, s) + J_z(Z, S) (Z - m) + J_sigma(Z, S) (S - s)``   (``s`` the centre of ``S``),

encloses ``f(Z)`` without assuming that ``f`` is continuous. Where no discontinuous operation switches, ``S`` is a
point and this is the ordinary centred form; where one does (e.g. ``sign(a)`` on a box through ``a = 0``) the
lifted term costs ``|dG/dsigma|`` over the box, small when the function is continuous there (``sign(a) g(a)`` with
``g(0) = 0``).

Soundness rests on the mean-value theorem for ``G`` along the segment from ``(m, s)`` to ``(z, sigma(z))``: ``G``
is locally Lipschitz where its Jacobian enclosure is finite, and CasADi's derivative formulas for ``fabs``,
``fmin``, ``fmax`` evaluate to their one-sided derivatives, whose hull the interval evaluation covers. A non-finite
Jacobian enclosure makes the centred form infinite, so the intersection falls back to the natural form.

Coordinates that no box varies can be left out of the Jacobian (``columns``), which shortens it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hocbf import interval
from hocbf.errors import ShapeError
from hocbf.interval import SWITCHING, IntervalFunction

__all__ = ["Enclosure", "Expansion", "centred_sum", "intersect", "MESSAGES"]

_EQUAL_DEPTH = 10**6                  # structural comparison depth of lifted operations' arguments (the whole graph)

MESSAGES = {
    "fn": "fn must be a casadi.Function with one dense vector input z, got {got}",
    "columns": "columns must be distinct indices in [0, {n}) of the coordinates of z that vary, got {got}",
    "box": "lo and hi must both have shape (B, {n}), got {lo} and {hi}",
    "fixed": ("coordinates {names} of z are not in columns, so every box must fix them (lo == hi); boxes {where} "
              "vary them: build the Enclosure with those columns"),
}


@dataclass(frozen=True)
class Expansion:
    """The pieces of the centred form of every output over a batch of B boxes.

    Attributes
    ----------
    value : list of (lo, hi)
        ``G(m, s)``, each end of shape (B, m_o).
    jacobian : list of (lo, hi)
        ``[J_z, J_sigma]`` over ``Z x S``, each end of shape (B, m_o, k + S).
    offsets : (lo, hi)
        ``[Z - m, S - s]`` over the Jacobian's columns, each end of shape (B, k + S).
    sigma : numpy.ndarray, shape (B, S)
        ``s``: the lifted symbols' values at the expansion point (inside ``S``).
    """

    value: list
    jacobian: list
    offsets: tuple[np.ndarray, np.ndarray]
    sigma: np.ndarray

    def centred(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``value + jacobian . offsets`` per output."""
        off = (self.offsets[0][:, None, :], self.offsets[1][:, None, :])
        return [centred_sum(v, j, off) for v, j in zip(self.value, self.jacobian)]


class Enclosure:
    """Natural and centred enclosures of every output of ``fn(z)`` over batches of boxes.

    Parameters
    ----------
    fn : casadi.Function
        SX function with one dense input ``z`` (n,) and any number of dense outputs.
    columns : sequence of int, optional
        Coordinates of ``z`` that boxes may vary (default all); the others must be degenerate (``lo == hi``) in
        every box given to the centred form.

    Attributes
    ----------
    has_centred_form : bool
        False when no coordinate varies (``columns`` empty).
    n_lifted : int
        Free variables the discontinuous operations are lifted into (see the module docstring; operations on
        structurally equal arguments share one).

    Examples
    --------
    >>> z = ca.SX.sym("z", 2)
    >>> enc = Enclosure(ca.Function("f", [z], [z[0] * z[1] - z[0] ** 2]))
    >>> lo, hi = np.array([[0.9, 1.9]]), np.array([[1.1, 2.1]])
    >>> (nat_lo, nat_hi), = enc.natural(lo, hi)
    >>> (cen_lo, cen_hi), = enc.centred(lo, hi)
    >>> bool(cen_hi[0, 0] - cen_lo[0, 0] < nat_hi[0, 0] - nat_lo[0, 0])
    True
    """

    def __init__(self, fn: ca.Function, columns: Sequence[int] | None = None):
        if not isinstance(fn, ca.Function) or fn.n_in() != 1:
            got = type(fn).__name__ if not isinstance(fn, ca.Function) else f"{fn.n_in()} inputs"
            raise TypeError(MESSAGES["fn"].format(got=got))
        self._natural = IntervalFunction(fn, domain="strict")
        n = fn.sparsity_in(0).numel()
        cols = np.arange(n) if columns is None else np.asarray(list(columns), dtype=int)
        if cols.ndim != 1 or np.unique(cols).size != cols.size or np.any((cols < 0) | (cols >= n)):
            raise ValueError(MESSAGES["columns"].format(n=n, got=np.atleast_1d(cols).tolist()))
        self._fn, self._n, self._cols = fn, n, cols
        self._sizes = [fn.sparsity_out(i).numel() for i in range(fn.n_out())]
        self.has_centred_form = bool(cols.size)
        self.n_lifted = 0
        self._lifted = self._jac = None
        self._parts: dict = {}              # restrictions of the lifted function to some entries, by selection
        self._owner = np.zeros(0, np.int64)
        if self.has_centred_form:
            z, sigma, outs, self._owner = _lift(fn)
            wrt = ca.vertcat(*[z[int(i)] for i in cols], sigma)
            lifted = ca.Function(f"{fn.name()}_lifted", [z, sigma], [ca.vec(ca.densify(o)) for o in outs])
            jac = [ca.vec(ca.jacobian(ca.vec(ca.densify(o)), wrt).T) for o in outs]     # row-major (m_o, k + S)
            self._lifted = IntervalFunction(lifted, domain="strict")
            self.n_lifted = int(sigma.shape[0])
            self._jac = IntervalFunction(ca.Function(f"{fn.name()}_jacobian", [z, sigma], jac), domain="strict")

    @property
    def function(self) -> ca.Function:
        return self._fn

    @property
    def columns(self) -> np.ndarray:
        """Indices of the coordinates of ``z`` in the Jacobian, shape (k,); lifted variables follow them."""
        return self._cols.copy()

    @property
    def operations(self) -> frozenset[str]:
        """CasADi operations of the function and, when built, of its lifted Jacobian."""
        ops = self._natural.operations
        return ops | self._jac.operations if self._jac is not None else ops

    def natural(self, lo: np.ndarray, hi: np.ndarray, trace: bool = False):
        """Natural enclosures over the boxes: one ``(lo, hi)`` pair of shape (B, m_o) per output.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n)
            The boxes.
        trace : bool
            Also return the trace that :meth:`expansion` needs (the enclosures of the discontinuous operations'
            outputs, and whether none switches): ``(outputs, trace)``.
        """
        lo, hi = self._boxes(lo, hi)
        if trace:
            outs, branch_free, switches = self._natural.with_branches([lo], [hi])
            return outs, (branch_free, switches)
        return self._natural([lo], [hi])

    def point(self, z: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Outward-rounded enclosures of the values at points (the rounding of the evaluation).

        Parameters
        ----------
        z : numpy.ndarray, shape (B, n)
        """
        z, _ = self._boxes(z, z)
        return self._natural([z], [z])

    def centre(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The centres ``lo / 2 + hi / 2``: inside every box, exact where ``lo == hi``.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n)

        Returns
        -------
        numpy.ndarray, shape (B, n)
        """
        return np.where(lo == hi, lo, 0.5 * lo + 0.5 * hi)

    def expansion(self, lo: np.ndarray, hi: np.ndarray, trace=None) -> Expansion | None:
        """The centred form's pieces over the boxes; None without columns.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n)
        trace : tuple, optional
            From :meth:`natural` (``trace=True``) on the same boxes; computed when not given.

        Returns
        -------
        Expansion or None
        """
        if self._jac is None:
            return None
        lo, hi = self._boxes(lo, hi)
        others = np.setdiff1d(np.arange(self._n), self._cols)
        varied = np.any(lo[:, others] != hi[:, others], axis=1)
        if varied.any():
            raise ValueError(MESSAGES["fixed"].format(names=others.tolist(),
                                                      where=np.flatnonzero(varied)[:10].tolist()))
        if trace is None:
            trace = self.natural(lo, hi, trace=True)[1]
        s_lo, s_hi = self._switch_intervals(trace[1])
        m = self.centre(lo, hi)
        s = np.where(s_lo == s_hi, s_lo, 0.5 * s_lo + 0.5 * s_hi)
        value = self._lifted([m, s], [m, s])
        jac = self._jac([lo, s_lo], [hi, s_hi])
        width = self._cols.size + s.shape[1]
        jac = [(a.reshape(-1, size, width), b.reshape(-1, size, width)) for (a, b), size in zip(jac, self._sizes)]
        d_z = interval.sub((lo[:, self._cols], hi[:, self._cols]), (m[:, self._cols], m[:, self._cols]))
        d_s = interval.sub((s_lo, s_hi), (s, s))
        offsets = (np.concatenate([d_z[0], d_s[0]], axis=1), np.concatenate([d_z[1], d_s[1]], axis=1))
        return Expansion(value, jac, offsets, s)

    def lifted_point(self, z: np.ndarray, sigma: np.ndarray, entries=None) -> list[tuple[np.ndarray, np.ndarray]]:
        """Outward-rounded values of the lifted function ``G`` at points ``(z, sigma)``.

        With ``sigma`` an expansion's :attr:`Expansion.sigma` and ``z`` inside its box, ``G(z, sigma)`` is a valid
        expansion point of the centred form (any point of ``Z x S`` is, by the mean-value theorem).

        Parameters
        ----------
        z : numpy.ndarray, shape (B, n)
        sigma : numpy.ndarray, shape (B, S)
        entries : tuple of sequences of int, optional
            Only these entries of each output (one sequence per output, indices into its flattened values): the
            instructions the others alone need are skipped, the selected values are the same.
        """
        z, _ = self._boxes(z, z)
        return self._lifted_part(entries)([z, sigma], [z, sigma])

    def _lifted_part(self, entries) -> IntervalFunction:
        """The lifted function restricted to ``entries`` (see :meth:`lifted_point`), built once per selection."""
        if entries is None:
            return self._lifted
        key = tuple(tuple(int(i) for i in e) for e in entries)
        part = self._parts.get(key)
        if part is None:
            fn = self._lifted.function
            z, sigma = ca.SX.sym("z", fn.sparsity_in(0).numel()), ca.SX.sym("sigma", fn.sparsity_in(1).numel())
            outs = fn(z, sigma)
            outs = [outs] if fn.n_out() == 1 else outs
            picked = [ca.vertcat(*[o[i] for i in e]) if e else ca.SX(0, 1) for o, e in zip(outs, key)]
            part = self._parts[key] = IntervalFunction(ca.Function(f"{fn.name()}_part", [z, sigma], picked),
                                                       domain="strict")
        return part

    def _switch_intervals(self, switches):
        """The lifted symbols' intervals (B, S): the intersection over the instructions sharing each symbol."""
        lo, hi = switches
        S = self.n_lifted
        out_lo, out_hi = np.full((lo.shape[0], S), -np.inf), np.full((lo.shape[0], S), np.inf)
        for k, j in enumerate(self._owner.tolist()):
            out_lo[:, j] = np.maximum(out_lo[:, j], lo[:, k])
            out_hi[:, j] = np.minimum(out_hi[:, j], hi[:, k])
        return out_lo, out_hi

    def lifted_natural(self, lo: np.ndarray, hi: np.ndarray, switches: tuple[np.ndarray, np.ndarray], entries=None
                       ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Natural enclosures of the lifted function ``G`` over boxes ``[lo, hi] x switches``.

        With ``switches`` from the trace of a cell holding ``[lo, hi]``, this encloses ``f`` over the sub-box (see
        the module docstring), and stays valid for ``G(z', sigma)`` with ``sigma`` the cell's switches.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n)
        switches : (numpy.ndarray, numpy.ndarray), each of shape (B, T)
            The trace's enclosures of the T discontinuous instructions (from :meth:`natural`).
        entries : tuple of sequences of int, optional
            Only these entries of each output (see :meth:`lifted_point`).
        """
        lo, hi = self._boxes(lo, hi)
        s_lo, s_hi = self._switch_intervals(switches)
        return self._lifted_part(entries)([lo, s_lo], [hi, s_hi])

    def centred(self, lo: np.ndarray, hi: np.ndarray, trace=None) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """Centred-form enclosures of every output (see the module docstring); None without columns.

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n)
        trace : tuple, optional
            From :meth:`natural` on the same boxes.
        """
        ex = self.expansion(lo, hi, trace)
        return None if ex is None else ex.centred()

    def bounds(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The intersection of the natural and the centred enclosures (the natural one alone without columns).

        Parameters
        ----------
        lo, hi : numpy.ndarray, shape (B, n)
        """
        nat, trace = self.natural(lo, hi, trace=True)
        cen = self.centred(lo, hi, trace)
        if cen is None:
            return nat
        return [intersect(a, b) for a, b in zip(nat, cen)]

    def _boxes(self, lo, hi):
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        if lo.shape != hi.shape or lo.ndim != 2 or lo.shape[1] != self._n:
            raise ShapeError(MESSAGES["box"].format(n=self._n, lo=lo.shape, hi=hi.shape))
        return lo, hi


def _lift(fn: ca.Function) -> tuple[ca.SX, ca.SX, list[ca.SX], np.ndarray]:
    """Rebuild ``fn``'s outputs from its instructions with every discontinuous operation's output a free symbol.

    Returns ``z`` (n,), ``sigma`` (S,), the outputs as expressions of ``(z, sigma)``, and for each discontinuous
    instruction (in program order) the index of its symbol: instructions computing the same operation of
    structurally equal arguments share one (their enclosures can then be intersected).
    """
    z = ca.SX.sym("z", fn.sparsity_in(0).numel())
    work: list = [None] * fn.sz_w()
    outs = [ca.SX(fn.sparsity_out(i)) for i in range(fn.n_out())]
    sigma, keys, owner = [], [], []
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins, res = fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_CONST:
            work[res[0]] = ca.SX(float(fn.instruction_constant(k)))
        elif op == ca.OP_INPUT:
            work[res[0]] = z[ins[1]]
        elif op == ca.OP_OUTPUT:
            outs[res[0]].nz[res[1]] = work[ins[0]]
        elif op in SWITCHING:
            args = [work[i] for i in ins if i >= 0]
            same = next((j for j, (o, a) in enumerate(keys) if o == op and len(a) == len(args)
                         and all(ca.is_equal(x, y, _EQUAL_DEPTH) for x, y in zip(a, args))), None)
            if same is None:
                sigma.append(ca.SX.sym(f"sigma_{len(sigma)}"))
                keys.append((op, args))
                same = len(sigma) - 1
            owner.append(same)
            work[res[0]] = sigma[same]
        elif len(ins) == 1 or ins[1] < 0:
            work[res[0]] = ca.SX.unary(op, work[ins[0]])
        else:
            work[res[0]] = ca.SX.binary(op, work[ins[0]], work[ins[1]])
    return z, ca.vertcat(*sigma) if sigma else ca.SX(0, 1), outs, np.array(owner, dtype=np.int64)


def centred_sum(value: tuple[np.ndarray, np.ndarray], jac: tuple[np.ndarray, np.ndarray],
                offset: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``value + sum_k jac[..., k] * offset[..., k]`` in outward-rounded interval arithmetic.

    Parameters
    ----------
    value : (lo, hi), each of shape (...)
    jac, offset : (lo, hi), each broadcasting to shape (..., k)
    """
    return interval.add(value, interval.total(interval.mul(jac, offset), -1))


def intersect(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Intersection of two enclosures of the same values; NaN (no enclosure) in either stays NaN (fails closed).

    Parameters
    ----------
    a, b : (lo, hi)
    """
    return np.maximum(a[0], b[0]), np.minimum(a[1], b[1])
