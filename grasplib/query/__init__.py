"""The query layer: retrieve → align → prune → cluster → refine → score → rank (docs/query.md).

>>> from grasplib.query import GraspQuery                   # doctest: +SKIP
>>> res = GraspQuery("mylib", task="hold").run("bottle.obj")  # doctest: +SKIP
"""
from .pipeline import GraspQuery, run_query
from .results import Candidate, PoseReport, QueryResult

__all__ = ["GraspQuery", "run_query", "QueryResult", "Candidate", "PoseReport"]
