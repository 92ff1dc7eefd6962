"""The one status type of every solver in the package, and the result record of :func:`hocbf.qp.solve_qp`.

:class:`Status` is an integer enum: the torch solvers store its codes in int64 tensors, the safety filter
reports its members, and a member compares equal both to its code and to its name (``Status.OPTIMAL == 0``,
``Status.OPTIMAL == "optimal"``). ``Status(code)`` and ``Status(name)`` map one to the other. This module
imports no torch.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    import torch

__all__ = ["Status", "QPResult"]


class Status(enum.IntEnum):
    """Outcome of one QP instance or one filtered state: an integer code with a string name.

    Attributes
    ----------
    OPTIMAL
        ``"optimal"``, code 0: exact optimum of the QP as posed (verified on every row).
    INFEASIBLE
        ``"infeasible"``, code 1: no point satisfies the rows and the bounds. In ``infeasible="flag"`` mode the
        returned control is the finite least-violation point of the elastic relaxation.
    RELAXED
        ``"relaxed"``, code 2: the QP is infeasible; the control solves the documented elastic relaxation
        (``infeasible="relax"``).
    INACCURATE
        ``"inaccurate"``, code 3: the iterative method stopped without a verified optimum (iteration limit);
        its last, finite iterate is returned.
    NONFINITE
        ``"nonfinite"``, code 4: an input of this instance (state, reference, parameter) holds NaN or inf, or a
        row evaluates to NaN or inf there; there is no control, and the returned one is NaN
        (:meth:`hocbf.SafetyFilter.filter_batch`).

    Notes
    -----
    A member hashes like its name, so a dict keyed by the names (``{"optimal": ...}``) finds it; a dict keyed by
    the codes needs ``int(status)``.

    Examples
    --------
    >>> Status.RELAXED == "relaxed", Status.RELAXED == 2, Status("relaxed") is Status(2)
    (True, True, True)
    >>> str(Status.OPTIMAL), Status.OPTIMAL.label
    ('optimal', 'optimal')
    """

    OPTIMAL = 0, "optimal"
    INFEASIBLE = 1, "infeasible"
    RELAXED = 2, "relaxed"
    INACCURATE = 3, "inaccurate"
    NONFINITE = 4, "nonfinite"

    def __new__(cls, code: int, label: str):
        member = int.__new__(cls, code)
        member._value_ = code
        member._label = label
        return member

    @classmethod
    def _missing_(cls, value):
        """``Status("optimal")``: look a member up by its name."""
        if isinstance(value, str):
            for member in cls:
                if member._label == value:
                    return member
        return None

    @property
    def label(self) -> str:
        """The string name (``"optimal"``, ``"infeasible"``, ...), the status the safety filter reports."""
        return self._label

    def __eq__(self, other) -> bool:
        if isinstance(other, str):
            return self._label == other
        return int.__eq__(self, other)

    def __ne__(self, other) -> bool:
        result = self.__eq__(other)
        return result if result is NotImplemented else not result

    def __hash__(self) -> int:
        # equal to its name, so a member finds the entry of a dict keyed by the names
        return hash(self._label)

    def __str__(self) -> str:
        return self._label

    def __format__(self, spec: str) -> str:
        return format(self._label, spec)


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
        """Number of instances with the given status.

        Parameters
        ----------
        status : Status
            The status to count.
        """
        return int((self.status == int(status)).sum())
