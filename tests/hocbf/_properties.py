"""Hypothesis budgets and strict-xfail parameters shared by the property suites of the QP and the safety filter.

A helper module, not a test module. Every combination of a property test runs as a ``slow`` variant (30
derandomized examples, ``-m slow``) and, where the suite says so, as a ``fast`` one (one example, default run).
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

__all__ = ["FAST", "SLOW", "SEEDS", "cases"]

# seeds do not shrink usefully: no shrink phase; the failing seed and instance are in the message
_COMMON = dict(deadline=None, database=None, phases=(Phase.explicit, Phase.generate), report_multiple_bugs=False,
               suppress_health_check=[HealthCheck.too_slow])
FAST = settings(max_examples=1, derandomize=True, **_COMMON)   #: the budget of a fast variant
SLOW = settings(max_examples=30, derandomize=True, **_COMMON)  #: the budget of a slow variant
SEEDS = st.integers(0, 2**32 - 1)                              #: hypothesis draws the seed of each batch


def cases(test: str, combos, fast=lambda combo: True, *, known_failures: dict[tuple, str],
          marks=lambda combo: ()) -> list:
    """Parameters ``(*combo, budget)``: a ``slow`` variant of every combination and a fast one where ``fast(combo)``.

    Both are ``xfail(strict=True)`` where ``known_failures`` names a bug of ``(test, *combo)`` not yet fixed, the
    slow one alone where it names ``(test, *combo, "slow")`` (the examples are derandomized, so a strict xfail turns
    into a failure exactly when the bug is fixed). ``marks(combo)`` adds marks to both variants (e.g. a skip).
    """
    out = []
    for combo in combos:
        reason = known_failures.get((test, *combo))
        slow_reason = reason or known_failures.get((test, *combo, "slow"))
        name = "-".join(str(k) for k in combo)
        extra = list(marks(combo))
        if fast(combo):
            out.append(pytest.param(*combo, FAST, marks=[*extra, *_xfail(reason)], id=f"{name}-fast"))
        out.append(pytest.param(*combo, SLOW, marks=[*extra, pytest.mark.slow, *_xfail(slow_reason)],
                                id=f"{name}-slow"))
    return out


def _xfail(reason: str | None) -> list:
    return [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
