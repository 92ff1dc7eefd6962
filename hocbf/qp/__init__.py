"""Batched, exact, differentiable quadratic programs for CBF-QPs and BarrierNet layers.

``solve_qp`` solves ``min 1/2 u^T H u + F^T u  s.t.  G u <= h, lo <= u <= hi`` for a batch of instances in
PyTorch (any device, float32/float64), with the exact active-set enumeration for up to three controls
(:mod:`hocbf.qp.exact`), an interior point method with an exact active-set re-solve beyond
(:mod:`hocbf.qp.general`), and the implicit KKT gradient (:mod:`hocbf.qp.kkt`). ``solve_qp_numpy`` is the
NumPy front end. This subpackage needs torch; ``import hocbf`` does not import it.
"""

from hocbf.qp.exact import MAX_EXACT_CONTROLS, n_candidates
from hocbf.qp.numpy_api import NumpyQPResult, solve_qp_numpy
from hocbf.qp.solve import INFEASIBLE_MODES, METHODS, solve_qp
from hocbf.qp.status import QPResult, Status

__all__ = [
    "solve_qp",
    "solve_qp_numpy",
    "QPResult",
    "NumpyQPResult",
    "Status",
    "METHODS",
    "INFEASIBLE_MODES",
    "MAX_EXACT_CONTROLS",
    "n_candidates",
]
