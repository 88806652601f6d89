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
    from index import build as build_index
    from .hand import load_hand
    from .library import Library
    from .mesh import load_mesh
    from .query import GraspQuery, QueryResult
    from .tasks import builtin_task, load_task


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


def query(mesh, library, region=None, *, task="hold", mass=None, top: int | None = 5,
          params: Params | None = None, units: str | None = None, seed: int | None = None):
    """Grasps from ``library`` for a new object: retrieve, align, prune, cluster, refine, score, rank.

    Parameters
    ----------
    mesh : str, os.PathLike or trimesh.Trimesh
        The new object: a mesh file (OBJ, STL, PLY, OFF, GLB) or a trimesh already in metres.
    library : str, os.PathLike, Library or Snapshot
        An indexed grasp library (``grasplib index build``).
    region : None, dict, str or (f,) bool array, optional
        The portion to grasp (a selector, see :mod:`grasplib.regions`); None means the whole object.
    task : str, Task or path
        ``"hold"``, ``"lift"``, ``"pour"``, ``"any"``, a :class:`~grasplib.tasks.Task` or a task file.
    mass : float, optional
        kg; scales the task wrenches (None: unit forces, fine for ranking).
    top : int or None
        Keep at most this many ranked candidates (None: all).
    params : Params, optional
        Tunables; default: the parameters stored with the library's index.
    units : str, optional
        Units of a mesh file (``"m"``, ``"mm"``, ...; None: detect).
    seed : int, optional
        Seed of every random draw (default ``params.seed``).

    Returns
    -------
    QueryResult
        ``.candidates`` ranked best first, ``.to_frame()``, ``.save(folder)``, ``.explain(pose)``.
    """
    from .indexdata import stored_params
    from .query import GraspQuery
    from .query.pipeline import _open_snapshot

    snapshot = _open_snapshot(library)
    if params is None:
        params = stored_params(snapshot) or DEFAULT
    return GraspQuery(snapshot, params, task=task, mass=mass, top=top).run(mesh, region, units=units, seed=seed)
