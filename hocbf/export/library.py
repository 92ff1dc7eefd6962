"""A :class:`~hocbf.SafetyFilter` written as a standalone C99 library: ``<prefix>.c``, ``<prefix>.h``, a Makefile.

The exact QP is CasADi's code generation of :attr:`SafetyFilter.function <hocbf.SafetyFilter.function>` (the
rows, the active-set enumeration and the final check, as one branch-free function); around it the library
carries the filter's own status logic in plain C: the finiteness and run-time penalty checks of
:meth:`~hocbf.SafetyFilter.filter`, and for ``infeasible="flag"`` / ``"relax"`` the elastic relaxation, solved
exactly by enumerating its candidate active sets. Everything is sized at generation: the
library allocates nothing, keeps no global state and needs only libm.

Generation is deterministic: the same filter and prefix give byte-identical files (floating-point constants are
written as C99 hexadecimal literals, exactly). Nothing is generated or compiled at import.

Example
-------
>>> from hocbf.export import export_c                                   # doctest: +SKIP
>>> lib = export_c(safe, "out/acc_filter", prefix="acc")                # doctest: +SKIP
>>> sorted(lib.files)                                                   # doctest: +SKIP
['Makefile', 'acc.c', 'acc.h', 'acc_harness.c']
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf.errors import ExportError
from hocbf.filter import CHECK_TOL, MAX_RELAX_RATIO, SafetyFilter
from hocbf.qp.status import Status

__all__ = ["export_c", "ExportedFilter", "STATUSES", "MAX_RELAX_CANDIDATES", "MESSAGES"]

#: Status codes of the generated ``<prefix>_step`` (``<PREFIX>_<NAME>`` in its header). The first four are the
#: codes of :class:`hocbf.qp.Status`; the negative ones stand for the exceptions of
#: :meth:`hocbf.SafetyFilter.filter` (``PenaltyError``, ``SolverError``) and for a C caller's NULL pointer.
#: ``"infeasible"`` comes with the relaxed control in ``infeasible="flag"`` mode and with no control (NaN, the
#: ``InfeasibleQPError`` of the Python filter) in ``infeasible="raise"`` mode; ``"nonfinite"`` stands for both
#: ``NonFiniteInputError`` cases (NaN or inf in an input, or a row undefined at a finite input).
STATUSES = {
    "optimal": int(Status.OPTIMAL),
    "infeasible": int(Status.INFEASIBLE),
    "relaxed": int(Status.RELAXED),
    "nonfinite": int(Status.NONFINITE),
    "penalty": -1,
    "solver": -2,
    "argument": -3,
}
MAX_RELAX_CANDIDATES = 10000  #: most partitions the exported relaxation may enumerate
_PREFIX = re.compile(r"[a-z][a-z0-9_]{0,39}")
_PLACEHOLDER = re.compile(r"@([A-Z_]+)@")
_SAFE_TEXT = re.compile(r"[^A-Za-z0-9_.,:+\- ()\[\]=<>']")
_INPUTS = ["x", "theta", "u_ref", "u_min", "u_max"]
_OUTPUTS = ["u", "feasible", "packed"]
_PACKED = ("finite", "found", "margins", "b", "V", "A", "c")

MESSAGES = {
    "filter": "safety_filter must be a hocbf.SafetyFilter, got {got}",
    "solver": (
        "export_c needs a SafetyFilter with solver='exact' (its branch-free Function is what becomes C), got "
        "solver={got!r}: build the filter with solver='exact'"
    ),
    "prefix": (
        "prefix names every C symbol of the library: 1 to 40 lowercase letters, digits and underscores starting "
        "with a letter, not starting with 'casadi'; got {got!r}"
    ),
    "directory": "directory {path} exists and is not a directory; pass the path of a directory to write into",
    "write": "writing {path} failed ({detail})",
    "function": (
        "SafetyFilter.function is not the exact filter's SX Function (x, theta, u_ref, u_min, u_max) -> (u, "
        "feasible, packed) ({detail}); hocbf.export and hocbf.filter are out of step"
    ),
    "layout": (
        "the packed output of SafetyFilter.function has no readable layout ({detail}); hocbf.export and "
        "hocbf.filter are out of step"
    ),
    "cost": (
        "export_c writes the default cost 1/2 (u - u_ref)^T H (u - u_ref) with a constant H (its relaxation and its "
        "statuses are written for it); this filter's cost has {what}: export a filter with the default cost, or "
        "generate the exact QP alone with SafetyFilter.function.generate() (no statuses, no relaxation)"
    ),
    "vector_params": (
        "export_c writes one double per parameter (N_PARAMS, PARAM_NAMES); this filter has vector or matrix "
        "parameters {names}: declare their entries as scalar parameters to export it"
    ),
    "relaxation": (
        "export_c writes the default relaxation of infeasible QPs (every row, L2 penalty, bounds hard); this filter "
        "relaxes with options {options}: export it with infeasible='raise', or without the relaxation options"
    ),
    "relax_size": (
        "the exported relaxation of infeasible QPs would solve {count} candidates (2^{rows} sets of violated "
        "rows times the bound sides of {q} controls); the limit is {limit}: export a filter built with "
        "infeasible='raise', or with fewer rows"
    ),
}


class ExportedFilter(NamedTuple):
    """The C library of one filter, as returned by :func:`export_c`.

    Attributes
    ----------
    prefix : str
        Prefix of every C symbol (``<prefix>_step``) and macro (``<PREFIX>_OPTIMAL``) of the library.
    files : dict of str to str
        File name -> text: ``<prefix>.c``, ``<prefix>.h``, ``<prefix>_harness.c`` (the batch driver of
        :func:`hocbf.export.run_c`, POSIX) and ``Makefile``.
    paths : tuple of pathlib.Path
        The files written (empty when :func:`export_c` got no directory).
    infeasible : str
        The filter's ``infeasible`` mode, compiled into the library.
    state_names, control_names, param_names, row_names : tuple of str
        Order of ``x``, ``u_ref`` / ``u``, ``params`` and ``margins``.
    relax_candidates : int
        Candidates the exported relaxation solves per infeasible call (0 in ``infeasible="raise"`` mode).
    stack_bytes : int
        Bytes of the fixed work arrays one call keeps on the stack.
    """

    prefix: str
    files: dict[str, str]
    paths: tuple[Path, ...]
    infeasible: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    param_names: tuple[str, ...]
    row_names: tuple[str, ...]
    relax_candidates: int
    stack_bytes: int

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    @property
    def n_rows(self) -> int:
        return len(self.row_names)


def export_c(safety_filter: SafetyFilter, directory: str | os.PathLike | None = None,
             prefix: str = "hocbf_filter") -> ExportedFilter:
    """Write ``safety_filter`` as a standalone C99 library (``.c``/``.h`` pair, Makefile, batch harness).

    Parameters
    ----------
    safety_filter : SafetyFilter
        A filter with ``solver="exact"``; its bounds, ``H``, CLFs, relaxation weight and ``infeasible`` mode are
        compiled in.
    directory : path, optional
        Where to write the files (created if missing; each file replaced atomically, never written through a
        symbolic link). Default: write nothing, return the texts.
    prefix : str
        Prefix of every C symbol, so that several exported filters link into one program: 1 to 40 lowercase
        letters, digits and underscores, starting with a letter.

    Returns
    -------
    ExportedFilter
        The file texts, the paths written and the sizes of the C interface.

    Raises
    ------
    TypeError
        If ``safety_filter`` is not a :class:`~hocbf.SafetyFilter`.
    ValueError
        If the solver is not ``"exact"``, the cost is not the default ``1/2 (u - u_ref)^T H (u - u_ref)`` with a
        constant ``H``, the filter relaxes infeasible QPs with options (``relax_rows``, ``max_slack``,
        ``relax_penalty``, ``relax_side``), the prefix is not a valid one, ``directory`` is a file, or the
        relaxation would solve more than :data:`MAX_RELAX_CANDIDATES` candidates.
    ExportError
        If the filter's Function does not have the documented form, or a file cannot be written.

    Notes
    -----
    ``<prefix>_step(x, u_ref, params, u, &status, margins)`` returns 0 when ``u`` holds a control (statuses
    ``optimal``, ``relaxed``, ``infeasible`` in ``"flag"`` mode) and 1 otherwise, with ``u`` and ``margins``
    NaN: the library never returns an unchecked control or ``u_ref`` in place of one. Status codes:
    :data:`STATUSES`.
    """
    if not isinstance(safety_filter, SafetyFilter):
        raise TypeError(MESSAGES["filter"].format(got=type(safety_filter).__name__))
    if safety_filter.solver != "exact":
        raise ValueError(MESSAGES["solver"].format(got=safety_filter.solver))
    terms = [what for what, present in (("a state-dependent H(x, theta)", not isinstance(safety_filter.H, np.ndarray)),
                                        ("a linear term F", safety_filter.F is not None)) if present]
    if terms:
        raise ValueError(MESSAGES["cost"].format(what=" and ".join(terms)))
    if safety_filter.infeasible != "raise" and safety_filter.relaxation is not None:
        raise ValueError(MESSAGES["relaxation"].format(options=safety_filter.relaxation))
    shaped = [n for n, shape in zip(safety_filter.param_names, safety_filter.param_shapes) if shape != ()]
    if shaped:
        raise ValueError(MESSAGES["vector_params"].format(names=shaped))
    if not isinstance(prefix, str) or not _PREFIX.fullmatch(prefix) or prefix.startswith("casadi"):
        raise ValueError(MESSAGES["prefix"].format(got=prefix))
    target = None if directory is None else Path(directory)
    if target is not None and target.exists() and not target.is_dir():
        raise ValueError(MESSAGES["directory"].format(path=target))
    exported = _generate(safety_filter, prefix)
    if target is None:
        return exported
    return exported._replace(paths=tuple(_write(target, name, text) for name, text in exported.files.items()))


# --- generation --------------------------------------------------------------------------------------------------
def _generate(sf: SafetyFilter, prefix: str) -> ExportedFilter:
    fn = _exact_function(sf, prefix)
    system = sf.constraints.system
    q, r, k = system.n_controls, len(sf.row_names), len(sf.clfs)
    layout = _packed_layout(sf, fn, q, r, k)
    positive = _positive_indices(sf)
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": False, "with_export": False})
    gen.add(fn)
    sizes = {"SZ_ARG": fn.sz_arg(), "SZ_RES": fn.sz_res(), "SZ_IW": max(fn.sz_iw(), 1), "SZ_W": max(fn.sz_w(), 1)}
    values = {
        "PREFIX": prefix, "UPPER": prefix.upper(), "GUARD": f"{prefix.upper()}_H",
        "TITLE": _comment(sf.constraints.name),
        "N_STATES": str(system.n_states), "N_CONTROLS": str(q), "N_PARAMS": str(len(sf.param_names)),
        "N_ROWS": str(r), "N_CLFS": str(k),
        "STATE_NAMES": _names(system.state_names), "CONTROL_NAMES": _names(system.control_names),
        "PARAM_NAMES": _names(sf.param_names), "ROW_NAMES": _names(sf.row_names),
        "N_POSITIVE": str(len(positive)), "POSITIVE_LEN": str(max(len(positive), 1)),
        "POSITIVE": _ints(positive or [0]), "POSITIVE_NAMES": _names([sf.param_names[i] for i in positive]),
        "U_MIN": _doubles(sf.u_min), "U_MAX": _doubles(sf.u_max),
        "PACKED_SIZE": str(fn.numel_out(2)), "CASADI_CODE": gen.dump().rstrip("\n"),
        **{f"I_{name.upper()}": str(start) for name, start in layout.items()},
        **{key: str(value) for key, value in sizes.items()},
    }
    # step(): arg, res, iw, w, u_qp, feasible, packed; CasADi's own scalars (as many as w)
    stack = 8 * (sizes["SZ_ARG"] + sizes["SZ_RES"] + sizes["SZ_IW"] + 2 * sizes["SZ_W"] + q + 1 + fn.numel_out(2))
    if sf.infeasible == "raise":
        n_candidates = 0
        values.update(RELAXATION="", RELAXATION_NOTE="",
                      ON_INFEASIBLE=f"return refuse({prefix.upper()}_INFEASIBLE, u, status, margins);",
                      INFEASIBLE_MODE="infeasible=\"raise\": status INFEASIBLE and no control (the Python filter\n"
                                      " * raises InfeasibleQPError).")
    else:
        relax, n_candidates, relax_stack = _relaxation(sf, q, r, k)
        values.update(relax)
        values["RELAXATION_NOTE"] = " and the elastic relaxation of infeasible QPs"
        code = "RELAXED" if sf.infeasible == "relax" else "INFEASIBLE"
        values["ON_INFEASIBLE"] = f"return relax(packed, u_ref, {prefix.upper()}_{code}, u, status, margins);"
        values["INFEASIBLE_MODE"] = (
            f"infeasible=\"{sf.infeasible}\": status {code} with the control of the elastic relaxation\n"
            " * (bounds hard, row violations weighted as in hocbf.SafetyFilter).")
        values["RELAXATION"] = _render("relaxation.c.in", values)
        stack += relax_stack
    values["STACK_BYTES"] = str(stack)
    files = {
        f"{prefix}.h": _render("filter.h.in", values),
        f"{prefix}.c": _render("filter.c.in", values),
        f"{prefix}_harness.c": _render("harness.c.in", values),
        "Makefile": _render("Makefile.in", values),
    }
    return ExportedFilter(prefix, files, (), sf.infeasible, tuple(system.state_names), tuple(system.control_names),
                          tuple(sf.param_names), tuple(sf.row_names), n_candidates, stack)


def _exact_function(sf: SafetyFilter, prefix: str) -> ca.Function:
    """The filter's Function, renamed ``<prefix>_qp`` (the same SX algorithm, replayed)."""
    fn = sf.function
    if not fn.is_a("SXFunction"):
        raise ExportError(MESSAGES["function"].format(detail=f"a {fn.class_name()}"))
    if fn.name_in() != _INPUTS or fn.name_out() != _OUTPUTS:
        raise ExportError(MESSAGES["function"].format(detail=f"inputs {fn.name_in()}, outputs {fn.name_out()}"))
    args = fn.sx_in()
    return ca.Function(f"{prefix}_qp", args, fn.call(args), _INPUTS, _OUTPUTS)


