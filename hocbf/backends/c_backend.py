"""C code generation for CasADi Functions, compiled with a system C compiler and loaded back."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["generate_c", "compile_c"]


def generate_c(fn: ca.Function, directory: str | Path, with_header: bool = True) -> Path:
    """Write ``<directory>/<fn.name()>.c`` (and ``.h``); returns the path of the C file."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = f"{fn.name()}.c"
    gen = ca.CodeGenerator(name, {"with_header": with_header})
    gen.add(fn)
    gen.generate(str(directory) + "/")
    return directory / name


def compile_c(fn: ca.Function, directory: str | Path | None = None, compiler: str = "gcc",
              flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """Generate C for ``fn``, compile it into a shared library and load it as a CasADi Function.

    The returned Function has the same name, inputs and outputs as ``fn`` and runs the compiled code.

    Raises
    ------
    RuntimeError
        If the compiler is missing or fails (its stderr is included).
    """
    if shutil.which(compiler) is None:
        raise RuntimeError(f"C compiler {compiler!r} not found on PATH")
    directory = Path(directory) if directory is not None else Path(tempfile.mkdtemp(prefix="hocbf_c_"))
    source = generate_c(fn, directory)
    library = source.with_suffix(".so")
    cmd = [compiler, "-fPIC", "-shared", *flags, str(source), "-o", str(library)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling {source} failed ({' '.join(cmd)}):\n{proc.stderr}")
    return ca.external(fn.name(), str(library))
