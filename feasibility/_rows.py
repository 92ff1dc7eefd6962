"""Private: normalise rows (HOCBF, sequences, ConstraintSet) and compile batched evaluators over ``z = (x, theta)``.

The feasibility tools work on the psi chains of HOCBF rows; other :class:`hocbf.row.Row` kinds (CLFs, feasibility
constraints, which have no chain) are refused with a message naming them.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import casadi as ca
import numpy as np

from hocbf.backends import evaluator
from hocbf.barrier import HOCBF
from hocbf.constraints import ConstraintSet
from hocbf.errors import ShapeError
from hocbf.row import Row

RowsLike = HOCBF | ConstraintSet | Sequence[HOCBF]

MESSAGES = {
    "type": "{what} must be an HOCBF, a sequence of HOCBFs or a ConstraintSet, got {got}",
    "not_hocbf": ("{what}: the feasibility tools need HOCBF rows (their psi chain), but {rows} are not; "
                  "turn a feasibility constraint into one with to_hocbf(), and leave CLFs to the safety filter"),
    "shaped": ("{what}: the feasibility tools take scalar parameters only (a region gives one range per name), but "
               "{shaped} are vector or matrix parameters; declare their entries as scalar symbols "
               "(casadi.SX.sym('c_0'), ...) to verify these rows"),
}


def check_scalar_params(rows, what: str) -> None:
    """Refuse rows (a Row or a ConstraintSet) with vector or matrix parameters, naming them and their shapes."""
    shaped = {n: s for n, s in zip(rows.param_names, rows.param_shapes) if s != ()}
    if shaped:
        raise ShapeError(MESSAGES["shaped"].format(what=what, shaped=", ".join(f"{n!r} {s}" for n, s in
                                                                                 shaped.items())))


def as_constraint_set(rows: RowsLike, what: str = "rows") -> ConstraintSet:
    """A ConstraintSet of HOCBF rows from one HOCBF, a sequence of them, or a ConstraintSet."""
    if isinstance(rows, ConstraintSet):
        cs = rows
    elif isinstance(rows, Row):
        cs = ConstraintSet([rows], name=rows.name)
    elif isinstance(rows, Sequence) and not isinstance(rows, str):
        cs = ConstraintSet(list(rows), name=what)
    else:
        raise TypeError(MESSAGES["type"].format(what=what, got=type(rows).__name__))
    other = [r.label for r in cs.constraints if not isinstance(r, HOCBF)]
    if other:
        raise TypeError(MESSAGES["not_hocbf"].format(what=what, rows=other))
    check_scalar_params(cs, what)
    return cs


def flat_rowmajor(mat: ca.SX) -> ca.SX:
    """Entries of ``mat`` (r, c) as a column, row-major."""
    return ca.vec(mat.T)


class CompiledRows:
    """Batched NumPy evaluators of a ConstraintSet over stacked points ``z = (x, theta)``.

    Outputs at points ``z`` (N, n + k): ``A`` (N, R, q), ``c`` (N, R), ``psi`` (N, P) (every psi_i of every row,
    ordered row by row; :attr:`psi_owner` maps each to its row).
    """

    def __init__(self, cs: ConstraintSet):
        self.cs = cs
        sysm = cs.system
        self.z = ca.vertcat(sysm.x, cs.theta)
        self.n_states, self.n_params = sysm.n_states, cs.theta.shape[0]
        self.n_rows, self.n_controls = cs.n_rows, sysm.n_controls
        psi, owner, labels = [], [], []
        for r_i, row in enumerate(cs.constraints):
            for k, p in enumerate(row.psi):
                psi.append(p)
                owner.append(r_i)
                labels.append(f"{row.name}: psi_{k} (C_{k + 1})")
        self.psi_expr = ca.vertcat(*psi)
        self.psi_owner = np.array(owner)
        self.psi_labels = tuple(labels)
        self.A_expr, self.c_expr = cs.A, cs.c

    @property
    def names(self) -> tuple[str, ...]:
        return self.cs.system.state_names + self.cs.param_names

    @cached_property
    def _eval(self):
        fn = ca.Function(
            f"{self.cs.name}_rows", [self.z], [flat_rowmajor(self.A_expr), self.c_expr, self.psi_expr],
            ["z"], ["A", "c", "psi"],
        )
        return evaluator(fn, "numpy", {"A": (self.n_rows * self.n_controls,), "c": (self.n_rows,),
                                       "psi": (self.psi_expr.shape[0],)})

    def evaluate(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """``A`` (N, R, q), ``c`` (N, R), ``psi`` (N, P) at points ``z`` (N, n + k)."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        with np.errstate(all="ignore"):
            out = self._eval(z)
        n = z.shape[0]
        return {
            "A": np.asarray(out["A"]).reshape(n, self.n_rows, self.n_controls),
            "c": np.asarray(out["c"]).reshape(n, self.n_rows),
            "psi": np.asarray(out["psi"]).reshape(n, -1),
        }

    @cached_property
    def gradient_function(self) -> ca.Function:
        """``z -> (dA/dz, dc/dz)`` flattened row-major: ``(R*q*(n+k),)`` and ``(R*(n+k),)`` (SX, for intervals)."""
        a = flat_rowmajor(self.A_expr)
        return ca.Function(
            f"{self.cs.name}_row_gradients", [self.z],
            [flat_rowmajor(ca.jacobian(a, self.z)), flat_rowmajor(ca.jacobian(self.c_expr, self.z))],
            ["z"], ["dA", "dc"],
        )

    @cached_property
    def rows_function(self) -> ca.Function:
        """``z -> (A flat row-major (R*q,), c (R,), psi (P,))`` as a CasADi SX Function."""
        return ca.Function(
            f"{self.cs.name}_rows_sx", [self.z], [flat_rowmajor(self.A_expr), self.c_expr, self.psi_expr],
            ["z"], ["A", "c", "psi"],
        )

    def stack(self, x, params) -> np.ndarray:
        """Stacked ``z`` (n + k,) from a state and parameter values (mapping or vector)."""
        from hocbf import _symbols as sym

        x = sym.as_numeric(x, self.n_states, "x", self.cs.system.state_names)
        theta = self.cs.params_vector(params)
        return np.concatenate([x.reshape(-1), np.asarray(theta, dtype=float).reshape(-1)])
