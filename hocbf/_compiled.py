"""Private: call C code generated from a CasADi SX Function through ctypes, with no per-call allocation.

``casadi.external`` loads the same library but every call goes through CasADi's Python layer (tens of
microseconds). Here the argument and work arrays are allocated once; a call copies the inputs into
fixed buffers, calls the C function and returns views of fixed output buffers (a couple of microseconds).
The shared library is cached on disk by a hash of the Function's serialisation.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["CompiledFunction", "build_library", "cache_directory", "compiler_available"]

_CASADI_INT = ctypes.c_longlong
_REAL_P = ctypes.POINTER(ctypes.c_double)


def cache_directory() -> Path:
    """Where compiled filters are kept: ``$HOCBF_CACHE_DIR`` or ``<tmp>/hocbf-cache-<user>``."""
    env = os.environ.get("HOCBF_CACHE_DIR")
    if env:
        return Path(env)
    user = os.environ.get("USER") or str(os.getuid() if hasattr(os, "getuid") else "user")
    return Path(tempfile.gettempdir()) / f"hocbf-cache-{user}"


def compiler_available(compiler: str = "gcc") -> bool:
    """True when ``compiler`` is on PATH."""
    return shutil.which(compiler) is not None


class CompiledFunction:
    """A CasADi SX Function compiled to a shared library and called through ctypes.

    Every input and output must be dense. Inputs are copied into :attr:`inputs` (flat float64 buffers,
    column-major like CasADi) and outputs are written into :attr:`outputs`.

    Parameters
    ----------
    fn : casadi.Function
        SX Function with dense inputs and outputs.
    compiler : str
        C compiler (``gcc``, ``clang``, ``cc``).
    flags : tuple of str
        Compiler flags.
    directory : path, optional
        Cache directory (default :func:`cache_directory`).
    """

    def __init__(self, fn: ca.Function, compiler: str = "gcc", flags: tuple[str, ...] = ("-O2",),
                 directory: str | Path | None = None):
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"input {fn.name_in(i)!r} of {fn.name()!r} must be dense to be compiled")
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise ValueError(f"output {fn.name_out(i)!r} of {fn.name()!r} must be dense to be compiled")
        self._fn = fn
        self._lib = ctypes.CDLL(str(_build(fn, compiler, flags, directory)))
        name = fn.name()
        work = getattr(self._lib, f"{name}_work")
        sizes = [_CASADI_INT() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sizes]) != 0:
            raise RuntimeError(f"{name}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sizes)
        self.inputs = tuple(np.zeros(fn.numel_in(i)) for i in range(fn.n_in()))
        self.outputs = tuple(np.zeros(fn.numel_out(i)) for i in range(fn.n_out()))
        self._arg = (_REAL_P * sz_arg)(*[a.ctypes.data_as(_REAL_P) for a in self.inputs])
        self._res = (_REAL_P * sz_res)(*[r.ctypes.data_as(_REAL_P) for r in self.outputs])
        self._iw = (_CASADI_INT * sz_iw)()
        self._w = (ctypes.c_double * sz_w)()
        self._call = getattr(self._lib, name)
        self._call.restype = ctypes.c_int
        self._call.argtypes = [ctypes.POINTER(_REAL_P), ctypes.POINTER(_REAL_P), ctypes.POINTER(_CASADI_INT),
                               ctypes.POINTER(ctypes.c_double), ctypes.c_int]
        self._args = (self._arg, self._res, self._iw, self._w, 0)

    @property
    def function(self) -> ca.Function:
        """The CasADi Function this library was generated from."""
        return self._fn

    def run(self) -> None:
        """Evaluate on the current contents of :attr:`inputs`; results land in :attr:`outputs`."""
        if self._call(*self._args) != 0:
            raise RuntimeError(f"compiled function {self._fn.name()!r} returned an error")

    def __call__(self, *arrays) -> tuple[np.ndarray, ...]:
        """Copy ``arrays`` (flat, column-major) into the inputs, run, and return copies of the outputs."""
        for buf, arr in zip(self.inputs, arrays):
            buf[:] = arr
        self.run()
        return tuple(r.copy() for r in self.outputs)


def _build(fn: ca.Function, compiler: str, flags: tuple[str, ...], directory) -> Path:
    gen = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    gen.add(fn)
    return build_library(gen.dump(), fn.name(), compiler, flags, directory)


def build_library(source: str, name: str, compiler: str = "gcc", flags: tuple[str, ...] = ("-O2",),
                  directory: str | Path | None = None) -> Path:
    """Compile C ``source`` to a shared library cached under ``directory`` by a hash of source and flags.

    Returns the library path; raises ``RuntimeError`` when the compiler is missing or fails.
    """
    if shutil.which(compiler) is None:
        raise RuntimeError(f"C compiler {compiler!r} not found on PATH")
    key = hashlib.sha1((source + compiler + " ".join(flags)).encode()).hexdigest()[:16]
    root = Path(directory) if directory is not None else cache_directory()
    root.mkdir(parents=True, exist_ok=True)
    library = root / f"{name}_{key}.so"
    if library.exists():
        return library
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source)
        built = Path(tmp) / library.name
        cmd = [compiler, "-fPIC", "-shared", *flags, str(src), "-o", str(built), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {name!r} failed ({' '.join(cmd)}):\n{proc.stderr}")
        os.replace(built, library)   # atomic: concurrent builders never see a partial library
    return library
