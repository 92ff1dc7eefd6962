"""Generate, resume or extend the expert dataset: NMPC-expert episodes rendered by the front camera, in shards.

Each episode is a seeded random scenario (:func:`~examples.vehicle.sim.scenarios.sample_scenarios`): with
probability ``obstacle_fraction`` it has ``n_obstacles`` static cars, otherwise it is lane following only. The
privileged NMPC expert (:class:`~examples.vehicle.expert.nmpc_expert.NMPCExpert`) drives all episodes of a shard in
lockstep (:func:`~examples.vehicle.sim.simulate.simulate`), then every step is rendered by
:class:`~examples.vehicle.camera.renderer.Camera` with domain randomisation seeded per episode
(:mod:`examples.vehicle.data.shard`).

Storage (:mod:`examples.vehicle.data.schema`): ``DIR/shard-00000.npz`` with ``shard_episodes`` consecutive
episodes each, written atomically, and ``DIR/card.json`` (:mod:`examples.vehicle.data.card`), rewritten atomically
after each shard. A re-run with the same arguments skips the complete shards and discards partial temporary files;
a larger ``episodes`` extends the dataset.

Example
-------
>>> cfg = DatasetConfig(episodes=4, steps=10, shard_episodes=2)      # doctest: +SKIP
>>> generate("data/tiny", cfg, workers=2)                              # doctest: +SKIP
>>> data = load_dataset("data/tiny")                                   # doctest: +SKIP
>>> data["image"].shape, data["d"].shape                               # doctest: +SKIP
((4, 10, 80, 200, 3), (4, 10))
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from examples.vehicle.constants import RECORDED_PACKAGES
from examples.vehicle.data.card import build_card, previous_card, shard_complete, shard_summary
from examples.vehicle.data.config import DatasetConfig
from examples.vehicle.data.executors import run_shards
from examples.vehicle.data.schema import CARD_NAME, shard_path
from examples.vehicle.data.store import directory_lock, write_json, write_shard
from hocbf._provenance import run_info, utc_timestamp

__all__ = ["GenerationReport", "generate"]


class GenerationReport(NamedTuple):
    """What :func:`generate` did: the final card, the shards it wrote and those it found complete."""

    card: dict
    generated: list
    skipped: list
    wall_time: float


def generate(out: str | os.PathLike, config: DatasetConfig | None = None, *, workers: int = 1,
             executor: str = "local", ray_address: str | None = None, progress: bool = False,
             on_shard: Callable[[int, Path], None] | None = None, command: str | None = None) -> GenerationReport:
    """Generate (or resume, or extend) the dataset ``config`` in directory ``out``.

    Parameters
    ----------
    out : path
        Dataset directory (created if needed).
    config : DatasetConfig, optional
        What to generate; default :class:`DatasetConfig()` (the ``small`` size).
    workers : int
        Parallel shard generators (>= 1); ``1`` with the local executor runs in this process. The content does
        not depend on it.
    executor : {"local", "ray"}
        ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` (spawn context); ``ray``: Ray tasks, on a
        fresh local Ray instance with ``workers`` CPUs, or on the cluster at ``ray_address`` (which must import
        this repository: install it there or keep it at the same path).
    ray_address : str, optional
        ``ray.init`` address (e.g. ``"auto"``); default start a local instance.
    progress : bool
        tqdm progress bar over episodes.
    on_shard : callable(index, path), optional
        Called after each shard and the card are written.
    command : str, optional
        Command line recorded in the card's ``runs`` with the machine, code and versions (default this
        process's command line).

    Returns
    -------
    GenerationReport

    Raises
    ------
    DatasetError
        If ``out`` holds a dataset generated with other settings (any setting but ``episodes``).
    """
    config = DatasetConfig() if config is None else config
    if not isinstance(config, DatasetConfig):
        raise TypeError(f"config must be a DatasetConfig, got {type(config).__name__}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if executor not in ("local", "ray"):
        raise ValueError(f"executor must be 'local' or 'ray', got {executor!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with directory_lock(out):
        for tmp in out.glob(".*.tmp"):                              # partial writes of an interrupted run
            tmp.unlink()
        old = previous_card(out, config)
        entries = {e["index"]: e for e in (old or {}).get("shards", []) if e["index"] < config.n_shards}
        entries = {i: e for i, e in entries.items() if e["episodes"] == list(config.shard_range(i))}
        skipped = []
        for i in range(config.n_shards):
            if shard_complete(out, config, i):
                if i not in entries:                                  # written, but the card never saw it
                    with np.load(shard_path(out, i), allow_pickle=False) as z:
                        arrays = {k: z[k] for k in z.files}
                    entries[i] = shard_summary(arrays, shard_path(out, i), i, config.shard_range(i), None)
                skipped.append(i)
            else:
                entries.pop(i, None)
        pending = [i for i in range(config.n_shards) if i not in entries]
        created = (old or {}).get("created", utc_timestamp())
        runs = list((old or {}).get("runs", []))
        info = run_info(command, packages=RECORDED_PACKAGES)
        run = {"started": utc_timestamp(), **{k: info[k] for k in ("command", "machine", "git", "versions")},
               "executor": executor, "workers": int(workers),
               "shards_generated": 0, "images_generated": 0, "wall_s": 0.0, "images_per_s": None}
        runs.append(run)
        write_json(out / CARD_NAME, build_card(config, entries, runs, created))
        results = run_shards(config, pending, int(workers), executor, ray_address)
        bar = None
        if progress and pending:
            from tqdm.auto import tqdm

            bar = tqdm(total=sum(np.diff(config.shard_range(i))[0] for i in pending), desc="generate", unit="ep")
        generated = []
        try:
            for index, arrays, timings in results:
                path = shard_path(out, index)
                write_shard(path, arrays, config.compress)
                entries[index] = shard_summary(arrays, path, index, config.shard_range(index), timings)
                generated.append(index)
                wall = time.perf_counter() - start
                run.update(shards_generated=len(generated), wall_s=round(wall, 2),
                           images_generated=run["images_generated"] + entries[index]["counts"]["images"])
                run["images_per_s"] = round(run["images_generated"] / max(wall, 1e-9), 2)
                card = build_card(config, entries, runs, created)
                write_json(out / CARD_NAME, card)
                if bar is not None:
                    bar.update(entries[index]["counts"]["episodes"])
                    bar.set_postfix(images_per_s=run["images_per_s"])
                if on_shard is not None:
                    on_shard(index, path)
        finally:
            if bar is not None:
                bar.close()
            close = getattr(results, "close", None)
            if close is not None:
                close()
        run["finished"] = utc_timestamp()
        card = build_card(config, entries, runs, created)
        write_json(out / CARD_NAME, card)
    return GenerationReport(card, generated, skipped, time.perf_counter() - start)
