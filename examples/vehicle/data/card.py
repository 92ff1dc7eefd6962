"""The dataset card ``DIR/card.json``: counts, ranges, seeds, camera, field units, per-shard episode ranges and
checksums, and the record of every run; built from the shards, read and checked.

A missing or corrupt (truncated, hand-edited) card is rebuilt by a re-run of ``generate`` from the shard files that
match the settings.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from pathlib import Path

import numpy as np

from examples.vehicle.camera.appearance import Randomization
from examples.vehicle.camera.geometry import CameraConfig
from examples.vehicle.constants import DT
from examples.vehicle.data.config import APPEARANCE_STREAM, MIX_STREAM, POSE_STREAM, DatasetConfig
from examples.vehicle.data.labels import MASK_WINDOW, PRESENT_WINDOW
from examples.vehicle.data.schema import (
    CARD_NAME,
    EPISODE_FIELDS,
    FORMAT,
    GENERATOR_VERSION,
    STEP_FIELDS,
    DatasetError,
    DatasetNotFoundError,
    code_version,
    shard_path,
)
from examples.vehicle.data.store import sha256_of, shard_meta
from examples.vehicle.sim.simulate import END_REASONS
from hocbf._provenance import utc_timestamp

__all__ = ["shard_summary", "build_card", "read_card", "previous_card", "shard_complete"]


def _finite_range(x: np.ndarray) -> list | None:
    x = x[np.isfinite(x)] if x.dtype.kind == "f" else x.ravel()
    return [x.min().item(), x.max().item()] if x.size else None


def shard_summary(arrays: dict, path: Path, index: int, episodes: tuple[int, int], timings: dict | None) -> dict:
    """Per-shard card entry: episode range, counts, ranges of every field over the valid steps, checksum."""
    valid = arrays["valid"].astype(bool)
    ranges = {k: _finite_range(np.asarray(arrays[k])[valid]) for k in STEP_FIELDS if k != "image"}
    ranges["image"] = _finite_range(arrays["image"][valid]) if valid.any() else None
    ranges.update({k: _finite_range(np.asarray(arrays[k])) for k in EPISODE_FIELDS})
    status = arrays["expert_status"][valid]
    end = arrays["end_reason"]
    counts = {
        "episodes": int(valid.shape[0]), "images": int(valid.sum()),
        "episodes_with_obstacles": int((arrays["n_obstacles"] > 0).sum()),
        "present_steps": int(arrays["present"].sum()), "ds_mask_steps": int(arrays["ds_mask"].sum()),
        "crashes": int((end == 1).sum()), "off_lane": int((end == 2).sum()),
        "expert_fallback_steps": int((status == 1).sum()), "expert_failed_steps": int((status == 2).sum()),
    }
    entry = {"file": path.name, "index": index, "episodes": list(episodes), "counts": counts, "ranges": ranges,
             "bytes": path.stat().st_size, "sha256": sha256_of(path)}
    if timings:
        entry["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
    return entry


def _merge_ranges(entries: list[dict]) -> dict:
    out: dict = {}
    for e in entries:
        for k, r in e["ranges"].items():
            if r is None:
                out.setdefault(k, None)
            elif out.get(k) is None:
                out[k] = list(r)
            else:
                out[k] = [min(out[k][0], r[0]), max(out[k][1], r[1])]
    return out


def build_card(cfg: DatasetConfig, entries: dict, runs: list, created: str) -> dict:
    """The card of ``cfg`` with the shard entries ``entries`` (index -> entry), the ``runs`` so far and the creation
    time."""
    done = [entries[i] for i in sorted(entries)]
    counts = {k: sum(e["counts"][k] for e in done) for k in (done[0]["counts"] if done else [])}
    counts.update(shards_complete=len(done), shards_total=cfg.n_shards, episodes_total=cfg.episodes,
                  steps_per_episode=cfg.steps, frames_stored=sum(e["counts"]["episodes"] for e in done) * cfg.steps)
    rand = Randomization() if cfg.randomize else Randomization.none()
    return {
        "format": FORMAT,
        "generator_version": GENERATOR_VERSION,
        "complete": len(done) == cfg.n_shards,
        "created": created,
        "updated": utc_timestamp(),
        "config": cfg.to_dict(),
        "config_key": cfg.key,
        "code_version": code_version(),
        "dt_s": DT,
        "end_reasons": list(END_REASONS),
        "seeds": {
            "base": cfg.seed,
            "scenario": "episode i: numpy.random.default_rng([seed, i]) (examples.vehicle.sim.scenarios)",
            "obstacle_mix": f"episode i has obstacles iff default_rng([seed, i, {MIX_STREAM}]).random() < "
                            "obstacle_fraction",
            "appearance": f"episode i: SeedSequence([seed, i, {APPEARANCE_STREAM}]).generate_state(1)[0] >> 1",
            **({"pose_jitter": f"episode i: default_rng([seed, i, {POSE_STREAM}]).uniform(-1, 1, (steps, 2)) x "
                               "pose_jitter"} if cfg.renders_off_path else {}),
        },
        "camera": _jsonable(dataclasses.asdict(CameraConfig(image_size=cfg.image_size))),
        "randomization": _jsonable(dataclasses.asdict(rand)),
        "windows_m": {"present": list(PRESENT_WINDOW), "ds_mask": list(MASK_WINDOW)},
        "fields": {
            **{k: {"per": "step", "shape": ["E", "T", "H", "W", 3] if k == "image" else ["E", "T"],
                   "dtype": f.dtype, "unit": f.unit, "description": f.description} for k, f in STEP_FIELDS.items()},
            **{k: {"per": "episode", "shape": ["E", "M", 2] if k == "obstacles" else ["E"], "dtype": f.dtype,
                   "unit": f.unit, "description": f.description} for k, f in EPISODE_FIELDS.items()},
        },
        "counts": counts,
        "ranges": _merge_ranges(done),
        "shards": done,
        "runs": runs,
    }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_jsonable(v) for v in obj]
    return obj


def read_card(directory: str | os.PathLike) -> dict:
    """The dataset card ``DIR/card.json``.

    Raises
    ------
    DatasetNotFoundError
        If ``directory`` or its card does not exist.
    DatasetError
        If the card is not valid JSON or not a card of this format.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetNotFoundError(f"no dataset at {directory}: the directory does not exist; create one with "
                                   f"`python -m examples.vehicle generate --out {directory}`")
    path = directory / CARD_NAME
    if not path.is_file():
        raise DatasetNotFoundError(f"{directory} has no {CARD_NAME}: it is not a dataset (or generation never "
                                   f"finished a shard); run `python -m examples.vehicle generate --out {directory}`")
    card, problem = _parse_card(path)
    if problem is not None:
        raise DatasetError(f"{path} is corrupt ({problem}); re-run generate with the same arguments: it rebuilds "
                           f"{CARD_NAME} from the shard files")
    if card.get("format") != FORMAT:
        raise DatasetError(f"{path} has format {card.get('format')!r}, expected {FORMAT!r}")
    return card


