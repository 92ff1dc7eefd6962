"""Test-session hygiene, the repository root and the C compiler, shared by every test module."""

import os
import shutil
import sys
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("derandomized", derandomize=True)
settings.load_profile("derandomized")      # every @given test draws the same examples in every run (no flaky draws)

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The repository root (the folder holding ``pyproject.toml``), whatever the depth of the test module."""
COMPILER = os.environ.get("HOCBF_CC") or "cc"
"""The C compiler the exported filters are built with (``HOCBF_CC``, as :mod:`hocbf.export`'s harness uses)."""
needs_cc = pytest.mark.skipif(shutil.which(COMPILER) is None,
                              reason=f"no C compiler {COMPILER!r} on PATH: the exported library cannot be built")


@pytest.fixture(autouse=True)
def _torch_default_dtype():
    """Every test starts with torch's own default dtype (float32), whatever a module set while being imported.

    Modules that want float64 by default set it in their own autouse fixture, which runs after this one.
    """
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_default_dtype(torch.float32)
    yield
