"""Read the expert dataset: whole fields into memory, several datasets as one, batches of episode sequences."""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from examples.vehicle.data.card import read_card
from examples.vehicle.data.schema import CARD_NAME, EPISODE_FIELDS, STEP_FIELDS, DatasetError
from examples.vehicle.data.store import sha256_of

__all__ = ["load_dataset", "load_datasets", "iterate_sequences"]


def load_dataset(directory: str | os.PathLike, fields: Sequence[str] | None = None, *,
                 shards: Sequence[int] | None = None, verify: bool = False) -> dict[str, np.ndarray]:
    """Read a dataset (its complete shards) into memory.

    Parameters
    ----------
    directory : path
        A directory written by :func:`generate`.
    fields : sequence of str, optional
        Fields to read (see :data:`STEP_FIELDS`, :data:`EPISODE_FIELDS`); default all. Leaving out ``"image"``
        reads a few kB per episode instead of ``T H W 3`` bytes.
    shards : sequence of int, optional
        Shard indices to read; default every complete shard in the card.
    verify : bool
        Check each shard's SHA-256 against the card.

    Returns
    -------
    dict of str -> ndarray
        Step fields (E, T) (``image`` (E, T, H, W, 3)), episode fields (E,) (``obstacles`` (E, M, 2)); the units
        and dtypes of the module table.

    Raises
    ------
    DatasetNotFoundError
        No directory or no card.
    DatasetError
        No complete shard, a listed shard missing or corrupt, a checksum or shape mismatch, an unknown field.
    """
    card = read_card(directory)
    directory = Path(directory)
    known = {**STEP_FIELDS, **EPISODE_FIELDS}
    names = list(known) if fields is None else list(fields)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise DatasetError(f"fields has unknown name(s) {unknown}; known: {list(known)}")
    entries = {e["index"]: e for e in card.get("shards", [])}
    if not entries:
        raise DatasetError(f"{directory} has no complete shard yet; run generate (it resumes) first")
    if shards is None:
        chosen = sorted(entries)
    else:
        chosen = [int(i) for i in shards]
        missing = [i for i in chosen if i not in entries]
        if missing:
            raise DatasetError(f"shards {missing} are not complete shards of {directory} (have {sorted(entries)})")
    T = int(card["config"]["steps"])
    parts: dict[str, list] = {n: [] for n in names}
    for i in chosen:
        entry = entries[i]
        path = directory / entry["file"]
        if not path.is_file():
            raise DatasetError(f"{path} is listed in {CARD_NAME} but missing; re-run generate with the same "
                               "arguments to regenerate it")
        if verify and sha256_of(path) != entry["sha256"]:
            raise DatasetError(f"{path} does not match its checksum in {CARD_NAME} (corrupt or replaced); delete "
                               "it and re-run generate to regenerate it")
        E = entry["episodes"][1] - entry["episodes"][0]
        try:
            with np.load(path, allow_pickle=False) as z:
                for n in names:
                    arr = z[n]
                    lead = (E, T) if n in STEP_FIELDS else (E,)
                    if arr.shape[: len(lead)] != lead:
                        raise DatasetError(f"{path}: field {n!r} has shape {arr.shape}, expected leading {lead}")
                    parts[n].append(arr)
        except DatasetError:
            raise
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{path} is corrupt ({type(exc).__name__}: {exc}); delete it and re-run generate "
                               "with the same arguments to regenerate it") from None
    return {n: np.concatenate(v) for n, v in parts.items()}


def load_datasets(directories: Sequence[str | os.PathLike], fields: Sequence[str] | None = None) -> dict:
    """Several datasets (e.g. a clean and a noise-injected one) as one: episodes concatenated in order.

    Episodes shorter than the longest are padded with ended steps (``valid`` 0, as an episode that ended early:
    NaN in the float fields, -1 in ``expert_status``, zeros elsewhere). Every dataset must have the same image size
    and obstacle slots (the shapes of each field past the episode and step axes); raises :class:`DatasetError`
    naming the first that differs.
    """
    parts = [load_dataset(d, fields) for d in directories]
    if not parts:
        raise ValueError("directories is empty")
    first = parts[0]
    steps = max((p[k].shape[1] for p in parts for k in p if k in STEP_FIELDS), default=0)
    for d, part in zip(directories[1:], parts[1:]):
        for k in first:
            cut = 2 if k in STEP_FIELDS else 1
            if k not in part or part[k].shape[cut:] != first[k].shape[cut:]:
                got = part[k].shape[1:] if k in part else "missing"
                raise DatasetError(f"{d}: field {k!r} has per-episode shape {got}, the first dataset "
                                   f"{directories[0]} has {first[k].shape[1:]}")
    return {k: np.concatenate([_padded(p[k], k, steps) if k in STEP_FIELDS else p[k] for p in parts]) for k in first}


