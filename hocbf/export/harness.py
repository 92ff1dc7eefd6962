"""Build an exported filter's batch harness in a private directory and run it once over a batch of inputs.

:func:`run_c` is how the exported library is checked against the Python filter (same status, same control) and
timed from C. The harness and the library are compiled from the texts of the :class:`ExportedFilter` (not from
files another user could have changed) in a fresh private temporary directory, which is removed afterwards.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hocbf._compiled import COMPILER_ENV
from hocbf.errors import CompileError, ExportError, ShapeError
from hocbf.export.library import ExportedFilter

__all__ = ["run_c", "CRun", "STRICT_FLAGS", "MESSAGES"]

#: The flags the exported library must compile under without a warning.
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")
_DEFAULT_COMPILER = "cc"

MESSAGES = {
    "exported": "exported must be the ExportedFilter that hocbf.export.export_c returned, got {got}",
    "batch": "{name} must have shape (N, {size}) ({names}), got shape {shape}",
    "length": "x, u_ref and params must hold the same number N of states, got {counts}",
    "params": "params is required: the filter has parameters {names}",
    "repeats": "repeats must be an integer >= 0, got {got!r}",
    "no_compiler": "C compiler {compiler!r} not found on PATH; install cc, gcc or clang, or set " + COMPILER_ENV,
    "compile": "compiling the harness of {prefix!r} failed ({cmd}):\n{detail}",
    "run": "the harness of {prefix!r} failed ({cmd}, exit status {code}):\n{detail}",
}


class CRun(NamedTuple):
    """What the exported library returned for a batch of ``N`` inputs (``q`` controls, ``r`` HOCBF rows).

    Attributes
    ----------
    status : ndarray of int, shape (N,)
        Status code of each call (:data:`hocbf.export.STATUSES`).
    u : ndarray, shape (N, q)
        The controls (NaN where the call returned no control).
    margins : ndarray, shape (N, r)
        ``A u + c`` per HOCBF row (NaN where the call returned no control).
    times : ndarray, shape (repeats, N), or None
        Wall time of each timed call (s), measured around the call with ``clock_gettime(CLOCK_MONOTONIC)``.
    """

    status: np.ndarray
    u: np.ndarray
    margins: np.ndarray
    times: np.ndarray | None


def run_c(exported: ExportedFilter, x, u_ref, params=None, *, repeats: int = 0, compiler: str | None = None,
          flags: tuple[str, ...] = STRICT_FLAGS, timeout: float = 600.0) -> CRun:
    """Compile the library with its harness and call ``<prefix>_step`` on every row of a batch, in one process.

    Parameters
    ----------
    exported : ExportedFilter
        From :func:`hocbf.export.export_c`.
    x : array_like, shape (N, n)
        States, ordered like ``exported.state_names``; NaN and inf are passed on as they are.
    u_ref : array_like, shape (N, q)
        Reference controls.
    params : array_like, shape (N, p), optional
        Parameters, ordered like ``exported.param_names``; required when ``p > 0``.
    repeats : int
        After the checked pass, time ``repeats`` more passes over the batch, call by call.
    compiler : str, optional
        C compiler; default ``$HOCBF_CC``, else ``cc``.
    flags : tuple of str
        Compiler flags of the library and the harness (``-lm`` is always added); default :data:`STRICT_FLAGS`.
    timeout : float
        Seconds allowed for the compilation and for the run, each.

    Returns
    -------
    CRun

    Raises
    ------
    ShapeError
        If an input does not have the shape above.
    CompileError
        If the compiler is missing or fails (a warning fails it under ``-Werror``).
    ExportError
        If the harness exits with an error (a sanitizer report included).
    """
    if not isinstance(exported, ExportedFilter):
        raise TypeError(MESSAGES["exported"].format(got=type(exported).__name__))
    if isinstance(repeats, bool) or not isinstance(repeats, (int, np.integer)) or repeats < 0:
        raise ValueError(MESSAGES["repeats"].format(got=repeats))
    inputs = _inputs(exported, x, u_ref, params)
    n = inputs.shape[0]
    cc = shutil.which(compiler or os.environ.get(COMPILER_ENV) or _DEFAULT_COMPILER)
    if cc is None:
        raise CompileError(MESSAGES["no_compiler"].format(compiler=compiler or os.environ.get(COMPILER_ENV)
                                                          or _DEFAULT_COMPILER))
    prefix = exported.prefix
    with tempfile.TemporaryDirectory(prefix=f"hocbf-{prefix}-") as work:
        root = Path(work)
        for name, text in exported.files.items():
            (root / name).write_text(text, encoding="utf-8")
        cmd = [cc, *flags, f"{prefix}_harness.c", f"{prefix}.c", "-o", "harness", "-lm"]
        _run(cmd, root, timeout, "compile", prefix, CompileError)
        inputs.tofile(root / "in.bin")
        run = ["./harness", "in.bin", "out.bin"] + ([str(int(repeats)), "times.bin"] if repeats else [])
        _run(run, root, timeout, "run", prefix, ExportError)
        out = np.fromfile(root / "out.bin", dtype=np.float64).reshape(n, 1 + exported.n_controls + exported.n_rows)
        times = np.fromfile(root / "times.bin", dtype=np.float64).reshape(int(repeats), n) * 1e-9 if repeats else None
    q = exported.n_controls
    return CRun(out[:, 0].astype(np.int64), out[:, 1:1 + q].copy(), out[:, 1 + q:].copy(), times)


def _inputs(exported: ExportedFilter, x, u_ref, params) -> np.ndarray:
    """One contiguous float64 record ``(x, u_ref, params)`` per state, shape (N, n + q + p)."""
    if params is None:
        if exported.n_params:
            raise ValueError(MESSAGES["params"].format(names=list(exported.param_names)))
        params = np.zeros((np.shape(x)[0] if np.ndim(x) == 2 else 0, 0))
    parts = []
    for name, value, names in (("x", x, exported.state_names), ("u_ref", u_ref, exported.control_names),
                               ("params", params, exported.param_names)):
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != len(names):
            raise ShapeError(MESSAGES["batch"].format(name=name, size=len(names), names=", ".join(names),
                                                      shape=arr.shape))
        parts.append(arr)
    counts = [p.shape[0] for p in parts]
    if len(set(counts)) != 1:
        raise ShapeError(MESSAGES["length"].format(counts=counts))
    return np.ascontiguousarray(np.concatenate(parts, axis=1))


def _run(cmd: list[str], cwd: Path, timeout: float, what: str, prefix: str, error: type[Exception]) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        raise error(MESSAGES[what].format(prefix=prefix, cmd=" ".join(cmd), code=None, detail=exc)) from exc
    if proc.returncode != 0:
        detail = (proc.stderr or proc.stdout)[-4000:]
        raise error(MESSAGES[what].format(prefix=prefix, cmd=" ".join(cmd), code=proc.returncode, detail=detail))
