"""The image regressor network (torch); imported only by :class:`perception.LearnedEstimator`."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ImageRegressor"]


class ImageRegressor(nn.Module):
    """Conv encoder, global max-pool, optional LSTM, MLP head (the reference BarrierNet/VISTA perception trunk).

    Parameters
    ----------
    n_out : int
        Number of regressed quantities ``k``.
    channels, kernels, strides : sequence of int
        Conv layers (default 24-36-48-64-64 channels, kernels 5-5-3-3-3, strides 2-2-2-1-1), each followed by
        batch-norm and ReLU; padding ``kernel // 2``.
    dropout : float
        Dropout after the pooled features and between head layers.
    recurrent : bool
        Insert an ``LSTM(features, hidden)`` over the time axis.
    hidden : int
        LSTM width.
    head : sequence of int
        Hidden widths of the MLP head.

    Shape
    -----
    - Input: ``(B, 3, H, W)`` or, recurrent, ``(B, T, 3, H, W)``; float images in ``[0, 1]``.
    - Output: ``(B, k)`` or ``(B, T, k)`` in *normalised* units (see the ``target_mean``/``target_scale``
      buffers), plus the LSTM state ``(h, c)`` when recurrent.
    """

    def __init__(
        self,
        n_out: int,
        *,
        channels=(24, 36, 48, 64, 64),
        kernels=(5, 5, 3, 3, 3),
        strides=(2, 2, 2, 1, 1),
        dropout: float = 0.3,
        recurrent: bool = False,
        hidden: int = 64,
        head=(32, 32),
    ):
        super().__init__()
        if not (len(channels) == len(kernels) == len(strides)):
            raise ValueError("channels, kernels and strides must have the same length")
        layers: list[nn.Module] = []
        c_in = 3
        for c, k, s in zip(channels, kernels, strides, strict=True):
            layers += [nn.Conv2d(c_in, c, k, s, padding=k // 2, bias=False), nn.BatchNorm2d(c), nn.ReLU()]
            c_in = c
        self.encoder = nn.Sequential(*layers)
        self.drop = nn.Dropout(dropout)
        self.recurrent = bool(recurrent)
        self.lstm = nn.LSTM(c_in, hidden, batch_first=True) if recurrent else None
        width = hidden if recurrent else c_in
        mlp: list[nn.Module] = []
        for w in head:
            mlp += [nn.Linear(width, w), nn.ReLU(), nn.Dropout(dropout)]
            width = w
        mlp.append(nn.Linear(width, n_out))
        self.head = nn.Sequential(*mlp)
        self.register_buffer("pixel_mean", torch.tensor(0.5))
        self.register_buffer("target_mean", torch.zeros(n_out))
        self.register_buffer("target_scale", torch.ones(n_out))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 3, H, W)`` -> globally max-pooled features ``(N, C)``."""
        return self.drop(torch.amax(self.encoder(x - self.pixel_mean), dim=(-2, -1)))

    def forward(self, x: torch.Tensor, state=None):
        if not self.recurrent:
            return self.head(self.features(x))
        B, T = x.shape[:2]
        f = self.features(x.flatten(0, 1)).unflatten(0, (B, T))
        y, state = self.lstm(f, state)
        return self.head(y), state

    def extra_repr(self) -> str:
        return f"recurrent={self.recurrent}"
