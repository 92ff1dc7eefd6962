"""Private: the one C compiler driver of the package, its verified per-user cache, and CasADi Functions called
through ctypes with no per-call allocation.

Every compiled path (the exact safety filter, the two-control QP kernel, :func:`hocbf.backends.compile_c`)
builds through :func:`build_library`:

* the cache is per user (:func:`cache_directory`) and must be private (:func:`usable_directory`): a real
  directory owned by the current user and writable by nobody else, below directories that only the user or
  root can change;
* a library is named by the sha256 of its source, the compiler's resolved path and ``--version`` output, and
  the flags (with ``-march=native``, also this machine's CPU model and feature flags, so a cache shared between
  machines never hands one a library built for another CPU); it is compiled in a private temporary directory
  inside the cache and moved into place with ``os.replace``, then a sidecar ``<library>.sha256`` with the digest
  of the built file is moved into place;
* a library is loaded only after verification (a regular file owned by the user, writable by nobody else,
  whose sha256 equals its sidecar's), so a planted, truncated or empty file is never mapped: it is rebuilt
  once, and if the rebuilt file does not verify either the build fails with :class:`~hocbf.errors.CompileError`.

Callers with a slower path of their own use :func:`compiled_or_none` or :func:`warn_fallback`: one
:class:`~hocbf.errors.CompileWarning` per failure and process, never an exception.

``casadi.external`` loads the same libraries but every call goes through CasADi's Python layer (tens of
microseconds). :class:`CompiledFunction` allocates the argument and work arrays once; a call copies the inputs
into fixed buffers, calls the C function and returns views of fixed output buffers (a couple of microseconds).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from hocbf.errors import CompileError, CompileWarning

__all__ = [
    "CompiledFunction",
    "build_library",
    "load_library",
    "generate_source",
    "compiled_or_none",
    "warn_fallback",
    "cache_directory",
    "usable_directory",
    "compiler_available",
    "MESSAGES",
    "CACHE_ENV",
    "COMPILER_ENV",
]

CACHE_ENV = "HOCBF_CACHE_DIR"  # overrides the cache directory
NATIVE_FLAG = "-march=native"  # builds for this machine's CPU (see build_library)
COMPILER_ENV = "HOCBF_CC"  # overrides the default compiler ("gcc")
_DEFAULT_COMPILER = "gcc"
_VERSION_TIMEOUT_S = 30.0
_COMPILE_TIMEOUT_S = 600.0
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_DIGEST = re.compile(r"[0-9a-f]{64}")
_CASADI_INT = ctypes.c_longlong
_REAL_P = ctypes.POINTER(ctypes.c_double)

MESSAGES = {
    "dense_in": "input {name!r} of {fn!r} must be dense to be compiled; wrap it with casadi.densify",
    "dense_out": "output {name!r} of {fn!r} must be dense to be compiled; wrap it with casadi.densify",
    "name": "library name {name!r} must be a C identifier (letters, digits, underscores)",
    "no_compiler": "C compiler {compiler!r} not found on PATH; install gcc or clang, or set " + COMPILER_ENV,
    "version": "C compiler {compiler} does not answer --version ({detail}); set " + COMPILER_ENV + " to a working one",
    "compile": "compiling {name!r} failed ({cmd}):\n{detail}",
    "codegen": "generating C for {name!r} failed: {detail}",
    "dir_create": "cannot create the cache directory {path} ({detail}); set " + CACHE_ENV + " to a writable directory",
    "dir_link": "cache directory {path} is a symbolic link; set " + CACHE_ENV + " to a real directory you own",
    "dir_kind": "cache directory {path} is not a directory; set " + CACHE_ENV + " to a directory you own",
    "dir_owner": ("cache directory {path} belongs to uid {uid}, not to you (uid {me}); set " + CACHE_ENV
                  + " to a directory you own"),
    "dir_mode": ("cache directory {path} is writable by group or others (mode {mode:03o}); run chmod 700 on it, "
                 "or set " + CACHE_ENV + " to a private directory"),
    "parent": ("{path}, a parent of the cache directory, can be changed by another user (uid {uid}, mode "
               "{mode:03o}); set " + CACHE_ENV + " to a directory below a path only you or root can change"),
    "read_only": "cache directory {path} is read-only (mode {mode:03o}); make it writable or set " + CACHE_ENV,
    "write": "writing {name!r} into the cache directory {path} failed ({detail})",
    "unverified": ("library {path} does not verify after a rebuild ({detail}); remove it and its .sha256 sidecar, "
                   "or set " + CACHE_ENV + " to another directory"),
    "load": "loading {path} failed ({detail})",
    "native": "a build for this machine's CPU (an '=native' flag) needs the CPU model from /proc/cpuinfo for the "
              "library's name; it is unknown",
    "symbol": "library {path} lacks the symbol {symbol!r}",
    "work": "{name}_work failed (status {status}): the generated code does not match this CasADi",
    "run": "compiled function {name!r} returned an error",
    "fallback": "{purpose}: {reason}; falling back to {fallback}",
}

#: appended to the generated source of a CompiledFunction: the function called with its four work pointers in one
#: array, so a call passes one argument
_ONE_POINTER_CALL = """
/* hocbf: {name} with (arg, res, iw, w) in one array */
CASADI_SYMBOL_EXPORT int {name}_one_pointer(void** p) {{
  return {name}((const casadi_real**) p[0], (casadi_real**) p[1], (casadi_int*) p[2], (casadi_real*) p[3], 0);
}}
"""

_FAILED: dict[Path, CompileError] = {}  # libraries whose build failed in this process: not retried
_WARNED: set[tuple[str, str]] = set()  # (purpose, reason) pairs already warned about


def _uid() -> int:
    """The effective user id, which owns what this process creates."""
    return os.geteuid()


def _default_compiler() -> str:
    return os.environ.get(COMPILER_ENV) or _DEFAULT_COMPILER


def cache_directory() -> Path:
    """Where compiled libraries are kept (not checked; see :func:`usable_directory`).

    ``$HOCBF_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/hocbf`` (when ``XDG_CACHE_HOME`` is an absolute path,
    as the XDG specification requires), else ``~/.cache/hocbf``.
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "hocbf"


