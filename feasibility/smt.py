"""SMT-LIB 2 export of region claims, and an independent cross-check of certificates with z3.

:func:`smtlib_query` writes the **negation** of a claim over a box as an SMT-LIB 2 script (logic ``QF_NRA`` plus
``ite``): it is satisfiable exactly when the claim fails somewhere in the box. The rows' CasADi graph is written
instruction by instruction, every floating-point constant as its exact rational value, so the script states the
claim about the same real-valued functions the interval proofs are about (the rounding of a floating-point
evaluation is not part of either). Only polynomial operations (and ``fabs``, ``fmin``, ``fmax``, ``sign`` as
``ite``; division by constants) have such a form; anything else raises :class:`~hocbf.errors.NotPolynomialError`.

* ``"feasible"``: some ``z`` of the box inside every ``C_i`` (scope ``"safe"``) and multipliers ``y >= 0``,
  ``sum y = 1`` with ``sum_j max(Y_j u_min_j, Y_j u_max_j) + y^T c(z) < 0`` (``Y = y^T A(z)``): by LP duality no
  control of the box satisfies every row there;
* ``"initial"``: some ``z`` with a ``psi_i(z) < 0``;
* ``"regular"``: some ``z`` inside a row's ``C`` where every entry of its ``A`` is 0 and ``c <= 0``.

:func:`cross_check` asks z3 (``pip install "hocbf[verify]"``) about the leaves of a :class:`Certificate`:
certified leaves must be ``unsat``, refuted leaves ``sat``; z3's ``unknown`` (timeout) is counted, not judged.
"""

from __future__ import annotations

from fractions import Fraction

import casadi as ca
import numpy as np

from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import as_box
from hocbf._extras import require
from hocbf.errors import NotPolynomialError

__all__ = ["smtlib_query", "z3_check", "cross_check", "SMT_CLAIMS", "MESSAGES"]

#: claims with an SMT-LIB form
SMT_CLAIMS = ("feasible", "initial", "regular")

MESSAGES = {
    "claim": "claim must be one of {choices} (the claims with an SMT-LIB form), got {got!r}",
    "operation": ("{name!r} uses the CasADi operation {op}, which has no exact SMT-LIB (QF_NRA) form; the SMT "
                  "cross-check covers polynomial rows only"),
    "divisor": "{name!r} divides by a non-constant expression, which has no exact QF_NRA form",
    "power": "{name!r} raises to the power {p}, which is not a non-negative integer",
    "box": "lo and hi must be vectors of the {n} coordinates {names}, lo <= hi, got shapes {lo} and {hi}",
}

_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*"}


def _real(x: float) -> str:
    """The exact rational value of a float in SMT-LIB syntax."""
    if not np.isfinite(x):
        raise NotPolynomialError(f"constant {x} has no SMT-LIB form")
    f = Fraction(float(x))
    num = f"{abs(f.numerator)}.0" if f.denominator == 1 else f"(/ {abs(f.numerator)}.0 {f.denominator}.0)"
    return f"(- {num})" if f < 0 else num


