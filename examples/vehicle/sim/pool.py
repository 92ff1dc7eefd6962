"""Local worker processes that end with their parent: the process pool of dataset generation and evaluation.

:func:`process_pool` is a :class:`concurrent.futures.ProcessPoolExecutor` (spawn context) whose workers exit when
the process that made the pool dies, however it dies (``SIGKILL`` included), instead of finishing their task or
waiting for work forever as orphans. On Linux each worker asks the kernel for ``SIGKILL`` when its parent ends
(``prctl(PR_SET_PDEATHSIG)``); elsewhere a daemon thread in each worker polls the parent id every
:data:`POLL_S` seconds and exits once the worker has been re-parented. Workers only compute and return results
(the parent writes every file), so killing them loses nothing.

Linux sends that signal when the *thread* that started the worker ends, and the pool starts workers in the thread
that submits work: submit from a thread that outlives the pool (the callers here submit from the thread that
collects the results).
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import ctypes.util
import multiprocessing as mp
import os
import signal
import sys
import threading
import time

__all__ = ["POLL_S", "process_pool"]

POLL_S = 0.5                 #: parent check period of the portable watchdog (s)
_PR_SET_PDEATHSIG = 1        # <linux/prctl.h>


def process_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A spawn-context process pool of ``workers`` (>= 1) processes that die with the calling process."""
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                  initializer=_die_with_parent, initargs=(os.getpid(),))


def _die_with_parent(parent: int) -> None:
    """Worker initializer: arrange to exit when process ``parent`` ends (and exit now if it already has)."""
    if not _parent_death_signal():
        threading.Thread(target=_watch, args=(parent,), name="parent-watchdog", daemon=True).start()
    if os.getppid() != parent:              # the parent died before the signal was armed
        os._exit(1)


def _parent_death_signal() -> bool:
    """Ask Linux to send this process ``SIGKILL`` when its parent ends; False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_S)
    os._exit(1)
