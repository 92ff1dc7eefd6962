"""Private helpers for CasADi symbols: normalising inputs, names, dependency checks, declared parameters.

A row's parameters are *declared* symbols: a scalar (``casadi.SX.sym("r")``), a vector (``casadi.SX.sym("c", 2)``)
or a matrix (``casadi.SX.sym("obstacles", 3, 2)``), each passed by its own name as a number or an array of its
shape. The Functions take them as one flat vector ``theta``: the scalars first, in first-seen order, then the
vectors and matrices in first-seen order, each flattened row-major (C order, as ``numpy.ravel`` and
``torch.reshape`` flatten; CasADi's own ``vec`` is column-major). With the scalars first, the index of a scalar
parameter (a class-K penalty, a CLF rate) in the names is its index in ``theta``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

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
    "param_symbol": (
        "{what}: {value} is not a parameter symbol; pass scalar symbols (casadi.SX.sym('r')), vector or matrix "
        "symbols (casadi.SX.sym('c', 2), casadi.SX.sym('obstacles', 3, 2)) or a list of them"
    ),
    "param_twice": (
        "{what}: two different symbols are named {name!r}; reuse the same casadi.SX symbol or rename one"
    ),
    "param_entry": (
        "{what}: the symbol {entry!r} is both {first} and {second}; declare it once (as the scalar or inside the "
        "vector, not both)"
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


class Param(NamedTuple):
    """One declared parameter: its name, its symbol and the shape of its value.

    Attributes
    ----------
    name : str
        The name it is passed by (``"obstacles"``).
    symbol : casadi.SX
        The symbol, shape (1, 1), (n, 1) or (r, c).
    shape : tuple of int
        The shape of its value: ``()`` for a scalar, ``(n,)`` for a column vector, ``(r, c)`` otherwise.
    """

    name: str
    symbol: ca.SX
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        """Number of entries (its length in ``theta``)."""
        return math.prod(self.shape)

    @property
    def flat(self) -> ca.SX:
        """The entries as a column, row-major (its slice of ``theta``)."""
        return ca.vec(self.symbol.T)

    def entry_names(self) -> tuple[str, ...]:
        """Names of the scalar symbols it is made of (what an expression using it depends on)."""
        return tuple(self.symbol[i].name() for i in range(self.symbol.numel()))


class ParamLayout(NamedTuple):
    """Declared parameters merged by name, and the flat ``theta`` they make.

    Attributes
    ----------
    theta : casadi.SX, shape (k, 1)
        Every entry, scalars first, then each vector and matrix row-major.
    params : tuple of Param
        The parameters in ``theta``'s order.
    """

    theta: ca.SX
    params: tuple[Param, ...]

    @property
    def names(self) -> tuple[str, ...]:
        """One name per declared parameter."""
        return tuple(p.name for p in self.params)

    @property
    def shapes(self) -> tuple[tuple[int, ...], ...]:
        """The shape of each parameter's value, ordered like :attr:`names`."""
        return tuple(p.shape for p in self.params)

    @property
    def symbols(self) -> tuple[ca.SX, ...]:
        """The declared symbols, ordered like :attr:`names`."""
        return tuple(p.symbol for p in self.params)

    def entry_names(self) -> tuple[str, ...]:
        """Names of every scalar symbol of the parameters."""
        return tuple(n for p in self.params for n in p.entry_names())


class Parametrised:
    """The read-only parameter properties of an object holding its :class:`ParamLayout` as ``_layout``."""

    _layout: ParamLayout

    @property
    def theta(self) -> ca.SX:
        """Every parameter entry, shape (k, 1): ordered like :attr:`param_names`, each flattened row-major."""
        return self._layout.theta

    @property
    def param_names(self) -> tuple[str, ...]:
        """One name per parameter: the scalars first, then the vectors and matrices."""
        return self._layout.names

    @property
    def param_shapes(self) -> tuple[tuple[int, ...], ...]:
        """The shape of each parameter's value, ordered like :attr:`param_names` (``()`` for a scalar)."""
        return self._layout.shapes

    @property
    def param_symbols(self) -> tuple[ca.SX, ...]:
        """The parameter symbols (scalar, vector or matrix), ordered like :attr:`param_names`."""
        return self._layout.symbols

    @property
    def param_entry_names(self) -> tuple[str, ...]:
        """Names of the scalar symbols the parameters are made of (``M_0``, ``M_1``, ... of a matrix ``M``)."""
        return self._layout.entry_names()

    @property
    def param_entry_labels(self) -> tuple[str, ...]:
        """A label per entry of :attr:`theta` for messages: ``"r"`` for a scalar, ``"M[0,1]"`` for an entry."""
        return entry_labels(self._layout)


