"""Class-K penalties that are positive by construction (a negative penalty flips the safety condition)."""

from __future__ import annotations

import torch

__all__ = ["positive_penalty", "PENALTY_KINDS"]

PENALTY_KINDS = ("sigmoid", "softplus")


def positive_penalty(z: torch.Tensor, kind: str = "sigmoid", scale: float = 4.0, minimum: float = 0.0) -> torch.Tensor:
    """Map unconstrained network outputs to strictly positive penalties ``p_i(z)``.

    Parameters
    ----------
    z : torch.Tensor, shape (B, k)
        Raw outputs of the penalty head.
    kind : {"sigmoid", "softplus"}
        ``"sigmoid"``: ``minimum + scale * sigmoid(z)``, bounded in ``(minimum, minimum + scale)`` (the reference
        BarrierNet uses ``4 * sigmoid``); ``"softplus"``: ``minimum + scale * softplus(z)``, unbounded above.
    scale : float
        Positive scale.
    minimum : float
        Non-negative floor added to the penalty (keeps it away from 0 if wanted).

    Returns
    -------
    torch.Tensor, shape (B, k)
        Penalties, ``> minimum``; differentiable.

    Examples
    --------
    >>> import torch
    >>> positive_penalty(torch.zeros(1, 2))
    tensor([[2., 2.]])
    """
    if kind not in PENALTY_KINDS:
        raise ValueError(f"kind must be one of {PENALTY_KINDS}, got {kind!r}")
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    if not minimum >= 0:
        raise ValueError(f"minimum must be >= 0, got {minimum!r}")
    base = torch.sigmoid(z) if kind == "sigmoid" else torch.nn.functional.softplus(z)
    return minimum + scale * base
