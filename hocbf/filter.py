"""Safety filter for deployment: the CBF-QP (optionally CLF-CBF-QP), one state per call or a batch per call.

``SafetyFilter(constraints, u_min, u_max, H).filter(x, u_ref, params)`` returns the control closest to
``u_ref`` (in the ``H`` metric) that satisfies every hard row ``A(x) u + c(x) >= 0`` (HOCBFs) and the bounds,
each relaxed row (a :class:`~hocbf.row.Row` with a slack weight ``w_j``: CLFs) with its own slack:

``min_{u, delta} 1/2 (u - u_ref)^T H (u - u_ref) + F^T u + sum_j 1/2 w_j delta_j^2``
``s.t.  A_i u + c_i >= 0 (hard rows),  A_j u + c_j + delta_j >= 0 (relaxed rows),  u_min <= u <= u_max``.

The cost may depend on the state: ``H(x, theta)`` (symmetric positive definite, checked at every call) and the
linear term ``F(x, theta)`` are CasADi expressions of the states and parameters (``F = 0`` by default). With a
linear term the cost can say it all, ``1/2 u^T H u + F^T u`` (the ACC's ``(u - F_r(v))^2 / m^2`` is
``H = 2 / m^2``, ``F = -2 F_r(v) / m^2``), and ``filter(x, params=...)`` needs no ``u_ref`` (it is 0).

``filter_batch(X, U_ref, params)`` gives the same answer for ``N`` states at once (one compiled call for the
batch with the exact solver, and one for its relaxed states), with a :class:`~hocbf.qp.status.Status` per state.

An infeasible QP is relaxed (``infeasible="flag"`` or ``"relax"``): by default every hard row gets a slack with the
penalty ``relax_weight/2 s^2`` and the bounds stay hard. The relaxation options choose which rows give way
(``relax_rows``), bound their slack (``max_slack``), take the L1 exact penalty (``relax_penalty="l1"``), or let the
bounds give way instead of the rows (``relax_side="bounds"``); see :class:`SafetyFilter`.

Three solvers give the same answer:

* ``"exact"`` (default): the active-set enumeration (every active set of at most ``q + k`` rows, in whitened
  coordinates) written as one branch-free CasADi SX Function together with the rows, compiled to C (cached on
  disk) and called through ctypes; a few microseconds per call. :attr:`SafetyFilter.function` is that
  Function, ready for ``generate()``.
* ``"casadi"``: the rows' CasADi Function and a conic solver shipped with CasADi (``daqp`` by default;
  ``qpoases``, ``osqp``), which can also be generated as C. The QP is scaled before the solve (unit-diagonal
  Hessian, every row divided by its own norm), so no row is dropped for being small and the relaxation solves
  whatever ``H`` and ``relax_weight``.
* ``"cvxpy"``: a cvxpy ``Parameter`` problem (OSQP with polishing, Clarabel as fallback): the reference.

With ``"casadi"`` and ``"cvxpy"``, a ``u_ref`` inside the bounds that passes the final check of every row is
returned as it is (it is the optimum), not an iterative solver's approximation of it. These two are references
for ``H`` of moderate conditioning: from ``cond(H)`` of about 1e10 their iterative solvers can miss the optimum by
more than 1e-6 (relative), call a feasible QP infeasible, or fail to solve it (:class:`~hocbf.errors.SolverError`),
though never report a control that breaks a row as optimal; ``"exact"`` has no such limit.

Every solver fails closed. A row that evaluates to NaN or inf at a finite state raises
:class:`~hocbf.errors.NonFiniteInputError` naming the row (in every ``infeasible`` mode: there is no control
to return); a run-time penalty that is not ``> 0`` raises :class:`~hocbf.errors.PenaltyError`. Before a
control is reported ``"optimal"`` it is checked against every original row, each divided by its own norm
(:data:`CHECK_TOL`); a solver answer that fails the check, or a solver that returns nothing, raises
:class:`~hocbf.errors.SolverError`, never a stale or unchecked control.
"""

from __future__ import annotations

import ctypes
import math
import operator
import time
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf import _validation as val
from hocbf._params import pack
from hocbf.constraints import ConstraintSet
from hocbf.errors import (
    CompileError,
    InfeasibleQPError,
    NameMismatchError,
    NonFiniteInputError,
    NotPositiveDefiniteError,
    ShapeError,
    SolverError,
)
from hocbf.qp._enumerate import PIVOT_TOL, candidate_count, exact_qp_sx, unit_rows
from hocbf.qp._relax_choices import MESSAGES as CHOICES
from hocbf.qp._relax_choices import RELAX_PENALTIES, RELAX_SIDES, check_choices
from hocbf.qp.status import Status
from hocbf.row import Row

__all__ = ["SafetyFilter", "FilterResult", "FilterBatchResult", "SOLVERS", "INFEASIBLE_MODES", "CONIC_SOLVERS",
           "RELAX_PENALTIES", "RELAX_SIDES", "MESSAGES", "CHECK_TOL", "CHECK_PROPAGATION", "MAX_RELAX_RATIO"]

SOLVERS = ("exact", "casadi", "cvxpy")
INFEASIBLE_MODES = ("raise", "flag", "relax")
CONIC_SOLVERS = ("daqp", "qpoases", "osqp")
MAX_EXACT_CANDIDATES = 5000  #: largest active-set enumeration the exact solver builds
#: The final check of an ``"optimal"`` control: row ``i`` (over ``z = (u, delta)``) must satisfy
#: ``G_i z + c_i >= -CHECK_TOL (|G_i| |z| + |c_i|) - CHECK_PROPAGATION |G_i|_1 e``: hold to ``CHECK_TOL``
#: relative to the row's own terms (the rounding scale of its evaluation), plus a little of ``e``, the largest
#: ``(|G_j| |z| + |c_j|) / |G_j|_1`` of the active rows ``j`` (the vertex's own rounding); whatever the scale
#: of the row, of ``u`` or of ``u_ref``.
CHECK_TOL = 1e-9
CHECK_PROPAGATION = 1e-11
ROUNDING = 1e-12  #: relative rounding allowed in a row's margin when judging activity
MAX_RELAX_RATIO = 1e10  #: cap of ``relax_weight |A_i|^2 / lambda_min(H)`` in the relaxation (what float64 resolves)
# Reference solves, in order, until one reports optimal (or infeasible where that is possible). OSQP's
# polishing step is an exact solve on the identified active set; an interior point (Clarabel) is accurate
# to only ~1e-5 at degenerate optima (a bound active with a zero multiplier, u_ref on a bound) and in the
# relaxation (objective dominated by relax_weight/2 |s|^2). Clarabel is the fallback when OSQP stops early.
# No warm start: an answer must not depend on the previous call.
_CVXPY_ATTEMPTS = (
    ("OSQP", {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 100000, "warm_start": False}),
    ("CLARABEL", {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 400}),
    ("CLARABEL", {}),
)

MESSAGES = {
    "solver": "solver must be one of {choices}, got {got!r}",
    "infeasible": "infeasible must be one of {choices}, got {got!r}",
    "conic": "conic must be one of {choices}, got {got!r}",
    "constraints": "constraints must be a ConstraintSet, a Row (an HOCBF) or a sequence of Rows, got {got}",
    "clf": "clf must be a CLF or a sequence of CLFs (rows with a slack weight), got {got}",
    "clf_system": "CLF {name!r} belongs to system {got!r}, not {expected!r}: build it on the constraints' system",
    "hard_rows": (
        "a safety filter needs at least one hard row (an HOCBF or a feasibility constraint); {rows} all carry a "
        "slack weight"
    ),
    "relax_weight": "relax_weight must be a finite number > 0, got {got!r}",
    "active_tol": "active_tol must be a number in [0, 1), got {got!r}",
    "compile": "compile must be True, False or 'auto', got {got!r}",
    "exact_size": (
        "solver='exact' would enumerate {count} active sets ({nz} QP variables, {rows} rows incl. bounds); "
        "the limit is {limit}: use solver='casadi'"
    ),
    "infeasible_qp": (
        "SafetyFilter: no control within the bounds satisfies every row at x={x}; least-violation margins "
        "A u + c: {margins}. Pass infeasible='relax' (or 'flag') for the elastic relaxation, or add a "
        "feasibility CBF (feasibility package) so the rows and the bounds stay compatible"
    ),
    "relax_failed": (
        "no solution returned (largest relax_weight |A_i|^2 / lambda_min(H): {ratio:.3g}, capped at 1e10); check "
        "the scale of the rows and of H"
    ),
    "solver_failed": "{solver} failed at x={x}: {why}",
    "rows_nonfinite": (
        "rows {rows} evaluate to NaN or inf at x={x} (x and params are finite): the state or a parameter is outside "
        "a barrier's domain; the filter has no control to return"
    ),
    "result_nonfinite": "a NaN or inf came out of the solve although every row is finite (extreme scales?)",
    "unverified": (
        "{solver} returned a control that violates rows {rows} at x={x} (violation / row norm: {viol}); it is "
        "not reported as optimal"
    ),
    "batch_entry": "filter_batch, state {index} of {batch}: {error}",
    "batch_run": "the compiled batch of {name!r} failed at state {index}",
    "u_ref_required": (
        "{arg} is required: this filter's cost is 1/2 (u - u_ref)^T H (u - u_ref); pass {arg}, or build the filter "
        "with a linear term F (then the cost says it all and {arg} defaults to 0)"
    ),
    "cost_shape": "{name} must have shape {expected}, got shape {shape}",
    "cost_symbols": "declare them in cost_params=[...] (or as parameters of the system or of a row)",
    "cost_param_twice": (
        "cost_params: a different symbol is already named {name!r} (a parameter of the rows); reuse that symbol or "
        "rename one"
    ),
    "cost_nonfinite": (
        "the cost's {what} evaluates to NaN or inf at x={x} (x and params are finite): the state or a parameter is "
        "outside the domain of its expression; the filter has no QP to solve"
    ),
    "cost_not_pd": (
        "H(x, theta) is not symmetric positive definite at x={x} (smallest eigenvalue {eig:.3g}; a Cholesky pivot "
        "must exceed {tol:g} of its diagonal entry): the QP must be strictly convex; fix the expression of H"
    ),
    **CHOICES,
    "relax_rows": "relax_rows must name hard rows of this filter, once each, out of {names}; got {got!r}",
    "relax_rows_side": (
        "relax_rows chooses the rows that give way; with relax_side='bounds' the bounds give way and every row "
        "stays hard: drop relax_rows (or use relax_side='rows')"
    ),
    "relax_no_bounds": "relax_side='bounds' needs a finite u_min or u_max that can give way",
    "max_slack": (
        "max_slack must be a number > 0 (+inf: unbounded), or one per {what} ({count} of them), got {got!r}"
    ),
    "conic_function_cost": (
        "SafetyFilter.function of solver='casadi' calls the conic solver with a constant cost; this filter's cost "
        "has a state-dependent H or a linear term F: use solver='exact', whose Function carries the cost and its "
        "run-time checks"
    ),
}


class FilterResult(NamedTuple):
    """Outcome of one :meth:`SafetyFilter.filter` call (``q`` controls, ``r`` hard rows, ``k`` relaxed rows).

    Hard rows are the HOCBFs (and feasibility constraints), relaxed rows the CLFs.

    Attributes
    ----------
    u : ndarray, shape (q,)
        Safe control (units of the system's controls).
    status : Status
        :class:`hocbf.qp.status.Status`, equal to its name: ``"optimal"`` (the QP as posed), ``"relaxed"``
        (infeasible QP, elastic relaxation, ``infeasible="relax"``) or ``"infeasible"`` (same relaxed ``u``,
        ``infeasible="flag"``; or, in either mode, a relaxation with options that has no point itself, with the
        default relaxation's ``u``).
    active : ndarray of bool, shape (r,)
        Hard rows holding with equality: ``A u + c <= active_tol (|A|_1 + |c|) + 1e-12 (|A| |u| + |c|)`` (within
        ``active_tol`` in units of u once the row is divided by its norm, or within rounding).
    active_bounds : ndarray of int8, shape (q,)
        ``+1`` at the upper bound, ``-1`` at the lower bound, ``0`` in between.
    margins : ndarray, shape (r,)
        ``A u + c`` per hard row (``psi_m`` at the returned control; ``>= 0`` unless relaxed).
    b : ndarray, shape (r,)
        Values of the hard rows (barriers ``b(x)``).
    slack : ndarray, shape (r,)
        Violation ``max(0, -(A u + c))`` of each row in the relaxation; zeros when ``status == "optimal"``.
    bound_slack : ndarray, shape (q,)
        Violation ``max(0, u - u_max, u_min - u)`` of the bounds (nonzero only when the bounds gave way,
        ``relax_side="bounds"``).
    clf_values : ndarray, shape (k,)
        Values of the relaxed rows (``V(x)`` of each CLF).
    clf_slack : ndarray, shape (k,)
        Slack ``delta`` of each relaxed row (units of V per second).
    u_ref : ndarray, shape (q,)
        The reference control that was filtered.
    solve_time : float
        Wall time of the call (s), evaluation of the rows included.
    """

    u: np.ndarray
    status: Status
    active: np.ndarray
    active_bounds: np.ndarray
    margins: np.ndarray
    b: np.ndarray
    slack: np.ndarray
    clf_values: np.ndarray
    clf_slack: np.ndarray
    u_ref: np.ndarray
    solve_time: float
    bound_slack: np.ndarray

    @property
    def optimal(self) -> bool:
        """True when the QP was feasible and solved as posed."""
        return self.status == Status.OPTIMAL

    @property
    def modified(self) -> bool:
        """True when the filter changed ``u_ref`` (beyond ``1e-9 (1 + |u_ref|)``)."""
        return bool(np.any(np.abs(self.u - self.u_ref) > 1e-9 * (1.0 + np.abs(self.u_ref))))


