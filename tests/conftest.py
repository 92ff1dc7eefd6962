"""Test-session hygiene and the repository root, shared by every test module."""

import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The repository root (the folder holding ``pyproject.toml``), whatever the depth of the test module."""


@pytest.fixture(autouse=True)
def _torch_default_dtype():
    """Every test starts with torch's own default dtype (float32), whatever a module set while being imported.

    Modules that want float64 by default set it in their own autouse fixture, which runs after this one.
    """
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_default_dtype(torch.float32)
    yield
