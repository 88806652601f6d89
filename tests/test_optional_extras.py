"""An optional extra that is not installed fails with one line naming the extra, not a traceback."""
from __future__ import annotations

import sys

import pytest

from grasplib.errors import GrasplibError


def test_dask_build_without_dask_names_the_extra(monkeypatch):
    import index.distributed as dist

    monkeypatch.setitem(sys.modules, "distributed", None)  # importing it now raises ImportError
    with pytest.raises(GrasplibError, match=r"pip install 'grasplib\[dask\]'"):
        with dist.connect(workers=2):
            pass