def usable_directory(directory: str | Path | None = None) -> Path:
    """The cache directory, created (mode 0700, missing parents too) if missing and checked to be private.

    ``directory`` (default :func:`cache_directory`) must be a directory, not a symbolic link, owned by the
    current user and not writable by group or others. Every directory above its real path must belong to the
    user or root and be unwritable by others, and by its group unless that is the user's private group,
    except when sticky (``/tmp``): otherwise another user could move the cache aside and put their own in its
    place. Its real path is returned, so that later accesses do not go through symbolic links again.

    Raises
    ------
    CompileError
        If the directory cannot be created or fails a check (the message names the path and how to fix it).
    """
    try:
        path = Path(directory if directory is not None else cache_directory()).expanduser().absolute()
    except RuntimeError as exc:  # no home directory to expand
        raise CompileError(MESSAGES["dir_create"].format(path=directory or "~/.cache/hocbf", detail=exc)) from exc
    missing = [d for d in (path, *path.parents) if not os.path.lexists(d)]
    try:
        for d in reversed(missing):  # as the XDG specification asks: every directory created 0700
            try:
                os.mkdir(d, 0o700)
            except FileExistsError:  # created concurrently: checked below like any existing one
                continue
            os.chmod(d, 0o700)  # the umask may have removed more than asked, or less
    except OSError as exc:
        raise CompileError(MESSAGES["dir_create"].format(path=path, detail=exc)) from exc
    parent = Path(os.path.realpath(path.parent))
    path = parent / path.name
    me = _uid()
    try:
        st = os.lstat(path)
        above = [(d, os.stat(d)) for d in (parent, *parent.parents)]
    except OSError as exc:
        raise CompileError(MESSAGES["dir_create"].format(path=path, detail=exc)) from exc
    if stat.S_ISLNK(st.st_mode):
        raise CompileError(MESSAGES["dir_link"].format(path=path))
    if not stat.S_ISDIR(st.st_mode):
        raise CompileError(MESSAGES["dir_kind"].format(path=path))
    if st.st_uid != me:
        raise CompileError(MESSAGES["dir_owner"].format(path=path, uid=st.st_uid, me=me))
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise CompileError(MESSAGES["dir_mode"].format(path=path, mode=stat.S_IMODE(st.st_mode)))
    for directory_above, pst in above:
        if pst.st_uid not in (me, 0) or _open_to_others(pst, me):
            raise CompileError(MESSAGES["parent"].format(path=directory_above, uid=pst.st_uid,
                                                         mode=stat.S_IMODE(pst.st_mode)))
    return path


