"""Private: a claim's cell assessment and counterexample search split over worker processes (one batch, several
cores).

The workers are forked from the calling process, so they share its claim (the compiled enclosures) without
pickling it; each receives a slice of the batch's cells with their random numbers and returns what
:meth:`feasibility.claims.Claim.examine` finds there. A claim examines every cell on its own, so the joined result
is the one a single process computes.
"""

from __future__ import annotations

import multiprocessing
import sys
import traceback
import warnings

import numpy as np

from feasibility.claims import Assessment

MESSAGES = {
    "workers": "workers must be an int >= 1, got {got!r}",
    "failed": "a certification worker failed while assessing cells:\n{detail}",
    "died": "a certification worker process ended unexpectedly (exit code {code}) while assessing cells",
    "no_fork": "workers={workers} needs forked processes, which this platform lacks; certifying in one process",
}


def fork_available() -> bool:
    """Whether worker processes are forked here: on Linux (Windows has no fork; on macOS forking a process with
    system libraries loaded is unsafe, and Python does not use it by default)."""
    return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()


def _died(proc) -> RuntimeError:
    """The error for a worker whose process ended (its exit code once it has been reaped)."""
    proc.join(5.0)
    return RuntimeError(MESSAGES["died"].format(code=proc.exitcode))


def _serve(claim, conn) -> None:
    """Worker loop: examine the cells received until ``None`` arrives."""
    while True:
        job = conn.recv()
        if job is None:
            return
        try:
            conn.send(("ok", claim.examine(*job)))
        except BaseException:                                        # report, then keep serving
            conn.send(("error", traceback.format_exc()))


class ParallelAssess:
    """``claim.examine`` over a batch, split into ``workers`` slices: ``workers - 1`` forked processes and this one.

    Parameters
    ----------
    claim : feasibility.claims.Claim
    workers : int
        Processes in all (1: no worker is started). Where :func:`fork_available` is False, one process, with a
        ``RuntimeWarning``.

    Raises
    ------
    RuntimeError
        From a call, if a worker raised (its traceback in the message) or died. The workers are then stopped, and
        later calls assess in this process.
    """

    def __init__(self, claim, workers: int):
        if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
            raise ValueError(MESSAGES["workers"].format(got=workers))
        self._claim = claim
        self._procs, self._conns = [], []
        if workers > 1 and not fork_available():
            warnings.warn(MESSAGES["no_fork"].format(workers=workers), RuntimeWarning, stacklevel=3)
            workers = 1
        if workers > 1:
            prepare = getattr(claim, "prepare", None)
            if prepare is not None:                         # the workers inherit what it builds
                prepare()
            ctx = multiprocessing.get_context("fork")
            for _ in range(workers - 1):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(claim, child), daemon=True)
                proc.start()
                child.close()
                self._procs.append(proc)
                self._conns.append(parent)

    @property
    def workers(self) -> int:
        """Processes that assess a batch (this one included); 1 once closed."""
        return len(self._procs) + 1

    def __call__(self, lo: np.ndarray, hi: np.ndarray, uniform: np.ndarray) -> tuple[Assessment, list]:
        """``claim.examine(lo, hi, uniform)`` of the cells ``[lo, hi]`` (B, n), as one process computes it: the
        assessment and the counterexample found in each cell (or None)."""
        if not self._procs or lo.shape[0] < 2 * self.workers:
            return self._claim.examine(lo, hi, uniform)
        cuts = np.array_split(np.arange(lo.shape[0]), self.workers)
        try:
            for conn, proc, part in zip(self._conns, self._procs, cuts[1:]):
                try:
                    conn.send((lo[part], hi[part], uniform[part]))
                except OSError:
                    raise _died(proc) from None
            parts = [self._claim.examine(lo[cuts[0]], hi[cuts[0]], uniform[cuts[0]])]
            replies = [self._reply(conn, proc) for conn, proc in zip(self._conns, self._procs)]
        except BaseException:
            self.close()                      # a worker may still owe a reply: never read it as the next one's
            raise
        failed = [value for status, value in replies if status != "ok"]
        if failed:
            self.close()
            raise RuntimeError(MESSAGES["failed"].format(detail=failed[0]))
        parts += [value for _, value in replies]
        return Assessment.concatenate([a for a, _ in parts]), [c for _, found in parts for c in found]

    @staticmethod
    def _reply(conn, proc):
        """A worker's ``(status, value)``; RuntimeError if its process ended."""
        try:
            return conn.recv()
        except (EOFError, OSError):
            raise _died(proc) from None

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        for conn in self._conns:
            try:
                conn.send(None)
                conn.close()
            except OSError:
                pass
        for proc in self._procs:
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
        self._procs, self._conns = [], []

    def __enter__(self) -> ParallelAssess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
