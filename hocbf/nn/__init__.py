"""Differentiable BarrierNet layers: the CBF-QP as a torch module, its functional twin and positive penalties.

This subpackage needs torch (``pip install "hocbf[torch]"``); ``import hocbf`` does not import it.
"""

from hocbf import _extras

_extras.require("torch", feature="hocbf.nn")   # before the modules below import torch

from hocbf.nn.functional import BarrierOutput, barrier_qp  # noqa: E402
from hocbf.nn.layer import BarrierLayer, RowEvaluator  # noqa: E402
from hocbf.nn.penalty import PENALTY_KINDS, positive_penalty  # noqa: E402

__all__ = ["BarrierLayer", "BarrierOutput", "RowEvaluator", "barrier_qp", "positive_penalty", "PENALTY_KINDS"]