def _parse_card(path: Path) -> tuple[dict | None, str | None]:
    """``(card, None)``, or ``(None, what is wrong)`` if ``path`` is not a JSON object with well-formed shard
    entries (a truncated or hand-edited card)."""
    try:
        card = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"not valid JSON: {exc}"
    if not isinstance(card, dict):
        return None, f"a JSON {type(card).__name__}, not an object"
    shards = card.get("shards", [])
    entry = ("index", "episodes", "file", "counts", "ranges", "sha256")
    if not isinstance(shards, list) or not all(isinstance(e, dict) and all(k in e for k in entry) for e in shards):
        return None, f"'shards' is not a list of entries with {list(entry)}"
    return card, None


def previous_card(out: Path, config: DatasetConfig) -> dict | None:
    """The card already in ``out`` (None if there is none or it is corrupt: it is then rebuilt from the shards);
    raises if it was made with other settings."""
    path = out / CARD_NAME
    if not path.exists():
        if any(out.glob("shard-*.npz")):
            warnings.warn(f"{out} has shards but no {CARD_NAME}; shards that match the settings are reused",
                          RuntimeWarning, stacklevel=3)
        return None
    problem = _parse_card(path)[1]
    if problem is not None:
        warnings.warn(f"{path} is corrupt ({problem}); rebuilding it from the shard files (shards that match the "
                      "settings are reused; the record of earlier runs is lost)", RuntimeWarning, stacklevel=3)
        return None
    card = read_card(out)
    if card.get("config_key") != config.key:
        theirs = card.get("config", {})
        mine = config.to_dict()
        diff = {k: (theirs.get(k), mine[k]) for k in mine if k not in ("episodes", "compress")
                and theirs.get(k) != mine[k]}
        if not diff and card.get("generator_version") != GENERATOR_VERSION:
            diff = {"generator_version": (card.get("generator_version"), GENERATOR_VERSION)}
        text = ", ".join(f"{k}={a!r} there but {b!r} asked" for k, a, b in ((k, *v) for k, v in diff.items()))
        raise DatasetError(f"{out} holds a dataset generated with other settings ({text}); re-run with the same "
                           "settings to resume or extend it, or choose another --out")
    return card


def shard_complete(out: Path, config: DatasetConfig, index: int) -> bool:
    """Whether shard ``index`` of ``out`` is a readable shard of ``config`` (warns when other code wrote it)."""
    path = shard_path(out, index)
    if not path.exists():
        return False
    try:
        meta = shard_meta(path)
    except DatasetError as exc:
        warnings.warn(f"regenerating shard {index}: {exc}", RuntimeWarning, stacklevel=3)
        return False
    ok = meta.get("key") == config.key and meta.get("episodes") == list(config.shard_range(index))
    if ok and meta.get("code_version") != code_version():
        warnings.warn(f"{path.name} was written by other code (code_version {meta.get('code_version')} vs "
                      f"{code_version()}): reused, but its images or labels may differ from new shards; delete the "
                      "shards to regenerate them all with this code", RuntimeWarning, stacklevel=3)
    return ok