def _open_to_others(st: os.stat_result, me: int) -> bool:
    """Whether a user other than ``me`` may rename entries of the directory ``st`` describes.

    A sticky directory (``/tmp``) lets only an entry's owner rename it; a group-writable one is safe when the
    group is ``me``'s private group (its primary group, listing no other member), the usual setup with
    umask 002.
    """
    if st.st_mode & stat.S_ISVTX:
        return False
    if st.st_mode & stat.S_IWOTH:
        return True
    return bool(st.st_mode & stat.S_IWGRP) and not _private_group(st.st_gid, me)


def _private_group(gid: int, me: int) -> bool:
    import grp
    import pwd

    try:
        user = pwd.getpwuid(me)
        return user.pw_gid == gid and set(grp.getgrgid(gid).gr_mem) <= {user.pw_name}
    except KeyError:
        return False


def _resolve_compiler(compiler: str | None) -> str:
    compiler = compiler or _default_compiler()
    found = shutil.which(compiler)
    if found is None:
        raise CompileError(MESSAGES["no_compiler"].format(compiler=compiler))
    return os.path.realpath(found)


def compiler_available(compiler: str | None = None) -> bool:
    """True when ``compiler`` (default ``$HOCBF_CC`` or ``gcc``) is on PATH."""
    return shutil.which(compiler or _default_compiler()) is not None


@functools.lru_cache(maxsize=16)
def _compiler_version(path: str) -> str:
    """``<path> --version`` output: part of the library key, so another compiler never reuses a library."""
    try:
        proc = subprocess.run([path, "--version"], capture_output=True, text=True, check=False,
                              timeout=_VERSION_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError) as exc:
        raise CompileError(MESSAGES["version"].format(compiler=path, detail=exc)) from exc
    if proc.returncode != 0 or not proc.stdout.strip():
        said = (proc.stderr.strip() or proc.stdout.strip() or "no output").splitlines()[0][:200]
        detail = f"exit status {proc.returncode}: {said}"
        raise CompileError(MESSAGES["version"].format(compiler=path, detail=detail))
    return proc.stdout


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _private_file_problem(path: Path, me: int) -> str | None:
    """Why ``path`` is not a non-empty regular file owned by ``me`` and writable by nobody else (None if it is)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return f"{path.name} is missing"
    if not stat.S_ISREG(st.st_mode):
        return f"{path.name} is not a regular file"
    if st.st_uid != me:
        return f"{path.name} belongs to uid {st.st_uid}"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{path.name} is writable by group or others"
    if st.st_size == 0:
        return f"{path.name} is empty"
    return None


def _verification_problem(library: Path, sidecar: Path) -> str | None:
    """Why ``library`` must not be loaded (None when it is private and its sha256 equals the sidecar's)."""
    me = _uid()
    try:
        problem = _private_file_problem(library, me) or _private_file_problem(sidecar, me)
        if problem:
            return problem
        expected = sidecar.read_text(encoding="ascii", errors="replace").strip()
        if not _DIGEST.fullmatch(expected):
            return f"{sidecar.name} holds no sha256 digest"
        if _sha256(library) != expected:
            return f"the sha256 of {library.name} differs from its sidecar"
    except OSError as exc:
        return f"reading {library.name} failed ({exc})"
    return None


def _compile(source: str, name: str, compiler: str, flags: tuple[str, ...], library: Path, sidecar: Path) -> None:
    """Compile into a private directory inside the cache, then move the library and its sidecar into place."""
    root = library.parent
    mode = os.stat(root).st_mode
    if not mode & stat.S_IWUSR:  # checked by hand: root's writes would succeed whatever the mode
        raise CompileError(MESSAGES["read_only"].format(path=root, mode=stat.S_IMODE(mode)))
    try:
        work = Path(tempfile.mkdtemp(prefix=f".build-{name}-", dir=root))  # mode 0700
    except OSError as exc:
        raise CompileError(MESSAGES["write"].format(name=name, path=root, detail=exc)) from exc
    try:
        (work / f"{name}.c").write_text(source)
        # relative names in a fixed working directory: the same inputs give the same bytes
        cmd = [compiler, "-fPIC", "-shared", *flags, f"{name}.c", "-o", library.name, "-lm"]
        try:
            proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False,
                                  timeout=_COMPILE_TIMEOUT_S)
        except (OSError, subprocess.SubprocessError) as exc:
            raise CompileError(MESSAGES["compile"].format(name=name, cmd=" ".join(cmd), detail=exc)) from exc
        built = work / library.name
        if proc.returncode != 0 or not built.is_file():
            detail = f"exit status {proc.returncode}\n{proc.stderr[-2000:]}"
            raise CompileError(MESSAGES["compile"].format(name=name, cmd=" ".join(cmd), detail=detail))
        os.chmod(built, 0o700)
        note = work / sidecar.name
        note.write_text(_sha256(built) + "\n", encoding="ascii")
        os.chmod(note, 0o600)
        os.replace(built, library)  # atomic: a reader sees the old file or the whole new one
        os.replace(note, sidecar)  # after the library: a reader never trusts a digest of a file not yet there
    except OSError as exc:
        raise CompileError(MESSAGES["write"].format(name=name, path=root, detail=exc)) from exc
    finally:
        shutil.rmtree(work, ignore_errors=True)


