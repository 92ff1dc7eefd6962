"""Files of the expert dataset: atomic writes, the directory lock, checksums and shard metadata.

Every file is written to a temporary file beside it, fsynced and renamed over the old one (:func:`os.replace`),
so a reader never sees half a shard or half a card; one generator at a time holds ``DIR/.lock``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from examples.vehicle.data.schema import FORMAT, DatasetError

__all__ = ["atomic_write", "write_shard", "write_json", "directory_lock", "sha256_of", "shard_meta"]


def atomic_write(path: Path, write: Callable) -> None:
    """Write ``path`` through ``write(file)`` into a temporary file beside it, fsync, then rename over it."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())                  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):               # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_shard(path: Path, arrays: dict, compress: bool) -> None:
    """Write the shard ``arrays`` to ``path`` atomically (``compress``: ``numpy.savez_compressed``)."""
    save = np.savez_compressed if compress else np.savez
    atomic_write(path, lambda f: save(f, **arrays))


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` as JSON atomically (NaN refused)."""
    text = json.dumps(data, indent=1, sort_keys=False, allow_nan=False) + "\n"
    atomic_write(path, lambda f: f.write(text.encode()))


@contextlib.contextmanager
def directory_lock(directory: Path):
    """An exclusive advisory lock on ``DIR/.lock`` (released when the process ends, even if killed)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(directory / ".lock", "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DatasetError(f"another generator is writing {directory}; wait for it or use another --out") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def shard_meta(path: Path) -> dict:
    """The ``_meta`` entry of a shard file; raises DatasetError if the file is not a readable shard."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["_meta"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise DatasetError(f"{path} is not a readable dataset shard ({type(exc).__name__}: {exc}); delete it "
                           "and re-run generate with the same arguments to regenerate it") from None
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{path} has format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta
