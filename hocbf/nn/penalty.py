"""Class-K penalties that are positive by construction (a negative penalty flips the safety condition)."""

from __future__ import annotations

import torch

__all__ = ["positive_penalty", "PENALTY_KINDS", "MESSAGES"]

PENALTY_KINDS = ("sigmoid", "softplus")

MESSAGES = {
    "kind": "kind must be one of {choices}, got {got!r}",
    "scale": "scale must be > 0, got {got!r}",
    "minimum": "minimum must be >= 0, got {got!r}",
}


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
        Penalties, ``> minimum``; differentiable. Strictly positive in every floating dtype: where
        ``scale * sigmoid(z)`` (or ``softplus``) underflows to 0 (``z`` of about -90 in float32, -17 in
        float16), the smallest normal number of the dtype (``torch.finfo(dtype).tiny``) keeps the penalty
        above 0; it is added, so it changes no representable value elsewhere and leaves the gradient as is.

    Examples
    --------
    >>> import torch
    >>> positive_penalty(torch.zeros(1, 2))
    tensor([[2., 2.]])
    """
    if kind not in PENALTY_KINDS:
        raise ValueError(MESSAGES["kind"].format(choices=PENALTY_KINDS, got=kind))
    if not scale > 0:
        raise ValueError(MESSAGES["scale"].format(got=scale))
    if not minimum >= 0:
        raise ValueError(MESSAGES["minimum"].format(got=minimum))
    base = torch.sigmoid(z) if kind == "sigmoid" else torch.nn.functional.softplus(z)
    return (minimum + scale * base) + torch.finfo(base.dtype).tiny
