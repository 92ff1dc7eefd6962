"""Translate a CasADi SX Function's instruction list into straight-line Python source.

The source is backend-neutral: every call goes through names (``sin``, ``pow``, ``stack``...) that a
backend namespace (NumPy or PyTorch) supplies. Inputs arrive as transposed views, one row per nonzero, so
each symbol is a (B,) vector (or a 0-d value when that input is not batched).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hocbf.errors import ShapeError

_UNARY = {
    ca.OP_ASSIGN: "{0}", ca.OP_NEG: "(-{0})", ca.OP_SQ: "({0} * {0})", ca.OP_TWICE: "(2.0 * {0})",
    ca.OP_INV: "(1.0 / {0})", ca.OP_SQRT: "sqrt({0})", ca.OP_EXP: "exp({0})", ca.OP_LOG: "log({0})",
    ca.OP_SIN: "sin({0})", ca.OP_COS: "cos({0})", ca.OP_TAN: "tan({0})", ca.OP_ASIN: "asin({0})",
    ca.OP_ACOS: "acos({0})", ca.OP_ATAN: "atan({0})", ca.OP_SINH: "sinh({0})", ca.OP_COSH: "cosh({0})",
    ca.OP_TANH: "tanh({0})", ca.OP_ASINH: "asinh({0})", ca.OP_ACOSH: "acosh({0})",
    ca.OP_ATANH: "atanh({0})", ca.OP_FABS: "fabs({0})", ca.OP_SIGN: "sign({0})",
    ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})", ca.OP_ERF: "erf({0})",
    ca.OP_EXPM1: "expm1({0})", ca.OP_LOG1P: "log1p({0})", ca.OP_NOT: "logical_not({0})",
}
_BINARY = {
    ca.OP_ADD: "({0} + {1})", ca.OP_SUB: "({0} - {1})", ca.OP_MUL: "({0} * {1})", ca.OP_DIV: "({0} / {1})",
    ca.OP_POW: "pow({0}, {1})", ca.OP_CONSTPOW: "pow({0}, {1})", ca.OP_ATAN2: "atan2({0}, {1})",
    ca.OP_FMIN: "fmin({0}, {1})", ca.OP_FMAX: "fmax({0}, {1})", ca.OP_HYPOT: "hypot({0}, {1})",
    ca.OP_COPYSIGN: "copysign({0}, {1})", ca.OP_FMOD: "fmod({0}, {1})",
    ca.OP_LT: "lt({0}, {1})", ca.OP_LE: "le({0}, {1})", ca.OP_EQ: "eq({0}, {1})", ca.OP_NE: "ne({0}, {1})",
    ca.OP_AND: "logical_and({0}, {1})", ca.OP_OR: "logical_or({0}, {1})",
    ca.OP_IF_ELSE_ZERO: "if_else_zero({0}, {1})",
}


def output_shape(sparsity: ca.Sparsity) -> tuple[int, ...]:
    """Per-instance shape of an output: () for scalars, (r,) for columns, (r, c) otherwise."""
    r, c = sparsity.size1(), sparsity.size2()
    if (r, c) == (1, 1):
        return ()
    if c == 1:
        return (r,)
    return (r, c)


def output_shapes(fn: ca.Function, overrides: dict[str, tuple[int, ...]] | None = None) -> list[tuple[int, ...]]:
    """Per-instance output shapes of ``fn``; ``overrides`` (name -> shape) must keep the element count."""
    overrides = dict(overrides or {})
    shapes = []
    for k in range(fn.n_out()):
        name, default = fn.name_out(k), output_shape(fn.sparsity_out(k))
        shape = tuple(overrides.pop(name, default))
        if int(np.prod(shape)) != fn.numel_out(k):
            raise ShapeError(f"shape {shape} does not fit output {name!r} with {fn.numel_out(k)} entries")
        shapes.append(shape)
    if overrides:
        raise KeyError(f"unknown outputs {sorted(overrides)} of {fn.name()!r}")
    return shapes


def generate_source(fn: ca.Function, constant_namespace: dict, func_name: str = "generated") -> str:
    """Python source of ``def func_name(_shape, _like, i0, i1, ...) -> tuple of (B, numel) arrays``.

    Parameters
    ----------
    fn : casadi.Function
        An SX Function with dense inputs.
    constant_namespace : dict
        NumPy namespace used to fold instructions whose operands are all constants.
    """
    if not fn.is_a("SXFunction"):
        raise TypeError(f"only SX Functions can be translated, got a {fn.class_name()} (call .expand() first)")
    for k in range(fn.n_in()):
        if not fn.sparsity_in(k).is_dense():
            raise ShapeError(f"input {fn.name_in(k)!r} of {fn.name()!r} must be dense")
    consts: dict[int, float] = {}      # work slot -> known constant
    lines = []
    outputs: dict[tuple[int, int], str] = {}

    def operand(w: int) -> str:
        return repr(consts[w]) if w in consts else f"w{w}"

    for k in range(fn.n_instructions()):
        op, ins, outs = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_INPUT:
            consts.pop(outs[0], None)
            lines.append(f"w{outs[0]} = i{ins[0]}[{ins[1]}]")
        elif op == ca.OP_OUTPUT:
            outputs[(outs[0], outs[1])] = operand(ins[0])
            if ins[0] not in consts:
                lines.append(f"o{outs[0]}_{outs[1]} = w{ins[0]}")
                outputs[(outs[0], outs[1])] = f"o{outs[0]}_{outs[1]}"
        elif op == ca.OP_CONST:
            consts[outs[0]] = float(fn.instruction_constant(k))
        elif op == ca.OP_PARAMETER:
            raise TypeError(f"{fn.name()!r} has free parameters; they cannot be translated")
        else:
            table = _UNARY if op in _UNARY else _BINARY if op in _BINARY else None
            if table is None:
                raise NotImplementedError(f"CasADi operation {op} in {fn.name()!r} has no translation yet")
            args = [operand(w) for w in ins[: 1 if table is _UNARY else 2]]
            expr = table[op].format(*args)
            if all(w in consts for w in ins[: len(args)]):
                consts[outs[0]] = float(eval(expr, dict(constant_namespace)))  # noqa: S307 - our own source
            else:
                consts.pop(outs[0], None)
                lines.append(f"w{outs[0]} = {expr}")
    results = []
    for oi in range(fn.n_out()):
        sp = fn.sparsity_out(oi)
        rows, cols = sp.size1(), sp.size2()
        dense = ["0.0"] * (rows * cols)
        r_idx, c_idx = sp.get_triplet()
        for nz, (r, c) in enumerate(zip(r_idx, c_idx)):
            dense[r * cols + c] = outputs.get((oi, nz), "0.0")
        items = [e if e.startswith("o") else f"full({e}, _shape, _like)" for e in dense]
        results.append(f"stack([{', '.join(items)}], _shape)")
    args = ", ".join(f"i{k}" for k in range(fn.n_in()))
    body = "\n".join(f"    {line}" for line in lines) or "    pass"
    return f"def {func_name}(_shape, _like, {args}):\n{body}\n    return ({', '.join(results)},)\n"


NUMPY_NAMESPACE = {
    "sqrt": np.sqrt, "exp": np.exp, "log": np.log, "sin": np.sin, "cos": np.cos, "tan": np.tan,
    "asin": np.arcsin, "acos": np.arccos, "atan": np.arctan, "sinh": np.sinh, "cosh": np.cosh,
    "tanh": np.tanh, "asinh": np.arcsinh, "acosh": np.arccosh, "atanh": np.arctanh, "fabs": np.abs,
    "sign": np.sign, "floor": np.floor, "ceil": np.ceil, "expm1": np.expm1, "log1p": np.log1p,
    "pow": np.power, "atan2": np.arctan2, "fmin": np.minimum, "fmax": np.maximum, "hypot": np.hypot,
    "copysign": np.copysign, "fmod": np.fmod,
    "lt": lambda a, b: np.less(a, b) * 1.0, "le": lambda a, b: np.less_equal(a, b) * 1.0,
    "eq": lambda a, b: np.equal(a, b) * 1.0, "ne": lambda a, b: np.not_equal(a, b) * 1.0,
    "logical_not": lambda a: np.logical_not(a) * 1.0,
    "logical_and": lambda a, b: np.logical_and(a, b) * 1.0,
    "logical_or": lambda a, b: np.logical_or(a, b) * 1.0,
    "if_else_zero": lambda c, a: np.where(np.not_equal(c, 0), a, 0.0),
}


def _np_erf(a):
    from scipy.special import erf

    return erf(a)


NUMPY_NAMESPACE["erf"] = _np_erf
