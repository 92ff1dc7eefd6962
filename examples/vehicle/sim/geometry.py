"""Car-polygon geometry of the metrics: overlap fraction and clearance between ego and obstacle boxes (shapely)."""

from __future__ import annotations

import numpy as np

__all__ = ["overlap_and_clearance"]


def overlap_and_clearance(ego, other) -> tuple[np.ndarray, np.ndarray]:
    """Overlap (fraction of the ego's area) and clearance (m) between pairs of convex quadrilaterals.

    Parameters
    ----------
    ego, other : array_like, shape (K, 4, 2)
        World corners (m), e.g. from :meth:`examples.vehicle.sim.road.Road.car_corners`.

    Returns
    -------
    overlap : ndarray, shape (K,)
        ``area(ego & other) / area(ego)`` in [0, 1].
    clearance : ndarray, shape (K,)
        Shortest distance between the two polygons (m); 0 where they touch or overlap.
    """
    import shapely

    ego, other = np.asarray(ego, dtype=float), np.asarray(other, dtype=float)
    if ego.ndim != 3 or ego.shape[1:] != (4, 2):
        raise ValueError(f"ego must have shape (K, 4, 2), got {ego.shape}")
    if other.shape != ego.shape:
        raise ValueError(f"other must have the shape of ego {ego.shape}, got {other.shape}")
    if not (np.all(np.isfinite(ego)) and np.all(np.isfinite(other))):
        raise ValueError("ego and other corners must be finite")
    a, b = shapely.polygons(ego), shapely.polygons(other)
    area = shapely.area(a)
    if np.any(area <= 0):
        raise ValueError("ego polygons must have a positive area (corners counter-clockwise, not degenerate)")
    return shapely.area(shapely.intersection(a, b)) / area, shapely.distance(a, b)
