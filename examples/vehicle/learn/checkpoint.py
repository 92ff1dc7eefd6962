"""Policy checkpoints of the vehicle case study: tensors and plain values only, read without running code.

A checkpoint is one ``torch.save`` file holding a dict:

=========  ============================================================================================
key        value
=========  ============================================================================================
format     :data:`FORMAT`
config     dict of str -> str, int, float, bool or None: the :class:`~examples.vehicle.learn.train.TrainConfig`
model      dict of str -> Tensor: the policy's ``state_dict``
history    list of dicts: one training record per epoch
epoch      int >= 0: epochs trained
optim      dict, training checkpoints only: the optimiser's ``state_dict`` (exported policies leave it out)
=========  ============================================================================================

:func:`read_checkpoint` loads with ``torch.load(weights_only=True)``: the unpickler rebuilds tensors, containers
and numbers only and refuses every other global, so a file crafted to run code while loading is rejected before
any of it runs. Every failure (no file, a directory, truncated or crafted bytes, another format, a wrong entry)
raises :class:`CheckpointError` naming the file. There is no reader for files without the ``format`` entry.
"""

from __future__ import annotations

import os
import pickle
import re
import tempfile
import warnings
from pathlib import Path

__all__ = ["FORMAT", "MESSAGES", "CheckpointError", "write_checkpoint", "read_checkpoint"]

FORMAT = "hocbf.vehicle.policy/1"   #: ``format`` entry of every policy checkpoint
_RETRAIN = "re-create it with `python -m examples.vehicle train`"

MESSAGES = {
    "missing": "checkpoint {path} does not exist; " + _RETRAIN,
    "not_file": "checkpoint {path} is not a file (a directory?); give the path of a policy_<key>.pt file",
    "unsafe": "checkpoint {path} was refused: it holds {what}, which a policy checkpoint never contains and which "
              "would run code if loaded; use only checkpoints written by `python -m examples.vehicle train`",
    "unreadable": "checkpoint {path} is not a readable torch.save file ({why}): it is truncated or corrupt; "
                  "delete it and " + _RETRAIN,
    "format": "checkpoint {path} has format {found!r}, expected {expected!r} (files written before this format "
              "are not read); " + _RETRAIN,
    "entry": "checkpoint {path}: entry {key!r} must be {what}, got {got}; " + _RETRAIN,
    "optim": "checkpoint {path} has no optimiser state (an exported policy, e.g. from examples/vehicle/assets): "
             "pass its directory as --init to warm-start from it, or delete it to train from scratch",
    "policy": "checkpoint {path} does not fit a DrivingPolicy ({why}); " + _RETRAIN,
}


class CheckpointError(ValueError):
    """A policy checkpoint is missing, unreadable, unsafe, of another format or malformed."""


def write_checkpoint(payload: dict, path: str | os.PathLike) -> Path:
    """Write ``payload`` (the entries of the module table but ``format``) to ``path`` atomically.

    Parameters
    ----------
    payload : dict
        ``config``, ``model``, ``history``, ``epoch`` and optionally ``optim``.
    path : path
        Destination ``.pt`` file; its directory is created if needed.

    Returns
    -------
    Path
        ``path``.
    """
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save({"format": FORMAT, **payload}, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_checkpoint(path: str | os.PathLike) -> dict:
    """Read and check a checkpoint written by :func:`write_checkpoint`; never runs code from the file.

    Parameters
    ----------
    path : path
        A ``policy_<key>.pt`` file.

    Returns
    -------
    dict
        The entries of the module table (tensors on the CPU).

    Raises
    ------
    CheckpointError
        If the file is missing, not a regular file, truncated, asks for anything but tensors and plain values,
        has another ``format`` or a malformed entry.
    """
    import torch

    path = Path(path)
    if not path.exists():
        raise CheckpointError(MESSAGES["missing"].format(path=path))
    if not path.is_file():
        raise CheckpointError(MESSAGES["not_file"].format(path=path))
    try:
        with warnings.catch_warnings():           # torch warns about the pickle protocol of foreign files
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, OSError, EOFError, RuntimeError, ValueError, TypeError, KeyError,
            IndexError) as exc:
        refused = re.search(r"GLOBAL (\S+)", str(exc)) if isinstance(exc, pickle.UnpicklingError) else None
        if refused:                                 # the restricted unpickler stopped an import of code
            raise CheckpointError(MESSAGES["unsafe"].format(path=path, what=f"the global {refused.group(1)}")) from None
        why = f"{type(exc).__name__}: {_detail(exc)}"
        raise CheckpointError(MESSAGES["unreadable"].format(path=path, why=why)) from None
    _check(state, path)
    return state


def _detail(exc: Exception) -> str:
    """The first line of ``exc`` (torch's text around a restricted-unpickler failure says nothing useful here)."""
    if isinstance(exc, pickle.UnpicklingError):
        return "bytes that are not a pickle of tensors and plain values"
    return (str(exc).splitlines() or ["no data"])[0]


def _check(state, path: Path) -> None:
    """Raise :class:`CheckpointError` unless ``state`` has the entries of the module table."""
    import torch

    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(MESSAGES["format"].format(path=path, found=found, expected=FORMAT))
    plain = (str, int, float, bool, type(None))
    checks = {
        "config": ("a dict of str -> str, number, bool or None with a str 'variant' and a bool 'lane_cbf'",
                   lambda v: isinstance(v, dict) and all(isinstance(k, str) and isinstance(x, plain)
                                                         for k, x in v.items())
                   and isinstance(v.get("variant"), str) and isinstance(v.get("lane_cbf"), bool)),
        "model": ("a dict of str -> Tensor",
                  lambda v: isinstance(v, dict) and all(isinstance(k, str) and isinstance(x, torch.Tensor)
                                                        for k, x in v.items())),
        "history": ("a list of dicts", lambda v: isinstance(v, list) and all(isinstance(r, dict) for r in v)),
        "epoch": ("an int >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
        "optim": ("a dict", lambda v: isinstance(v, dict)),
    }
    for key, (what, ok) in checks.items():
        if key == "optim" and key not in state:
            continue
        value = state.get(key)
        if not ok(value):
            got = "nothing" if key not in state else f"{type(value).__name__} {_short(value)}"
            raise CheckpointError(MESSAGES["entry"].format(path=path, key=key, what=what, got=got))


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
