"""Private: the certifier's witness search compiled from ``witness_kernel.c`` (ctypes): the vertex enumeration of
:mod:`feasibility.lp` and the S-procedure multipliers' heuristic of :class:`feasibility.claims.Feasible`.

Same method, tolerances and order of operations as the NumPy versions (so the same bits), one instance at a time
and without their large temporaries. Built on first use with the project's verified cached builder
(:func:`hocbf._compiled.build_library`); when it cannot be built, one :class:`~hocbf.errors.CompileWarning` says
so and the NumPy twins run. ``HOCBF_WITNESS_KERNEL=numpy`` in the environment switches the kernel off.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["enumerate_vertices", "multipliers", "available", "MESSAGES"]

MESSAGES = {"subsets": "the active sets must name constraints 0..{last}; got indices {low}..{high}",
            "subsets_shape": "the active sets must be an array (C, {d}) of constraint indices, got shape {got}",
            "shapes": "multipliers need g_row (B, R, K), g_psi (B, P, K), rad (B, K), r_m (B, R), psi_m (B, P); got "
                      "{got}"}

_SOURCE = Path(__file__).with_name("witness_kernel.c")
_P = ctypes.c_void_p
_I = ctypes.c_int64
SIZES = (2, 3)          #: the LP sizes ``d`` (variables) the kernel handles
MAX_CONSTRAINTS = 64    #: and the most constraints


@lru_cache(maxsize=1)
def _functions():
    """``(enumerate, multipliers)`` of the loaded kernel, or None (one warning) when it cannot be built, or
    switched off."""
    from hocbf._compiled import load_kernel

    return load_kernel(_SOURCE, "hocbf_witness", "HOCBF_WITNESS_KERNEL",
                       {"hocbf_lp_enumerate": [_I, _I, _I, _P, _P, _I, _P, _P, _P, _P],
                        "hocbf_multipliers": [_I, _I, _I, _I, _P, _P, _P, _P, _P, _P]},
                       purpose="the compiled witness search", fallback="its NumPy twin")


def available() -> bool:
    """Whether the compiled kernel is loaded (building it on the first call)."""
    return _functions() is not None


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
    functions = _functions() if d in SIZES and m <= MAX_CONSTRAINTS else None
    if functions is None:
        return None
    G = np.ascontiguousarray(G, dtype=np.float64)
    h = np.ascontiguousarray(np.broadcast_to(h, (n, m)), dtype=np.float64)
    subsets = np.ascontiguousarray(subsets, dtype=np.int64)
    if subsets.ndim != 2 or subsets.shape[1] != d:
        raise ValueError(MESSAGES["subsets_shape"].format(d=d, got=subsets.shape))
    if subsets.size and (subsets.min() < 0 or subsets.max() >= m):
        raise IndexError(MESSAGES["subsets"].format(last=m - 1, low=int(subsets.min()), high=int(subsets.max())))
    t, v, best = np.empty(n), np.empty((n, d)), np.empty(n, np.int64)
    status = functions[0](n, m, d, G.ctypes.data, h.ctypes.data, subsets.shape[0], subsets.ctypes.data,
                          t.ctypes.data, v.ctypes.data, best.ctypes.data)
    if status != 0:
        return None
    return t, v, best


def multipliers(g_row: np.ndarray, g_psi: np.ndarray, rad: np.ndarray, r_m: np.ndarray, psi_m: np.ndarray
                ) -> np.ndarray | None:
    """The multipliers ``lam`` (B, R, P) of :meth:`feasibility.claims.Feasible._multipliers` from the kernel, or
    None when it is not built.

    Parameters
    ----------
    g_row : numpy.ndarray, shape (B, R, K)
        The rows' gradients at the witness (finite).
    g_psi : numpy.ndarray, shape (B, P, K)
        The psi's gradients (finite).
    rad : numpy.ndarray, shape (B, K)
        Half-widths of the cells' offsets.
    r_m, psi_m : numpy.ndarray, shapes (B, R) and (B, P)
        Rows and psi at the centres.
    """
    functions = _functions()
    if functions is None:
        return None
    B, R, K = g_row.shape
    P = g_psi.shape[1]
    args = [np.ascontiguousarray(a, dtype=np.float64) for a in (g_row, g_psi, rad, r_m, psi_m)]
    if [a.shape for a in args] != [(B, R, K), (B, P, K), (B, K), (B, R), (B, P)]:
        raise ValueError(MESSAGES["shapes"].format(got=[a.shape for a in args]))
    lam = np.empty((B, R, P))
    if functions[1](B, R, P, K, *(a.ctypes.data for a in args), lam.ctypes.data) != 0:
        return None
    return lam
