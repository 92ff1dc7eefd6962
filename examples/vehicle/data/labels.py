"""Labels of the expert dataset that describe the obstacle: the nearest car by arc length and its windows."""

from __future__ import annotations

import numpy as np

__all__ = ["PRESENT_WINDOW", "MASK_WINDOW", "nearest_obstacle"]

PRESENT_WINDOW = (-10.0, 60.0)       #: ``present`` needs ds in this window (m)
MASK_WINDOW = (-5.0, 40.0)           #: ``ds_mask`` needs ds in this window (m), as the reference loss


def nearest_obstacle(s: np.ndarray, obstacles: np.ndarray, present: np.ndarray):
    """``ds`` (E, T) and ``d_obs`` (E, T) of the nearest present car by ``|s_obs - s|``; NaN without cars."""
    gap = obstacles[:, None, :, 0] - s[:, :, None]                       # (E, T, M)
    dist = np.where(present[:, None, :], np.abs(gap), np.inf)
    dist = np.where(np.isnan(dist), np.inf, dist)
    j = np.argmin(dist, axis=-1)
    ds = np.take_along_axis(gap, j[..., None], -1)[..., 0]
    d_obs = np.broadcast_to(obstacles[:, None, :, 1], gap.shape)
    d_obs = np.take_along_axis(d_obs, j[..., None], -1)[..., 0]
    none = ~np.isfinite(np.take_along_axis(dist, j[..., None], -1)[..., 0])
    return np.where(none, np.nan, ds), np.where(none, np.nan, d_obs)
