"""Training batches of the driving policy: random windows of expert episodes (images or cached encoder features)
with the fields its losses need."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["FIELDS", "sequence_batches"]

FIELDS = ("d", "mu", "ds", "d_obs", "kappa", "v", "delta", "present", "ds_mask", "a", "omega", "valid")


def sequence_batches(data: dict, episodes: np.ndarray, batch: int, seq: int, rng: np.random.Generator,
                     features: torch.Tensor | None = None):
    """Random windows: yields ``(images (B, T, 3, H, W) float in [0, 1], fields dict of (B, T) tensors)``.

    With ``features`` (E, T_data, F) (a frozen encoder's output for every frame) the windows of those are
    yielded instead of images.
    """
    valid_len = data["valid"][episodes].sum(axis=1).astype(int)
    usable = episodes[valid_len >= seq]
    if len(usable) == 0:
        raise ValueError(f"no episode has {seq} valid steps; lower seq or generate longer episodes")
    lengths = data["valid"][usable].sum(axis=1).astype(int)
    while True:
        pick = rng.integers(0, len(usable), batch)
        starts = rng.integers(0, lengths[pick] - seq + 1)
        idx = usable[pick][:, None], starts[:, None] + np.arange(seq)[None, :]
        if features is not None:
            images = features[torch.from_numpy(idx[0]), torch.from_numpy(idx[1])]
        else:
            images = torch.from_numpy(data["image"][idx]).permute(0, 1, 4, 2, 3).float().div_(255.0)
        fields = {k: torch.from_numpy(np.nan_to_num(np.asarray(data[k][idx], dtype=np.float32))) for k in FIELDS}
        yield images, fields
