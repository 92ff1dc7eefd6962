"""Branch and bound over a box of states and parameters: every cell ends certified, refuted or unknown.

Cells are dyadic sub-boxes of the region (integer coordinates ``index``, ``level`` per axis, edges from
:func:`feasibility.certificate.edges`), processed breadth first in batches: the claim assesses a batch (interval
bounds; certified cells keep their witness), looks for a counterexample in each open cell (a cell holding a
checked one is refuted once it is ``refute_depth`` bisections deep; a coarser one is bisected on, the half holding
the point inheriting it without a new assessment -- it cannot be certified), and the rest are bisected along the
coordinate the claim scores highest, until the cell budget, the time limit or the depth limit leaves them
unknown. The bisection tree is returned in pre-order, so the leaves
tile the region by construction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import threadpool_limits

from feasibility._parallel import ParallelAssess
from feasibility.certificate import CERTIFIED, LEAF, REFUTED, UNKNOWN, Counterexample, cell_boxes
from feasibility.claims import SEARCH_POINTS

__all__ = ["SearchResult", "branch_and_bound", "MAX_LEVEL", "MAX_SHRINK_LEVELS"]

#: most bisections of one coordinate (below that a cell's edges would be a few ulp apart)
MAX_LEVEL = 44
#: most levels of priority a cell's shrink factor costs, in units of ``focus`` (a cell the centre decides nothing
#: about gets this). Measured on the vehicle (450k cells, focus 2): a cap of 2 decides 64.7 % of the volume, 1
#: 61.7 %, 3 63.0 %, 8 53.8 %, breadth first 56.7 %: a loose cap lets cells that keep failing be refined far
#: below the coarse cells
MAX_SHRINK_LEVELS = 2.0


@dataclass(frozen=True)
class SearchResult:
    """What :func:`branch_and_bound` found; leaf arrays are in the tree's pre-order.

    Attributes
    ----------
    tree : numpy.ndarray, dtype uint8
    verdict, kind, index : numpy.ndarray, shape (L,)
    witness : (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        The certified leaves' witness numbers, sparse: leaf positions, columns and values (zeros left out).
    counterexamples : tuple of Counterexample
    cells_assessed : int
    wall_s : float
    stopped : str
        Why the search ended.
    workers : int
        Processes that assessed the batches.
    depth : numpy.ndarray, shape (L,), optional
        Bisections of each leaf (its volume is ``2^-depth`` of the region).
    """

    tree: np.ndarray
    verdict: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    witness: tuple
    counterexamples: tuple[Counterexample, ...]
    cells_assessed: int
    wall_s: float
    stopped: str
    workers: int = 1
    depth: np.ndarray | None = None


def branch_and_bound(claim, *, divisions: int = 1, max_cells: int = 100000, max_depth: int = 200,
                     refute_depth: int = 12, time_limit: float = 60.0, tolerance: float = 0.0, batch: int = 4096,
                     seed: int = 0, focus: float = 0.0, workers: int = 1) -> SearchResult:
    """Decide ``claim`` (a :class:`feasibility.claims.Claim`) on cells of its region.

    Parameters
    ----------
    claim : Claim
    divisions : int
        Initial cells per varying coordinate (rounded up to a power of two).
    max_cells : int
        Most cells assessed (initial and bisected ones).
    max_depth : int
        Most bisections of one cell (over all coordinates).
    refute_depth : int
        Bisections a cell needs before a counterexample makes it a refuted leaf (coarser cells holding one are
        bisected on, the half holding the counterexample inheriting it, so refuted leaves resolve where the claim
        fails to cells of ``2^-refute_depth`` of the region).
    time_limit : float
        Wall-clock budget (s); checked between batches.
    tolerance : float
        Stop once the open cells (neither certified nor refuted yet) hold at most this fraction of the region's
        volume; they end unknown.
    batch : int
        Cells assessed together (vectorised).
    seed : int
        Seed of the counterexample search.
    focus : float
        Order of the queue: a cell's key is its depth (bisections) plus ``focus * log2(shrink)``, ``shrink`` its
        parent's estimate (the claim's ``aux["shrink"]``, >= 1) of how much the enclosures must shrink before it
        is decided, smallest key first. ``0`` is breadth first; ``focus > 0`` refines first the cells close to
        being decided (the key estimates the depth where a cell is decided), so a time limit leaves the hardest
        cells unknown rather than the coarsest. The order never changes how a verdict is proved.
    workers : int
        Processes that assess each batch (forked, :class:`feasibility._parallel.ParallelAssess`); the verdicts
        are those of one process, reached sooner.
    """
    # one BLAS thread per process while several assess (more would oversubscribe the cores)
    with threadpool_limits(1 if workers > 1 else None), ParallelAssess(claim, workers) as examine:
        used = examine.workers
        result = _search(claim, examine, divisions, max_cells, max_depth, refute_depth, time_limit, tolerance, batch,
                         seed, focus)
    return replace(result, workers=used)


def _search(claim, examine, divisions, max_cells, max_depth, refute_depth, time_limit, tolerance, batch, seed,
            focus) -> SearchResult:
    """The search of :func:`branch_and_bound`, assessing and refuting batches with ``examine(lo, hi, uniform)``
    (:meth:`feasibility.claims.Claim.examine`)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    n, var = claim.lo.size, claim.varying
    nodes = _Nodes()

    def split(ids, idx, lev, ax):
        """Bisect cells along ``ax`` (one per cell); returns the children, left then right."""
        k = ids.size
        left = nodes.split(ids, ax)
        rows = np.arange(k)
        idx2, lev2 = np.repeat(idx[None], 2, 0), np.repeat(lev[None], 2, 0)
        idx2[0, rows, ax] = 2 * idx[rows, ax]
        idx2[1, rows, ax] = 2 * idx[rows, ax] + 1
        lev2[:, rows, ax] += 1
        return np.concatenate([left, left + k]), idx2.reshape(2 * k, n), lev2.reshape(2 * k, n)

    ids, idx, lev = np.zeros(1, np.int64), np.zeros((1, n), np.int64), np.zeros((1, n), np.int64)
    levels = int(np.ceil(np.log2(max(int(divisions), 1))))
    for a in var:
        for _ in range(levels):
            ids, idx, lev = split(ids, idx, lev, np.full(ids.size, a))
    is_var = np.isin(np.arange(n), var)[None]

    def _depth(lev_):
        return np.where(is_var, lev_, 0).sum(axis=1)

    queue = _Queue(is_var)
    queue.append((ids, idx, lev, np.full(ids.size, -1, np.int64)), _depth(lev))
    leaves: list[tuple] = []            # chunks (ids, verdict, kind, index)
    sparse: list[tuple] = []            # chunks (ids, column, value) of the certified leaves' witnesses
    ces: list[Counterexample] = []
    assessed, stopped = 0, "every cell decided"

    def close(ids_, verdict, kind=None, index=None, data=None):
        k = ids_.size
        if not k:
            return
        kind = np.zeros(k, np.uint8) if kind is None else kind.astype(np.uint8)
        index = np.full(k, -1, np.int64) if index is None else index.astype(np.int64)
        leaves.append((ids_, np.full(k, verdict, np.uint8), kind, index))
        if data is not None and data.size:
            rows, cols = np.nonzero(np.nan_to_num(data, nan=0.0))
            sparse.append((ids_[rows], cols.astype(np.int16), data[rows, cols]))

    def widest(idx_, lev_):
        lo_, hi_ = cell_boxes(claim.lo, claim.hi, idx_, lev_)
        rel = np.where(is_var & (lev_ < MAX_LEVEL), (hi_ - lo_) / claim.width, -np.inf)
        return np.argmax(rel, axis=1)

    def split_holding(ids_, idx_, lev_, cex_):
        """Bisect cells holding counterexamples ``cex_``; the half holding the point inherits it."""
        ax = widest(idx_, lev_)
        kids, kidx, klev = split(ids_, idx_, lev_, ax)
        k = ids_.size
        pts = np.array([ces[c].point for c in cex_.tolist()])
        lo_right = cell_boxes(claim.lo, claim.hi, kidx[k:], klev[k:])[0]           # the right halves' lower edges
        in_right = pts[np.arange(k), ax] > lo_right[np.arange(k), ax]
        kcex = np.concatenate([np.where(in_right, -1, cex_), np.where(in_right, cex_, -1)])
        queue.append((kids, kidx, klev, kcex), _depth(klev))

    while queue:
        tol_hit = tolerance > 0 and queue.open_volume <= tolerance
        ids, idx, lev, cex = queue.take(batch)
        if tol_hit or time.perf_counter() - t0 > time_limit or assessed + ids.size > max_cells:
            stopped = ("tolerance reached" if tol_hit else
                       "time limit" if time.perf_counter() - t0 > time_limit else "cell budget")
            for q_ids, _, _, q_cex in [(ids, idx, lev, cex)] + queue.drain():
                close(q_ids[q_cex >= 0], REFUTED, index=q_cex[q_cex >= 0])
                close(q_ids[q_cex < 0], UNKNOWN)
            break
        depth = _depth(lev)
        held = cex >= 0
        final = held & ((depth >= refute_depth) | (depth >= max_depth))
        close(ids[final], REFUTED, index=cex[final])
        carry = held & ~final
        if carry.any():
            split_holding(ids[carry], idx[carry], lev[carry], cex[carry])
        todo = np.flatnonzero(~held)
        if not todo.size:
            continue
        ids, idx, lev, depth = ids[todo], idx[todo], lev[todo], depth[todo]
        assessed += ids.size
        lo, hi = cell_boxes(claim.lo, claim.hi, idx, lev)
        a, found = examine(lo, hi, rng.random((ids.size, SEARCH_POINTS, n)))
        close(ids[a.certified], CERTIFIED, a.kind[a.certified], a.index[a.certified], a.data[a.certified])
        open_ = np.flatnonzero(~a.certified)
        if not open_.size:
            continue
        found = [found[i] for i in open_.tolist()]
        refuted = np.array([c is not None for c in found], dtype=bool)
        if refuted.any():
            pos = np.arange(len(ces), len(ces) + int(refuted.sum()))
            ces += [c for c in found if c is not None]
            cells = open_[refuted]
            final = (depth[cells] >= refute_depth) | (depth[cells] >= max_depth)
            close(ids[cells[final]], REFUTED, index=pos[final])
            if (~final).any():
                split_holding(ids[cells[~final]], idx[cells[~final]], lev[cells[~final]], pos[~final])
        rest = open_[~refuted]
        if not rest.size:
            continue
        score = np.where(np.isfinite(a.score[rest]), a.score[rest], -np.inf)
        score = np.where(is_var & (lev[rest] < MAX_LEVEL), score, -np.inf)
        ax = np.argmax(score, axis=1)
        flat = ~(score[np.arange(rest.size), ax] > 0)
        ax = np.where(flat, widest(idx[rest], lev[rest]), ax)
        deep = (depth[rest] >= max_depth) | np.all(~is_var | (lev[rest] >= MAX_LEVEL), axis=1)
        close(ids[rest[deep]], UNKNOWN)
        go = rest[~deep]
        if go.size:
            kids = split(ids[go], idx[go], lev[go], ax[~deep]) + (np.full(2 * go.size, -1, np.int64),)
            queue.append(kids, _depth(kids[2]) + np.tile(_focus_levels(a.aux.get("shrink"), rest[~deep], focus), 2))
    tree, order, depth = nodes.encode(is_var[0])
    ids_all = np.concatenate([c[0] for c in leaves])
    position = np.full(nodes.size, -1, np.int64)
    position[order] = np.arange(order.size)
    rows = position[ids_all]
    verdict, kind, index = (np.empty(order.size, dt) for dt in (np.uint8, np.uint8, np.int64))
    for arr, k in ((verdict, 1), (kind, 2), (index, 3)):
        arr[rows] = np.concatenate([c[k] for c in leaves])
    if sparse:
        witness = (position[np.concatenate([c[0] for c in sparse])], np.concatenate([c[1] for c in sparse]),
                   np.concatenate([c[2] for c in sparse]))
    else:
        witness = (np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0))
    if stopped == "every cell decided" and np.any(verdict == UNKNOWN):
        stopped = "depth limit"
    return SearchResult(tree, verdict, kind, index, witness, tuple(ces), assessed, time.perf_counter() - t0,
                        stopped, depth=depth)


