"""Where independent tasks run: in this process, in local worker processes, or as Ray tasks.

Dataset generation (one task per shard) and the closed-loop evaluation (one task per chunk of episodes) both map a
picklable module-level function over a list of argument tuples and collect the results as they finish; the caller
alone writes files, so killing workers loses nothing. The three places:

- ``"local"`` with one worker: the tasks one after the other in this process;
- ``"local"`` with more: :func:`examples.vehicle.sim.pool.process_pool` (spawn context, workers end when this
  process dies);
- ``"ray"``: a fresh local Ray instance with ``workers`` CPUs, shut down afterwards, or the running cluster at
  ``address`` (every node must be able to import this repository: a checkout at the same path, or an installed
  copy; the repository root is put on the workers' ``PYTHONPATH``). A failed task is retried twice, as Ray's
  ``max_retries`` does for a worker that died.

Results do not depend on the place: every task depends only on its arguments.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from examples.vehicle.sim.pool import process_pool

__all__ = ["EXECUTORS", "MESSAGES", "run_tasks"]

EXECUTORS = ("local", "ray")     #: the accepted values of ``executor``

MESSAGES = {
    "executor": "executor must be one of {choices}, got {got!r}",
    "workers": "workers must be an integer >= 1, got {got!r}",
    "ray": "executor='ray' needs Ray: pip install 'ray[default]'",
}

_RAY_MIN_STORE = 256 << 20       # bytes: Ray's object store of a fresh local instance, at least


def run_tasks(fn: Callable, tasks: Sequence[tuple], *, workers: int = 1, executor: str = "local",
              address: str | None = None, store_bytes: int = 0) -> Iterator[tuple[int, object]]:
    """``fn(*args)`` for every ``args`` of ``tasks``, yielded as ``(index into tasks, result)`` as they finish.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function.
    tasks : sequence of tuple
        The arguments of each call.
    workers : int
        Local processes, or the CPUs of a fresh local Ray instance (>= 1).
    executor : {"local", "ray"}
        Where the calls run (module docstring).
    address : str, optional
        The Ray cluster to join (``"auto"`` or ``"host:port"``); None starts a fresh local instance.
    store_bytes : int
        Bytes the results may need in Ray's object store at once (a fresh local instance gets twice that, at least
        256 MiB).

    Returns
    -------
    generator of (int, object)
        Closing it (``.close()``) stops the local workers, or the Ray instance it started, at once.

    Raises
    ------
    ValueError
        ``executor`` is not one of :data:`EXECUTORS` or ``workers`` is not an integer >= 1.
    ImportError
        ``executor="ray"`` without Ray installed.
    """
    if executor not in EXECUTORS:
        raise ValueError(MESSAGES["executor"].format(choices=EXECUTORS, got=executor))
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(MESSAGES["workers"].format(got=workers))
    if not tasks or (executor == "local" and workers == 1):
        return _run_inline(fn, tasks)
    if executor == "ray":
        return _run_ray(fn, tasks, int(workers), address, store_bytes)
    return _run_local(fn, tasks, int(workers))


def _run_inline(fn: Callable, tasks: Sequence[tuple]) -> Iterator[tuple[int, object]]:
    for i, args in enumerate(tasks):
        yield i, fn(*args)


def _run_local(fn: Callable, tasks: Sequence[tuple], workers: int) -> Iterator[tuple[int, object]]:
    from concurrent.futures import as_completed

    pool = process_pool(min(workers, len(tasks)))
    try:
        futures = {pool.submit(fn, *args): i for i, args in enumerate(tasks)}
        for future in as_completed(futures):
            yield futures[future], future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _repo_root() -> str:
    return str(Path(__file__).resolve().parents[3])


def _run_ray(fn: Callable, tasks: Sequence[tuple], workers: int, address: str | None,
             store_bytes: int) -> Iterator[tuple[int, object]]:
    try:
        import ray
    except ImportError:
        raise ImportError(MESSAGES["ray"]) from None
    started = False
    if not ray.is_initialized():
        path = os.pathsep.join(p for p in (_repo_root(), os.environ.get("PYTHONPATH", "")) if p)
        kwargs = {"runtime_env": {"env_vars": {"PYTHONPATH": path}}, "include_dashboard": False,
                  "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=workers, object_store_memory=max(_RAY_MIN_STORE, 2 * int(store_bytes)))
        ray.init(address=address, **kwargs)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(fn)
        refs = {remote.remote(*args): i for i, args in enumerate(tasks)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield refs[done[0]], ray.get(done[0])
    finally:
        if started:
            ray.shutdown()
