"""The command line's start-up hook: SciPy imported without its docstring rewriting, nothing else changed."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
import scipy

from grasplib.cli import _startup

CHECKED = _startup._version(scipy.__version__) in _startup.SCIPY_CHECKED

#: run in a fresh interpreter (SciPy not imported yet): install the hook or not, then use SciPy
PROBE = textwrap.dedent("""
    import json, sys
    from grasplib.cli._startup import skip_scipy_doc_notes
    installed = skip_scipy_doc_notes() if sys.argv[1] == "hook" else False
    import numpy as np
    import scipy.ndimage as nd
    import scipy.special as sp
    from scipy._lib._array_api import xp_capabilities_table
    x = np.zeros((9, 9)); x[4, 4] = 1.0
    print(json.dumps({
        "installed": installed,
        "note": "Array API Standard Support" in (nd.gaussian_filter.__doc__ or ""),
        "doc_start": (nd.gaussian_filter.__doc__ or "").strip().splitlines()[0],
        "in_table": nd.gaussian_filter in xp_capabilities_table,
        "entries": {fn.__name__: {k: repr(v) for k, v in sorted(xp_capabilities_table[fn].items())}
                    for fn in (nd.gaussian_filter, nd.distance_transform_edt, nd.map_coordinates, sp.erf)
                    if fn in xp_capabilities_table},
        "edt": nd.distance_transform_edt(1 - x).tolist(),
        "erf": float(sp.erf(0.3)),
    }))
""")


def _probe(mode: str, **env) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True,
                         env={**os.environ, **env})
    return json.loads(out.stdout)


@pytest.mark.skipif(not CHECKED, reason=f"SciPy {scipy.__version__} is not one the hook was checked against "
                                        f"(grasplib.cli._startup.SCIPY_CHECKED): it leaves SciPy alone")
def test_hook_keeps_scipy_results_and_drops_only_the_docstring_notes():
    plain, hooked = _probe("plain"), _probe("hook")
    assert hooked["installed"] and not plain["installed"]
    assert plain["note"] and not hooked["note"]  # the rewrite happened without the hook, not with it
    assert hooked["doc_start"] == plain["doc_start"]  # the docstring itself is SciPy's
    assert hooked["in_table"] and plain["in_table"]  # the capabilities are still recorded ...
    assert len(plain["entries"]) >= 3 and hooked["entries"] == plain["entries"]  # ... as SciPy records them
    assert hooked["edt"] == plain["edt"] and hooked["erf"] == plain["erf"]


def test_opt_out_and_late_install_leave_scipy_alone():
    kept = _probe("hook", GRASPLIB_KEEP_SCIPY_DOCS="1")
    assert not kept["installed"]
    if CHECKED:
        assert kept["note"]
    # in this process SciPy's array-API layer is imported already: too late, nothing installed
    import scipy.ndimage  # noqa: F401

    assert "scipy._lib._array_api" in sys.modules
    assert _startup.skip_scipy_doc_notes() is False
    assert not any(isinstance(f, _startup._Hook) for f in sys.meta_path)


def test_main_with_argv_is_not_an_entry_point(capsys):
    from grasplib.cli import main

    before = list(sys.meta_path)
    assert main(["--version"]) == 0
    assert sys.meta_path == before