def build_library(source: str, name: str, compiler: str | None = None, flags: tuple[str, ...] = ("-O2",),
                  directory: str | Path | None = None) -> Path:
    """Compile C ``source`` to a shared library in the verified cache and return its (verified) path.

    Parameters
    ----------
    source : str
        C source of the library.
    name : str
        C identifier used in the file names (``<name>_<sha256>.so``).
    compiler : str, optional
        C compiler (``gcc``, ``clang``, ``cc`` or a path); default ``$HOCBF_CC`` or ``gcc``.
    flags : tuple of str
        Compiler flags (``-fPIC -shared`` and ``-lm`` are always added).
    directory : path, optional
        Cache directory (default :func:`cache_directory`), checked by :func:`usable_directory`.

    Returns
    -------
    pathlib.Path
        The library, verified against its sidecar just now: safe to load.

    Raises
    ------
    CompileError
        If the cache is unusable or read-only, the compiler is missing or fails, or the library does not verify
        after one rebuild. A build that failed is not retried in the same process.
    """
    if not _NAME.fullmatch(name):
        raise CompileError(MESSAGES["name"].format(name=name))
    root = usable_directory(directory)
    cc = _resolve_compiler(compiler)
    parts = [source, cc, _compiler_version(cc), list(flags)]
    if any(flag.endswith("=native") for flag in flags):            # -march=native, -mcpu=native, -mtune=native
        cpu = host_cpu()
        if cpu is None:
            raise CompileError(MESSAGES["native"])
        parts.append(cpu)
    identity = json.dumps(parts)
    library = root / f"{name}_{hashlib.sha256(identity.encode()).hexdigest()}.so"
    if library in _FAILED:
        raise _FAILED[library]
    sidecar = library.with_name(library.name + ".sha256")
    if _verification_problem(library, sidecar) is None:
        return library
    try:
        _compile(source, name, cc, tuple(flags), library, sidecar)
        problem = _verification_problem(library, sidecar)
        if problem is not None:
            raise CompileError(MESSAGES["unverified"].format(path=library, detail=problem))
    except CompileError as exc:
        _FAILED[library] = exc
        raise
    return library


def load_library(source: str, name: str, compiler: str | None = None, flags: tuple[str, ...] = ("-O2",),
                 directory: str | Path | None = None) -> ctypes.CDLL:
    """:func:`build_library`, then load the verified library with ctypes (same arguments).

    Raises
    ------
    CompileError
        As :func:`build_library`, or if the dynamic loader refuses the library.
    """
    library = build_library(source, name, compiler, flags, directory)
    try:
        return ctypes.CDLL(str(library))
    except OSError as exc:
        raise CompileError(MESSAGES["load"].format(path=library, detail=exc)) from exc