def entry_labels(layout: ParamLayout) -> tuple[str, ...]:
    """A label per entry of ``layout.theta`` for messages: ``"r"`` for a scalar, ``"obstacles[1,0]"`` for an entry."""
    labels: list[str] = []
    for p in layout.params:
        if p.shape == ():
            labels.append(p.name)
        else:
            labels.extend(f"{p.name}[{','.join(map(str, i))}]" for i in np.ndindex(*p.shape))
    return tuple(labels)


def _matrix_name(expr: ca.SX) -> str | None:
    """The name ``base`` of a symbol made by ``casadi.SX.sym(base, r, c)`` (entries ``base_0``, ``base_1``, ...)."""
    if not (expr.is_dense() and expr.is_symbolic()):
        return None
    first = expr[0].name()
    base = first[:-2] if first.endswith("_0") else None
    if base and all(expr[i].name() == f"{base}_{i}" for i in range(expr.numel())):
        return base
    return None


def as_params(value, what: str) -> tuple[Param, ...]:
    """The declared parameters of ``value``: None, a symbol, or a list of symbols.

    A vector or matrix made by ``casadi.SX.sym(name, r, c)`` is one parameter ``name`` of shape ``(r,)`` (a
    column) or ``(r, c)``; any other SX (``casadi.vertcat`` of scalar symbols) is a list of scalar parameters.
    """
    if value is None:
        return ()
    if isinstance(value, ca.MX) or (isinstance(value, (list, tuple)) and any(isinstance(v, ca.MX) for v in value)):
        raise TypeError(MESSAGES["mx"].format(what=what))
    items = [value] if isinstance(value, ca.SX) else list(value)
    out: list[Param] = []
    for item in items:
        if isinstance(item, Param):
            out.append(item)
            continue
        if not isinstance(item, ca.SX):
            raise TypeError(MESSAGES["param_symbol"].format(what=what, value=item))
        if item.is_empty():
            continue
        name = _matrix_name(item) if item.numel() > 1 else None
        if name is not None:
            shape = (item.shape[0],) if item.is_column() else tuple(item.shape)
            out.append(Param(name, item, shape))
        else:
            col, names = as_symbols(item, what)
            out.extend(Param(n, col[i], ()) for i, n in enumerate(names))
    return tuple(out)


def merge_params(params: Sequence[Param], what: str) -> ParamLayout:
    """Union of declared parameters by name; a name must always mean the same symbol, an entry belong to one.

    The layout puts the scalars first (first-seen order), then the vectors and matrices (first-seen order).
    """
    merged: dict[str, Param] = {}
    for p in params:
        seen = merged.get(p.name)
        if seen is not None and (seen.shape != p.shape or not ca.is_equal(seen.symbol, p.symbol)):
            raise NameMismatchError(MESSAGES["param_twice"].format(what=what, name=p.name))
        merged.setdefault(p.name, p)
    ordered = tuple(sorted(merged.values(), key=lambda p: p.shape != ()))      # stable: first-seen within each
    owner: dict[str, str] = {}
    for p in ordered:
        label = f"the parameter {p.name!r}" if p.shape == () else f"an entry of the parameter {p.name!r}"
        for entry in p.entry_names():
            if entry in owner:
                raise NameMismatchError(MESSAGES["param_entry"].format(what=what, entry=entry, first=owner[entry],
                                                                       second=label))
            owner[entry] = label
    theta = ca.vertcat(*[p.flat for p in ordered]) if ordered else ca.SX(0, 1)
    return ParamLayout(theta, ordered)


def declared_params(params, what: str) -> tuple[tuple[Param, ...], tuple[str, ...]]:
    """A row's own parameters (None, a symbol or a list, as :func:`as_params`) merged by name, and their entry names.

    The entry names are those of the scalar symbols an expression using the parameters depends on.
    """
    layout = merge_params(as_params(params, what), what)
    return layout.params, layout.entry_names()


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
    """``(index in names, name, what, why)`` for each parameter of ``positive`` (name -> (what, why)).

    The positive parameters are scalars, and scalars come first in a :class:`ParamLayout`, so the index in
    ``names`` is the index in ``theta``.
    """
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
