"""Where shards are computed: :func:`examples.vehicle.sim.executors.run_tasks` with one task per shard (in this
process, in local worker processes, or as Ray tasks on a fresh local instance or on a cluster). Workers return shard
arrays; only the calling process writes files, so the card has one writer."""

from __future__ import annotations

from collections.abc import Iterator

from examples.vehicle.data.config import DatasetConfig
from examples.vehicle.data.schema import STEP_FIELDS
from examples.vehicle.data.shard import shard_task
from examples.vehicle.sim.executors import run_tasks

__all__ = ["run_shards"]


def run_shards(cfg: DatasetConfig, pending: list[int], workers: int, executor: str = "local",
               address: str | None = None) -> Iterator:
    """Shards ``pending`` computed by ``workers`` workers of ``executor``: yields ``(index, arrays, timings)`` as
    they finish (``address``: the Ray cluster to join, None for a fresh local instance)."""
    tasks = [(cfg.to_dict(), i) for i in pending]
    results = run_tasks(shard_task, tasks, workers=workers, executor=executor, address=address,
                        store_bytes=_shard_bytes(cfg))
    try:
        for _, shard in results:
            yield shard
    finally:
        results.close()                  # stops the local pool or the Ray instance it started


def _shard_bytes(cfg: DatasetConfig) -> int:
    H, W = cfg.image_size
    return cfg.shard_episodes * cfg.steps * (H * W * 3 + 4 * len(STEP_FIELDS))
