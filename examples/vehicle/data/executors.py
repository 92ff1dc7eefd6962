"""Where shards are computed: in this process, in local worker processes (:func:`examples.vehicle.sim.pool.
process_pool`: spawn context, workers end when the generating process dies), or as Ray tasks on a fresh local
instance or on a cluster (every node must be able to import this repository, e.g. a checkout at the same path or
an installed copy). Workers return shard arrays; only the calling process writes files, so the card has one
writer."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from examples.vehicle.data.config import DatasetConfig
from examples.vehicle.data.schema import STEP_FIELDS
from examples.vehicle.data.shard import generate_shard, shard_task
from examples.vehicle.sim.pool import process_pool

__all__ = ["run_inline", "run_local", "run_ray"]


def run_inline(cfg: DatasetConfig, pending: list[int]) -> Iterator:
    """Shards ``pending`` computed one after the other in this process: yields ``(index, arrays, timings)``."""
    for i in pending:
        yield generate_shard(cfg, i)


def run_local(cfg: DatasetConfig, pending: list[int], workers: int) -> Iterator:
    """Shards ``pending`` computed by ``workers`` local processes (they die with this one), as they finish."""
    from concurrent.futures import as_completed

    if not pending:
        return
    pool = process_pool(min(workers, len(pending)))
    try:
        futures = [pool.submit(shard_task, cfg.to_dict(), i) for i in pending]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _repo_root() -> str:
    return str(Path(__file__).resolve().parents[2])


def run_ray(cfg: DatasetConfig, pending: list[int], workers: int, address: str | None) -> Iterator:
    """Shards ``pending`` computed as Ray tasks (a fresh local instance, or the cluster at ``address``)."""
    try:
        import ray
    except ImportError:
        raise ImportError("--executor ray needs Ray: pip install 'ray[default]'") from None
    if not pending:
        return
    started = False
    if not ray.is_initialized():
        path = os.pathsep.join(p for p in (_repo_root(), os.environ.get("PYTHONPATH", "")) if p)
        kwargs = {"runtime_env": {"env_vars": {"PYTHONPATH": path}}, "include_dashboard": False,
                  "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=workers, object_store_memory=max(256 << 20, 2 * _shard_bytes(cfg)))
        ray.init(address=address, **kwargs)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(shard_task)
        refs = [task.remote(cfg.to_dict(), i) for i in pending]
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def _shard_bytes(cfg: DatasetConfig) -> int:
    H, W = cfg.image_size
    return cfg.shard_episodes * cfg.steps * (H * W * 3 + 4 * len(STEP_FIELDS))