def _packed_layout(sf: SafetyFilter, fn: ca.Function, q: int, r: int, k: int) -> dict[str, int]:
    """Start of each part of the packed output the status logic reads, checked against its expected size.

    ``SafetyFilter`` does not document this layout yet; it is read from the slices the filter itself uses.
    """
    slices = getattr(sf, "_slices", None)
    if not isinstance(slices, dict):
        raise ExportError(MESSAGES["layout"].format(detail="SafetyFilter._slices is missing"))
    sizes = {"finite": 1, "found": 1, "margins": r, "b": r, "V": k, "A": (r + k) * q, "c": r + k}
    layout = {}
    for name in _PACKED:
        part = slices.get(name)
        if not isinstance(part, slice) or part.stop - part.start != sizes[name] or part.stop > fn.numel_out(2):
            raise ExportError(MESSAGES["layout"].format(detail=f"part {name!r} is {part}, expected {sizes[name]} "
                                                               f"entries within {fn.numel_out(2)}"))
        layout[name] = part.start
    return layout


def _positive_indices(sf: SafetyFilter) -> list[int]:
    """Indices into ``params`` of the run-time penalties and CLF rates, which must be ``> 0``."""
    names = dict(sf.constraints.positive_params)
    for clf in sf.clfs:
        names.update(clf.positive_params)
    return sorted(sf.param_names.index(n) for n in names if n in sf.param_names)


