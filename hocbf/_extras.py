"""Optional dependencies: import one, or say which extra of the package to install.

``import hocbf`` needs only the core dependencies; a feature that needs an optional one calls :func:`require` at
its first use, so a base install reports ``pip install "hocbf[torch]"`` instead of ``No module named 'torch'``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from hocbf.errors import MissingExtraError

__all__ = ["EXTRAS", "MESSAGES", "require"]

EXTRAS = {          #: top-level module -> the extra of ``pyproject.toml`` that installs it
    "torch": "torch",
    "cv2": "vision",
    "matplotlib": "viz",
    "rerun": "viz",
    "shapely": "vehicle",
    "gymnasium": "gym",
    "ray": "ray",
    "z3": "verify",
}

MESSAGES = {
    "missing": '{feature} needs {module!r}, which is not installed; install it with: pip install "hocbf[{extra}]"',
    "unknown": "module must be one of {choices} (the modules of the optional extras), got {got!r}",
}


def require(module: str, feature: str) -> ModuleType:
    """Import the optional dependency ``module`` for ``feature``, or raise naming the extra that installs it.

    Parameters
    ----------
    module : str
        Top-level module name, a key of :data:`EXTRAS` (e.g. ``"torch"``, ``"cv2"``).
    feature : str
        What needs it, as the user wrote it (e.g. ``"hocbf.nn"``); it starts the error message.

    Returns
    -------
    module
        The imported module.

    Raises
    ------
    MissingExtraError
        ``module`` is not installed (an :class:`ImportError`); the message names ``pip install "hocbf[extra]"``.
        An installed module that fails while importing re-raises its own error unchanged.
    ValueError
        ``module`` is not the module of an extra.

    Examples
    --------
    >>> torch = require("torch", feature="hocbf.nn")    # doctest: +SKIP
    """
    if module not in EXTRAS:
        raise ValueError(MESSAGES["unknown"].format(choices=sorted(EXTRAS), got=module))
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:      # the module is there but one of its own imports is missing: its error is clearer
            raise
        raise MissingExtraError(MESSAGES["missing"].format(feature=feature, module=module,
                                                           extra=EXTRAS[module])) from exc
