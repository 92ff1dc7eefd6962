"""Differentiable BarrierNet layers: the CBF-QP as a torch module, its functional twin and positive penalties.

This subpackage needs torch; ``import hocbf`` does not import it.
"""

from hocbf.nn.functional import BarrierOutput, barrier_qp
from hocbf.nn.layer import BarrierLayer, RowEvaluator
from hocbf.nn.penalty import PENALTY_KINDS, positive_penalty

__all__ = ["BarrierLayer", "BarrierOutput", "RowEvaluator", "barrier_qp", "positive_penalty", "PENALTY_KINDS"]
