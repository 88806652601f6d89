"""The query layer: retrieve → align → prune → cluster → refine → score → rank (docs/query.md).

>>> from grasplib.query import GraspQuery                   # doctest: +SKIP
>>> res = GraspQuery("mylib", task="hold").run("bottle.obj")  # doctest: +SKIP
"""
import sys
import types

from .pipeline import GraspQuery, run_query
from .results import Candidate, PoseReport, QueryResult

__all__ = ["GraspQuery", "run_query", "QueryResult", "Candidate", "PoseReport"]


class _CallableModule(types.ModuleType):
    """``grasplib.query(...)``: importing this subpackage rebinds that name to it, so it forwards the call."""

    def __call__(self, *args, **kwargs):
        from .._api import query

        return query(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
