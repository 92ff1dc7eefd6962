"""Private helpers for CasADi symbols: normalising inputs, names, dependency checks."""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from hocbf.errors import NameMismatchError, PenaltyError, ShapeError

SymbolsLike = ca.SX | Sequence[ca.SX] | None

MESSAGES = {
    "positive": "{what} must be a finite number > 0, got {value}{why}",
    "positive_symbol": "{what} must be a scalar symbol or a number, got {value}",
    "mx": "{what}: casadi.MX symbols are not supported; create them with casadi.SX.sym (hocbf builds SX graphs)",
    "control": (
        "{what} uses the control(s) {controls}: it must be a function of the states and parameters only (the "
        "controls enter its row through the Lie derivatives of the chain)"
    ),
}
_NAMED: dict[str, ca.SX] = {}  #: parameters named by a string: one symbol per name, shared by every row
PENALTY_WHY = ": a non-positive penalty flips the safety condition"


def as_column(value, what: str) -> ca.SX:
    """Return ``value`` (an SX, a list of SX/numbers, or None) as an SX column vector."""
    if value is None:
        return ca.SX(0, 1)
    if isinstance(value, ca.SX):
        expr = value
    elif isinstance(value, ca.MX):
        raise TypeError(MESSAGES["mx"].format(what=what))
    else:
        items = list(value)
        if not items:
            return ca.SX(0, 1)
        if any(isinstance(v, ca.MX) for v in items):
            raise TypeError(MESSAGES["mx"].format(what=what))
        expr = ca.vertcat(*[ca.SX(v) for v in items])
    if expr.is_empty():
        return ca.SX(0, 1)
    if not expr.is_column():
        if expr.is_row():
            expr = expr.T
        else:
            raise ShapeError(f"{what} must be a vector, got shape {expr.shape}")
    return expr


def as_matrix(value, what: str) -> ca.SX:
    """Return ``value`` (an SX, a number, or nested lists of SX/numbers) as an SX matrix."""
    if isinstance(value, ca.SX):
        return value
    if isinstance(value, ca.MX):
        raise TypeError(MESSAGES["mx"].format(what=what))
    if isinstance(value, (int, float, np.ndarray, ca.DM)):
        return ca.SX(value)
    rows = list(value)
    if rows and all(isinstance(r, (list, tuple)) for r in rows):
        return ca.vertcat(*[ca.horzcat(*[ca.SX(e) for e in r]) for r in rows])
    return as_column(rows, what)


def as_symbols(value, what: str) -> tuple[ca.SX, tuple[str, ...]]:
    """Return ``(column, names)`` for a collection of pure, distinct CasADi symbols."""
    col = as_column(value, what)
    names = []
    for i in range(col.shape[0]):
        entry = col[i]
        if not entry.is_symbolic():
            raise TypeError(f"{what}[{i}] = {entry} is not a pure symbol (create it with casadi.SX.sym)")
        names.append(entry.name())
    check_unique(names, what)
    return col, tuple(names)


def merge_symbols(symbols, what: str) -> tuple[ca.SX, tuple[str, ...]]:
    """Union of scalar symbols by name, in first-seen order; a name must always mean the same symbol."""
    merged: dict[str, ca.SX] = {}
    for s in symbols:
        name = s.name()
        if name in merged and not ca.is_equal(merged[name], s):
            raise NameMismatchError(
                f"{what}: two different symbols are named {name!r}; reuse the same casadi.SX symbol or rename one"
            )
        merged.setdefault(name, s)
    column = ca.vertcat(*merged.values()) if merged else ca.SX(0, 1)
    return column, tuple(merged)


def check_unique(names: Sequence[str], what: str) -> None:
    seen = set()
    for name in names:
        if name in seen:
            raise NameMismatchError(f"{what}: the name {name!r} is used twice; symbol names must be unique")
        seen.add(name)


def free_symbol_names(expr: ca.SX) -> set[str]:
    """Names of the symbols an SX expression depends on."""
    return {s.name() for s in ca.symvar(expr)}


def check_no_controls(expr: ca.SX, control_names: Sequence[str], what: str) -> None:
    """Raise if ``expr`` (a barrier or a Lyapunov function) uses a control symbol."""
    used = sorted(free_symbol_names(expr) & set(control_names))
    if used:
        raise NameMismatchError(MESSAGES["control"].format(what=what, controls=used))


def check_depends_only_on(expr: ca.SX, allowed: Sequence[str], what: str, hint: str) -> None:
    """Raise if ``expr`` uses a symbol whose name is not in ``allowed``."""
    unknown = sorted(free_symbol_names(expr) - set(allowed))
    if unknown:
        raise NameMismatchError(f"{what} depends on unknown symbol(s) {unknown}; {hint}")


def is_structural_zero(expr: ca.SX) -> bool:
    """True when every entry of ``expr`` is identically zero (structurally, after simplification)."""
    for i in range(expr.numel()):
        entry = expr[i]
        if entry.nnz() and not ca.simplify(entry).is_zero():
            return False
    return True


def positive_or_symbol(value, what: str, why: str = ""):
    """A gain given as a number (must be finite and > 0), a parameter name or a scalar SX symbol.

    A name is the same symbol wherever it is used (every order of a chain, every row), so one name is one
    parameter with one value.
    """
    if isinstance(value, str):
        return _NAMED.setdefault(value, ca.SX.sym(value))
    if isinstance(value, ca.SX):
        if value.shape != (1, 1) or not value.is_symbolic():
            raise PenaltyError(MESSAGES["positive_symbol"].format(what=what, value=value))
        return value
    number = float(value)
    if not (np.isfinite(number) and number > 0):
        raise PenaltyError(MESSAGES["positive"].format(what=what, value=value, why=why))
    return number


def positive_checks(positive: dict[str, tuple[str, str]],
                    names: Sequence[str]) -> tuple[tuple[int, str, str, str], ...]:
    """``(index in names, name, what, why)`` for each parameter of ``positive`` (name -> (what, why))."""
    return tuple((names.index(n), n, what, why) for n, (what, why) in positive.items() if n in names)


def as_numeric(values, length: int, what: str, names: Sequence[str] = ()) -> np.ndarray:
    """Validate a numeric array whose last axis has ``length`` entries; returns float64."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0 and length == 1:
        arr = arr.reshape(1)
    if arr.shape[-1:] != (length,):
        label = f" ({', '.join(names)})" if names else ""
        raise ShapeError(f"{what} must have {length} entries{label} on its last axis, got shape {arr.shape}")
    return arr
