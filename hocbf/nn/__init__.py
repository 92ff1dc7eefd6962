"""Differentiable CBF-QP layers (BarrierNet) for PyTorch; ``import hocbf`` does not import this package.

``BarrierLayer(constraints)`` turns a :class:`hocbf.ConstraintSet` into an ``nn.Module`` whose output is the
exact, differentiable solution of ``min 1/2 (u - u_ref)^T H (u - u_ref)  s.t.  A(x, theta) u + c(x, theta) >= 0,
u_min <= u <= u_max``; :func:`barrier_qp` is its stateless twin and :func:`positive_penalty` maps network outputs
to penalties that are positive by construction.
"""

from hocbf.nn.layer import BarrierLayer, LayerOutput, barrier_qp, positive_penalty

__all__ = ["BarrierLayer", "LayerOutput", "barrier_qp", "positive_penalty"]
