"""grasplib: libraries of human grasps, searchable by shape and task.

The flow is ingest -> index -> query -> analytics; see docs/architecture.md.

>>> import grasplib                                                             # doctest: +SKIP
>>> grasplib.query("spray.obj", library="lib/", task="hold", mass=0.4).save("results/")  # doctest: +SKIP

The names below are the package-level API. Everything except :class:`Params` is imported on first use, so
``import grasplib`` stays cheap (the CLI's ``--help`` and ``--version`` never load numpy-heavy stages).
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .params import DEFAULT, Params

__version__ = "0.1.0"

#: public name -> (module, attribute), resolved lazily by :func:`__getattr__`
_LAZY = {
    "Library": ("grasplib.library", "Library"),
    "load_mesh": ("grasplib.mesh", "load_mesh"),
    "load_hand": ("grasplib.hand", "load_hand"),
    "GraspQuery": ("grasplib.query", "GraspQuery"),
    "QueryResult": ("grasplib.query", "QueryResult"),
    "builtin_task": ("grasplib.tasks", "builtin_task"),
    "load_task": ("grasplib.tasks", "load_task"),
    # the index stage is its own top-level package (index/); this facade is the one place grasplib names it
    "build_index": ("index", "build"),
}

__all__ = ["Params", "DEFAULT", "__version__", "query", *_LAZY]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from index import build as build_index  # noqa: F401

    from .hand import load_hand  # noqa: F401
    from .library import Library  # noqa: F401
    from .mesh import load_mesh  # noqa: F401
    from .query import GraspQuery, QueryResult  # noqa: F401
    from .tasks import builtin_task, load_task  # noqa: F401


def __getattr__(name: str):
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'grasplib' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


from ._api import query  # noqa: E402 - after the lazy table; see grasplib/_api.py
