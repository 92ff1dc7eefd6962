"""Standalone C export of a safety filter: a dependency-free C99 library generated from the one definition.

:func:`export_c` writes a :class:`~hocbf.SafetyFilter` as ``<prefix>.c`` / ``<prefix>.h`` plus a Makefile and
a batch harness: one allocation-free call ``<prefix>_step(x, u_ref, params, u, &status, margins)`` with the
filter's statuses and fail-closed rules, needing only libm. :func:`run_c` compiles the library with its harness
and runs it over a batch, to compare it with the Python filter or to time it. See ``docs/export.md``.
"""

from hocbf.export.harness import STRICT_FLAGS, CRun, run_c
from hocbf.export.library import MAX_RELAX_CANDIDATES, STATUSES, ExportedFilter, export_c

__all__ = ["export_c", "ExportedFilter", "run_c", "CRun", "STATUSES", "STRICT_FLAGS", "MAX_RELAX_CANDIDATES"]