def _expressions(fn: ca.Function, names: list[str]) -> tuple[list[str], list[list[str]]]:
    """``define-fun`` lines of every instruction of ``fn`` (one input ``z``) and the terms of each output's entries."""
    defs, work, consts = [], {}, {}
    outs = [["0.0"] * fn.sparsity_out(i).numel() for i in range(fn.n_out())]
    nz = [np.asarray(fn.sparsity_out(i).find(), dtype=int) for i in range(fn.n_out())]
    name = fn.name()
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins, res = fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_INPUT:
            work[res[0]] = names[ins[1]]
            consts.pop(res[0], None)
            continue
        if op == ca.OP_OUTPUT:
            outs[res[0]][nz[res[0]][res[1]]] = work[ins[0]]
            continue
        if op == ca.OP_CONST:
            value = float(fn.instruction_constant(k))
            work[res[0]] = _real(value)
            consts[res[0]] = value
            continue
        a = work[ins[0]]
        b = work[ins[1]] if len(ins) > 1 and ins[1] >= 0 else None
        if op in _BINARY:
            term = f"({_BINARY[op]} {a} {b})"
        elif op == ca.OP_NEG:
            term = f"(- {a})"
        elif op == ca.OP_TWICE:
            term = f"(* 2.0 {a})"
        elif op == ca.OP_SQ:
            term = f"(* {a} {a})"
        elif op == ca.OP_ASSIGN:
            term = a
        elif op == ca.OP_DIV:
            if ins[1] not in consts or consts[ins[1]] == 0:
                raise NotPolynomialError(MESSAGES["divisor"].format(name=name))
            term = f"(/ {a} {b})"
        elif op == ca.OP_INV:
            if ins[0] not in consts or consts[ins[0]] == 0:
                raise NotPolynomialError(MESSAGES["divisor"].format(name=name))
            term = f"(/ 1.0 {a})"
        elif op in (ca.OP_CONSTPOW, ca.OP_POW):
            p = consts.get(ins[1])
            if p is None or p < 0 or p != int(p):
                raise NotPolynomialError(MESSAGES["power"].format(name=name, p=p))
            term = "1.0" if p == 0 else "(* " + " ".join([a] * int(p)) + ")" if p > 1 else a
        elif op == ca.OP_FABS:
            term = f"(ite (>= {a} 0.0) {a} (- {a}))"
        elif op == ca.OP_FMIN:
            term = f"(ite (<= {a} {b}) {a} {b})"
        elif op == ca.OP_FMAX:
            term = f"(ite (>= {a} {b}) {a} {b})"
        elif op == ca.OP_SIGN:
            term = f"(ite (> {a} 0.0) 1.0 (ite (< {a} 0.0) (- 1.0) 0.0))"
        else:
            raise NotPolynomialError(MESSAGES["operation"].format(name=name, op=_OP_NAMES.get(op, op)))
        defs.append(f"(define-fun t{k} () Real {term})")
        work[res[0]] = f"t{k}"
        consts.pop(res[0], None)
    return defs, outs


def smtlib_query(constraints, claim: str, lo, hi, box=None, scope: str = "safe") -> str:
    """An SMT-LIB 2 script that is satisfiable exactly when ``claim`` fails somewhere in the box ``[lo, hi]``.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
        Rows with polynomial ``A``, ``c`` and ``psi``.
    claim : {"feasible", "initial", "regular"}
        See the module docstring.
    lo, hi : array_like, shape (n + k,)
        The box of ``z = (x, theta)`` (states then parameters, in the rows' order).
    box : ControlBox or (u_min, u_max), optional
        The control box (needed for ``"feasible"``).
    scope : {"safe", "all"}
        For ``"feasible"``: inside every ``C_i`` only, or everywhere.

    Returns
    -------
    str
        The script: declarations, the box, the negated claim, ``(check-sat)``.

    Raises
    ------
    NotPolynomialError
        The rows use an operation with no exact QF_NRA form (the message names it).
    """
    if claim not in SMT_CLAIMS:
        raise ValueError(MESSAGES["claim"].format(choices=SMT_CLAIMS, got=claim))
    cs = as_constraint_set(constraints, "constraints")
    rows = CompiledRows(cs)
    coords = [f"z{i}" for i in range(rows.z.shape[0])]
    lo, hi = np.asarray(lo, dtype=float).reshape(-1), np.asarray(hi, dtype=float).reshape(-1)
    if lo.size != len(coords) or hi.size != len(coords) or np.any(lo > hi):
        raise ValueError(MESSAGES["box"].format(n=len(coords), names=list(rows.names), lo=lo.shape, hi=hi.shape))
    lines = ["(set-logic QF_NRA)", *(f"; {c} = {n}" for c, n in zip(coords, rows.names))]
    for c, a, b in zip(coords, lo, hi):
        lines.append(f"(declare-const {c} Real)")
        bound = f"(= {c} {_real(a)})" if a == b else f"(and (<= {_real(a)} {c}) (<= {c} {_real(b)}))"
        lines.append(f"(assert {bound})")
    defs, (A, c, psi) = _expressions(rows.rows_function, coords)
    lines += defs
    R, q = rows.n_rows, rows.n_controls
    A = [A[r * q:(r + 1) * q] for r in range(R)]              # row-major flat -> per row
    if claim == "feasible":
        box = as_box(box, names=cs.system.control_names, n_controls=q)
        ys = [f"y{r}" for r in range(R)]
        lines += [f"(declare-const {y} Real)" for y in ys]
        lines += [f"(assert (>= {y} 0.0))" for y in ys]
        lines.append(f"(assert (= (+ {' '.join(ys)} 0.0) 1.0))")
        if scope == "safe":
            lines += [f"(assert (>= {p} 0.0))" for p in psi]
        support = []
        for j in range(q):
            Y = f"(+ {' '.join(f'(* {ys[r]} {A[r][j]})' for r in range(R))} 0.0)"
            lo_j, hi_j = _real(box.u_min[j]), _real(box.u_max[j])
            support.append(f"(ite (>= (* {Y} {hi_j}) (* {Y} {lo_j})) (* {Y} {hi_j}) (* {Y} {lo_j}))")
        yc = " ".join(f"(* {ys[r]} {c[r]})" for r in range(R))
        lines.append(f"(assert (< (+ {' '.join(support)} {yc} 0.0) 0.0))")
    elif claim == "initial":
        lines.append(f"(assert (or {' '.join(f'(< {p} 0.0)' for p in psi)} false))")
    else:
        cases = []
        for r in range(R):
            own = [psi[i] for i in np.flatnonzero(rows.psi_owner == r)]
            inside = " ".join(f"(>= {p} 0.0)" for p in own)
            zero = " ".join(f"(= {a} 0.0)" for a in A[r])
            cases.append(f"(and {inside} {zero} (<= {c[r]} 0.0))")
        lines.append(f"(assert (or {' '.join(cases)} false))")
    lines.append("(check-sat)")
    return "\n".join(lines) + "\n"