def _padded(a: np.ndarray, name: str, steps: int) -> np.ndarray:
    """Step field ``a`` (E, T, ...) padded to ``steps`` steps with the values of ended steps."""
    if a.shape[1] == steps:
        return a
    fill = np.nan if a.dtype.kind == "f" else (-1 if name == "expert_status" else 0)
    pad = np.full((a.shape[0], steps - a.shape[1]) + a.shape[2:], fill, dtype=a.dtype)
    return np.concatenate([a, pad], axis=1)


def iterate_sequences(data: dict | str | os.PathLike, batch_size: int = 8, seq_len: int | None = None, *,
                      fields: Sequence[str] | None = None, episodes: Sequence[int] | np.ndarray | None = None,
                      shuffle: bool = True, seed: int = 0, drop_last: bool = False, fill_nan: float | None = 0.0,
                      as_torch: bool = True) -> Iterator[tuple]:
    """Batches of episode sequences for a recurrent model: one pass over ``episodes``.

    Parameters
    ----------
    data : dict or path
        Output of :func:`load_dataset`, or a dataset directory (then loaded).
    batch_size : int
        Sequences per batch ``B``.
    seq_len : int, optional
        Length ``T'`` of a random crop from each episode (start uniform so that the crop lies within the valid
        steps where the episode is long enough); default the whole episode.
    fields : sequence of str, optional
        Step fields to return besides the images; default all scalar step fields.
    episodes : sequence of int, optional
        Rows of ``data`` to draw from (e.g. the training split); default all.
    shuffle, seed : bool, int
        Shuffle episode order and crops with ``numpy.random.default_rng(seed)``; use a new seed per epoch.
    drop_last : bool
        Drop a last batch smaller than ``batch_size``.
    fill_nan : float or None
        Replace NaN (steps after the end, ``ds``/``d_obs`` without obstacles) by this value; ``None`` keeps NaN.
        Mask losses with ``valid`` and ``ds_mask``.
    as_torch : bool
        Yield torch tensors (images uint8 (B, T', H, W, 3), fields float32 (B, T')) instead of NumPy arrays.

    Yields
    ------
    images : (B, T', H, W, 3) uint8
    fields : dict of str -> (B, T') float32
    """
    if not isinstance(data, dict):
        data = load_dataset(data)
    if "image" not in data or "valid" not in data:
        raise DatasetError("data must contain 'image' and 'valid' (load them with load_dataset)")
    names = [k for k in STEP_FIELDS if k != "image" and k in data] if fields is None else list(fields)
    missing = [n for n in names if n not in data or n == "image"]
    if missing:
        raise DatasetError(f"fields {missing} are not scalar step fields of data (have {sorted(data)})")
    E, T = data["valid"].shape
    rows = np.arange(E) if episodes is None else np.asarray(episodes, dtype=np.int64)
    if rows.size and (rows.min() < 0 or rows.max() >= E):
        raise IndexError(f"episodes must lie in [0, {E}), got range [{rows.min()}, {rows.max()}]")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    L = T if seq_len is None else int(seq_len)
    if not 1 <= L <= T:
        raise ValueError(f"seq_len must lie in [1, {T}] (the episode length), got {seq_len}")
    rng = np.random.default_rng(seed)
    order = rng.permutation(rows) if shuffle else rows
    n_valid = data["valid"].sum(axis=1)
    for k in range(0, order.size, int(batch_size)):
        idx = order[k: k + int(batch_size)]
        if drop_last and idx.size < batch_size:
            return
        top = np.maximum(np.minimum(n_valid[idx], T) - L, 0)
        starts = rng.integers(0, top + 1) if shuffle else np.zeros(idx.size, dtype=np.int64)
        steps = starts[:, None] + np.arange(L)[None, :]
        images = data["image"][idx[:, None], steps]
        out = {}
        for n in names:
            v = data[n][idx[:, None], steps].astype(np.float32)
            out[n] = v if fill_nan is None else np.nan_to_num(v, nan=fill_nan)
        if as_torch:
            import torch

            images = torch.from_numpy(np.ascontiguousarray(images))
            out = {n: torch.from_numpy(v) for n, v in out.items()}
        yield images, out