@functools.lru_cache(maxsize=1)
def host_cpu() -> str | None:
    """This machine's CPU models and feature flags (every distinct one in ``/proc/cpuinfo``: cores may differ), or
    None where that file cannot be read (then nothing is built for the CPU: :data:`NATIVE_FLAG` is not used)."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    fields = {"vendor_id", "model name", "flags", "CPU implementer", "CPU part", "Features"}
    keep = sorted({line.strip() for line in text.splitlines() if line.split(":")[0].strip() in fields})
    return "\n".join(keep) if keep else None


def load_kernel(source: Path, name: str, switch: str, signatures: dict, purpose: str, fallback: str):
    """The functions of a hand-written C kernel, or None: switched off (``$switch`` is ``numpy``) or not built (one
    :class:`~hocbf.errors.CompileWarning` naming ``purpose`` and ``fallback``).

    Built with :func:`load_library` without ``-ffast-math`` and without contraction into fused multiply-adds, so
    every expression rounds as written (the kernels' NumPy twins rely on it); for this machine's CPU
    (:data:`NATIVE_FLAG`, wider vector instructions, the same results) where :func:`host_cpu` knows it and the
    compiler accepts the flag, else for any CPU of the architecture.

    Parameters
    ----------
    source : pathlib.Path
        The C file.
    name : str
        Library name in the cache.
    switch : str
        Environment variable that switches the kernel off.
    signatures : dict
        C function name -> ctypes argument types (each returns ``int``).
    purpose, fallback : str
        What the kernel is for, and what runs without it (the warning's words).

    Returns
    -------
    tuple or None
        The ctypes functions, in the order of ``signatures``.
    """
    if os.environ.get(switch, "c").lower() == "numpy":
        return None
    portable = ("-O3", "-ffp-contract=off")
    text = source.read_text()
    try:
        try:
            lib = load_library(text, name, flags=portable + (NATIVE_FLAG,))
        except CompileError:                            # the CPU unknown, or a compiler without the flag
            lib = load_library(text, name, flags=portable)
    except CompileError as exc:
        warn_fallback(exc, purpose=purpose, fallback=fallback)
        return None
    functions = []
    for symbol, argtypes in signatures.items():
        fn = _symbol(lib, symbol)
        fn.restype, fn.argtypes = ctypes.c_int, argtypes
        functions.append(fn)
    return tuple(functions)


def function_source(fn: ca.Function) -> str:
    """The C source of a :class:`CompiledFunction` of ``fn``: CasADi's, and the call with one pointer argument.

    Raises
    ------
    CompileError
        If CasADi cannot generate code for ``fn``.
    """
    return generate_source(fn) + _ONE_POINTER_CALL.format(name=fn.name())


def generate_source(fn: ca.Function, with_header: bool = False) -> str:
    """The C source CasADi generates for ``fn`` (one translation unit).

    Raises
    ------
    CompileError
        If CasADi cannot generate code for ``fn``.
    """
    try:
        gen = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": with_header})
        gen.add(fn)
        return gen.dump()
    except RuntimeError as exc:
        raise CompileError(MESSAGES["codegen"].format(name=fn.name(), detail=exc)) from exc


def _symbol(lib: ctypes.CDLL, symbol: str):
    try:
        return getattr(lib, symbol)
    except AttributeError as exc:
        raise CompileError(MESSAGES["symbol"].format(path=lib._name, symbol=symbol)) from exc


class CompiledFunction:
    """A CasADi SX Function compiled to a shared library and called through ctypes.

    Every input and output must be dense. Inputs are copied into :attr:`inputs` (flat float64 buffers,
    column-major like CasADi) and outputs are written into :attr:`outputs`.

    Parameters
    ----------
    fn : casadi.Function
        SX Function with dense inputs and outputs.
    compiler : str, optional
        C compiler (``gcc``, ``clang``, ``cc``); default ``$HOCBF_CC`` or ``gcc``.
    flags : tuple of str
        Compiler flags.
    directory : path, optional
        Cache directory (default :func:`cache_directory`).

    Raises
    ------
    ValueError
        If an input or output of ``fn`` is sparse.
    CompileError
        If the library cannot be built, verified or loaded (see :func:`build_library`); :func:`compiled_or_none`
        turns this into one warning.
    """

    def __init__(self, fn: ca.Function, compiler: str | None = None, flags: tuple[str, ...] = ("-O2",),
                 directory: str | Path | None = None):
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(MESSAGES["dense_in"].format(name=fn.name_in(i), fn=fn.name()))
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise ValueError(MESSAGES["dense_out"].format(name=fn.name_out(i), fn=fn.name()))
        self._fn = fn
        name = fn.name()
        self._lib = load_library(function_source(fn), name, compiler, flags, directory)
        work = _symbol(self._lib, f"{name}_work")
        sizes = [_CASADI_INT() for _ in range(4)]
        status = work(*[ctypes.byref(s) for s in sizes])
        if status != 0:
            raise CompileError(MESSAGES["work"].format(name=name, status=status))
        sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sizes)
        self.inputs = tuple(np.zeros(fn.numel_in(i)) for i in range(fn.n_in()))
        self.outputs = tuple(np.zeros(fn.numel_out(i)) for i in range(fn.n_out()))
        self._arg = (_REAL_P * sz_arg)(*[a.ctypes.data_as(_REAL_P) for a in self.inputs])
        self._res = (_REAL_P * sz_res)(*[r.ctypes.data_as(_REAL_P) for r in self.outputs])
        self._iw = (_CASADI_INT * sz_iw)()
        self._w = (ctypes.c_double * sz_w)()
        self._call = _symbol(self._lib, f"{name}_one_pointer")
        self._call.restype = ctypes.c_int
        # one argument, no argtypes: ctypes converts nothing on a call (each argument costs it ~0.05 us)
        self._context = (ctypes.c_void_p * 4)(*[ctypes.cast(a, ctypes.c_void_p)
                                                for a in (self._arg, self._res, self._iw, self._w)])

    @property
    def function(self) -> ca.Function:
        """The CasADi Function this library was generated from."""
        return self._fn

    def run(self) -> None:
        """Evaluate on the current contents of :attr:`inputs`; results land in :attr:`outputs`."""
        if self._call(self._context) != 0:
            raise RuntimeError(MESSAGES["run"].format(name=self._fn.name()))

    def __call__(self, *arrays) -> tuple[np.ndarray, ...]:
        """Copy ``arrays`` (flat, column-major) into the inputs, run, and return copies of the outputs."""
        for buf, arr in zip(self.inputs, arrays):
            buf[:] = arr
        self.run()
        return tuple(r.copy() for r in self.outputs)


def warn_fallback(error: CompileError, *, purpose: str, fallback: str, stacklevel: int = 3) -> None:
    """Issue one :class:`~hocbf.errors.CompileWarning` naming ``purpose``, the reason and the ``fallback``.

    The same ``(purpose, reason)`` warns once per process, however often the caller falls back.
    """
    key = (purpose, str(error))
    if key in _WARNED:
        return
    _WARNED.add(key)
    warnings.warn(MESSAGES["fallback"].format(purpose=purpose, reason=error, fallback=fallback), CompileWarning,
                  stacklevel=stacklevel)


def compiled_or_none(fn: ca.Function, *, purpose: str) -> CompiledFunction | None:
    """``fn`` compiled (:class:`CompiledFunction`, default compiler and cache), or None after one warning.

    Parameters
    ----------
    fn : casadi.Function
        SX Function with dense inputs and outputs.
    purpose : str
        What the compiled code is for, named in the warning (e.g. ``"the exact safety filter"``).

    Returns
    -------
    CompiledFunction or None
        None when the compiler is missing or fails, the cache is unusable or read-only, or the library does not
        verify; a :class:`~hocbf.errors.CompileWarning` then says why and that the CasADi virtual machine runs
        instead (once per reason and process).

    Raises
    ------
    ValueError
        If an input or output of ``fn`` is sparse (a caller error, not an environment one).
    """
    try:
        return CompiledFunction(fn)
    except CompileError as exc:
        warn_fallback(exc, purpose=purpose, fallback="the CasADi virtual machine")
        return None
