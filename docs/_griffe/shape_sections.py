"""A griffe extension for the torch-style ``Shape:`` block of the project's layer docstrings.

The ``nn.Module`` docstrings follow torch and list tensor shapes in a ``Shape:`` block after the numpydoc
parameters; the numpy parser would read it as one more parameter. This turns the block into a numpydoc
section titled "Shape", which the docs render as its own box.
"""

from __future__ import annotations

import re

import griffe

_SHAPE = re.compile(r"^Shape:\n((?:[ \t]+\S.*\n?)+)", re.MULTILINE)


def _section(match: re.Match) -> str:
    body = "\n".join(line.strip() for line in match.group(1).splitlines())
    return f"Shape\n-----\n{body}\n"


class ShapeSections(griffe.Extension):
    """Rewrite ``Shape:`` blocks into numpydoc sections before the docstrings are parsed."""

    def on_instance(self, *, node, obj: griffe.Object, agent, **kwargs) -> None:
        if obj.docstring is not None and "Shape:" in obj.docstring.value:
            obj.docstring.value = _SHAPE.sub(_section, obj.docstring.value)
