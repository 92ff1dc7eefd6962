"""Hand-made scenario batches shared by the vehicle metrics tests."""

import numpy as np

from examples.vehicle.sim import road as rd
from examples.vehicle.sim.scenarios import ScenarioBatch


def straight_batch(x0, obstacles) -> ScenarioBatch:
    """Straight 400 m roads, episode ``i`` starting at ``x0[i]`` with one obstacle ``(s, d)`` or none (None)."""
    n = len(x0)
    obs = np.array([[o if o is not None else (np.nan, np.nan)] for o in obstacles], dtype=float)
    present = np.array([[o is not None] for o in obstacles])
    return ScenarioBatch(tuple(rd.straight(400.0) for _ in range(n)), np.array(x0, dtype=float), obs, present, 1,
                         0, np.arange(n))
