"""Argument types and shared help texts of the vehicle commands.

Every argument is checked by its ``type=`` function, so a bad command line ends in one ``usage`` line and an
``error:`` line naming the argument (exit code 2). :func:`integer`, :func:`real`, :func:`existing_file`,
:func:`existing_dir`, :func:`output_dir`, :func:`output_file` and :func:`obstacle_range` raise
:class:`argparse.ArgumentTypeError` with a message of :data:`MESSAGES`. :data:`HELP` is the help text of an
option that a command adds without one (``--seed``, ``--episodes``, ... mean the same in every command).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

__all__ = ["MESSAGES", "HELP", "integer", "real", "existing_file", "existing_dir", "output_dir", "output_file",
           "obstacle_range", "add_executor_arguments"]

MESSAGES = {
    "integer": "must be an integer >= {low}, got {text!r}",
    "real": "must be a finite number in {interval}, got {text!r}",
    "file": "{text!r} is not an existing file",
    "dir": "{text!r} is not an existing directory",
    "output_dir": "{text!r} is an existing file; give a directory (it is created if needed)",
    "output_file": "{text!r} is an existing directory; give a file name",
    "output_parent": "{text!r} cannot be created: {parent!r} is a file, not a directory",
    "obstacles": "takes N or LOW-HIGH with {low} <= LOW <= HIGH, got {text!r}",
}

HELP = {    #: option -> help text, used where a command adds the option without one
    "--out": "output directory (created if needed)",
    "--episodes": "number of episodes",
    "--steps": "step limit per episode, 0.1 s each",
    "--seed": "random seed",
    "--workers": "worker processes",
    "--road": "road of each episode: random curvature, straight, S-bend, or a mix of the three",
    "--nmpc-solver": "NLP solver of the NMPC expert",
    "--executor": "run the episodes in local worker processes or on a Ray cluster",
    "--ray-address": "Ray cluster address, e.g. auto or host:6379 (default: start a local instance)",
    "--image-size": "camera image height and width (pixels)",
    "--title": "title of the markdown file",
    "--epochs": "training epochs",
    "--batch-size": "training batch size (frames)",
    "--lr": "learning rate of the optimiser",
    "--weight-decay": "weight decay of the optimiser",
    "--val-fraction": "fraction of the episodes held out for validation",
    "--test-fraction": "fraction of the episodes held out for the test",
    "--no-progress": "no progress bars",
    "--variants": "policy variants to evaluate",
    "--eval-episodes": "episodes of the closed-loop evaluation per variant",
}


def integer(low: int) -> Callable[[str], int]:
    """``type=`` of an integer argument ``>= low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(MESSAGES["integer"].format(low=low, text=text))
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def real(low: float, high: float = math.inf, *, open_low: bool = False, open_high: bool = True
         ) -> Callable[[str], float]:
    """``type=`` of a finite float in ``[low, high]`` (``open_low`` / ``open_high`` exclude the ends)."""
    interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        inside = (low < value if open_low else low <= value) and (value < high if open_high else value <= high)
        if not (math.isfinite(value) and inside):
            raise argparse.ArgumentTypeError(MESSAGES["real"].format(interval=interval, text=text))
        return value

    parse.__name__ = f"number in {interval}"
    return parse


def existing_file(text: str) -> Path:
    """``type=`` of a path that must be an existing regular file."""
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(MESSAGES["file"].format(text=text))
    return Path(text)


def existing_dir(text: str) -> Path:
    """``type=`` of a path that must be an existing directory."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(MESSAGES["dir"].format(text=text))
    return Path(text)


def output_dir(text: str) -> Path:
    """``type=`` of an output directory: an existing directory, or a path that can be created as one."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(MESSAGES["output_dir"].format(text=text))
    _check_parents(path, text)
    return path


def output_file(text: str) -> Path:
    """``type=`` of an output file: not an existing directory, its parents directories or creatable."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(MESSAGES["output_file"].format(text=text))
    _check_parents(path, text)
    return path


def _check_parents(path: Path, text: str) -> None:
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(MESSAGES["output_parent"].format(text=text, parent=str(parent)))
            return


def obstacle_range(low: int) -> Callable[[str], int | tuple[int, int]]:
    """``type=`` of ``--obstacles``: ``"N"`` -> N, ``"LOW-HIGH"`` -> (LOW, HIGH), all ``>= low``."""
    def parse(text: str):
        try:
            lo, hi = (int(v) for v in text.split("-", 1)) if "-" in text else (int(text), int(text))
        except ValueError:
            lo = hi = None
        if lo is None or not low <= lo <= hi:
            raise argparse.ArgumentTypeError(MESSAGES["obstacles"].format(low=low, text=text))
        return (lo, hi) if "-" in text else lo

    parse.__name__ = "N or LOW-HIGH"
    return parse


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """``--executor {local,ray}`` and ``--ray-address`` (:func:`examples.vehicle.sim.executors.run_tasks`)."""
    from examples.vehicle.sim.executors import EXECUTORS

    p.add_argument("--executor", choices=EXECUTORS, default="local", help=HELP["--executor"])
    p.add_argument("--ray-address", default=None, help=HELP["--ray-address"])
