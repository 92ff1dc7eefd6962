"""C code generation for CasADi Functions, compiled with a system C compiler and loaded back."""

from __future__ import annotations

from pathlib import Path

import casadi as ca

from hocbf._compiled import build_library, generate_source
from hocbf.errors import CompileError

__all__ = ["generate_c", "compile_c", "MESSAGES"]

MESSAGES = {
    "external": "CasADi could not load the compiled library {path} for {name!r} ({detail})",
}


def generate_c(fn: ca.Function, directory: str | Path, with_header: bool = True) -> Path:
    """Write ``<directory>/<fn.name()>.c`` (and ``.h``); returns the path of the C file.

    Parameters
    ----------
    fn : casadi.Function
        The Function to generate.
    directory : str or pathlib.Path
        Where the files go (created if missing).
    with_header : bool
        Also write ``<fn.name()>.h``.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = f"{fn.name()}.c"
    gen = ca.CodeGenerator(name, {"with_header": with_header})
    gen.add(fn)
    gen.generate(str(directory) + "/")
    return directory / name


def compile_c(fn: ca.Function, directory: str | Path | None = None, compiler: str | None = None,
              flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """Generate C for ``fn``, compile it into a shared library and load it as a CasADi Function.

    The library is built by the package's one compiler driver (:func:`hocbf._compiled.build_library`): in the
    private per-user cache (``$HOCBF_CACHE_DIR``, ``$XDG_CACHE_HOME/hocbf`` or ``~/.cache/hocbf``), named by
    the sha256 of source, compiler and flags, and loaded only once its sha256 matches the one recorded when it
    was built.

    Parameters
    ----------
    fn : casadi.Function
        The Function to compile.
    directory : path, optional
        Where to also write the generated ``<fn.name()>.c`` and ``.h`` for inspection (default: nowhere); the
        library itself always lives in the cache.
    compiler : str, optional
        C compiler (``gcc``, ``clang``, ``cc`` or a path); default ``$HOCBF_CC`` or ``gcc``.
    flags : tuple of str
        Compiler flags.

    Returns
    -------
    casadi.Function
        Same name, inputs and outputs as ``fn``, running the compiled code.

    Raises
    ------
    hocbf.errors.CompileError
        A ``RuntimeError``: the compiler is missing or fails (its stderr is included), the cache is unusable
        or read-only, the library does not verify, or CasADi cannot load it. Unlike the package's internal
        compiled paths this does not fall back to uncompiled code: the caller asked for C.
    """
    if directory is not None:
        generate_c(fn, directory)
    library = build_library(generate_source(fn), fn.name(), compiler, flags)
    try:
        return ca.external(fn.name(), str(library))
    except RuntimeError as exc:
        raise CompileError(MESSAGES["external"].format(path=library, name=fn.name(), detail=exc)) from exc
