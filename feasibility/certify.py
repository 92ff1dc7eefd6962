"""Sound verification over whole regions: :func:`certify` proves or refutes a claim cell by cell.

The claims (:mod:`feasibility.claims`):

* ``"feasible"`` -- the QP (every row and the control box) has a solution at every point of the region inside
  the safe set of the rows (``scope="safe"``) or everywhere (``scope="all"``). Given the rows of an
  :class:`feasibility.Enlargement` (``enlargement.constraints``), whose safe set includes ``b_F >= 0`` of every
  level, this is the guarantee of the feasibility-CBF chain;
* ``"initial"`` -- Theorem 1's initial condition: the region lies in every ``C_i`` of every row;
* ``"regular"`` -- ``L_g L_f^{m-1} b != 0`` wherever a row is enforced and the drift does not satisfy it strictly;
* ``"class_k"`` -- every class-K term of every chain is non-decreasing, zero at 0, with a positive penalty.

The region is bisected (:mod:`feasibility.bnb`); every cell ends **certified** (by outward-rounded interval
bounds: natural and centred forms), **refuted** (it holds a counterexample proved at that point and checked with
the rows and the safety filter) or **unknown** (budget spent). The result is a :class:`Certificate`, savable as
JSON and re-checkable with :meth:`Certificate.replay`.
"""

from __future__ import annotations

import math

import numpy as np

from feasibility._rows import as_constraint_set
from feasibility.bnb import branch_and_bound
from feasibility.certificate import Certificate
from feasibility.claims import KINDS, build_claim
from feasibility.region import Region
from hocbf._provenance import run_info

__all__ = ["certify", "MESSAGES"]

MESSAGES = {
    "region": "region must be a feasibility.Region, got {got}",
    "positive_int": "{name} must be an int >= 1, got {got!r}",
    "time_limit": "time_limit must be a finite number of seconds > 0, got {got!r}",
    "tolerance": "tolerance must be a volume fraction in [0, 1), got {got!r}",
    "focus": "focus must be a finite number of priority levels >= 0 (0: breadth first), got {got!r}",
    "scope": "scope is an option of claim='feasible' only (got claim={claim!r})",
}


