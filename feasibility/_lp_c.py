"""Private: the vertex enumeration of :mod:`feasibility.lp` compiled from ``lp_kernel.c`` (ctypes).

Same method, tolerances and order of operations as the NumPy enumeration, one instance at a time and without its
``(N, subsets, d, d)`` temporaries. Built on first use with the project's verified cached builder
(:func:`hocbf._compiled.build_library`); when it cannot be built, one :class:`~hocbf.errors.CompileWarning` says
so and the NumPy enumeration runs. ``HOCBF_LP_KERNEL=numpy`` in the environment switches the kernel off.
"""

from __future__ import annotations

import ctypes
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from hocbf.errors import CompileError

__all__ = ["enumerate_vertices", "available", "MESSAGES"]

MESSAGES = {"subsets": "the active sets must name constraints 0..{last}; got indices {low}..{high}"}

_SOURCE = Path(__file__).with_name("lp_kernel.c")
_P = ctypes.c_void_p
_I = ctypes.c_int64
SIZES = (2, 3)          #: the LP sizes ``d`` (variables) the kernel handles
MAX_CONSTRAINTS = 64    #: and the most constraints


@lru_cache(maxsize=1)
def _kernel():
    """The loaded kernel function, or None (one warning) when it cannot be built, or switched off."""
    if os.environ.get("HOCBF_LP_KERNEL", "c").lower() == "numpy":
        return None
    from hocbf._compiled import load_library, warn_fallback

    try:
        # no -ffast-math, no contraction into fused multiply-adds: every expression rounds as written
        lib = load_library(_SOURCE.read_text(), "hocbf_lp", flags=("-O3", "-ffp-contract=off"))
    except CompileError as exc:
        warn_fallback(exc, purpose="the compiled LP enumeration", fallback="the NumPy enumeration")
        return None
    run = lib.hocbf_lp_enumerate
    run.restype = ctypes.c_int
    run.argtypes = [_I, _I, _I, _P, _P, _I, _P, _P, _P, _P]
    return run


def available() -> bool:
    """Whether the compiled kernel is loaded (building it on the first call)."""
    return _kernel() is not None


def enumerate_vertices(G: np.ndarray, h: np.ndarray, subsets: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(t, v, best)`` of :func:`feasibility.lp._enumerate` from the kernel, or None where it does not apply (not
    built, or a size outside :data:`SIZES` / :data:`MAX_CONSTRAINTS`).

    Parameters
    ----------
    G : numpy.ndarray, shape (N, m, d)
    h : numpy.ndarray, shape (N, m)
    subsets : numpy.ndarray, shape (C, d), int
    """
    n, m, d = G.shape
    run = _kernel() if d in SIZES and m <= MAX_CONSTRAINTS else None
    if run is None:
        return None
    G = np.ascontiguousarray(G, dtype=np.float64)
    h = np.ascontiguousarray(h, dtype=np.float64)
    subsets = np.ascontiguousarray(subsets, dtype=np.int64)
    if subsets.size and (subsets.min() < 0 or subsets.max() >= m):
        raise IndexError(MESSAGES["subsets"].format(last=m - 1, low=int(subsets.min()), high=int(subsets.max())))
    t, v, best = np.empty(n), np.empty((n, d)), np.empty(n, np.int64)
    status = run(n, m, d, G.ctypes.data, h.ctypes.data, subsets.shape[0], subsets.ctypes.data, t.ctypes.data,
                 v.ctypes.data, best.ctypes.data)
    if status != 0:
        return None
    return t, v, best
