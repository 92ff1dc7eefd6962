"""Private: the relaxation choices shared by :func:`hocbf.qp.solve_qp` and :class:`hocbf.SafetyFilter` (torch-free,
so the filter imports it without torch)."""

from __future__ import annotations

__all__ = ["RELAX_PENALTIES", "RELAX_SIDES", "MESSAGES", "check_choices"]

RELAX_PENALTIES = ("l2", "l1")   #: penalties of a slack: ``relax_weight/2 s^2`` or the exact penalty ``relax_weight s``
RELAX_SIDES = ("rows", "bounds")  #: what gives way in the relaxation: the rows, or the control bounds

MESSAGES = {
    "relax_penalty": "relax_penalty must be one of {choices}, got {got!r}",
    "relax_side": "relax_side must be one of {choices}, got {got!r}",
}


def check_choices(penalty: str, side: str) -> None:
    """Refuse a ``relax_penalty`` not in :data:`RELAX_PENALTIES` or a ``relax_side`` not in :data:`RELAX_SIDES`."""
    if penalty not in RELAX_PENALTIES:
        raise ValueError(MESSAGES["relax_penalty"].format(choices=RELAX_PENALTIES, got=penalty))
    if side not in RELAX_SIDES:
        raise ValueError(MESSAGES["relax_side"].format(choices=RELAX_SIDES, got=side))