def _relaxation(sf: SafetyFilter, q: int, r: int, k: int) -> tuple[dict[str, str], int, int]:
    """Template values of the relaxation, its number of candidates (partitions) and its stack bytes."""
    sides = math.prod(1 + int(np.isfinite(lo)) + int(np.isfinite(hi)) for lo, hi in zip(sf.u_min, sf.u_max))
    count = 2 ** (r + k) * sides
    if count > MAX_RELAX_CANDIDATES:
        raise ValueError(MESSAGES["relax_size"].format(count=count, rows=r + k, q=q, limit=MAX_RELAX_CANDIDATES))
    H = sf.H
    values = {
        "N_SIDES": str(3**q), "RELAX_WEIGHT": _double(_relax_weight(sf)),
        "LAMBDA_MIN": _double(np.linalg.eigvalsh(H)[0]), "MAX_RATIO": _double(MAX_RELAX_RATIO),
        "CHECK_TOL": _double(CHECK_TOL), "H": _matrix(H), "CHOL_T": _matrix(np.linalg.cholesky(H).T),
        "CLF_LEN": str(max(k, 1)), "CLF_WEIGHT": _doubles([clf.slack_weight for clf in sf.clfs] or [0.0]),
    }
    rows = q + r + k
    # relax(): rho, best_u, m, v; candidate(): M, M0, t, t0, dx, x; least_squares(): col; kkt_point(): grad, terms
    stack = 8 * ((r + k) + 2 * q + r + 2 * rows * q + 2 * rows + 2 * q + rows + 2 * q) + 4 * 3 * q
    return values, count, stack


