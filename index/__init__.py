"""Index stage: records -> pose features, match-count weights, pre-filter, stored in the library.

``build(lib, params)`` writes (or incrementally updates) the library's index; ``status(lib, params)`` says
whether it is fresh. Reading a build is ``grasplib.indexdata.load_index``. See docs/index.md.
"""
from __future__ import annotations

from grasplib.params import DEFAULT, Params

from .build import BuildReport, build, compute_index

__all__ = ["build", "status", "compute_index", "BuildReport"]


def status(lib, params: Params = DEFAULT) -> tuple[str, str]:
    """(state, reason) of the library's index: ``"fresh"``, ``"stale"`` or ``"missing"``."""
    from grasplib.indexdata import index_status

    return index_status(lib.snapshot(), params)
