"""One report object that gathers feasibility results, prints a readable summary and keeps figure paths."""

from __future__ import annotations

from pathlib import Path

__all__ = ["FeasibilityReport"]


class FeasibilityReport:
    """Sections of results (anything with ``describe()``, or text) and figures, in order.

    Parameters
    ----------
    title : str

    Examples
    --------
    >>> rep = FeasibilityReport("ACC")
    >>> _ = rep.add("note", "the plain QP turns infeasible at 7.5 s")
    >>> print(rep.summary())
    # ACC
    <BLANKLINE>
    ## note
    the plain QP turns infeasible at 7.5 s
    """

    def __init__(self, title: str):
        self._title = str(title)
        self._sections: list[tuple[str, object]] = []
        self._figures: list[tuple[Path, str]] = []

    @property
    def title(self) -> str:
        return self._title

    @property
    def sections(self) -> tuple[tuple[str, object], ...]:
        return tuple(self._sections)

    @property
    def figures(self) -> tuple[tuple[Path, str], ...]:
        """``(path, caption)`` of every figure added."""
        return tuple(self._figures)

    def add(self, heading: str, item) -> FeasibilityReport:
        """Append a section: a result with ``describe()``, a string, or a list of them.

        Parameters
        ----------
        heading : str
            Title of the section.
        item : str, object with ``describe()``, or list or tuple of those
            The content; a list gives one paragraph per element.

        Returns
        -------
        FeasibilityReport
            This report (calls chain).
        """
        if not (isinstance(item, str) or hasattr(item, "describe") or isinstance(item, (list, tuple))):
            raise TypeError(f"item must be a str, have describe(), or be a list of those; got {type(item).__name__}")
        self._sections.append((str(heading), item))
        return self

    def add_figure(self, path, caption: str) -> FeasibilityReport:
        """Record a figure written elsewhere (e.g. by :func:`feasibility.plot_region_slice`).

        Parameters
        ----------
        path : str or pathlib.Path
            Where the figure file is (it is listed, not read or copied).
        caption : str
            One line describing the figure.

        Returns
        -------
        FeasibilityReport
            This report (calls chain).
        """
        self._figures.append((Path(path), str(caption)))
        return self

    @staticmethod
    def _text(item) -> str:
        if isinstance(item, str):
            return item
        if isinstance(item, (list, tuple)):
            return "\n".join(FeasibilityReport._text(i) for i in item)
        return item.describe()

    def summary(self) -> str:
        """The whole report as Markdown-ish text."""
        parts = [f"# {self._title}"]
        for heading, item in self._sections:
            parts.append(f"\n## {heading}\n{self._text(item)}")
        if self._figures:
            parts.append("\n## figures")
            parts += [f"- {p}: {c}" for p, c in self._figures]
        return "\n".join(parts)

    def __str__(self) -> str:
        return self.summary()

    def save(self, path) -> Path:
        """Write :meth:`summary` to ``path`` (parent folders created).

        Parameters
        ----------
        path : str or pathlib.Path
            The text file to write (overwritten if it exists).

        Returns
        -------
        pathlib.Path
            The path written.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.summary() + "\n")
        return path
