"""Reference rows shared by the tests of several packages (a helper module, not a test module).

Built from :mod:`hocbf.models` only, so that the tests of ``hocbf``, ``feasibility`` and ``perception`` never
import the case studies in ``examples``.
"""

from hocbf import ConstraintSet, models

__all__ = ["driving_rows"]


def driving_rows(n_obstacles: int = 1) -> ConstraintSet:
    """Obstacle disks ``obs{i}`` (dCBF penalties) followed by the two lane rows on :func:`hocbf.models.bicycle_system`.

    The rows the vehicle case study deploys by default; parameters ``kappa``, then ``obs{i}_s``, ``obs{i}_d``,
    ``obs{i}_p1``, ``obs{i}_p2`` per obstacle. Filter them with ``models.BICYCLE_U_MIN``, ``models.BICYCLE_U_MAX``.
    """
    car = models.bicycle_system()
    rows = [models.obstacle_barrier(car, i) for i in range(n_obstacles)]
    return ConstraintSet([*rows, *models.lane_barriers(car)], name="driving")