class _Nodes:
    """The bisection tree: split axis and children of every node (ids are allocated in increasing order)."""

    def __init__(self):
        self._axis = np.full(1024, -1, np.int16)
        self._kids = np.full((1024, 2), -1, np.int64)
        self.size = 1                                 # node 0 is the root

    def split(self, ids: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """Give the nodes ``ids`` children ``left`` and ``left + len(ids)``; returns ``left``."""
        k = ids.size
        left = np.arange(self.size, self.size + k)
        self.size += 2 * k
        while self._axis.size < self.size:
            self._axis = np.concatenate([self._axis, np.full(self._axis.size, -1, np.int16)])
            self._kids = np.concatenate([self._kids, np.full(self._kids.shape, -1, np.int64)])
        self._axis[ids] = axes
        self._kids[ids, 0], self._kids[ids, 1] = left, left + k
        return left

    def encode(self, varying: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pre-order code (split axis per internal node, 255 per leaf), the leaf ids in that order and their depths
        (bisections from the root along the ``varying`` axes, a bool mask: a leaf is ``2^-depth`` of the region).

        Vectorised one depth at a time: each node's depth and subtree size, then its pre-order position (a left
        child follows its parent, a right child follows the left subtree).
        """
        n = self.size
        axis, kids = self._axis[:n], self._kids[:n]
        inner = axis >= 0
        depth = np.zeros(n, np.int64)
        levels, frontier = [], np.zeros(1, np.int64)
        while frontier.size:
            levels.append(frontier)
            parents = frontier[inner[frontier]]
            frontier = kids[parents].ravel()
            depth[frontier] = np.repeat(depth[parents] + varying[axis[parents]], 2)
        size = np.ones(n, np.int64)
        for nodes in reversed(levels):
            par = nodes[inner[nodes]]
            size[par] += size[kids[par, 0]] + size[kids[par, 1]]
        pos = np.zeros(n, np.int64)
        for nodes in levels:
            par = nodes[inner[nodes]]
            pos[kids[par, 0]] = pos[par] + 1
            pos[kids[par, 1]] = pos[par] + 1 + size[kids[par, 0]]
        code = np.full(n, LEAF, np.uint8)
        code[pos[inner]] = axis[inner]
        order = np.empty(n, np.int64)
        order[pos] = np.arange(n)
        order = order[~inner[order]]
        return code, order, depth[order]


class _Queue:
    """Cells ``(ids, index, level, counterexample)`` in buckets by an integer priority key (smallest first, first in
    first out within a bucket), with the open volume."""

    def __init__(self, is_var):
        self._buckets: dict[int, list] = {}
        self._is_var = is_var
        self.open_volume = 0.0

    def __bool__(self) -> bool:
        return bool(self._buckets)

    def _volume(self, lev, cex) -> float:
        return float(np.ldexp(1.0, -np.where(self._is_var, lev, 0).sum(axis=1))[cex < 0].sum())

    def append(self, chunk, key: np.ndarray) -> None:
        """Queue the cells of ``chunk`` under their keys ``key`` (one int per cell)."""
        if not chunk[0].size:
            return
        self.open_volume += self._volume(chunk[2], chunk[3])
        for k in np.unique(key).tolist():
            part = key == k
            self._buckets.setdefault(k, []).append(tuple(a[part] for a in chunk))

    def take(self, batch: int):
        """Up to ``batch`` cells of the smallest keys (chunks are merged)."""
        parts, count = [], 0
        while self._buckets and count < batch:
            k = min(self._buckets)
            chunks = self._buckets[k]
            head, room = chunks[0], batch - count
            if head[0].size <= room:
                parts.append(chunks.pop(0))
                if not chunks:
                    del self._buckets[k]
            else:
                parts.append(tuple(a[:room] for a in head))
                chunks[0] = tuple(a[room:] for a in head)
            count += parts[-1][0].size
        out = tuple(np.concatenate([p[k] for p in parts]) for k in range(4))
        self.open_volume = max(0.0, self.open_volume - self._volume(out[2], out[3]))
        return out

    def drain(self) -> list:
        chunks = [c for k in sorted(self._buckets) for c in self._buckets[k]]
        self._buckets, self.open_volume = {}, 0.0
        return chunks


def _focus_levels(shrink, sel, focus: float) -> np.ndarray:
    """Integer priority levels of the cells ``sel`` from their shrink factors (see ``focus``; NaN counts as
    ``inf``); zeros without them."""
    if shrink is None or focus <= 0:
        return np.zeros(sel.size, np.int64)
    factor = np.nan_to_num(shrink[sel], nan=np.inf, posinf=np.inf)
    with np.errstate(divide="ignore"):
        levels = np.minimum(np.log2(np.maximum(factor, 1.0)), MAX_SHRINK_LEVELS)
    return np.floor(focus * levels).astype(np.int64)