def _relax_weight(sf: SafetyFilter) -> float:
    """The filter's relaxation weight (``SafetyFilter`` keeps it without a public property yet)."""
    return float(sf._relax_weight)


# --- text ----------------------------------------------------------------------------------------------------------
def _render(template: str, values: dict[str, str]) -> str:
    text = resources.files("hocbf.export").joinpath("templates", template).read_text(encoding="utf-8")
    return _PLACEHOLDER.sub(lambda match: values[match.group(1)], text)


def _double(value: float) -> str:
    """An exact C99 literal: hexadecimal, or ``INFINITY``."""
    value = float(value)
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return value.hex()


def _doubles(values) -> str:
    return ", ".join(_double(v) for v in values)


def _matrix(M: np.ndarray) -> str:
    return ", ".join("{" + _doubles(row) + "}" for row in M)


def _ints(values) -> str:
    return ", ".join(str(int(v)) for v in values)


def _comment(text: str) -> str:
    """``text`` safe inside a C comment, a C string and a Makefile comment."""
    return _SAFE_TEXT.sub("?", str(text))


def _names(names) -> str:
    return "(" + ", ".join(_comment(n) for n in names) + ")" if names else "(none)"


def _write(directory: Path, name: str, text: str) -> Path:
    """Write ``directory/name`` through a temporary file and an atomic rename (a link there is replaced)."""
    path = directory / name
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", dir=directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError as exc:
        raise ExportError(MESSAGES["write"].format(path=path, detail=exc)) from exc
    return path