def certify(constraints, region: Region, claim: str = "feasible", *, box=None, scope: str = "safe",
            divisions: int = 2, max_cells: int = 200000, max_depth: int = 200, refute_depth: int = 12,
            time_limit: float = 60.0, tolerance: float = 0.0, batch: int = 4096, seed: int = 0,
            focus: float = 0.0, workers: int = 1) -> Certificate:
    """Prove or refute ``claim`` over ``region``, cell by cell.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
        The rows (for the chain's guarantee: ``enlargement.constraints``).
    region : Region
        A range or a value for every state and parameter of the rows (state units, parameter units).
    claim : {"feasible", "initial", "regular", "class_k"}
        What to prove (see the module docstring).
    box : ControlBox or (u_min, u_max), optional
        The control bounds (control units); needed for ``"feasible"``, used by the filter check of the others.
    scope : {"safe", "all"}
        Where ``"feasible"`` must hold.
    divisions : int
        Initial cells per varying coordinate (rounded up to a power of two).
    max_cells : int
        Budget of cells assessed.
    max_depth : int
        Most bisections of one cell.
    refute_depth : int
        Bisections a cell holding a counterexample needs before it is a refuted leaf: refuted leaves are cells of
        ``2^-refute_depth`` of the region's volume, so the refuted volume resolves where the claim fails.
    time_limit : float
        Wall-clock budget (s).
    tolerance : float
        Stop once the undecided cells hold at most this fraction of the region's volume (they end unknown);
        0 decides every cell the budget allows.
    batch : int
        Cells assessed together.
    seed : int
        Seed of the counterexample search (recorded).
    focus : float
        Queue order: ``0`` bisects breadth first; ``focus > 0`` refines first the cells whose worst row falls
        short by least (``focus`` levels of priority per doubling of the shortfall, see
        :func:`feasibility.bnb.branch_and_bound`), so a time limit leaves the hardest cells unknown. It changes
        which cells are decided within the budget, never how a verdict is proved.
    workers : int
        Processes that assess the cells of each batch (``workers - 1`` are forked from this one). The verdicts are
        those of one process; more cells fit in the time limit. Forking needs a platform that has it (Linux);
        elsewhere the search runs in this process, with a ``RuntimeWarning``. The number used is in
        ``stats["workers"]``.

    Returns
    -------
    Certificate

    Raises
    ------
    NameMismatchError
        A state or parameter of the rows has no range in ``region`` (or the region names an unknown one).
    TypeError, ValueError
        Invalid arguments (the message names the argument).

    Examples
    --------
    >>> cert = certify(model.constraints, Region({"p": 0.0, "v": (0, 30), "z": (0, 120)}),   # doctest: +SKIP
    ...                box=(model.u_min, model.u_max), time_limit=20)
    >>> cert.certified, cert.status                                                       # doctest: +SKIP
    """
    if not isinstance(region, Region):
        raise TypeError(MESSAGES["region"].format(got=type(region).__name__))
    for name, value in (("divisions", divisions), ("max_cells", max_cells), ("max_depth", max_depth),
                        ("refute_depth", refute_depth), ("batch", batch), ("workers", workers)):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(MESSAGES["positive_int"].format(name=name, got=value))
    if not (isinstance(time_limit, (int, float)) and math.isfinite(time_limit) and time_limit > 0):
        raise ValueError(MESSAGES["time_limit"].format(got=time_limit))
    if not (isinstance(tolerance, (int, float)) and 0 <= tolerance < 1):
        raise ValueError(MESSAGES["tolerance"].format(got=tolerance))
    if not (isinstance(focus, (int, float)) and not isinstance(focus, bool) and math.isfinite(focus) and focus >= 0):
        raise ValueError(MESSAGES["focus"].format(got=focus))
    if claim != "feasible" and scope != "safe":
        raise ValueError(MESSAGES["scope"].format(claim=claim))
    cs = as_constraint_set(constraints, "constraints")
    resolved = region.resolve(cs.system.state_names, cs.param_names)
    options = {"scope": scope} if claim == "feasible" else {}
    the_claim = build_claim(claim, cs, box, resolved.names, resolved.lo, resolved.hi, options)
    res = branch_and_bound(the_claim, divisions=divisions, max_cells=max_cells, max_depth=max_depth,
                           refute_depth=refute_depth, time_limit=float(time_limit), tolerance=float(tolerance),
                           batch=batch, seed=seed, focus=float(focus), workers=workers)
    sysm = cs.system
    b = the_claim.box
    cert = Certificate(
        claim=claim, statement=the_claim.statement, options=the_claim.options,
        assumptions=the_claim.assumptions, method=the_claim.method,
        system={"name": sysm.name, "states": list(sysm.state_names), "controls": list(sysm.control_names),
                "params": list(cs.param_names)},
        rows=cs.row_names, fingerprint=the_claim.fingerprint,
        box=None if b is None else {"u_min": b.u_min.tolist(), "u_max": b.u_max.tolist()},
        names=resolved.names, lo=resolved.lo, hi=resolved.hi, tree=res.tree, verdict=res.verdict, kind=res.kind,
        index=res.index, witness=res.witness, width=the_claim.n_data, counterexamples=res.counterexamples,
        budget={"divisions": divisions, "max_cells": max_cells, "max_depth": max_depth, "refute_depth": refute_depth,
                "time_limit_s": time_limit, "tolerance": tolerance, "batch": batch, "focus": focus,
                "stopped": res.stopped},
        seed=seed, stats={"cells_assessed": res.cells_assessed, "wall_s": res.wall_s, "workers": res.workers},
        provenance=run_info(packages=("numpy", "scipy", "casadi")),
    )
    volumes = np.ldexp(1.0, -res.depth)                 # the search's leaf depths: no decoding of the tree
    by_kind = {KINDS[k]: float(volumes[(cert.verdict == 0) & (cert.kind == k)].sum())
               for k in sorted(set(cert.kind[cert.verdict == 0].tolist()))}
    cert.stats["by_kind"] = by_kind
    return cert

