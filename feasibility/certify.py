"""Certified cells: a Lipschitz bound of the feasibility margin, from interval enclosures of its symbolic gradients.

The slack margin ``s*(z) = max_{u in box} min_i w_i (a_i(z) u + c_i(z))`` (see :mod:`feasibility.lp`) is
Lipschitz in ``z = (x, theta)``. Writing ``u = m + h * s`` (box centre ``m``, half-width ``h``, ``|s_j| <= 1``)
each row is ``c~_i(z) + sum_j a_ij(z) h_j s_j`` with ``c~_i = c_i + a_i m``, so on a cell ``Z``

``|s*(z) - s*(z_c)| <= sum_k L_k |z_k - z_c,k|``,
``L_k = max_i w_i (sup_Z |d c~_i / d z_k| + sum_j h_j sup_Z |d a_ij / d z_k|)``

(a max-min of functions perturbed by at most ``eps`` moves by at most ``eps``). The suprema come from interval
enclosures of the exact symbolic Jacobians over the cell (:mod:`feasibility.interval`), so a cell with
``s*(z_c) - sum_k L_k r_k >= 0`` (``r`` the half-widths) is **proved** feasible everywhere.

A second, independent certificate is tried on every cell: the LP maximiser ``u_c`` at the centre is kept fixed
and the interval enclosure of ``min_i (a_i(z) u_c + c_i(z))`` over the cell is computed; if its lower end is
``>= 0`` the single control ``u_c`` satisfies every row on the whole cell (**fixed-control certificate**). A cell
counts as certified when either certificate holds. Cells whose interval
enclosure of some ``psi_i`` is entirely negative lie outside the safe set and are excluded; cells whose centre is
infeasible (and inside the safe set) are refuted; the rest are bisected along their widest coordinate until a
budget is spent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feasibility._rows import CompiledRows
from feasibility.box import ControlBox
from feasibility.interval import IntervalFunction
from feasibility.lp import slack_margin
from feasibility.region import ResolvedRegion

__all__ = ["CellCertificate", "certify_cells"]


@dataclass(frozen=True)
class CellCertificate:
    """Outcome of :func:`certify_cells`; volume fractions are of the region's varying coordinates.

    Attributes
    ----------
    certified, refuted, excluded, undecided : float
        Volume fractions: proved feasible; centre infeasible inside the safe set; proved outside the safe set;
        left open when the budget ran out.
    by_lipschitz, by_fixed_control : float
        Volume fractions proved by each certificate (a cell proved by both counts in both).
    n_evaluated : int
        Cells evaluated (including the ones later split).
    cells : dict
        ``{"certified" | "refuted" | "excluded" | "undecided": (lo (C, n + k), hi (C, n + k))}`` final cells.
    names : tuple of str
        Coordinate names of the columns of the cells.
    """

    certified: float
    refuted: float
    excluded: float
    undecided: float
    by_lipschitz: float
    by_fixed_control: float
    n_evaluated: int
    cells: dict
    names: tuple[str, ...]

    def describe(self) -> str:
        return (f"certified cells ({self.n_evaluated} cells evaluated): {100 * self.certified:.1f}% of the region "
                f"proved feasible (Lipschitz bound {100 * self.by_lipschitz:.1f}%, fixed control "
                f"{100 * self.by_fixed_control:.1f}%), {100 * self.excluded:.1f}% proved outside the safe set, "
                f"{100 * self.refuted:.1f}% refuted (infeasible centre), {100 * self.undecided:.1f}% undecided")


def certify_cells(rows: CompiledRows, box: ControlBox, region: ResolvedRegion, divisions: int = 4,
                  max_cells: int = 20000, weights: np.ndarray | None = None, restrict_to_safe: bool = True
                  ) -> CellCertificate:
    """Prove feasibility of the QP on cells of ``region`` (see the module docstring).

    Parameters
    ----------
    rows : CompiledRows
        The rows (private compiled form of a ConstraintSet).
    box : ControlBox
    region : ResolvedRegion
    divisions : int
        Initial cells per varying coordinate (lowered so the initial grid fits in ``max_cells``).
    max_cells : int
        Budget of cell evaluations (each bisection round costs its cells).
    weights : numpy.ndarray, shape (R,), optional
        Positive row weights of the slack margin (default 1).
    restrict_to_safe : bool
        Exclude cells proved outside the safe set ``{psi_i >= 0 for all i}``.
    """
    w = np.ones(rows.n_rows) if weights is None else np.asarray(weights, dtype=float)
    grad = IntervalFunction(rows.gradient_function)
    rows_int = IntervalFunction(rows.rows_function)
    var = region.varying
    full = np.where(region.hi > region.lo, region.hi - region.lo, 1.0)
    divisions = max(1, min(int(divisions), int(np.floor(max(max_cells, 1) ** (1.0 / max(var.size, 1)) + 1e-9))))
    lo, hi = region.cells(divisions)
    vol = np.full(lo.shape[0], 1.0 / lo.shape[0])
    q, n_rows = rows.n_controls, rows.n_rows
    mid, half = box.mid, box.half_width
    final = {k: ([], []) for k in ("certified", "refuted", "excluded", "undecided")}
    fractions = dict.fromkeys(final, 0.0)
    by = {"lipschitz": 0.0, "fixed": 0.0}
    evaluated = 0

    def keep(kind, mask):
        final[kind][0].append(lo[mask])
        final[kind][1].append(hi[mask])
        fractions[kind] += float(vol[mask].sum())

    while lo.shape[0]:
        evaluated += lo.shape[0]
        centre = 0.5 * (lo + hi)
        ev = rows.evaluate(centre)
        margin, u_c = slack_margin(ev["A"], ev["c"], box.u_min, box.u_max, w)
        (A_lo, A_hi), (c_lo, c_hi), (p_lo, p_hi) = rows_int([lo], [hi])
        A_lo, A_hi = A_lo.reshape(-1, n_rows, q), A_hi.reshape(-1, n_rows, q)
        u_fix = np.nan_to_num(u_c)[:, None, :]
        fixed_lb = (c_lo + np.where(u_fix >= 0, A_lo * u_fix, A_hi * u_fix).sum(axis=2)).min(axis=1)
        by_fixed = np.isfinite(margin) & (np.nan_to_num(fixed_lb, nan=-np.inf) >= 0)
        (dA_lo, dA_hi), (dc_lo, dc_hi) = grad([lo], [hi])
        nz = lo.shape[1]
        dA = np.maximum(np.abs(dA_lo), np.abs(dA_hi)).reshape(-1, n_rows, q, nz)
        # d c~/dz = dc/dz + sum_j m_j dA_j/dz (interval), then its sup of |.|
        a_lo, a_hi = dA_lo.reshape(-1, n_rows, q, nz), dA_hi.reshape(-1, n_rows, q, nz)
        m_pos, m_neg = np.maximum(mid, 0), np.minimum(mid, 0)
        ct_lo = dc_lo.reshape(-1, n_rows, nz) + np.einsum("j,nrjk->nrk", m_pos, a_lo) \
            + np.einsum("j,nrjk->nrk", m_neg, a_hi)
        ct_hi = dc_hi.reshape(-1, n_rows, nz) + np.einsum("j,nrjk->nrk", m_pos, a_hi) \
            + np.einsum("j,nrjk->nrk", m_neg, a_lo)
        ct = np.maximum(np.abs(ct_lo), np.abs(ct_hi))
        lip = (w[None, :, None] * (ct + np.einsum("j,nrjk->nrk", half, dA))).max(axis=1)   # (N, nz)
        radius = 0.5 * (hi - lo)
        bound = margin - np.sum(np.where(radius > 0, lip * radius, 0.0), axis=1)
        by_lip = np.isfinite(bound) & (bound >= 0)
        certified = by_lip | by_fixed
        if restrict_to_safe:
            outside = np.any(p_hi < 0, axis=1)
            c_ev = ev["psi"]
            centre_safe = np.all(c_ev >= 0, axis=1)
        else:
            outside = np.zeros(lo.shape[0], bool)
            centre_safe = np.ones(lo.shape[0], bool)
        certified &= ~outside
        by["lipschitz"] += float(vol[certified & by_lip].sum())
        by["fixed"] += float(vol[certified & by_fixed].sum())
        refuted = ~certified & ~outside & centre_safe & (margin < 0)
        keep("certified", certified)
        keep("excluded", outside & ~certified)
        keep("refuted", refuted)
        rest = ~(certified | outside | refuted)
        lo, hi, vol = lo[rest], hi[rest], vol[rest]
        if not lo.shape[0]:
            break
        if var.size == 0 or evaluated + 2 * lo.shape[0] > max_cells:
            keep("undecided", np.ones(lo.shape[0], bool))
            break
        rel = (hi - lo)[:, var] / full[var]
        axis = var[np.argmax(rel, axis=1)]
        idx = np.arange(lo.shape[0])
        cut = 0.5 * (lo[idx, axis] + hi[idx, axis])
        lo2, hi2 = lo.copy(), hi.copy()
        hi[idx, axis] = cut
        lo2[idx, axis] = cut
        lo, hi = np.vstack([lo, lo2]), np.vstack([hi, hi2])
        vol = np.concatenate([vol / 2, vol / 2])
    cells = {k: (np.vstack(v[0]) if v[0] else np.zeros((0, region.lo.size)),
                 np.vstack(v[1]) if v[1] else np.zeros((0, region.lo.size))) for k, v in final.items()}
    return CellCertificate(fractions["certified"], fractions["refuted"], fractions["excluded"],
                           fractions["undecided"], by["lipschitz"], by["fixed"], evaluated, cells, region.names)