def _z3():
    return require("z3", feature="the z3 cross-check (feasibility.smt)")


def z3_check(script: str, timeout_ms: int = 10000) -> tuple[str, dict | None]:
    """Run z3 on an SMT-LIB 2 script from :func:`smtlib_query`.

    Parameters
    ----------
    script : str
    timeout_ms : int
        z3's time limit (ms); past it the answer is ``"unknown"``.

    Returns
    -------
    answer : {"sat", "unsat", "unknown"}
    model : dict or None
        For ``"sat"``: ``{"z0": value, ...}`` (floats) of z3's model.

    Raises
    ------
    MissingExtraError
        z3 is not installed (``pip install "hocbf[verify]"``).
    """
    z3 = _z3()
    solver = z3.Solver()
    solver.set("timeout", int(timeout_ms))
    solver.add(z3.parse_smt2_string(script))
    answer = str(solver.check())
    if answer != "sat":
        return answer, None
    model = solver.model()
    values = {}
    for d in model.decls():
        v = model[d]
        if z3.is_rational_value(v):
            values[d.name()] = float(Fraction(v.numerator_as_long(), v.denominator_as_long()))
        elif z3.is_algebraic_value(v):
            values[d.name()] = float(Fraction(v.approx(20).as_fraction()))
    return answer, values


def cross_check(certificate, constraints, box=None, max_leaves: int = 200, timeout_ms: int = 10000,
                seed: int = 0) -> dict:
    """Ask z3 about leaves of a certificate: certified leaves must be ``unsat``, refuted ones ``sat``.

    Parameters
    ----------
    certificate : Certificate
        Of a claim in :data:`SMT_CLAIMS`, over polynomial rows.
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
        The certificate's rows.
    box : ControlBox or (u_min, u_max), optional
        The control box (default the certificate's).
    max_leaves : int
        Leaves checked (the refuted ones first, then certified ones at random).
    timeout_ms : int
        z3's time limit per leaf.
    seed : int

    Returns
    -------
    dict
        ``checked``, ``agree``, ``unknown`` (z3 timed out) and ``disagreements``: a list of
        ``{"leaf", "verdict", "z3", "model"}`` where z3 contradicts the certificate.
    """
    if box is None and certificate.box is not None:
        box = (np.array(certificate.box["u_min"]), np.array(certificate.box["u_max"]))
    lo, hi = certificate.leaf_boxes()
    rng = np.random.default_rng(seed)
    refuted = np.flatnonzero(certificate.verdict == 1)
    certified = rng.permutation(np.flatnonzero(certificate.verdict == 0))
    leaves = np.concatenate([refuted[: max_leaves // 2], certified])[:max_leaves]
    scope = certificate.options.get("scope", "safe")
    out = {"checked": 0, "agree": 0, "unknown": 0, "disagreements": []}
    for leaf in leaves.tolist():
        script = smtlib_query(constraints, certificate.claim, lo[leaf], hi[leaf], box=box, scope=scope)
        answer, model = z3_check(script, timeout_ms)
        out["checked"] += 1
        expected = "unsat" if certificate.verdict[leaf] == 0 else "sat"
        if answer == "unknown":
            out["unknown"] += 1
        elif answer == expected:
            out["agree"] += 1
        else:
            out["disagreements"].append({"leaf": leaf, "verdict": int(certificate.verdict[leaf]), "z3": answer,
                                         "model": model})
    return out
