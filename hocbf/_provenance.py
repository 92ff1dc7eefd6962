"""Private: where a result came from (command line, machine, date, versions, code), for results files.

Every command of the case studies and every benchmark that writes results records :func:`run_info` (in its JSON)
and :func:`markdown_lines` (at the head of its markdown), so that a number can always be traced to the command,
the machine and the date that produced it. Only the standard library is imported; package versions are looked
up when asked for (an already imported module's ``__version__``, else the installed distribution's metadata),
so recording them imports nothing.

Example
-------
>>> info = run_info(command_line("python -m examples.vehicle", ["demo", "--out", "out/demo"]))
>>> info["command"]
'python -m examples.vehicle demo --out out/demo'
>>> sorted(info)
['command', 'cpus', 'date', 'git', 'load_average', 'machine', 'versions']
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

__all__ = ["command_line", "machine", "processor", "git_commit", "versions", "utc_timestamp", "run_info",
           "markdown_lines"]

_ROOT = Path(__file__).resolve().parents[1]        # the repository (or site-packages) holding hocbf
_GIT_TIMEOUT_S = 5.0
_DISTRIBUTIONS = {"cv2": "opencv-python-headless", "rerun": "rerun-sdk"}   # import name -> distribution


def command_line(prog: str, argv: Sequence[str] | None = None) -> str:
    """``prog`` followed by ``argv`` (default ``sys.argv[1:]``), each argument shell-quoted where needed."""
    argv = sys.argv[1:] if argv is None else argv
    return " ".join([prog, *(shlex.quote(str(a)) for a in argv)])


def processor() -> str:
    """The CPU model: ``platform.processor()``, else the first ``model name`` of ``/proc/cpuinfo``, else
    ``"unknown CPU"``."""
    name = platform.processor()
    if name and name != platform.machine():
        return name
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return name or "unknown CPU"


def machine() -> str:
    """One line: architecture, CPU model, logical CPU count and operating system."""
    return (f"{platform.machine()}, {processor()}, {os.cpu_count()} logical CPUs, "
            f"{platform.system()} {platform.release()}")


def git_commit(root: str | os.PathLike | None = None) -> str | None:
    """Short commit of the git checkout at ``root`` (default: the one holding :mod:`hocbf`), with ``+modified``
    when tracked files differ from it; None without git, outside a checkout, or if git takes over 5 s."""
    root = _ROOT if root is None else Path(root)
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=_GIT_TIMEOUT_S)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=_GIT_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    return f"{commit}+modified" if dirty.returncode == 0 and dirty.stdout.strip() else commit


def versions(packages: Sequence[str]) -> dict[str, str | None]:
    """Version of each package (import names, e.g. ``"cv2"``): the imported module's ``__version__``, else the
    installed distribution's; None where neither is found. Imports nothing."""
    out: dict[str, str | None] = {}
    for name in packages:
        version = getattr(sys.modules.get(name), "__version__", None)
        if version is None:
            try:
                version = importlib.metadata.version(_DISTRIBUTIONS.get(name, name))
            except importlib.metadata.PackageNotFoundError:
                version = None
        out[name] = None if version is None else str(version)
    return out


def utc_timestamp() -> str:
    """Now, UTC, ISO 8601 to the second: ``2026-01-31T12:00:00Z``."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def run_info(command: str | None = None, *, packages: Sequence[str] = ("numpy",)) -> dict:
    """The provenance of this run as a JSON-ready dict.

    Parameters
    ----------
    command : str, optional
        The command that runs, e.g. ``command_line("python -m examples.vehicle", argv)``; default this process's
        own command line (the interpreter's name and ``sys.argv``).
    packages : sequence of str
        Import names whose versions are recorded (:func:`versions`).

    Returns
    -------
    dict
        ``command``, ``date`` (``YYYY-MM-DD HH:MM UTC``), ``machine`` (:func:`machine`), ``cpus``,
        ``load_average`` (1, 5, 15 min; None where the platform has none), ``git`` (:func:`git_commit`) and
        ``versions``: ``python`` and each of ``packages`` (a version string, or None).
    """
    if command is None:
        command = command_line(Path(sys.executable).name, sys.argv)
    load = [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None
    return {
        "command": command,
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine(),
        "cpus": os.cpu_count(),
        "load_average": load,
        "git": git_commit(),
        "versions": {"python": platform.python_version(), **versions(packages)},
    }


def markdown_lines(info: dict) -> list[str]:
    """Markdown bullets of a :func:`run_info` dict: command, date, machine, versions and code."""
    return [f"- command: `{info['command']}`",
            f"- date: {info['date']}",
            f"- machine: {info['machine']}; load average {info.get('load_average')}",
            "- versions: " + ", ".join(f"{k} {v}" for k, v in info.get("versions", {}).items()),
            f"- code: git {info.get('git') or 'unknown'}"]