class FilterBatchResult(NamedTuple):
    """Outcome of one :meth:`SafetyFilter.filter_batch` call over ``N`` states.

    Row ``i`` of every field is the field of :class:`FilterResult` that :meth:`SafetyFilter.filter` gives at
    state ``i``, except for states flagged :attr:`~hocbf.qp.status.Status.NONFINITE` (NaN or inf in the state,
    the reference or a parameter, or rows that evaluate to NaN or inf there): their ``u``, ``margins``, ``b``,
    ``slack``, ``clf_values``, ``clf_slack`` and ``bound_slack`` are NaN, ``active`` is False and ``active_bounds``
    0.

    Attributes
    ----------
    u : ndarray, shape (N, q)
        Safe controls.
    status : ndarray of Status, shape (N,)
        Object array of :class:`hocbf.qp.status.Status` (``status == "optimal"`` compares elementwise;
        ``status.astype(int)`` gives the integer codes).
    active : ndarray of bool, shape (N, r)
    active_bounds : ndarray of int8, shape (N, q)
    margins : ndarray, shape (N, r)
        ``A u + c`` per hard row.
    b : ndarray, shape (N, r)
    slack : ndarray, shape (N, r)
    clf_values : ndarray, shape (N, k)
    clf_slack : ndarray, shape (N, k)
    u_ref : ndarray, shape (N, q)
    solve_time : float
        Wall time of the whole call (s).
    bound_slack : ndarray, shape (N, q)
    """

    u: np.ndarray
    status: np.ndarray
    active: np.ndarray
    active_bounds: np.ndarray
    margins: np.ndarray
    b: np.ndarray
    slack: np.ndarray
    clf_values: np.ndarray
    clf_slack: np.ndarray
    u_ref: np.ndarray
    solve_time: float
    bound_slack: np.ndarray

    @property
    def optimal(self) -> np.ndarray:
        """Mask (N,) of the states whose QP was feasible and solved as posed."""
        return self.status == Status.OPTIMAL

    def count(self, status) -> int:
        """Number of states with ``status`` (a :class:`~hocbf.qp.status.Status` or its name).

        Parameters
        ----------
        status : Status or str
            The status to count.
        """
        return int(np.count_nonzero(self.status == Status(status)))


#: the members by code, to turn an array of codes into an array of Status
_STATUSES = np.array(list(Status), dtype=object)


