"""Docstring meta-test: every public function, class and method documents its signature in numpydoc.

Public means listed in the ``__all__`` of ``hocbf``, ``feasibility``, ``perception`` or one of their modules
(every public module is imported, so ``hocbf.qp``, ``hocbf.nn``, ``hocbf.backends``, ``hocbf.export`` and
``hocbf.gym`` are included). Each docstring is parsed with numpydoc's parser and must have

* a summary line, and no section numpydoc does not know;
* every parameter of the signature in Parameters (``self``/``cls`` excepted; ``*args``/``**kwargs`` documented
  as such), and no documented parameter that the signature lacks;
* shapes written one way: ``shape (B, q)`` in the type field (a torch-style ``Shape:`` block, as layers have,
  is its own section);
* no references to documents users cannot see (``DESIGN 3.3``, ``issue 6``).
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import inspect
import pkgutil
import re
import warnings

import pytest

numpydoc_docscrape = pytest.importorskip("numpydoc.docscrape", reason="the dev extra installs numpydoc")

PACKAGES = ("hocbf", "feasibility", "perception")
#: the torch-style block of a layer's docstring (rendered as its own section by the docs site)
SHAPE_BLOCK = re.compile(r"^Shape:\n(?:[ \t]+\S.*\n?)+", re.MULTILINE)
#: one dimension of a shape: ``B``, ``q``, ``n_i``, ``3``, ``...``, ``n + k``, ``1 or B``
_DIM = r"(?:\d+|\.\.\.|[a-z](?:_[a-z])?\d*|[A-Z][a-z0-9]{0,2})"
_ENTRY = rf"\s*(?:1 or B|{_DIM}(?:\s*[-+*]\s*{_DIM})*)\s*"
#: a shape tuple, e.g. ``(B, q)`` or ``(n,)`` (a tuple of types or names, ``(lo, hi)``, is not a shape)
TUPLE = re.compile(rf"\((?:{_ENTRY},)+(?:{_ENTRY})?\)")
#: what must stand right before a shape tuple in a type field: ``shape (n,)``, ``shape (q,) or (B, q)``
SHAPE_LEAD = re.compile(r"(?:\bshape|\bshape \(.*(?:\bor|,))\s*$")
INTERNAL_REFERENCE = re.compile(r"\bDESIGN\b(?:\.md)?\s*\d(?:[\d.]*\d)?|\b[Ii]ssue\s*#?\s*\d+|\bNOTES\.md\b")
TYPE_SECTIONS = ("Parameters", "Other Parameters", "Returns", "Yields", "Attributes")


def _modules():
    """Every module of the packages, imported."""
    for package in PACKAGES:
        root = importlib.import_module(package)
        yield root
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."):
            if not any(part.startswith("_") for part in info.name.split(".")):   # private modules: not a surface
                yield importlib.import_module(info.name)


def _ours(obj) -> bool:
    return (getattr(obj, "__module__", None) or "").split(".")[0] in PACKAGES


def _public_objects() -> dict[str, object]:
    """``qualified name -> object`` of the public functions and classes, and of the public methods of the classes."""
    found: dict[str, object] = {}
    for module in _modules():
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or not _ours(obj):
                continue
            found.setdefault(f"{obj.__module__}.{obj.__qualname__}", obj)
    for key, obj in list(found.items()):
        if not inspect.isclass(obj):
            continue
        for name, member in vars(obj).items():
            if isinstance(member, (classmethod, staticmethod)):
                member = member.__func__
            if not name.startswith("_") and inspect.isfunction(member) and _ours(member):
                found.setdefault(f"{key}.{name}", member)
    return found


PUBLIC = _public_objects()


def _record_fields(cls) -> tuple[str, ...]:
    """The fields of a NamedTuple or dataclass (their constructor's parameters, documented as Attributes)."""
    if dataclasses.is_dataclass(cls):
        return tuple(f.name for f in dataclasses.fields(cls))
    return tuple(getattr(cls, "_fields", ()))


def _signature_names(obj) -> list[str] | None:
    """Parameters a docstring must document (``*args`` as ``*args``); None where the signature is not ours."""
    if inspect.isclass(obj):
        if issubclass(obj, (enum.Enum, BaseException)) or _record_fields(obj) or getattr(obj, "_is_protocol", False):
            return None  # enums, errors and records have generated signatures; a protocol is never instantiated
        init = obj.__dict__.get("__init__") or next(
            (vars(base)["__init__"] for base in obj.__mro__[1:] if "__init__" in vars(base) and _ours(base)), None)
        if init is None:
            return None
        obj = init
    names = []
    for p in inspect.signature(obj).parameters.values():
        if p.name in ("self", "cls"):
            continue
        prefix = {p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind, "")
        names.append(prefix + p.name)
    return names


def _documented(entries) -> list[str]:
    """Names of numpydoc entries; ``lo, hi : ...`` documents two."""
    return [part.strip().replace("\\*", "*") for entry in entries for part in entry.name.split(",") if part.strip()]


def _problems(obj) -> list[str]:
    text = inspect.getdoc(obj)
    if not text:
        return ["no docstring"]
    problems = []
    if INTERNAL_REFERENCE.search(text):
        problems.append(f"refers to an internal document: {INTERNAL_REFERENCE.search(text).group(0)!r}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        doc = numpydoc_docscrape.NumpyDocString(SHAPE_BLOCK.sub("", text))
    problems += [f"numpydoc: {w.message}" for w in caught]
    if not "".join(doc["Summary"]).strip():
        problems.append("no summary line")
    for section in TYPE_SECTIONS:
        for entry in doc[section]:
            for match in TUPLE.finditer(entry.type):
                if not SHAPE_LEAD.search(entry.type[:match.start()]):
                    problems.append(f"{section} {entry.name!r}: write shapes as 'shape {match.group(0)}', got "
                                    f"{entry.type!r}")
                    break
    documented = _documented(doc["Parameters"]) + _documented(doc["Other Parameters"])
    record = inspect.isclass(obj) and _record_fields(obj)
    signature = list(_record_fields(obj)) if record else _signature_names(obj)
    if signature is not None:
        unknown = [n for n in documented if n not in signature]
        documented += _documented(doc["Attributes"]) if record else []    # fields may be documented as Attributes
        missing = [n for n in signature if n not in documented]
        if missing:
            problems.append(f"parameters not documented: {missing}")
        if unknown:
            problems.append(f"documented but not in the signature: {unknown}")
    return problems


def test_the_walk_finds_every_kind_of_public_object():
    """The walk reaches the subpackages and methods (a broken walk would pass the main test vacuously)."""
    for key in ("hocbf.filter.SafetyFilter", "hocbf.filter.SafetyFilter.filter_batch", "hocbf.nn.layer.BarrierLayer",
                "hocbf.nn.functional.barrier_qp", "hocbf.qp.solve.solve_qp", "hocbf.export.library.export_c",
                "hocbf.gym.SafetyFilterWrapper", "hocbf.backends.c_backend.compile_c", "hocbf.row.Row"):
        assert key in PUBLIC, key
    assert any(k.startswith("feasibility.") for k in PUBLIC) and any(k.startswith("perception.") for k in PUBLIC)


def test_the_checks_catch_what_they_should():
    """Each rule on a docstring written to break it."""

    def f(x, y, *args, **kwargs):
        """Do a thing (see DESIGN 3.3).

        Parameters
        ----------
        x : ndarray, (B, q)
            A batch.
        z : float
            Not in the signature.
        *args
            More.
        """

    def g():
        """
        Notes
        -----
        None.

        Shapes
        ------
        Unknown to numpydoc.
        """

    problems = _problems(f)
    assert "refers to an internal document: 'DESIGN 3.3'" in problems
    assert "Parameters 'x': write shapes as 'shape (B, q)', got 'ndarray, (B, q)'" in problems
    assert "parameters not documented: ['y', '**kwargs']" in problems
    assert "documented but not in the signature: ['z']" in problems
    assert _problems(g) == ["numpydoc: Unknown section Shapes", "no summary line"]


def test_every_public_docstring_documents_its_signature():
    report = {key: problems for key, obj in sorted(PUBLIC.items()) if (problems := _problems(obj))}
    lines = [f"{inspect.getsourcefile(PUBLIC[key])}:{key}: {problem}" for key, ps in report.items() for problem in ps]
    assert not lines, f"{len(lines)} docstring problems:\n" + "\n".join(lines)
