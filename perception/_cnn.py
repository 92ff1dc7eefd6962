"""The image regressor network (torch); imported only by :class:`perception.LearnedEstimator`."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ImageRegressor"]


class ImageRegressor(nn.Module):
    """Conv encoder, spatial pooling, optional LSTM, MLP head (after the reference BarrierNet/VISTA trunk).

    Parameters
    ----------
    n_out : int
        Number of regressed quantities ``k``.
    channels, kernels, strides : sequence of int
        Conv layers (default 24-36-48-64-64 channels, kernels 5-5-3-3-3, strides 2-2-2-1-1), each followed by
        batch-norm and ReLU; padding ``kernel // 2``.
    grid : (int, int) or None
        Max-pool the feature map to a ``rows x columns`` grid, flatten it and project it to ``channels[-1]``
        features (default ``(2, 4)``). ``None`` is the reference trunk's global max-pool, which keeps *where*
        a feature is only through border effects, yet the lateral offset ``d`` and the obstacle offset ``d_obs``
        are positions of lane markings and cars (on the vehicle data the global pool learned d far more slowly).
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
        grid: tuple[int, int] | None = (2, 4),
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
        if grid is None:
            self.pool = nn.AdaptiveMaxPool2d(1)
            self.project = nn.Flatten()
        else:
            rows, cols = (int(v) for v in grid)
            if rows < 1 or cols < 1:
                raise ValueError(f"grid must be two positive integers (rows, columns) or None, got {grid!r}")
            self.pool = nn.AdaptiveMaxPool2d((rows, cols))
            self.project = nn.Sequential(nn.Flatten(), nn.Linear(c_in * rows * cols, c_in), nn.ReLU())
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
        """``(N, 3, H, W)`` -> pooled features ``(N, C)``."""
        return self.drop(self.project(self.pool(self.encoder(x - self.pixel_mean))))

    def forward(self, x: torch.Tensor, state=None):
        if not self.recurrent:
            return self.head(self.features(x))
        B, T = x.shape[:2]
        f = self.features(x.flatten(0, 1)).unflatten(0, (B, T))
        y, state = self.lstm(f, state)
        return self.head(y), state

    def extra_repr(self) -> str:
        return f"recurrent={self.recurrent}"
