"""``grasplib.query``: the one-call query of the package-level API.

It lives here, not in ``grasplib/__init__.py``, because ``grasplib.query`` is also the name of the query
subpackage: importing that subpackage rebinds the package attribute ``grasplib.query`` to the module. The
subpackage's module object is therefore callable and forwards to :func:`query`, so
``grasplib.query(mesh, library=...)`` works whichever of the two the attribute holds.
"""
from __future__ import annotations

from .params import DEFAULT, Params


def query(mesh, library, region=None, *, task="hold", mass=None, top: int | None = 5,
          params: Params | None = None, units: str | None = None, seed=None):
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
    seed : int or numpy.random.Generator, optional
        Seed of every random draw, or a Generator to draw from (default ``params.seed``); see
        :meth:`grasplib.query.GraspQuery.run`.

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
