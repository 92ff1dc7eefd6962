"""Batched, exact, differentiable quadratic programs for CBF-QPs and BarrierNet layers.

``solve_qp`` solves ``min 1/2 u^T H u + F^T u  s.t.  G u <= h, lo <= u <= hi`` for a batch of instances in
PyTorch (any device; solved in float64 by default, whatever the inputs' dtype), with the exact active-set
enumeration for up to three controls (:mod:`hocbf.qp.exact`), an interior point method with an exact active-set
re-solve beyond (:mod:`hocbf.qp.general`), and the implicit KKT gradient (:mod:`hocbf.qp.kkt`).
``solve_qp_numpy`` is the NumPy front end. The solvers need torch and load it on first use of one of these names;
the torch-free modules (:mod:`hocbf.qp.status`, the symbolic enumeration behind the safety filter) import without
it.
"""

import importlib

__all__ = [
    "solve_qp",
    "solve_qp_numpy",
    "QPResult",
    "NumpyQPResult",
    "Status",
    "METHODS",
    "INFEASIBLE_MODES",
    "RELAX_PENALTIES",
    "RELAX_SIDES",
    "MAX_RELAX_PARTITIONS",
    "MAX_EXACT_CONTROLS",
    "n_candidates",
]

_HOME = {
    "solve_qp": "hocbf.qp.solve",
    "METHODS": "hocbf.qp.solve",
    "INFEASIBLE_MODES": "hocbf.qp.solve",
    "RELAX_PENALTIES": "hocbf.qp.solve",
    "RELAX_SIDES": "hocbf.qp.solve",
    "MAX_RELAX_PARTITIONS": "hocbf.qp.solve",
    "solve_qp_numpy": "hocbf.qp.numpy_api",
    "NumpyQPResult": "hocbf.qp.numpy_api",
    "QPResult": "hocbf.qp.status",
    "Status": "hocbf.qp.status",
    "MAX_EXACT_CONTROLS": "hocbf.qp.exact",
    "n_candidates": "hocbf.qp.exact",
}


def __getattr__(name: str):
    """Load a public name (and torch, for the solvers) on first access."""
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if _HOME[name] != "hocbf.qp.status":
        from hocbf._extras import require

        require("torch", feature=f"hocbf.qp.{name}")
    value = getattr(importlib.import_module(_HOME[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
