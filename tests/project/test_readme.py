"""The README's quick start runs as written."""

import re

from tests.conftest import REPO_ROOT

README = REPO_ROOT / "README.md"


def test_quick_start_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2, "README lost its python blocks"
    scope: dict = {}
    for i, block in enumerate(blocks):     # later blocks build on the quick start's names
        exec(compile(block, f"README python block {i}", "exec"), scope)
    assert "relative degree 2" in capsys.readouterr().out
