"""Is the closed-loop estimate of ``d`` pulled towards the lane centre? Its error by bin of the true ``d``."""

from __future__ import annotations

import numpy as np

__all__ = ["D_BINS", "d_bias_by_bin"]

D_BINS = (-2.5, -1.8, -1.4, -0.8, 0.8, 1.4, 1.8, 2.5)  #: bins of the true lateral offset d (m)


def d_bias_by_bin(traj, bins=D_BINS) -> list[dict]:
    """Closed-loop error of the estimated ``d`` by bin of the true ``d``: ``[{lo, hi, steps, bias, mae}]`` (m).

    Shows whether the estimate is pulled towards the lane centre near the edges (positive bias for d < 0,
    negative for d > 0), which a lane CBF on estimated states turns into leaving the lane.
    """
    est, truth = traj.extras["estimates"][..., 0], traj.extras["truth"][..., 0]
    ok = np.isfinite(est) & np.isfinite(truth)
    err, d = (est - truth)[ok], truth[ok]
    out = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (d >= lo) & (d < hi)
        out.append({"lo": lo, "hi": hi, "steps": int(sel.sum()),
                    "bias": float(err[sel].mean()) if sel.any() else None,
                    "mae": float(np.abs(err[sel]).mean()) if sel.any() else None})
    return out
