"""Per-instance solver status codes and the result record of :func:`hocbf.qp.solve_qp`."""

from __future__ import annotations

import enum
from typing import NamedTuple

import torch

__all__ = ["Status", "QPResult"]


class Status(enum.IntEnum):
    """Outcome of one QP instance, stored as an integer in :attr:`QPResult.status`.

    Attributes
    ----------
    OPTIMAL
        Exact optimum of the QP as posed (KKT conditions verified on the identified active set).
    INFEASIBLE
        No point satisfies ``G u <= h`` and the bounds (to the solver tolerance). In ``infeasible="flag"``
        mode the returned ``u`` is the finite least-violation point of the relaxation (see ``solve_qp``).
    RELAXED
        The QP is infeasible; ``u`` solves the documented elastic relaxation (``infeasible="relax"``).
    INACCURATE
        The iterative method stopped without a verified optimum (iteration limit); ``u`` is its last,
        finite iterate.
    """

    OPTIMAL = 0
    INFEASIBLE = 1
    RELAXED = 2
    INACCURATE = 3


class QPResult(NamedTuple):
    """Solution and diagnostics of a batch of QPs.

    Shapes are for a batch of ``B`` instances with ``q`` controls and ``m`` rows of ``G``; an unbatched
    call drops the leading ``B``.

    Attributes
    ----------
    u : torch.Tensor, shape (B, q)
        Minimiser; differentiable with respect to ``H``, ``F``, ``G``, ``h``, ``lo``, ``hi``.
    status : torch.Tensor, shape (B,), int64
        :class:`Status` code of each instance.
    active : torch.Tensor, shape (B, m), bool
        Rows of ``G`` in the active set used for the solution and its gradient.
    multipliers : torch.Tensor, shape (B, m)
        Lagrange multipliers (``>= 0``) of the rows of ``G``; zero off the active set.
    bound_multipliers : torch.Tensor, shape (B, q)
        Signed multipliers of the box: ``> 0`` where ``u <= hi`` is active, ``< 0`` where ``lo <= u`` is
        active, zero where neither is (or no bounds were given).
    slack : torch.Tensor, shape (B, m)
        Elastic slack ``s = max(0, G u - h)`` of relaxed instances (status ``RELAXED`` or ``INFEASIBLE``);
        zero elsewhere.
    """

    u: torch.Tensor
    status: torch.Tensor
    active: torch.Tensor
    multipliers: torch.Tensor
    bound_multipliers: torch.Tensor
    slack: torch.Tensor

    @property
    def optimal(self) -> torch.Tensor:
        """Boolean mask (B,) of instances with status ``OPTIMAL``."""
        return self.status == Status.OPTIMAL

    def count(self, status: Status) -> int:
        """Number of instances with the given status."""
        return int((self.status == int(status)).sum())
