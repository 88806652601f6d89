"""numpydoc coverage of the public API: every function users call has a Parameters section naming each of its
arguments, one entry each, and a Returns section when it returns something (issue 15: it cannot regress).

The public API here: what ``grasplib/__init__.py`` exports (its functions and the public methods of its
classes) and the public functions of the topic modules users call.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import re

import pytest

#: Topic modules whose public functions (``__all__``, re-exports of a package's own submodules included) are
#: checked, besides the package-level exports.
TOPIC_MODULES = ("grasplib.geometry", "grasplib.proximity", "grasplib.mesh", "grasplib.hand", "grasplib.quality",
                 "grasplib.evaluate", "grasplib.export", "grasplib.library", "grasplib.tasks", "grasplib.kmeans",
                 "grasplib.units", "grasplib.capture_json", "grasplib.regions", "grasplib.sampling",
                 "grasplib.features")
#: Classes of the topic modules that users hold (returned by the API above): their public methods too.
TOPIC_CLASSES = ("grasplib.hand.HandModel", "grasplib.library.Snapshot", "grasplib.library.Writer",
                 "grasplib.proximity.SurfaceQuery", "grasplib.evaluate.Evaluation")


def sections(doc: str) -> dict[str, list[str]]:
    """numpydoc sections of a (cleaned) docstring: title -> its lines."""
    lines = inspect.cleandoc(doc or "").splitlines()
    out: dict[str, list[str]] = {}
    cur = None
    for i, line in enumerate(lines):
        if line.strip() and i + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[i + 1].strip()):
            cur = line.strip()
            out[cur] = []
        elif cur is not None and not re.fullmatch(r"-{3,}", line.strip()):
            out[cur].append(line)
    return out


def problems(fn) -> list[str]:
    """What ``fn``'s docstring lacks (empty when it is complete)."""
    sig = inspect.signature(fn)
    args = [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    doc = inspect.getdoc(fn)
    if not doc:
        return ["no docstring"]
    sec = sections(doc)
    out = []
    if args:
        if "Parameters" not in sec:
            return ["no Parameters section"]
        named = set()
        for line in sec["Parameters"]:
            if not line or line[0].isspace():
                continue  # a description line
            m = re.match(r"^(\*{0,2}[A-Za-z_][\w, ]*?)\s*(?::|$)", line)
            if not m:
                continue
            names = [n.strip().lstrip("*") for n in m.group(1).split(",")]
            if len(names) > 1:
                out.append(f"one entry documents several parameters: {m.group(1)!r}")
            if re.search(r"\s;\s+\w+\s*:", line):
                out.append(f"several parameters on one line: {line.strip()[:60]!r}")
            named.update(names)
        missing = [a for a in args if a not in named]
        if missing:
            out.append(f"parameters not documented: {missing}")
    if sig.return_annotation not in (None, "None", inspect.Signature.empty) and not (
            {"Returns", "Yields"} & set(sec)):
        out.append("no Returns section")
    return out


def _documented_by_class(cls) -> bool:
    """A dataclass documents its generated ``__init__`` in its Attributes (Params: field by field, with the
    table in docs/architecture.md)."""
    if not dataclasses.is_dataclass(cls):
        return False
    return cls.__name__ == "Params" or bool({"Attributes", "Parameters"} & set(sections(cls.__doc__ or "")))


def _methods(qualname: str, cls) -> list[tuple[str, object]]:
    out = []
    for attr, meth in vars(cls).items():
        if isinstance(meth, (staticmethod, classmethod)):
            meth = meth.__func__
        if not inspect.isfunction(meth) or (attr.startswith("_") and attr != "__init__"):
            continue
        if attr == "__init__" and _documented_by_class(cls):
            continue
        if attr == "__init__" and "Parameters" in sections(cls.__doc__ or ""):
            # numpydoc: the class docstring documents the constructor
            out.append((qualname, _with_doc(cls.__init__, cls.__doc__)))
            continue
        if attr == "__init__" and qualname.startswith("grasplib.library."):
            continue  # Snapshot / Writer come from Library.snapshot() / .writer(), never constructed by users
        out.append((f"{qualname}.{attr}", meth))
    return out


def public_api() -> list[tuple[str, object]]:
    out = []
    top = importlib.import_module("grasplib")
    for name in top.__all__:
        obj = importlib.import_module("grasplib._api").query if name == "query" else getattr(top, name)
        if inspect.isfunction(obj):
            out.append((f"grasplib.{name}", obj))
        elif inspect.isclass(obj):
            out += _methods(f"grasplib.{name}", obj)
    for qualname in TOPIC_CLASSES:
        modname, _, cls = qualname.rpartition(".")
        out += _methods(qualname, getattr(importlib.import_module(modname), cls))
    for modname in TOPIC_MODULES:
        mod = importlib.import_module(modname)
        names = getattr(mod, "__all__", None) or [n for n in vars(mod) if not n.startswith("_")]
        for name in names:
            obj = getattr(mod, name, None)
            if inspect.isfunction(obj) and (obj.__module__ or "").startswith(modname):
                out.append((f"{modname}.{name}", obj))
    return out


def _with_doc(fn, doc):
    def probe(*a, **k):  # the signature of fn, the docstring of its class
        pass
    probe.__signature__ = inspect.signature(fn)
    probe.__doc__ = doc
    return probe


API = public_api()


def test_the_api_list_is_not_empty():
    names = {n for n, _ in API}
    assert len(API) > 60
    assert {"grasplib.query", "grasplib.load_mesh", "grasplib.Library.open", "grasplib.geometry.kabsch",
            "grasplib.evaluate.check_grasp"} <= names


@pytest.mark.parametrize("name, fn", API, ids=[n for n, _ in API])
def test_numpydoc_sections(name, fn):
    assert problems(fn) == []


def test_the_checker_catches_what_it_should():
    def packed(a, b):
        """Sum.

        Parameters
        ----------
        a, b : float
        """

    def semicolons(a, b) -> float:
        """Sum.

        Parameters
        ----------
        a : float ; b : float
        """

    def good(a, *args, b: int = 1, **kw) -> float:
        """Sum.

        Parameters
        ----------
        a : float
            First.
        b : int
            Second.

        Returns
        -------
        float
        """

    assert problems(packed) == ["one entry documents several parameters: 'a, b'"]
    assert "no Returns section" in problems(semicolons) and any("one line" in p for p in problems(semicolons))
    assert problems(good) == []