class SafetyFilter:
    """A CBF-QP safety filter with control bounds, optional CLF rows and infeasibility handling.

    Everything is prepared in ``__init__`` (symbolic QP, compiled C code, solver objects); a
    :meth:`filter` call validates its inputs and runs the prepared solver, and :meth:`filter_batch` does the
    same for many states in one call.

    Parameters
    ----------
    constraints : ConstraintSet or Row or sequence of Row
        The rows ``A(x, theta) u + c(x, theta) >= 0`` (:class:`~hocbf.row.Row`): hard rows (HOCBFs,
        feasibility constraints), and relaxed rows (CLFs, rows with a :attr:`~hocbf.row.Row.slack_weight`),
        each of which adds a slack variable to the QP. At least one row must be hard.
    u_min, u_max : float or array_like, shape (q,), optional
        Control bounds (control units); ``-inf`` / ``+inf`` entries (or None) leave a side open.
    H : array_like or casadi.SX, shape (q, q) or (q,), optional
        Symmetric positive definite weight of ``1/2 (u - u_ref)^T H (u - u_ref)``; a vector is a diagonal.
        Default identity. A CasADi SX expression of the states and parameters is a state-dependent weight
        ``H(x, theta)``: only its symmetric part is used, and at every call it must pass a Cholesky pivot test
        (each pivot above ``1e-13`` of its diagonal entry), or the call raises
        :class:`~hocbf.errors.NotPositiveDefiniteError` (in every ``infeasible`` mode: there is no QP to solve).
    F : array_like or casadi.SX, shape (q,), optional
        Linear term ``F(x, theta)^T u`` of the cost (units of the objective per control unit), a constant or an
        SX expression of the states and parameters. With it ``u_ref`` may be omitted (it is 0) and the cost is
        ``1/2 u^T H u + F^T u``; :attr:`FilterResult.u_ref` is then the cost's unconstrained minimiser
        ``u_ref - H^-1 F``.
    cost_params : casadi.SX or sequence of casadi.SX, optional
        Scalar symbols that ``H`` or ``F`` use besides the states and the parameters of the system and the rows;
        they are appended to :attr:`param_names`.
    relax_rows : sequence of str, optional
        Names of the hard rows that may give way in the relaxation; the others stay hard. Default: every hard row.
    relax_penalty : {"l2", "l1"}
        Penalty of a slack ``s`` in the relaxation: ``relax_weight/2 s^2`` (default) or the exact penalty
        ``relax_weight s`` (see Notes).
    max_slack : float or array_like, optional
        Bound ``0 <= s_i <= max_slack_i`` of each slack (row units; control units for the bounds), ``> 0``: one
        number, or one per relaxed row (in the order of ``relax_rows``), or with ``relax_side="bounds"`` one per
        control (both of its bounds). Default: unbounded.
    relax_side : {"rows", "bounds"}
        What gives way when the QP is infeasible: the rows (default; the bounds stay hard, as an actuator's limits
        do), or the bounds (every row stays hard and ``u`` may leave the box by a penalised slack, reported in
        :attr:`FilterResult.bound_slack`: for bounds that are comfort or soft limits, with rows that must hold).
    solver : {"exact", "casadi", "cvxpy"}
        See the module docstring. ``"exact"`` needs few QP variables (controls plus CLFs, about 3).
    infeasible : {"raise", "flag", "relax"}
        Infeasible QP: ``"raise"`` :class:`~hocbf.errors.InfeasibleQPError`; ``"flag"`` and ``"relax"``
        return the solution of the elastic relaxation (the same as :func:`hocbf.qp.solve_qp`'s)
        ``min ... + relax_weight/2 ||s||^2  s.t.  A u + c + s >= 0``, bounds hard, with status
        ``"infeasible"`` or ``"relaxed"``.
    clf : CLF or sequence of CLF, optional
        More relaxed rows, appended to ``constraints`` (the same as listing them there).
    relax_weight : float
        Weight of the squared row violation in the relaxation (violations in row units). Any ``H`` and weight
        solve (the relaxed QP is scaled); a row whose ``relax_weight |A_i|^2 / lambda_min(H)`` exceeds
        :data:`MAX_RELAX_RATIO` gets the weight of that ratio instead: beyond it float64 does not resolve the
        weighted problem (the slack barely moves the row in the ``H`` metric), and the least-violation point is
        the same to about ``1 / MAX_RELAX_RATIO`` relative.
    conic : {"daqp", "qpoases", "osqp"}
        CasADi conic solver of ``solver="casadi"`` and the first one tried (then the others) for the relaxation of
        ``solver="exact"`` where the compiled dual active-set kernel of :mod:`hocbf.qp._general_c` does not verify
        its answer or is unavailable (no torch, no compiler).
    compile : {"auto", True, False}
        ``solver="exact"``: compile the Function to C. ``"auto"``: compile, and when that fails (no compiler,
        a failing compiler, an unusable cache) warn once (:class:`~hocbf.errors.CompileWarning`) and let the
        CasADi virtual machine evaluate the same Function (slower per call, same result); ``True``: a failure
        raises; ``False``: never compile.
    active_tol : float
        Activity tolerance of rows and bounds (see :class:`FilterResult`).

    Notes
    -----
    A filter keeps fixed work buffers, so one instance must not be called from several threads at once. An exact
    filter with the default relaxation loads the relaxation's compiled kernel at construction (it imports torch
    when torch is installed; not with ``compile=False``), so that no call, the first relaxed one included, pays
    for loading it.

    **Relaxation options.** With ``relax_rows``, ``max_slack``, ``relax_penalty="l1"`` or ``relax_side="bounds"``
    an infeasible QP solves

    ``min_{u, delta, s} cost(u, delta) + sum_{i in R} pen(s_i)  s.t.  A_i u + c_i + s_i >= 0,  0 <= s_i <=
    max_slack_i (i in R),  the other rows and bounds as posed``

    with ``R`` the rows that give way (or the bounds, as rows ``u_max - u >= 0``, ``u - u_min >= 0``) and
    ``pen(s) = relax_weight/2 s^2`` (L2, capped as the default relaxation's) or ``relax_weight s`` (L1), by
    the cvxpy reference (OSQP, then Clarabel), its answer accepted only when every row and bound that stays hard
    (and every slack bound) passes the final check of :data:`CHECK_TOL`. Its status is ``"relaxed"``
    (``infeasible="relax"``) or ``"infeasible"`` (``"flag"``). When this relaxation has no point itself (the rows
    that stay hard conflict with each other or with the bounds, or ``max_slack`` is too small) the status is
    ``"infeasible"`` in either mode and ``u`` is the default relaxation's (every hard row, L2, bounds hard): a
    documented fallback, flagged. The L1 penalty is exact (the exact-penalty theorem): where the QP with the rows
    of ``R`` hard is feasible and ``relax_weight`` exceeds the largest of their Lagrange multipliers, the L1
    relaxation has the same solution, so a row gives way only when it must and the others keep their margins; the
    L2 penalty moves every active row a little (``s_i = lambda_i / relax_weight``).

    Numerics are scale-invariant where it matters for safety: scaling a row (by 1e-12 or 1e12) changes no
    status and no control of a feasible QP beyond rounding (a relaxed control does change: violations are
    weighed in row units), the exact solver's answers do not depend on the conditioning of ``H``, and no
    feasibility tolerance is relative to ``|u_ref|``, so an infeasible QP stays infeasible when ``u_ref`` is
    huge. ``u_min = +inf`` or ``u_max = -inf`` (no control at all) and NaN bounds are refused at construction.

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem, HOCBF, ConstraintSet
    >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> wall = HOCBF(di, 1 - p, penalties=[1.0, 1.0], name="wall")    # p <= 1
    >>> sf = SafetyFilter(ConstraintSet([wall]), u_min=-2.0, u_max=2.0)
    >>> u, res = sf.filter([0.0, 1.0], [1.0])       # row: -a - 2 v + (1 - p) >= 0  ->  a <= -1
    >>> float(u[0]), str(res.status), bool(res.active[0])
    (-1.0, 'optimal', True)
    """

    def __init__(self, constraints, u_min=None, u_max=None, H=None, solver: str = "exact",
                 infeasible: str = "raise", clf=None, relax_weight: float = 1e6, conic: str = "daqp",
                 compile: bool | str = "auto", active_tol: float = 1e-7, *, F=None, cost_params=None,
                 relax_rows=None, relax_penalty: str = "l2", max_slack=None, relax_side: str = "rows"):
        rows = _as_rows(constraints, clf)
        hard = tuple(r for r in rows.constraints if r.slack_weight is None)
        if not hard:
            raise ValueError(MESSAGES["hard_rows"].format(rows=list(rows.row_names)))
        self._clfs = tuple(r for r in rows.constraints if r.slack_weight is not None)
        if isinstance(constraints, ConstraintSet) and constraints.constraints == hard:
            self._cs = constraints
        else:
            self._cs = ConstraintSet(hard, name=rows.name)
        if solver not in SOLVERS:
            raise ValueError(MESSAGES["solver"].format(choices=SOLVERS, got=solver))
        if infeasible not in INFEASIBLE_MODES:
            raise ValueError(MESSAGES["infeasible"].format(choices=INFEASIBLE_MODES, got=infeasible))
        if conic not in CONIC_SOLVERS:
            raise ValueError(MESSAGES["conic"].format(choices=CONIC_SOLVERS, got=conic))
        if not (isinstance(relax_weight, (int, float)) and math.isfinite(relax_weight) and relax_weight > 0):
            raise ValueError(MESSAGES["relax_weight"].format(got=relax_weight))
        if not (isinstance(active_tol, (int, float)) and 0 <= active_tol < 1):
            raise ValueError(MESSAGES["active_tol"].format(got=active_tol))
        if compile not in (True, False, "auto"):
            raise ValueError(MESSAGES["compile"].format(got=compile))
        system = self._cs.system
        self._n, self._q = system.n_states, system.n_controls
        self._r, self._k = self._cs.n_rows, len(self._clfs)
        self._lo, self._hi = val.bounds(u_min, u_max, system.control_names)
        self._relax = self._relaxation(relax_rows, relax_penalty, max_slack, relax_side)
        self._relax_given = None if self._relax is None else {
            "relax_rows": tuple(self._cs.row_names[i] for i in self._relax.rows) if relax_side == "rows" else None,
            "relax_penalty": relax_penalty, "max_slack": max_slack, "relax_side": relax_side}
        self._options_qp = None              # the cvxpy problem of the relaxation with options, built on first need
        self._inside = np.zeros(self._q)     # bound_slack of a control within the bounds, shared and read-only
        self._inside.flags.writeable = False
        self._no_clf = np.zeros(0)                        # clf_values and clf_slack without relaxed rows
        self._no_clf.flags.writeable = False
        self._solver, self._mode, self._conic_name = solver, infeasible, conic
        self._relax_weight, self._active_tol = float(relax_weight), float(active_tol)
        self._w = np.array([c.slack_weight for c in self._clfs])
        self._theta, self._param_names, self._param_shapes = rows.theta, rows.param_names, rows.param_shapes
        self._scalar_params = all(shape == () for shape in self._param_shapes)
        self._positive = sym.positive_checks(rows.positive_params, self._param_names)
        self._cost = _cost_terms(H, F, cost_params, system, self._theta)
        if self._cost.names:                 # the cost's own parameters come last
            self._theta = ca.vertcat(self._theta, self._cost.symbols)
            self._param_names = self._param_names + self._cost.names
            self._param_shapes = self._param_shapes + ((),) * len(self._cost.names)
        self._H = self._cost.H               # None when H depends on the state or the parameters
        self._nz = self._q + self._k
        self._P = None
        if self._H is not None:
            self._P = np.zeros((self._nz, self._nz))
            self._P[: self._q, : self._q] = self._H
            self._P[self._q:, self._q:] = np.diag(self._w) if self._k else np.zeros((0, 0))
        self._build_rows()
        self._build_checks()
        self._compiled = None
        self._compile = compile
        # the relaxation's compiled kernel, loaded here so that no call pays for loading it (torch, the library);
        # compile=False compiles nothing: the relaxation then goes to the conic solves
        self._kernel = (_relaxation_kernel() if solver == "exact" and self._relax is None and compile is not False
                        else None)
        self._batch = None                   # the packed Function over a batch, built on the first filter_batch
        self._checks_batched = None          # the checks over a batch, built on the first relaxed state of one
        self._conic_qps: dict[tuple[str, bool], _ConicQP] = {}
        self._conic_function = None
        if solver == "exact":
            self._build_exact(compile)
        elif solver == "casadi":
            self._qp_conic = next(self._conics(relax=False))
        else:
            self._cvx = _CvxpyQP(self._H, self._w, self._q, self._r, self._lo, self._hi, self._relax_weight)

    # --- construction ------------------------------------------------------------------------
    def _relaxation(self, rows, penalty: str, max_slack, side: str) -> _Relaxation | None:
        """The relaxation options, checked against the hard rows and the bounds; None for the default relaxation."""
        check_choices(penalty, side)
        if rows is None and penalty == "l2" and max_slack is None and side == "rows":
            return None
        upper, lower = np.isfinite(self._hi), np.isfinite(self._lo)
        if side == "bounds":
            if rows is not None:
                raise ValueError(MESSAGES["relax_rows_side"])
            if not (upper.any() or lower.any()):
                raise ValueError(MESSAGES["relax_no_bounds"])
            index, what, count = (), "control (both of its bounds)", len(self._hi)
        else:
            names = self._cs.row_names
            chosen = list(names) if rows is None else [rows] if isinstance(rows, str) else list(rows)
            if not chosen or len(set(chosen)) != len(chosen) or not all(n in names for n in chosen):
                raise ValueError(MESSAGES["relax_rows"].format(names=list(names), got=rows))
            index, what = tuple(names.index(n) for n in chosen), "relaxed row (in the order of relax_rows)"
            count = len(index)
        cap = None
        if max_slack is not None:
            values = np.asarray(max_slack, dtype=float)
            values = np.full(count, float(values)) if values.ndim == 0 else values
            if values.shape != (count,) or not np.all(values > 0):
                raise ValueError(MESSAGES["max_slack"].format(what=what, count=count, got=max_slack))
            cap = np.concatenate([values[upper], values[lower]]) if side == "bounds" else values.copy()
        return _Relaxation(index, penalty == "l1", cap, side)

    def _build_rows(self) -> None:
        A = ca.vertcat(self._cs.A, *[c.A for c in self._clfs])
        c = ca.vertcat(self._cs.c, *[c.c for c in self._clfs])
        V = ca.vertcat(*[c.value for c in self._clfs]) if self._clfs else ca.SX(0, 1)
        self._A_sx, self._c_sx = ca.densify(A), ca.densify(c)
        self._rows_fn = ca.Function(
            "safety_filter_rows", [self._cs.system.x, self._theta],
            [ca.densify(ca.reshape(A.T, -1, 1)), self._c_sx, ca.densify(self._cs.b), ca.densify(V)],
            ["x", "theta"], ["A", "c", "b", "V"],
        )
        cost = self._cost
        self._cost_fn = None
        if cost.varies:                      # H and F at a state, for the reference solvers and the relaxation
            H = ca.SX(ca.DM(self._H)) if cost.H_sx is None else cost.H_sx
            F = ca.SX.zeros(self._q, 1) if cost.F_sx is None else cost.F_sx
            self._cost_fn = ca.Function("safety_filter_cost", [self._cs.system.x, self._theta],
                                        [ca.densify(ca.reshape(H, -1, 1)), ca.densify(F)], ["x", "theta"],
                                        ["H", "F"])

    def _build_checks(self) -> None:
        """``(A, c, z, u_min, u_max) -> (margins, active, bounds, verified)``: the diagnostics of every solver.

        ``verified`` (per HOCBF and CLF row) is the final check of :data:`CHECK_TOL` on the original rows.
        """
        q, k, r = self._q, self._k, self._r
        A, c = ca.SX.sym("A", r + k, q), ca.SX.sym("c", r + k)
        z, lo, hi = ca.SX.sym("z", q + k), ca.SX.sym("u_min", q), ca.SX.sym("u_max", q)
        u = z[:q]
        delta = ca.vertcat(*[z[q + j] for j in range(k)]) if k else ca.SX(0, 1)
        slack = ca.vertcat(ca.SX.zeros(r), delta)                # CLF rows: A u + c + delta >= 0
        margin = ca.mtimes(A, u) + c + slack
        terms = ca.mtimes(ca.fabs(A), ca.fabs(u)) + ca.fabs(c) + ca.fabs(slack)
        norm = ca.sum2(ca.fabs(A)) + ca.vertcat(ca.SX.zeros(r), ca.SX.ones(k))
        near = margin <= self._active_tol * (norm + ca.fabs(c)) + ROUNDING * terms
        inherited = ca.mmax(ca.if_else(ca.logic_and(near, norm > 0), terms / ca.fmax(norm, 1e-300), 0))
        verified = margin + CHECK_TOL * terms + CHECK_PROPAGATION * norm * inherited >= 0
        mr, active = margin[:r], near[:r]
        tol_b = self._active_tol * (1 + ca.fabs(u))
        bounds = (u >= hi - tol_b) - (u <= lo + tol_b)
        self._checks_fn = ca.Function("safety_filter_checks", [A, c, z, lo, hi], [mr, active, bounds, verified],
                                      ["A", "c", "z", "u_min", "u_max"], ["margins", "active", "bounds", "verified"])

    def _qp_rows(self, A: ca.SX, c: ca.SX, lo: ca.SX, hi: ca.SX):
        """``G z <= h`` over ``z = (u, delta)``: HOCBF rows, CLF rows, finite upper then lower bounds."""
        q, k, rows, rhs, exclusive = self._q, self._k, [], [], set()
        for i in range(self._r + k):
            slack = ca.SX.zeros(1, k)
            if i >= self._r:
                slack[0, i - self._r] = -1
            rows.append(ca.horzcat(-A[i, :], slack))
            rhs.append(c[i])
        upper = {}
        for j in range(q):
            if np.isfinite(self._hi[j]):
                e = ca.SX.zeros(1, q + k)
                e[0, j] = 1
                upper[j] = len(rows)
                rows.append(e)
                rhs.append(hi[j])
        for j in range(q):
            if np.isfinite(self._lo[j]):
                e = ca.SX.zeros(1, q + k)
                e[0, j] = -1
                if j in upper:
                    exclusive.add(frozenset((upper[j], len(rows))))
                rows.append(e)
                rhs.append(-lo[j])
        return ca.vertcat(*rows), ca.vertcat(*rhs), exclusive

    def _build_exact(self, compile) -> None:
        x, theta = self._cs.system.x, self._theta
        u_ref, lo, hi = ca.SX.sym("u_ref", self._q), ca.SX.sym("u_min", self._q), ca.SX.sym("u_max", self._q)
        G, h, exclusive = self._qp_rows(self._A_sx, self._c_sx, lo, hi)
        count = candidate_count(G.shape[0], self._nz)
        if count > MAX_EXACT_CANDIDATES:
            raise ValueError(MESSAGES["exact_size"].format(count=count, nz=self._nz, rows=G.shape[0],
                                                           limit=MAX_EXACT_CANDIDATES))
        z0 = ca.vertcat(u_ref, ca.SX.zeros(self._k, 1))
        cost, k = self._cost, self._k
        P = self._P if cost.H_sx is None else ca.diagcat(cost.H_sx, ca.DM(np.diag(self._w)) if k else ca.DM(0, 0))
        f = None if cost.F_sx is None else ca.vertcat(cost.F_sx, ca.SX.zeros(k, 1))
        qp = exact_qp_sx(P, z0, G, h, exclusive, general=self._r + k, f=f)
        z, found = qp.z, qp.found
        q = self._q
        u = ca.fmin(ca.fmax(z[:q], lo), hi)      # removes rounding (~1e-12) at active bounds, nothing else
        z = ca.vertcat(u, *[z[q + j] for j in range(self._k)])
        margins, active, at_bounds, verified = self._checks_fn(self._A_sx, self._c_sx, z, lo, hi)
        V = ca.vertcat(*[c.value for c in self._clfs]) if self._clfs else ca.SX(0, 1)
        terms = {} if cost.H_sx is None else {"H": ca.reshape(cost.H_sx, -1, 1)}
        if cost.F_sx is not None:
            terms.update(F=cost.F_sx, u_free=qp.z_free[:q])
        values = ca.vertcat(ca.reshape(self._A_sx, -1, 1), self._c_sx, self._cs.b, V, z, *terms.values())
        finite = ca.logic_all(ca.fabs(values) < ca.inf)       # false for NaN (every comparison with NaN is)
        verified = ca.logic_all(verified)
        ok = ca.logic_and(ca.logic_and(finite, found > 0.5), verified)
        # the inputs finite and every run-time penalty > 0: ``ok`` alone then clears a call (see _filter_compiled)
        admissible = [ca.fabs(ca.vertcat(x, theta, u_ref)) < ca.inf] + [theta[i] > 0 for i, *_ in self._positive]
        ok = ca.logic_and(ok, ca.logic_all(ca.vertcat(*admissible)))
        if cost.H_sx is not None:                             # H(x, theta) passed the pivot test
            terms["pd"] = qp.positive_definite
            ok = ca.logic_and(ok, qp.positive_definite)
        parts = {"ok": ok, "finite": finite, "found": found, "verified": verified, "z": z, "margins": margins,
                 "active": active, "bounds": at_bounds, "b": self._cs.b, "V": V,
                 "A": ca.reshape(self._A_sx.T, -1, 1), "c": self._c_sx, **terms,
                 # for a single call's result: the control once more (the caller's copy), the reference and the
                 # slack of an optimal solution, each then a view of that call's own copy of the output
                 "u_copy": u, "u_ref": u_ref, "no_slack": ca.DM.zeros(self._r, 1)}
        self._slices, offset = {}, 0
        for name, part in parts.items():
            self._slices[name] = slice(offset, offset + part.numel())
            offset += part.numel()
        self._ok = self._slices["ok"].start
        sl = self._slices
        q, r, k = self._q, self._r, self._k
        z, flags, V = sl["z"].start, sl["active"].start, sl["V"].start
        self._fast = (slice(z, z + q), slice(flags, flags + r + q), slice(0, r), slice(r, r + q), sl["margins"],
                      sl["b"], sl["no_slack"], slice(V, V + k) if k else None, slice(z + q, z + q + k) if k else None,
                      sl["u_ref" if "u_free" not in sl else "u_free"], sl["u_copy"])
        self._free = self._slices.get("u_free")             # the cost's unconstrained minimiser, with a linear term
        self._param_values = _values_of(self._param_names)    # a dict's values in the order of theta
        packed = ca.densify(ca.vertcat(*parts.values()))
        # common subexpressions merged (the candidate solutions share most of their terms; the same values)
        self._function = ca.Function(
            "safety_filter", [x, theta, u_ref, lo, hi], [ca.densify(u), ca.densify(ok), packed],
            ["x", "theta", "u_ref", "u_min", "u_max"], ["u", "feasible", "packed"], {"cse": True},
        )
        self._packed_fn = ca.Function("safety_filter_packed", [x, theta, u_ref, lo, hi], [packed], {"cse": True})
        if compile is True:
            from hocbf._compiled import CompiledFunction

            self._compiled = CompiledFunction(self._packed_fn)
        elif compile == "auto":
            from hocbf._compiled import compiled_or_none

            self._compiled = compiled_or_none(self._packed_fn, purpose="the exact safety filter")
        if self._compiled is not None:
            ins = self._compiled.inputs
            ins[3][:], ins[4][:] = self._lo, self._hi
            self._c_x, self._c_theta, self._c_uref = ins[0], ins[1], ins[2]
            self._c_out = self._compiled.outputs[0]

    # --- read-only properties ----------------------------------------------------------------
    @property
    def constraints(self) -> ConstraintSet:
        """The hard rows (the ``constraints`` given, when they hold no relaxed row)."""
        return self._cs

    @property
    def clfs(self) -> tuple[Row, ...]:
        """The relaxed rows (CLFs), in order."""
        return self._clfs

    @property
    def solver(self) -> str:
        return self._solver

    @property
    def infeasible(self) -> str:
        return self._mode

    @property
    def u_min(self) -> np.ndarray:
        """Lower bounds, shape (q,) (``-inf`` where open)."""
        return self._lo.copy()

    @property
    def u_max(self) -> np.ndarray:
        """Upper bounds, shape (q,) (``+inf`` where open)."""
        return self._hi.copy()

    @property
    def H(self) -> np.ndarray | ca.SX:
        """Objective weight: an array (q, q), or the SX expression (q, q) (symmetric part) of a state-dependent one."""
        return self._cost.H_sx if self._H is None else self._H.copy()

    @property
    def F(self) -> ca.SX | None:
        """Linear term of the cost, an SX expression of shape (q, 1) (None without one)."""
        return self._cost.F_sx

    @property
    def relaxation(self) -> dict | None:
        """The relaxation options (``relax_rows``, ``relax_penalty``, ``max_slack``, ``relax_side``) as given; None
        for the default relaxation (every hard row, L2, the bounds hard)."""
        return None if self._relax_given is None else dict(self._relax_given)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the entries of ``params`` (the rows' scalar parameters, then their vectors and matrices)."""
        return self._param_names

    @property
    def param_shapes(self) -> tuple[tuple[int, ...], ...]:
        """The shape of each parameter's value, ordered like :attr:`param_names` (``()`` for a scalar)."""
        return self._param_shapes

    @property
    def row_names(self) -> tuple[str, ...]:
        """Names of the hard rows (entries of ``margins``, ``active``, ``b``, ``slack``)."""
        return self._cs.row_names

    @property
    def clf_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self._clfs)

    @property
    def compiled(self) -> bool:
        """True when the exact solver runs compiled C code."""
        return self._compiled is not None

    @property
    def function(self) -> ca.Function:
        """The filter as one CasADi Function, for NMPC-style embedding or C code generation.

        ``solver="exact"``: the branch-free SX Function
        ``(x (n,), theta (k,), u_ref (q,), u_min (q,), u_max (q,)) -> (u (q,), feasible, packed)``, where
        ``feasible`` is 1 only when ``x``, ``theta`` and ``u_ref`` are finite, every run-time penalty (and CLF
        rate) in ``theta`` is ``> 0``, the QP is feasible, every row (and the cost) is finite, a state-dependent
        ``H`` passed its pivot test and ``u`` passed the final check (use ``u`` only then); the cost
        ``H(x, theta)``, ``F(x, theta)`` is inside it.
        ``function.generate()`` gives self-contained C (no solver library) for an embedded target.
        ``solver="casadi"``: an MX Function ``(x, theta, u_ref, u_min, u_max) -> u`` calling the conic solver
        (C generation then needs that solver's sources); with the default cost only. Not available for
        ``solver="cvxpy"``.
        """
        if self._solver == "exact":
            return self._function
        if self._solver == "casadi":
            if self._cost.varies:
                raise AttributeError(MESSAGES["conic_function_cost"])
            if self._conic_function is None:
                self._conic_function = self._qp_conic.function(self._rows_fn, self._q, self._k, self._r)
            return self._conic_function
        raise AttributeError("SafetyFilter.function exists for solver='exact' or 'casadi', not 'cvxpy'")

    def params_vector(self, values) -> np.ndarray:
        """Parameter values as the flat ``theta``, shape (k,) (or (B, k) for a batch of values).

        Parameters
        ----------
        values : None, mapping or array_like, shape (k,) or (B, k)
            By name (a value of the parameter's shape each, :attr:`param_shapes`, or a batch of them with a leading
            axis), or already flat, ordered like :attr:`param_names` with each vector and matrix row-major.
        """
        return pack(values, self._param_names, "this filter", shapes=self._param_shapes)

    def __repr__(self) -> str:
        return (f"SafetyFilter(rows={list(self.row_names)}, clf={list(self.clf_names)}, solver={self._solver!r}, "
                f"infeasible={self._mode!r}, u_min={self._lo.tolist()}, u_max={self._hi.tolist()})")

    # --- filtering ---------------------------------------------------------------------------
    def filter(self, x, u_ref=None, params=None) -> tuple[np.ndarray, FilterResult]:
        """The safe control closest to ``u_ref`` at state ``x`` (the minimiser of the cost, in general).

        Parameters
        ----------
        x : array_like, shape (n,)
            State (units of the system's states).
        u_ref : array_like, shape (q,), optional
            Reference (nominal) control; required unless the filter has a linear term ``F`` (then 0 by default).
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names` (a mapping must name each one). With the compiled exact solver a float64
            array, a list, or a dict naming exactly the scalar parameters goes straight into the compiled call.

        Returns
        -------
        u : ndarray, shape (q,)
            Safe control (a copy of ``result.u``).
        result : FilterResult

        Raises
        ------
        TypeError
            ``u_ref`` is missing and the cost has no linear term.
        ShapeError, NonFiniteInputError, NameMismatchError
            Malformed ``x``, ``u_ref`` or ``params`` (the message names the argument).
        PenaltyError
            A run-time class-K penalty (or CLF rate) in ``params`` is not ``> 0``.
        NonFiniteInputError
            A row (or the cost's ``H`` or ``F``) evaluates to NaN or inf at this (finite) state; raised in every
            ``infeasible`` mode, the message names the rows.
        NotPositiveDefiniteError
            A state-dependent ``H`` is not positive definite at this state (every ``infeasible`` mode).
        InfeasibleQPError
            ``infeasible="raise"`` and no control satisfies every row within the bounds.
        SolverError
            The solver returned nothing, or a control that fails the final check (:data:`CHECK_TOL`).
        """
        t0 = time.perf_counter()
        if self._compiled is not None:
            done = self._filter_compiled(x, u_ref, params, t0)
            if done is not None:
                return done
        x = val.vector(x, self._n, "x", self._cs.system.state_names)
        u_ref = val.vector(self._reference("u_ref") if u_ref is None else u_ref, self._q, "u_ref",
                           self._cs.system.control_names).copy()      # the result's u_ref: never the caller's array
        result = self._solve(x, u_ref, self._params(params), t0)
        return result.u.copy(), result

    def _filter_compiled(self, x, u_ref, params, t0: float) -> tuple[np.ndarray, FilterResult] | None:
        """:meth:`filter`'s common case in one compiled call, ``(u, result)``: the inputs written straight into the C
        buffers, the result read off when the Function clears it (``ok``: inputs finite, penalties ``> 0``, rows
        finite, QP feasible, final check passed); None, and the validating path runs, for anything else (another
        input type or shape, a mapping that does not name exactly the scalar parameters, a NaN, an infeasible QP).

        Every microsecond of this path is per control step, so the layout is read from :attr:`_fast` (slices
        of the packed output, fixed when the filter is built) and the result holds views of one copy of it."""
        if not (_plain(x, self._n) and _plain(u_ref, self._q)):
            return None
        theta = self._c_theta
        try:                                                # [...] = copies into the buffer in place, fastest
            self._c_x[...] = x
            self._c_uref[...] = u_ref
            if type(params) is dict and self._scalar_params and len(params) == theta.size:
                theta[...] = self._param_values(params)         # KeyError if a name is missing
            elif _plain(params, theta.size):
                theta[...] = params
            elif not (params is None and theta.size == 0):
                return None
        except (KeyError, ValueError, TypeError):
            return None
        self._compiled.run()
        out = self._c_out
        if out[self._ok] < 0.5:
            return None
        z, flags, active, bounds, margins, b, no_slack, V, clf_slack, ref, u_copy = self._fast
        p = out.copy()
        f = p[flags].astype(_INT8)                    # active (0/1), then bounds (-1/0/1)
        return p[u_copy], _new_result((
            p[z], Status.OPTIMAL, f[active].view(_BOOL), f[bounds], p[margins], p[b], p[no_slack],
            self._no_clf if V is None else p[V], self._no_clf if V is None else p[clf_slack], p[ref],
            time.perf_counter() - t0, self._inside))

    def __call__(self, x, u_ref=None, params=None) -> np.ndarray:
        """Only the safe control of :meth:`filter`.

        Parameters
        ----------
        x : array_like, shape (n,)
            State.
        u_ref : array_like, shape (q,), optional
            Reference control (see :meth:`filter`).
        params : mapping or array_like, optional
            Values of :attr:`param_names`.
        """
        return self.filter(x, u_ref, params)[0]

    def _reference(self, arg: str) -> np.ndarray:
        """The ``u_ref`` of a call that omits it: 0 when the cost has a linear term."""
        if self._cost.F_sx is None:
            raise TypeError(MESSAGES["u_ref_required"].format(arg=arg))
        return np.zeros(self._q)

    def filter_batch(self, X, U_ref=None, params=None) -> tuple[np.ndarray, FilterBatchResult]:
        """The safe controls of ``N`` states at once: row ``i`` is what :meth:`filter` gives at ``X[i]``.

        With ``solver="exact"`` the whole batch is one call of the compiled batched Function (C code built on the
        first call and cached on disk; without a compiler, one evaluation of ``function.map(N)`` by the CasADi
        virtual machine), and the states whose QP is infeasible are relaxed together by one call of the compiled
        dual active-set kernel (:mod:`hocbf.qp._general_c`, with torch installed; the default relaxation). Only
        the states it leaves unverified, and every relaxation with options, are solved one by one. The other
        solvers solve the states one after the other.

        Parameters
        ----------
        X : array_like, shape (N, n)
            States, one per row.
        U_ref : array_like, shape (N, q) or (q,), optional
            Reference controls (one row for every state, or one for all); required unless the filter has a linear
            term ``F`` (then 0 by default).
        params : mapping or array_like, optional
            Values of :attr:`param_names`: a mapping ``name -> number or (N,) array``, or an array of shape
            (N, k) or (k,) ordered like :attr:`param_names`.

        Returns
        -------
        u : ndarray, shape (N, q)
            Safe controls (a copy of ``result.u``); NaN where the state is flagged ``"nonfinite"``.
        result : FilterBatchResult
            Per state: the :class:`~hocbf.qp.status.Status` and the diagnostics of :class:`FilterResult`.

        Raises
        ------
        ShapeError, NameMismatchError
            Malformed ``X``, ``U_ref`` or ``params`` (the message names the argument).
        PenaltyError
            A run-time penalty (or CLF rate) is not ``> 0`` at a finite state.
        InfeasibleQPError
            ``infeasible="raise"`` and some state has no feasible control (the message names the first one).
        SolverError
            As :meth:`filter`, naming the state.

        Notes
        -----
        NaN or inf in a state's row of ``X``, ``U_ref`` or the parameters, or rows that evaluate to NaN or inf
        there, flag that state ``Status.NONFINITE`` (its control is NaN); the other states are filtered as
        usual. Controls and diagnostics equal those of :meth:`filter` at each state to rounding (bit for bit
        when both run the same compiled code).

        Examples
        --------
        >>> import casadi as ca, numpy as np                                          # doctest: +SKIP
        >>> u, res = sf.filter_batch(np.zeros((3, 2)), np.ones((3, 1)))               # doctest: +SKIP
        >>> u.shape, res.status.tolist()                                              # doctest: +SKIP
        ((3, 1), [<Status.OPTIMAL: 0>, <Status.OPTIMAL: 0>, <Status.OPTIMAL: 0>])
        """
        t0 = time.perf_counter()
        system = self._cs.system
        X = val.rows(X, self._n, "X", system.state_names)
        N = X.shape[0]
        U_ref = val.rows(self._reference("U_ref") if U_ref is None else U_ref, self._q, "U_ref", system.control_names,
                         batch=N)
        theta = pack(params, self._param_names, "this filter", batch=N, shapes=self._param_shapes)
        valid = val.finite_rows(X, U_ref, theta)
        idx = np.nonzero(valid)[0]
        val.positive(theta if idx.size == N else theta[idx], self._positive)
        q, r, k = self._q, self._r, self._k
        u, margins, b, slack, beyond = (np.full((N, m), np.nan) for m in (q, r, r, r, q))
        values, deltas = np.full((N, k), np.nan), np.full((N, k), np.nan)
        active, bounds = np.zeros((N, r), dtype=bool), np.zeros((N, q), dtype=np.int8)
        codes = np.full(N, int(Status.NONFINITE))
        references = np.array(U_ref)
        slow, packed = idx, None
        if self._solver == "exact" and idx.size:
            sl, whole = self._slices, idx.size == N
            packed = self._packed_batch(*(X, theta, U_ref) if whole else (X[idx], theta[idx], U_ref[idx]))
            fast = packed[:, self._ok] > 0.5                  # feasible, finite and checked: read off the output
            if whole and fast.all():                          # the common case: slices, no gathers
                rows, p = slice(None), packed
            else:
                rows, p = idx[fast], packed[fast]
            z = p[:, sl["z"]]
            u[rows], deltas[rows] = z[:, :q], z[:, q:]
            active[rows], bounds[rows] = p[:, sl["active"]] > 0.5, p[:, sl["bounds"]]
            margins[rows], b[rows], values[rows], slack[rows] = p[:, sl["margins"]], p[:, sl["b"]], p[:, sl["V"]], 0.0
            beyond[rows] = 0.0
            if self._free is not None:
                references[rows] = p[:, self._free]
            codes[rows] = int(Status.OPTIMAL)
            slow, packed = idx[~fast], packed[~fast]
        if slow.size and self._mode != "raise" and self._solver == "exact":
            sl = self._slices
            posed = np.nonzero((packed[:, sl["finite"]][:, 0] > 0.5) & (packed[:, sl["found"]][:, 0] < 0.5))[0]
            if "pd" in sl:
                posed = posed[packed[posed, sl["pd"]][:, 0] > 0.5]
            p = packed[posed]
            A, c = p[:, sl["A"]].reshape(-1, r + k, q), p[:, sl["c"]]
            H = p[:, sl["H"]].reshape(-1, q, q) if "H" in sl else self._H
            u_free = U_ref[slow[posed]] if self._free is None else p[:, self._free]
            relaxed = self._relaxed_batch(A, c, H, u_free) if posed.size else None
            if relaxed is not None:
                z, solved = relaxed
                rows, p = slow[posed[solved]], p[solved]
                m, act, bnd = self._checks_batch(A[solved], c[solved], z[solved])
                u[rows], deltas[rows], margins[rows], slack[rows] = z[solved, :q], z[solved, q:], m, np.maximum(-m, 0)
                active[rows], bounds[rows], b[rows], values[rows] = act, bnd, p[:, sl["b"]], p[:, sl["V"]]
                references[rows], beyond[rows] = u_free[solved], 0.0
                codes[rows] = int(Status.RELAXED if self._mode == "relax" else Status.INFEASIBLE)
                left = np.ones(slow.size, dtype=bool)
                left[posed[solved]] = False
                slow, packed = slow[left], packed[left]
        for j, i in enumerate(slow):
            try:
                res = self._solve(X[i], U_ref[i], theta[i], t0, None if packed is None else packed[j])
            except NonFiniteInputError:
                continue                                      # rows NaN or inf at this state: flagged
            except (InfeasibleQPError, SolverError, NotPositiveDefiniteError) as exc:
                raise type(exc)(MESSAGES["batch_entry"].format(index=int(i), batch=N, error=exc)) from None
            u[i], active[i], bounds[i], margins[i], b[i], slack[i] = (res.u, res.active, res.active_bounds,
                                                                      res.margins, res.b, res.slack)
            values[i], deltas[i], codes[i], references[i] = res.clf_values, res.clf_slack, int(res.status), res.u_ref
            beyond[i] = res.bound_slack
        result = FilterBatchResult(u, _STATUSES[codes], active, bounds, margins, b, slack, values, deltas,
                                   references, time.perf_counter() - t0, beyond)
        return u.copy(), result

    def _params(self, params) -> np.ndarray:
        """``params`` of one state as the vector ``theta`` (k,): packed, finite, penalties ``> 0``."""
        theta = pack(params, self._param_names, "this filter", single=True, shapes=self._param_shapes)
        val.finite(theta, "params", self._param_names)
        val.positive(theta, self._positive)
        return theta

    def _solve(self, x, u_ref, theta, t0: float, packed: np.ndarray | None = None) -> FilterResult:
        """The private path of :meth:`filter` and :meth:`filter_batch` on validated inputs.

        ``packed``: the exact Function's output at this state when the batch has computed it already.
        """
        if self._solver == "exact":
            p = self._solve_exact(x, theta, u_ref) if packed is None else packed
            sl = self._slices
            if p[self._ok] > 0.5:                       # fast path: everything came out of the C call, checked
                z = p[sl["z"]]
                return FilterResult(z[: self._q], Status.OPTIMAL, p[sl["active"]] > 0.5,
                                    p[sl["bounds"]].astype(np.int8), p[sl["margins"]], p[sl["b"]], np.zeros(self._r),
                                    p[sl["V"]], z[self._q:], u_ref if self._free is None else p[self._free],
                                    time.perf_counter() - t0, self._inside)
            A, c, b, V = p[sl["A"]].reshape(self._r + self._k, self._q), p[sl["c"]], p[sl["b"]], p[sl["V"]]
            H = p[sl["H"]].reshape(self._q, self._q) if "H" in sl else self._H
            if p[sl["finite"]][0] < 0.5:
                self._raise_nonfinite(x, A, c, b, V, H, p[sl["F"]] if "F" in sl else None)
            if "pd" in sl and p[sl["pd"]][0] < 0.5:
                self._raise_not_pd(x, H)
            u_free = u_ref if self._free is None else p[self._free]
            out = _Posed(p[sl["z"]], p[sl["found"]][0] > 0.5, A, c, b, V, H, u_free)
        else:
            A, c, b, V = self._rows(x, theta)
            H, u_free = self._cost_at(x, theta, u_ref)
            z_free = np.concatenate([u_free, np.zeros(self._k)])
            if (np.all(u_free >= self._lo) and np.all(u_free <= self._hi)
                    and self._checks(A, c, z_free)[3].all()):
                z, feasible = z_free, True             # the cost's minimiser holds every row: it is the optimum
            elif self._solver == "casadi":
                z, feasible = self._solve_casadi(A, c, H, u_free)
            else:
                z, feasible = self._cvx.solve(A, c, H, u_free, lambda z: bool(self._checks(A, c, z)[3].all()),
                                              np.array2string(x, precision=6))
            out = _Posed(z, feasible, A, c, b, V, H, u_free)
        return self._result(x, out, t0)

    def _packed_batch(self, X: np.ndarray, theta: np.ndarray, U_ref: np.ndarray) -> np.ndarray:
        """The exact Function's packed output at each of ``M`` states, shape (M, packed size): one call."""
        if self._batch is None:
            self._batch = self._batched_function(self._packed_fn, "the batched exact safety filter")
        return self._call_batched(self._batch, X, theta, U_ref)

    def _batched_function(self, fn: ca.Function, purpose: str):
        """``fn`` (inputs: three per state, then ``u_min``, ``u_max``) compiled over a batch, or (no compiler with
        ``compile="auto"``, or ``compile=False``) ``fn`` itself, for the CasADi map."""
        if self._compile is False:
            return fn
        try:
            return _BatchedFunction(fn, batched=(True, True, True, False, False))
        except CompileError as exc:
            if self._compile is True:
                raise
            from hocbf._compiled import warn_fallback

            warn_fallback(exc, purpose=purpose, fallback="the CasADi virtual machine")
            return fn

    def _call_batched(self, batched, *per_state: np.ndarray) -> np.ndarray:
        """The output (M, width) of :meth:`_batched_function`'s result at ``M`` states (rows of ``per_state``)."""
        if isinstance(batched, _BatchedFunction):
            return batched(*per_state, self._lo, self._hi)
        M = per_state[0].shape[0]
        return np.asarray(batched.map(M)(*(a.T for a in per_state), self._lo, self._hi)).T.reshape(M, -1)

    def _relaxed_batch(self, A: np.ndarray, c: np.ndarray, H: np.ndarray, u_free: np.ndarray):
        """The default relaxation at ``M`` states whose QP is infeasible, solved together: ``(z (M, q + k), solved
        (M,) bool)``, or None when this filter solves its relaxation one state at a time.

        The relaxed QP of :meth:`_relaxed` (every hard row with a slack of weight ``W_i``, capped as there, the
        bounds hard) over ``(u, delta, t)``, the slack ``s_i = d_i t_i`` scaled to the Hessian's mean diagonal
        ``h`` (``d_i = sqrt(h / W_i)``, as the conic solve scales it), in one call of the compiled dual active-set
        kernel of :mod:`hocbf.qp._general_c`; ``solved`` marks the instances it verified (rows, multiplier signs),
        the others go to the conic solves of :meth:`_relaxed`. ``s >= 0`` needs no row: a negative slack only adds
        to the penalty. None when the filter holds no kernel (see :func:`_relaxation_kernel`).

        Parameters
        ----------
        A : ndarray, shape (M, r + k, q)
        c : ndarray, shape (M, r + k)
        H : ndarray, shape (q, q) or (M, q, q)
        u_free : ndarray, shape (M, q)
        """
        if self._kernel is None:
            return None
        import torch

        from hocbf.qp._whiten import default_tol

        M, q, k, r = A.shape[0], self._q, self._k, self._r
        H = H.reshape(-1, q, q)                             # (1, q, q) when constant: factorised once for the batch
        weight = self._relax_weights(A, np.broadcast_to(H, (M, q, q)))[1]
        scale = np.trace(H, axis1=1, axis2=2)[:, None] / q
        nz, upper, lower = q + k + r, np.isfinite(self._hi), np.isfinite(self._lo)
        P = np.zeros((H.shape[0], nz, nz))
        P[:, :q, :q] = H
        P[:, q:, q:] = np.diag(np.concatenate([self._w, np.zeros(r)]))
        P[:, np.arange(q + k, nz), np.arange(q + k, nz)] = scale
        G = np.zeros((M, r + k + upper.sum() + lower.sum(), nz))
        G[:, : r + k, :q] = -A
        G[:, np.arange(r), q + k + np.arange(r)] = -np.sqrt(scale / weight)
        G[:, np.arange(r, r + k), q + np.arange(k)] = -1.0
        eye = np.eye(q)
        G[:, r + k:, :q] = np.vstack([eye[upper], -eye[lower]])
        h = np.concatenate([c, np.broadcast_to(np.concatenate([self._hi[upper], -self._lo[lower]]),
                                               (M, upper.sum() + lower.sum()))], axis=1)
        F = np.zeros((M, nz))
        F[:, :q] = -np.einsum("bij,bj->bi", np.broadcast_to(H, (M, q, q)), u_free)
        sol = self._kernel.solve_general_c(*(torch.from_numpy(np.ascontiguousarray(v)) for v in (P, F, G, h)),
                                           default_tol(torch.float64), 50)
        w, m = sol.u.numpy(), G.shape[1]
        active = np.zeros((M, m + 1), dtype=bool)          # the kernel's active rows (its padding lands in column m)
        np.put_along_axis(active, np.where(sol.active_mask.numpy(), sol.active_index.numpy(), m), True, axis=1)
        u = np.clip(w[:, :q], self._lo, self._hi)
        n_up = int(upper.sum())
        for cols, side, bound in ((np.nonzero(upper)[0], active[:, r + k: r + k + n_up], self._hi),
                                  (np.nonzero(lower)[0], active[:, r + k + n_up: m], self._lo)):
            u[:, cols] = np.where(side, bound[cols], u[:, cols])     # an active bound holds exactly, not to rounding
        z = np.concatenate([u, w[:, q: q + k]], axis=1)
        return z, (sol.code.numpy() == 0) & np.isfinite(z).all(axis=1)

    def _relax_weights(self, A: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(ratio, weight)``, each (M, r): ``relax_weight |A_i|^2 / lambda_min(H)`` and the relaxation's weight of
        each hard row, ``relax_weight`` capped where that ratio exceeds :data:`MAX_RELAX_RATIO` (A (M, r + k, q),
        H (M, q, q))."""
        ratio = self._relax_weight * np.sum(A[:, : self._r] ** 2, axis=2) / np.linalg.eigvalsh(H)[:, :1]
        return ratio, self._relax_weight / np.clip(ratio / MAX_RELAX_RATIO, 1.0, 1e300)

    def _checks_batch(self, A: np.ndarray, c: np.ndarray, z: np.ndarray):
        """:meth:`_checks` at ``M`` states at once, one compiled call: ``margins (M, r), active (M, r) bool,
        bounds (M, q) int8``."""
        if self._checks_batched is None:
            r, q = self._r, self._q
            A_s, c_s, z_s = ca.SX.sym("A", (r + self._k) * q), ca.SX.sym("c", r + self._k), ca.SX.sym("z", self._nz)
            lo, hi = ca.SX.sym("u_min", q), ca.SX.sym("u_max", q)
            m, act, bnd, _ = self._checks_fn(ca.reshape(A_s, r + self._k, q), c_s, z_s, lo, hi)
            self._checks_batched = self._batched_function(ca.Function(
                "safety_filter_checks_batch", [A_s, c_s, z_s, lo, hi], [ca.vertcat(m, act, bnd)]),
                "the batched checks of the relaxation")
        # A (M, r + k, q) as the column-major (r + k, q) matrix of each state, one row per state
        out = self._call_batched(self._checks_batched, A.transpose(0, 2, 1).reshape(A.shape[0], -1), c, z)
        r = self._r
        return out[:, :r], out[:, r: 2 * r] > 0.5, out[:, 2 * r:].astype(np.int8)

    # --- solvers -----------------------------------------------------------------------------
    def _solve_exact(self, x, theta, u_ref) -> np.ndarray:
        """The packed output of the exact Function (layout in ``self._slices``)."""
        if self._compiled is not None:
            self._c_x[:] = x
            self._c_theta[:] = theta
            self._c_uref[:] = u_ref
            self._compiled.run()
            return self._c_out.copy()
        return np.asarray(self._packed_fn(x, theta, u_ref, self._lo, self._hi)).ravel()

    def _rows(self, x, theta):
        A, c, b, V = (np.asarray(v).ravel() for v in self._rows_fn(x, theta))
        A = A.reshape(self._r + self._k, self._q)
        if not math.isfinite(A.sum() + c.sum() + b.sum() + V.sum()):
            self._raise_nonfinite(x, A, c, b, V)
        return A, c, b, V

    def _raise_nonfinite(self, x, A, c, b, V, H=None, F=None):
        """Name the rows whose ``A``, ``c``, ``b`` (or CLF ``V``) are NaN or inf, else the cost's ``H`` or ``F``;
        else blame the solve."""
        r = self._r
        bad = ~np.isfinite(A).all(axis=1) | ~np.isfinite(c)
        bad[:r] |= ~np.isfinite(b)
        bad[r:] |= ~np.isfinite(V)
        names = [n for n, flag in zip(self.row_names + self.clf_names, bad) if flag]
        where = np.array2string(x, precision=6)
        if names:
            raise NonFiniteInputError(MESSAGES["rows_nonfinite"].format(rows=names, x=where))
        self._raise_cost_nonfinite(x, H, F)
        raise SolverError(MESSAGES["solver_failed"].format(solver=f"solver={self._solver!r}", x=where,
                                                           why=MESSAGES["result_nonfinite"]))

    @staticmethod
    def _raise_cost_nonfinite(x, H, F) -> None:
        """Raise :class:`~hocbf.errors.NonFiniteInputError` naming ``H`` or ``F`` when either holds NaN or inf."""
        terms = [name for name, v in (("H", H), ("F", F)) if v is not None and not np.isfinite(v).all()]
        if terms:
            raise NonFiniteInputError(MESSAGES["cost_nonfinite"].format(what=" and ".join(terms),
                                                                        x=np.array2string(x, precision=6)))

    def _raise_not_pd(self, x, H):
        eig = float(np.linalg.eigvalsh(0.5 * (H + H.T))[0])
        raise NotPositiveDefiniteError(MESSAGES["cost_not_pd"].format(x=np.array2string(x, precision=6), eig=eig,
                                                                      tol=PIVOT_TOL))

    def _cost_at(self, x, theta, u_ref) -> tuple[np.ndarray, np.ndarray]:
        """``(H (q, q), u_free (q,))`` at one state: the weight, checked, and the cost's unconstrained minimiser.

        ``1/2 (u - u_ref)^T H (u - u_ref) + F^T u`` equals ``1/2 (u - u_free)^T H (u - u_free)`` up to a constant,
        ``u_free = u_ref - H^-1 F``, so the solvers and the relaxation are posed on ``u_free`` and ``H`` alone.
        """
        if self._cost_fn is None:
            return self._H, u_ref
        H, F = (np.asarray(v).ravel() for v in self._cost_fn(x, theta))
        H = H.reshape(self._q, self._q)
        self._raise_cost_nonfinite(x, H, F)
        H = 0.5 * (H + H.T)
        L = _cholesky(H)
        if L is None:
            self._raise_not_pd(x, H)
        return H, u_ref - np.linalg.solve(L.T, np.linalg.solve(L, F))

    def _conics(self, relax: bool):
        """The conic solvers in turn, ``conic`` first, each built on first need (for the QP or its relaxation)."""
        for name in [self._conic_name] + [n for n in CONIC_SOLVERS if n != self._conic_name]:
            if (name, relax) not in self._conic_qps:
                slacks = np.concatenate([self._w, np.full(self._r if relax else 0, self._relax_weight)])
                self._conic_qps[name, relax] = _ConicQP(self._H, slacks, self._q, self._k, self._r, name, relax)
            yield self._conic_qps[name, relax]

    def _solve_casadi(self, A, c, H, u_free) -> tuple[np.ndarray, bool]:
        """``(z, feasible)`` of the first conic solver whose answer passes the final check; infeasible when none
        does and one said so.

        A solver that stops or misjudges (a far ``u_ref`` along a weak direction of ``H``) is followed by the
        next one, so the status does not hang on one solver's tolerances.
        """
        said_infeasible, z = False, None
        for qp in self._conics(relax=False):
            z, ok = qp.solve(A, c, u_free, self._lo, self._hi, None, H)
            if not ok:
                said_infeasible = True
                continue
            z = np.concatenate([np.clip(z[: self._q], self._lo, self._hi), z[self._q:]])
            if self._checks(A, c, z)[3].all():
                return z, True
        return z, not said_infeasible                  # unverified: the final check raises on it

    def _checks(self, A, c, z) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``margins (r,), active (r,) bool, bounds (q,) int8, verified (r + k,) bool`` of ``z`` (u clipped)."""
        m, act, bnd, ver = self._checks_fn(A, c, z, self._lo, self._hi)
        return (np.asarray(m).ravel(), np.asarray(act).ravel() > 0.5, np.asarray(bnd).ravel().astype(np.int8),
                np.asarray(ver).ravel() > 0.5)

    def _relaxed(self, x, posed: _Posed):
        """The elastic relaxation (always feasible, weights capped at :data:`MAX_RELAX_RATIO`): with
        ``solver="exact"`` the compiled kernel of :meth:`_relaxed_batch` when it verifies its answer, else (and for
        ``"casadi"``) the conic solvers in turn, ``conic`` first, until one solves."""
        A, c, H, u_free = posed.A, posed.c, posed.H, posed.u_free
        if self._solver == "cvxpy":
            return self._cvx.solve_relaxed(A, c, H, u_free, np.array2string(x, precision=6))
        if self._solver == "exact":
            kernel = self._relaxed_batch(A[None], c[None], H, u_free[None])
            if kernel is not None and kernel[1][0]:
                return kernel[0][0]
        ratio, weight = self._relax_weights(A[None], np.asarray(H)[None])
        ratio, weight = ratio[0], weight[0]
        for qp in self._conics(relax=True):
            z, ok = qp.solve(A, c, u_free, self._lo, self._hi, weight, H)
            if ok:
                return z[: self._nz]
        raise SolverError(MESSAGES["solver_failed"].format(
            solver=f"the relaxation ({', '.join(CONIC_SOLVERS)})", x=np.array2string(x, precision=6),
            why=MESSAGES["relax_failed"].format(ratio=float(ratio.max()))))

    def _raise_infeasible(self, x, posed: _Posed):
        """:class:`InfeasibleQPError` with the least-violation margins (or why they are unavailable)."""
        A, c = posed.A, posed.c
        try:
            z = self._relaxed(x, posed)
        except SolverError as exc:
            text = f"unavailable ({exc})"
        else:
            margins = A[: self._r] @ np.clip(z[: self._q], self._lo, self._hi) + c[: self._r]
            text = ", ".join(f"{n}={m:.4g}" for n, m in zip(self.row_names, margins))
        raise InfeasibleQPError(MESSAGES["infeasible_qp"].format(x=np.array2string(x, precision=4), margins=text))

    def _raise_unverified(self, x, A, c, z, verified):
        q, r = self._q, self._r
        names = self.row_names + self.clf_names
        slack = np.concatenate([np.zeros(r), z[q:]])
        norms = np.abs(A).sum(axis=1) + (np.arange(r + self._k) >= r)
        viol = -(A @ z[:q] + c + slack) / np.where(norms > 0, norms, 1.0)
        bad = np.nonzero(~verified)[0]
        raise SolverError(MESSAGES["unverified"].format(
            solver=f"solver={self._solver!r}", rows=[names[i] for i in bad], x=np.array2string(x, precision=6),
            viol=", ".join(f"{names[i]}={viol[i]:.3g}" for i in bad)))

    def _result(self, x, posed: _Posed, t0) -> FilterResult:
        z, A, c, b, V = posed.z, posed.A, posed.c, posed.b, posed.V
        q, r = self._q, self._r
        status, options = Status.OPTIMAL, None
        if not posed.feasible:
            if self._mode == "raise":
                self._raise_infeasible(x, posed)
            z, solved = self._relax_point(x, posed)
            status = Status.RELAXED if self._mode == "relax" and solved else Status.INFEASIBLE
            options = self._relax if solved else None           # None: every hard row was relaxed
        outside = options is not None and options.side == "bounds"   # the bounds gave way
        if not outside:
            z = np.concatenate([np.clip(z[:q], self._lo, self._hi), z[q:]])
        margins, active, active_bounds, verified = self._checks(A, c, z)
        if status == Status.OPTIMAL and not verified.all():
            self._raise_unverified(x, A, c, z, verified)
        slack = np.maximum(-margins, 0.0) if status != Status.OPTIMAL else np.zeros(r)
        if options is not None:                                 # rows that stayed hard have no slack
            given = np.zeros(r, dtype=bool)
            given[list(options.rows)] = True
            slack[~given] = 0.0
        u = z[:q]
        beyond = np.maximum(np.maximum(u - self._hi, self._lo - u), 0.0) if outside else np.zeros(q)
        return FilterResult(u, status, active, active_bounds, margins, b, slack, V, z[q:], posed.u_free,
                            time.perf_counter() - t0, beyond)

    def _relax_point(self, x, posed: _Posed) -> tuple[np.ndarray, bool]:
        """``(z, solved)``: the relaxation's point, or the default relaxation's (``solved`` False) when the
        relaxation with options has none."""
        spec = self._relax
        if spec is None:
            return self._relaxed(x, posed), True
        if self._options_qp is None:
            self._options_qp = self._cvx if self._solver == "cvxpy" else _CvxpyQP(
                self._H, self._w, self._q, self._r, self._lo, self._hi, self._relax_weight)
        z = self._options_qp.solve_options(posed.A, posed.c, posed.H, posed.u_free, spec,
                                           lambda z: self._holds_hard(posed.A, posed.c, z),
                                           np.array2string(x, precision=6))
        return (self._relaxed(x, posed), False) if z is None else (z, True)

    def _holds_hard(self, A, c, z) -> bool:
        """The final check of what stays hard in the relaxation with options: the rows that do not give way, the
        CLF rows, the bounds (clipped to) or the bounds' slack bounds, and the rows' slack bounds."""
        spec, q = self._relax, self._q
        checked, shifted = np.ones(A.shape[0], dtype=bool), c.copy()
        if spec.side == "rows":
            z = np.concatenate([np.clip(z[:q], self._lo, self._hi), z[q:]])
            given = list(spec.rows)
            if spec.max_slack is None:
                checked[given] = False
            else:
                shifted[given] += spec.max_slack
            return bool(self._checks(A, shifted, z)[3][checked].all())
        if not self._checks(A, c, z)[3].all():
            return False
        if spec.max_slack is None:
            return True
        u, upper, lower = z[:q], np.isfinite(self._hi), np.isfinite(self._lo)
        cap_hi, cap_lo = np.zeros(q), np.zeros(q)
        cap_hi[upper], cap_lo[lower] = spec.max_slack[: upper.sum()], spec.max_slack[upper.sum():]
        above = u - (self._hi + cap_hi) <= CHECK_TOL * (np.abs(u) + np.abs(self._hi) + cap_hi)
        below = (self._lo - cap_lo) - u <= CHECK_TOL * (np.abs(u) + np.abs(self._lo) + cap_lo)
        return bool((above | ~upper).all() and (below | ~lower).all())


# --- private helpers ---------------------------------------------------------------------------
def _relaxation_kernel():
    """:mod:`hocbf.qp._general_c`, the compiled dual active-set kernel that solves the exact filter's relaxation,
    or None (the relaxation then goes to the conic solves) without torch or when the kernel cannot be built."""
    try:
        import torch

        from hocbf.qp import _general_c
    except ImportError:
        return None
    return _general_c if _general_c.available(torch.zeros(1, dtype=torch.float64)) else None


def _plain(value, size: int) -> bool:
    """Whether ``value`` can go straight into a C buffer of ``size`` entries: a float64 array of shape (size,), or a
    list or tuple of ``size`` entries (anything else, a 0-d or (1,) array that would broadcast included, is
    validated first)."""
    if type(value) is np.ndarray:
        return value.dtype is _F64 and value.shape == (size,)     # NumPy's built-in dtypes are singletons
    return type(value) in (list, tuple) and len(value) == size


_F64, _INT8, _BOOL = np.dtype(np.float64), np.dtype(np.int8), np.dtype(np.bool_)


def _values_of(names: Sequence[str]):
    """``params -> tuple`` of the values of ``names`` in order (KeyError if one is missing). Always a tuple, so a
    value that is an array cannot broadcast into a one-parameter buffer; ``itemgetter`` for two or more names."""
    if len(names) > 1:
        return operator.itemgetter(*names)
    return lambda params: tuple(params[name] for name in names)


def _new_result(fields: tuple) -> FilterResult:
    """A FilterResult from its fields in order, without the keyword handling of its constructor."""
    return tuple.__new__(FilterResult, fields)


class _Posed(NamedTuple):
    """The QP at one state as a solver met it, and its answer (``q`` controls, ``r`` hard and ``k`` relaxed rows)."""

    z: np.ndarray           # (q + k,): the solver's answer
    feasible: bool
    A: np.ndarray           # (r + k, q)
    c: np.ndarray           # (r + k,)
    b: np.ndarray           # (r,)
    V: np.ndarray           # (k,)
    H: np.ndarray           # (q, q): the weight at this state
    u_free: np.ndarray      # (q,): the cost's unconstrained minimiser, u_ref - H^-1 F


class _Relaxation(NamedTuple):
    """The relaxation options of a filter, resolved against its rows and bounds."""

    rows: tuple[int, ...]           # the hard rows that give way (relax_side="rows")
    l1: bool
    max_slack: np.ndarray | None    # (p,): one per relaxed row, or per finite bound (upper ones first)
    side: str


class _Cost(NamedTuple):
    """The filter's cost ``1/2 (u - u_ref)^T H (u - u_ref) + F^T u``."""

    H: np.ndarray | None    # (q, q) constant weight; None when it depends on the state or the parameters
    H_sx: ca.SX | None      # (q, q) symmetric part of a state-dependent weight
    F_sx: ca.SX | None      # (q, 1) linear term; None without one
    symbols: ca.SX          # (p, 1) the cost's own parameters (besides the rows')
    names: tuple[str, ...]

    @property
    def varies(self) -> bool:
        """True when the cost is not the constant ``1/2 |u - u_ref|_H^2``."""
        return self.H_sx is not None or self.F_sx is not None


def _cost_terms(H, F, cost_params, system, theta: ca.SX) -> _Cost:
    """The cost's terms, checked: shapes, no controls, only known symbols; constants evaluated once."""
    q = system.n_controls
    own, names = sym.as_symbols(cost_params, "cost_params")
    known = {theta[i].name(): theta[i] for i in range(theta.numel())}
    new = []
    for i, name in enumerate(names):
        if name in known and not ca.is_equal(known[name], own[i]):
            raise NameMismatchError(MESSAGES["cost_param_twice"].format(name=name))
        if name not in known:
            new.append(i)
    allowed = system.state_names + tuple(known) + names
    terms = {}
    for name, value in (("H", H), ("F", F)):
        if isinstance(value, ca.MX):
            raise TypeError(sym.MESSAGES["mx"].format(what=name))
        if isinstance(value, ca.SX) and ca.symvar(value):
            sym.check_no_controls(value, system.control_names, name)
            sym.check_depends_only_on(value, allowed, name, MESSAGES["cost_symbols"])
            terms[name] = _cost_shape(value, name, q)
        elif value is None or name == "H":
            terms[name] = _constant(value) if isinstance(value, ca.SX) else value
        else:                                                 # a constant linear term
            constant = np.array(ca.evalf(value)) if isinstance(value, ca.SX) else np.asarray(value, dtype=float)
            val.finite(constant.ravel(), "F")
            terms[name] = _cost_shape(ca.SX(ca.DM(constant)), name, q)
    H_sx = terms["H"] if isinstance(terms["H"], ca.SX) else None
    return _Cost(None if H_sx is not None else val.weight(terms["H"], q), H_sx, terms["F"],
                 ca.vertcat(*[own[i] for i in new]) if new else ca.SX(0, 1), tuple(names[i] for i in new))


def _constant(expr: ca.SX) -> np.ndarray:
    """The value of an SX expression free of symbols; a column or a row flat (a diagonal weight)."""
    value = np.array(ca.evalf(expr))
    return value.ravel() if min(value.shape) == 1 else value


def _cost_shape(expr: ca.SX, name: str, q: int) -> ca.SX:
    """``H`` as (q, q) (a (q,) expression is a diagonal; the symmetric part is kept) or ``F`` as (q, 1)."""
    if name == "F":
        if expr.numel() != q or not (expr.is_column() or expr.is_row()):
            raise ShapeError(MESSAGES["cost_shape"].format(name="F", expected=f"({q},)", shape=expr.shape))
        return ca.reshape(expr, q, 1)
    if expr.shape != (q, q) and expr.numel() == q and (expr.is_column() or expr.is_row()):
        expr = ca.diag(ca.reshape(expr, q, 1))
    if expr.shape != (q, q):
        raise ShapeError(MESSAGES["cost_shape"].format(name="H", expected=f"({q}, {q}) or ({q},)", shape=expr.shape))
    return 0.5 * (expr + expr.T)


def _cholesky(H: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of a symmetric ``H``, or None when a pivot fails the test of the exact solver's graph
    (each pivot above :data:`~hocbf.qp._enumerate.PIVOT_TOL` of its diagonal entry)."""
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return None
    return L if np.all(np.diag(L) ** 2 > PIVOT_TOL * np.abs(np.diag(H))) else None


def _as_rows(constraints, clf) -> ConstraintSet:
    """Every row of the filter, in the order given (``constraints``, then ``clf``), as one ConstraintSet."""
    if isinstance(constraints, ConstraintSet):
        rows, name = list(constraints.constraints), constraints.name
    elif isinstance(constraints, Row):
        rows, name = [constraints], "constraints"
    elif isinstance(constraints, Sequence) and constraints and all(isinstance(r, Row) for r in constraints):
        rows, name = list(constraints), "constraints"
    else:
        raise TypeError(MESSAGES["constraints"].format(got=type(constraints).__name__))
    extra = [] if clf is None else [clf] if isinstance(clf, Row) else clf
    if not isinstance(extra, Sequence) or not all(isinstance(c, Row) and c.slack_weight is not None for c in extra):
        raise TypeError(MESSAGES["clf"].format(got=type(clf).__name__))
    system = rows[0].system
    for c in extra:
        if c.system is not system:
            raise ValueError(MESSAGES["clf_system"].format(name=c.name, got=c.system.name, expected=system.name))
    sym.check_unique([r.name for r in rows + list(extra)], "row names (HOCBFs and CLFs)")
    return ConstraintSet(rows + list(extra), name=name)


#: C loop over a batch around a generated CasADi function (inputs with stride 0 are shared by every state)
_BATCH_LOOP = """
/* hocbf: {name} over a batch, one call */
CASADI_SYMBOL_EXPORT int {name}_batch(const casadi_real** in, const casadi_int* stride, casadi_int n,
                                      casadi_real* out, casadi_int* iw, casadi_real* w) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_int i, j;
  for (i = 0; i < n; ++i) {{
    for (j = 0; j < {n_in}; ++j) arg[j] = in[j] + i * stride[j];
    res[0] = out + i * {n_out};
    if ({name}(arg, res, iw, w, 0)) return (int) (i + 1);
  }}
  return 0;
}}
"""


class _BatchedFunction:
    """A one-output CasADi SX Function compiled with a C loop over a batch of states (one ctypes call per batch).

    Built by the package's one compiler driver (:func:`hocbf._compiled.load_library`: verified per-user cache).
    Inputs marked ``batched`` are (M, numel) arrays, one row per state; the others are shared by every state.
    """

    def __init__(self, fn: ca.Function, batched: tuple[bool, ...]):
        from hocbf._compiled import generate_source, load_library

        name = fn.name()
        source = generate_source(fn) + _BATCH_LOOP.format(name=name, sz_arg=max(fn.sz_arg(), fn.n_in()),
                                                          sz_res=max(fn.sz_res(), 1), n_in=fn.n_in(),
                                                          n_out=fn.nnz_out(0))
        lib = load_library(source, f"{name}_batch")
        self._fn, self._batched, self._width = fn, batched, fn.nnz_out(0)
        self._iw = np.zeros(max(fn.sz_iw(), 1), dtype=np.int64)
        self._w = np.zeros(max(fn.sz_w(), 1))
        self._call = getattr(lib, f"{name}_batch")
        self._call.restype = ctypes.c_int
        real_p = ctypes.POINTER(ctypes.c_double)
        self._call.argtypes = [ctypes.POINTER(real_p), ctypes.POINTER(ctypes.c_longlong), ctypes.c_longlong, real_p,
                               ctypes.POINTER(ctypes.c_longlong), real_p]
        self._real_p = real_p

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        """The output at each state, shape (M, numel of the output)."""
        M = next(a.shape[0] for a, b in zip(inputs, self._batched) if b)
        arrays = [np.ascontiguousarray(a, dtype=float) if a.size else np.zeros(1) for a in inputs]
        strides = [self._fn.nnz_in(i) if b else 0 for i, b in enumerate(self._batched)]
        out = np.empty((M, self._width))
        pointers = (self._real_p * len(arrays))(*[a.ctypes.data_as(self._real_p) for a in arrays])
        iw = self._iw.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong))
        status = self._call(pointers, (ctypes.c_longlong * len(strides))(*strides), M,
                            out.ctypes.data_as(self._real_p), iw, self._w.ctypes.data_as(self._real_p))
        if status:
            raise SolverError(MESSAGES["batch_run"].format(name=self._fn.name(), index=status - 1))
        return out


class _ConicQP:
    """A CasADi conic solve of the filter QP over ``z = (u, delta[, s])`` with the rows as linear constraints.

    The QP is solved whitened, ``z = T w`` with an identity Hessian over ``w``: ``u = L^-T w_u`` where
    ``H / h = L L^T`` (``h`` the mean of ``diag H``) and each slack (CLF ``delta``, relaxation ``s``) scaled to
    the Hessian entry 1, so neither the conditioning of ``H``, nor a small ``H``, nor a large relaxation weight
    reach the solver. Every row is divided by its own norm over ``z``, so a row of 1e-8 is not dropped by the
    solver's absolute tolerances, which then act in units of ``z``, like the final check. The bounds of ``u``
    stay simple bounds when ``L`` is diagonal and become rows (unit over ``z``) otherwise. A zero row with
    ``c < 0`` is infeasible before any solve.

    A constant ``H`` is factorised once; a state-dependent one (``H=None`` here) at every solve, its whitening an
    input of the scaled rows, the bounds always rows.
    """

    def __init__(self, H: np.ndarray | None, slacks: np.ndarray, q: int, k: int, r: int, solver: str, relax: bool):
        self._q, self._k, self._r, self._relax = q, k, r, relax
        nz = q + slacks.size
        self._slacks, self._variable = slacks, H is None
        if H is not None:
            self._whiten(H)
        self._diagonal = not self._variable and bool(np.all(self._Tu == np.diag(np.diag(self._Tu))))
        self._P, self._nz = ca.DM.eye(nz), nz
        fixed = np.zeros((r + k, nz - q))                   # slack columns: CLF deltas, then relaxation slacks
        for j in range(k):
            fixed[r + j, j] = 1.0
        if relax:
            fixed[:r, k:] = np.eye(r)
        self._fixed = fixed
        m = r + k + (0 if self._diagonal else q)
        A, c, d = ca.SX.sym("A", r + k, q), ca.SX.sym("c", r + k), ca.SX.sym("d", nz - q)
        Tu = ca.SX.sym("Tu", q, q) if self._variable else ca.DM(self._Tu)
        a, c_unit = unit_rows(ca.horzcat(A, ca.DM(fixed)), c)       # unit rows over z: residuals in z units
        a = ca.horzcat(ca.mtimes(a[:, :q], Tu), ca.mtimes(a[:, q:], ca.diag(d)))   # ... over w
        if not self._diagonal:                                      # u = Tu w_u within the bounds: q rows
            a = ca.vertcat(a, ca.horzcat(Tu, ca.DM.zeros(q, nz - q)))
        ins, names = ([A, c, d, Tu], ["A", "c", "d", "Tu"]) if self._variable else ([A, c, d], ["A", "c", "d"])
        self._scaled_rows = ca.Function("safety_filter_qp_rows", ins, [a, -c_unit], names, ["a", "lba"])
        opts = {"error_on_fail": False}
        if solver == "daqp":
            opts["daqp"] = {"primal_tol": 1e-10}            # units of z (rows are unit); default 1e-6
        elif solver == "qpoases":
            opts.update(printLevel="none", sparse=False)
        elif solver == "osqp":
            opts["osqp"] = {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True, "max_iter": 20000}
        self._solver = ca.conic("safety_filter_qp", solver, {"h": ca.Sparsity.dense(nz, nz),
                                                             "a": ca.Sparsity.dense(m, nz)}, opts)
        self._lbx, self._ubx = np.full(nz, -np.inf), np.full(nz, np.inf)
        if relax:
            self._lbx[q + k:] = 0.0
        self._lba, self._uba = np.full(m, -np.inf), np.full(m, np.inf)
        self._g = np.zeros(nz)

    def _whiten(self, H: np.ndarray) -> None:
        """``H / h = L L^T`` (``h`` the mean of ``diag H``): ``w_u = L^T u``, ``u = Tu w_u``; slack scales ``d``."""
        self._h = float(np.mean(np.diag(H)))
        L = np.linalg.cholesky(H / self._h)
        self._Lt, self._Tu = L.T, np.linalg.inv(L).T
        self._d = np.sqrt(self._h / self._slacks)                   # slack = d * w_slack

    def _bounds(self, lo, hi):
        """Bounds of ``u`` over ``w``: simple bounds (diagonal ``Tu``) or the last ``q`` rows (returned as such)."""
        if self._diagonal:
            scale = np.diag(self._Tu)
            return lo / scale, hi / scale, None
        return np.full(self._q, -np.inf), np.full(self._q, np.inf), (lo, hi)

    def solve(self, A, c, u_ref, lo, hi, slack_weight=None, H=None) -> tuple[np.ndarray, bool]:
        """``(z, feasible)`` for rows ``A u + c (+ delta) >= 0``, the objective's ``u_ref`` and the bounds.

        ``slack_weight`` (r,), relaxation only: per-row weights replacing ``relax_weight`` for this solve.
        ``H`` (q, q): the weight at this state, used when it is state-dependent (ignored for a constant one).
        """
        q, rk = self._q, self._r + self._k
        if self._variable:
            self._whiten(H)
        d = self._d
        if slack_weight is not None:
            d = d.copy()
            d[self._k:] = np.sqrt(self._h / slack_weight)
        scaled = self._scaled_rows(A, c, d, self._Tu) if self._variable else self._scaled_rows(A, c, d)
        a, lba = (np.asarray(v) for v in scaled)
        self._lba[:rk] = lba.ravel()
        if np.any(self._lba[:rk][~a[:rk].any(axis=1)] > 0):   # 0 u >= -c with c < 0: the solvers skip such rows
            return np.zeros(self._nz), False
        self._g[:q] = -(self._Lt @ u_ref)                   # = Tu^T (-H u_ref) / h, without forming H u_ref
        self._lbx[:q], self._ubx[:q], rows = self._bounds(lo, hi)
        if rows is not None:
            self._lba[rk:], self._uba[rk:] = rows
        sol = self._solver(h=self._P, g=self._g, a=a, lba=self._lba, uba=self._uba, lbx=self._lbx, ubx=self._ubx)
        ok = bool(self._solver.stats()["success"])
        w = np.asarray(sol["x"]).ravel()
        if not ok:
            return np.concatenate([self._Tu @ w[:q], d * w[q:]]), False
        lam_a = np.asarray(sol["lam_a"]).ravel()
        w = self._polish(w, lam_a, np.asarray(sol["lam_x"]).ravel(), a)
        z = np.concatenate([self._Tu @ w[:q], d * w[q:]])
        scale = np.concatenate([np.abs(self._Tu) @ np.abs(w[:q]), np.abs(z[q:])])
        return self._onto_active_rows(z, scale, A, c, lam_a[:rk] != 0), True

    def _onto_active_rows(self, z, scale, A, c, active):
        """``z`` moved onto the active rows it holds with equality: ``z - pinv(M) (M z + c_A)`` in original units.

        ``u = Tu w`` rounds relative to ``scale = |Tu| |w|``, which a coupled ``H`` makes much larger than ``|u|``:
        a homogeneous row through a small ``u`` then keeps a residue of its own size. Over the active rows that
        ``z`` holds to 1e-9 of that scale, the minimum-norm correction leaves only the rounding of
        ``|M| |z| + |c|``; it is kept where it holds those rows at least as closely.
        """
        M = np.hstack([A, self._fixed])
        residual = M @ z + c
        active = active & (np.abs(residual) <= 1e-9 * (np.abs(M) @ scale + np.abs(c)))   # held with equality
        if not active.any():
            return z
        M, residual = M[active], residual[active]
        moved = z - np.linalg.pinv(M, rcond=np.sqrt(np.finfo(float).eps)) @ residual
        better = np.isfinite(moved).all() and np.abs(M @ moved + c[active]).max() <= np.abs(residual).max()
        return moved if better else z

    def function(self, rows_fn: ca.Function, q: int, k: int, r: int) -> ca.Function:
        """MX Function ``(x, theta, u_ref, u_min, u_max) -> u``: rows, then this (whitened) conic solve."""
        n, p = rows_fn.size1_in(0), rows_fn.size1_in(1)
        x, theta = ca.MX.sym("x", n), ca.MX.sym("theta", p)
        u_ref, lo, hi = ca.MX.sym("u_ref", q), ca.MX.sym("u_min", q), ca.MX.sym("u_max", q)
        A_flat, c, _, _ = rows_fn(x, theta)
        a, lba = self._scaled_rows(ca.reshape(A_flat, q, r + k).T, c, self._d)
        g = ca.vertcat(-ca.mtimes(ca.DM(self._Lt), u_ref), ca.DM.zeros(self._nz - q))
        free = ca.DM(self._nz - q, 1)
        if self._diagonal:
            scale = ca.DM(np.diag(self._Tu))
            lbx, ubx, uba = ca.vertcat(lo / scale, free - ca.inf), ca.vertcat(hi / scale, free + ca.inf), ca.inf
        else:
            lbx, ubx = ca.DM(self._nz, 1) - ca.inf, ca.DM(self._nz, 1) + ca.inf
            lba, uba = ca.vertcat(lba, lo), ca.vertcat(ca.DM(r + k, 1) + ca.inf, hi)
        sol = self._solver(h=self._P, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        u = ca.fmin(ca.fmax(ca.mtimes(ca.DM(self._Tu), sol["x"][:q]), lo), hi)
        return ca.Function("safety_filter_conic", [x, theta, u_ref, lo, hi], [u],
                           ["x", "theta", "u_ref", "u_min", "u_max"], ["u"])

    def _polish(self, w, lam_a, lam_x, a):
        """Re-solve exactly on the solver's active set (identity Hessian); keep ``w`` if that fails.

        The KKT solve is followed by one correction from the active rows' residual at the new point itself:
        the first solve rounds relative to the gradient (huge when ``u_ref`` is), the residual only relative to
        the point. The re-solved point replaces ``w`` when it is primal feasible and either close to ``w`` or
        dual feasible (its multipliers have the signs of the solver's, to 1e-9 of the gradient): it is then the
        optimum itself (the KKT conditions of a strictly convex QP), however far the solver stopped from it.
        """
        fixed, rows = lam_x != 0, lam_a != 0
        n_fixed, m = int(fixed.sum()), int(rows.sum())
        if n_fixed + m > self._nz:
            return w
        cand = np.where(lam_x > 0, self._ubx, np.where(lam_x < 0, self._lbx, 0.0))
        target = np.where(lam_a > 0, self._uba, self._lba)[rows]
        free = ~fixed
        mult = np.zeros(m)
        if n_fixed < self._nz:
            E = a[rows][:, free]
            norm = np.sqrt(np.einsum("ij,ij->i", E, E))
            norm[norm == 0] = 1.0
            nf = self._nz - n_fixed
            K = np.zeros((nf + m, nf + m))
            K[:nf, :nf] = np.eye(nf)
            K[:nf, nf:], K[nf:, :nf] = (E / norm[:, None]).T, E / norm[:, None]
            try:
                sol = np.linalg.solve(K, np.concatenate([-self._g[free], (target - a[rows] @ cand) / norm]))
                cand[free], mult = sol[:nf], sol[nf:] / norm
                rr = (a[rows] @ cand - target) / norm
                cand[free] -= np.linalg.solve(K, np.concatenate([np.zeros(nf), rr]))[:nf]
            except np.linalg.LinAlgError:
                return w
        tol = 1e-9 * np.abs(cand)
        value, terms = a @ cand, np.abs(a) @ np.abs(cand)
        lower = value - self._lba >= -1e-9 * (terms + np.where(np.isfinite(self._lba), np.abs(self._lba), 0.0))
        upper = value - self._uba <= 1e-9 * (terms + np.where(np.isfinite(self._uba), np.abs(self._uba), 0.0))
        feasible = lower.all() and upper.all()
        feasible = feasible and (cand >= self._lbx - tol).all() and (cand <= self._ubx + tol).all()
        close = (np.abs(cand - w) <= 1e-4 * (1.0 + np.abs(w))).all()
        grad = cand + self._g + a[rows].T @ mult                   # = -lam_x on the fixed variables
        dtol = 1e-9 * (1.0 + np.abs(self._g).max(initial=0.0) + np.abs(cand).max(initial=0.0))
        dual = (mult * np.sign(lam_a[rows]) >= -dtol).all() and (-grad[fixed] * np.sign(lam_x[fixed]) >= -dtol).all()
        return cand if (feasible and (close or dual)) else w


class _CvxpyQP:
    """The filter QP as a cvxpy Parameter problem (compiled once, re-solved with new parameter values).

    The same QP, whitened so that badly scaled or conditioned models (forces in kN with ``H = 2/m^2``,
    ``cond(H) = 1e10``) stay well posed for the conic solvers: ``u = T y`` with ``T = L^-T``, ``H = L L^T``
    (bounds of ``u`` become rows of ``y`` unless ``T`` is diagonal), each CLF slack scaled by ``sqrt(w)``, and
    every row (with its relaxation slack) divided by its norm. Each solve attempt is read right
    after it runs and accepted only when it is optimal and passes the caller's check; the QP is infeasible when
    no attempt is and one of them (or, when a huge ``u_ref`` defeats every attempt, a solve with ``u_ref = 0``,
    on which feasibility does not depend) says so; otherwise :class:`~hocbf.errors.SolverError`.

    A state-dependent ``H`` (``H=None`` here) is factorised at every solve; ``T`` is then a parameter of the
    bounds' rows. :meth:`solve_options` solves the relaxation with options (:class:`_Relaxation`) as a problem of
    its own, built on first use.
    """

    def __init__(self, H, w, q, r, lo, hi, relax_weight):
        import cvxpy as cp

        self._cp, self._q, self._r, self._k = cp, q, r, len(w)
        k = self._k
        self._Tp = cp.Parameter((q, q), name="T") if H is None else None
        if H is not None:
            self._whiten(H)
        self._sw, self._relax_weight = np.sqrt(w), relax_weight
        self._A = cp.Parameter((r + k, q), name="A")       # rows of A T, normalised
        self._c = cp.Parameter(r + k, name="c")
        self._g = cp.Parameter(q, name="g")                # -L^T u_ref: linear term (keeps the problem DPP)
        self._dcoef = cp.Parameter(k, name="delta_coef") if k else None
        self._sweight = cp.Parameter(r, name="slack_weight", nonneg=True)   # relax_weight * row norm^2
        self._bounds = (lo, hi)
        self._problem = self._build(relax=False)
        self._relaxed = self._options = None

    def _build(self, relax: bool):
        cp, q, r = self._cp, self._q, self._r
        y = cp.Variable(q, name="y")
        cost = 0.5 * cp.sum_squares(y) + self._g @ y
        rows = self._A[:r] @ y + self._c[:r]
        if relax:
            sigma = cp.Variable(r, name="sigma")              # slack / row norm
            cost = cost + 0.5 * cp.sum(cp.multiply(self._sweight, cp.square(sigma)))
            rows = rows + sigma
        return self._problem_of(y, cost, [rows >= 0] + self._box(y))

    def _problem_of(self, y, cost, cons):
        """``(problem, y, e)``: the CLF rows (slack ``e``, scaled by ``sqrt(w)``) added to ``cost`` and ``cons``."""
        cp, r, k = self._cp, self._r, self._k
        e = cp.Variable(k, name="e") if k else None
        if k:
            cost = cost + 0.5 * cp.sum_squares(e)
            cons = cons + [self._A[r:] @ y + self._c[r:] + cp.multiply(self._dcoef, e) >= 0]
        return cp.Problem(cp.Minimize(cost), cons), y, e

    def _box(self, y) -> list:
        """``u_min <= T y <= u_max`` on the finite bounds."""
        lo, hi, cons = *self._bounds, []
        for j in range(self._q):
            if self._Tp is not None:
                u_j = self._Tp[j, :] @ y
            else:
                u_j = self._T[j, j] * y[j] if np.count_nonzero(self._T[j]) == 1 else self._T[j] @ y
            if np.isfinite(lo[j]):
                cons.append(u_j >= lo[j])
            if np.isfinite(hi[j]):
                cons.append(u_j <= hi[j])
        return cons

    def _build_options(self, spec: _Relaxation):
        """The relaxation with options: the rows that give way (of ``A``, or the bounds as rows ``-u + u_max >= 0``,
        ``u - u_min >= 0``) get a slack ``sigma >= 0`` in units of their normalised row, penalised linearly (L1) or
        quadratically (L2) with per-row weights, capped by ``max_slack`` when it is given; the others stay hard."""
        cp, q = self._cp, self._q
        y = cp.Variable(q, name="y")
        cost = 0.5 * cp.sum_squares(y) + self._g @ y
        if spec.side == "rows":
            hard = [i for i in range(self._r) if i not in spec.rows]
            given = list(spec.rows)
            relaxed, cons = (self._A[given, :], self._c[given]), self._box(y)
            p = len(given)
        else:
            hard, p = list(range(self._r)), int(np.isfinite(self._bounds[0]).sum() + np.isfinite(self._bounds[1]).sum())
            self._Ab, self._cb = cp.Parameter((p, q), name="A_bounds"), cp.Parameter(p, name="c_bounds")
            relaxed, cons = (self._Ab, self._cb), []
        if hard:
            cons.append(self._A[hard, :] @ y + self._c[hard] >= 0)
        sigma = cp.Variable(p, name="sigma", nonneg=True)
        self._oweight = cp.Parameter(p, name="option_weight", nonneg=True)
        cons.append(relaxed[0] @ y + relaxed[1] + sigma >= 0)
        if spec.max_slack is not None:
            self._ocap = cp.Parameter(p, name="option_cap", nonneg=True)
            cons.append(sigma <= self._ocap)
        penalty = self._oweight @ sigma if spec.l1 else 0.5 * cp.sum(cp.multiply(self._oweight, cp.square(sigma)))
        return self._problem_of(y, cost + penalty, cons)

    def _whiten(self, H) -> None:
        L = np.linalg.cholesky(H)
        self._Lt, self._T = L.T, np.linalg.inv(L).T           # y = L^T u, u = T y
        if self._Tp is not None:
            self._Tp.value = self._T

    def _set(self, A, c, H, u_ref, relaxed) -> np.ndarray:
        """Set the rows (``A T``, each normalised; the ``relaxed`` ones over ``(y, slack)``), ``g`` and the CLF
        coefficients for one solve; return the row norms (r + k,)."""
        r = self._r
        if self._Tp is not None:
            self._whiten(H)
        As = A @ self._T
        norms = np.linalg.norm(As, axis=1)
        if self._k:
            norms[r:] = np.hypot(norms[r:], 1.0 / self._sw)
        norms[:r] = np.where(relaxed, np.hypot(norms[:r], 1.0), norms[:r])
        norms = np.where(norms > 0, norms, np.where(c != 0, np.abs(c), 1.0))     # a zero row: only sign(c)
        self._A.value, self._c.value = As / norms[:, None], c / norms
        self._g.value = -(self._Lt @ u_ref)                 # = T^T (-H u_ref), without forming H u_ref
        if self._k:
            self._dcoef.value = 1.0 / (self._sw * norms[r:])
        return norms

    def _slack_weights(self, norms: np.ndarray, l1: bool) -> np.ndarray:
        """Weights of the normalised slacks ``sigma = s / norm``: ``relax_weight norm`` (L1) or ``relax_weight
        norm^2`` (L2), capped at :data:`MAX_RELAX_RATIO` (``H`` is the identity here)."""
        if l1:
            return self._relax_weight * norms
        return np.minimum(self._relax_weight * norms**2, MAX_RELAX_RATIO)

    def _run(self, built, verify, where: str):
        """``z`` of the attempts in turn, or None when infeasible (only with ``verify``)."""
        problem, y, e = built
        tried, infeasible = [], False
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)     # "solution may be inaccurate": checked below
            for solver, options in _CVXPY_ATTEMPTS:
                try:
                    problem.solve(solver=solver, **options)
                except self._cp.error.SolverError as exc:
                    tried.append(f"{solver}: {exc}")
                    continue
                status = problem.status
                if status in ("optimal", "optimal_inaccurate") and y.value is not None:
                    z = np.concatenate([self._T @ y.value] + ([e.value / self._sw] if self._k else []))
                    if verify is None or verify(z):
                        return z
                    status += ", failing the final check"
                infeasible |= status in ("infeasible", "infeasible_inaccurate") and verify is not None
                tried.append(f"{solver}: {status}")      # an infeasible verdict too: OSQP's can be false
            if verify is not None and not infeasible:
                infeasible = self._infeasible(problem)
        if infeasible:
            return None
        raise SolverError(MESSAGES["solver_failed"].format(solver="cvxpy", x=where, why="; ".join(tried)))

    def _infeasible(self, problem) -> bool:
        """Feasibility does not depend on ``u_ref``: decide it with ``u_ref = 0`` when a huge one defeats the solves."""
        g = self._g.value
        self._g.value = np.zeros(self._q)
        try:
            problem.solve(solver="CLARABEL")
        except self._cp.error.SolverError:
            return False
        finally:
            self._g.value = g
        return problem.status in ("infeasible", "infeasible_inaccurate")

    def solve(self, A, c, H, u_ref, verify, where: str) -> tuple[np.ndarray, bool]:
        """``(z, feasible)``; ``verify(z)`` is the final check an optimal answer must pass; ``H`` the weight at this
        state (used when it is state-dependent)."""
        self._set(A, c, H, u_ref, np.zeros(self._r, dtype=bool))
        z = self._run(self._problem, verify, where)
        if z is None:
            return np.zeros(self._q + self._k), False
        return z, True

    def solve_relaxed(self, A, c, H, u_ref, where: str) -> np.ndarray:
        """The relaxation, weights capped at :data:`MAX_RELAX_RATIO` (see ``SafetyFilter``'s ``relax_weight``)."""
        if self._relaxed is None:
            self._relaxed = self._build(relax=True)
        norms = self._set(A, c, H, u_ref, np.ones(self._r, dtype=bool))
        self._sweight.value = self._slack_weights(norms[: self._r], l1=False)
        return self._run(self._relaxed, None, where)

    def solve_options(self, A, c, H, u_ref, spec: _Relaxation, verify, where: str) -> np.ndarray | None:
        """The relaxation with options: ``z``, or None when it has no point; ``verify(z)`` checks what stays hard."""
        if self._options is None:
            self._options = self._build_options(spec)
        relaxed = np.zeros(self._r, dtype=bool)
        if spec.side == "rows":
            relaxed[list(spec.rows)] = True
            norms = self._set(A, c, H, u_ref, relaxed)[list(spec.rows)]
        else:                                               # the bounds as rows -u + u_max >= 0, u - u_min >= 0
            self._set(A, c, H, u_ref, relaxed)
            lo, hi = self._bounds
            upper, lower = np.isfinite(hi), np.isfinite(lo)
            Ab = np.vstack([-self._T[upper], self._T[lower]])
            cb = np.concatenate([hi[upper], -lo[lower]])
            norms = np.hypot(np.linalg.norm(Ab, axis=1), 1.0)
            self._Ab.value, self._cb.value = Ab / norms[:, None], cb / norms
        self._oweight.value = self._slack_weights(norms, spec.l1)
        if spec.max_slack is not None:
            self._ocap.value = spec.max_slack / norms
        return self._run(self._options, verify, where)
