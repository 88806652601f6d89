"""Start-up of a ``grasplib`` process: what the command line changes in a process that is its own.

SciPy 1.17 decorates ~300 public functions with ``scipy._lib._array_api.xp_capabilities`` as their modules
are imported; the decorator parses each function's docstring with numpydoc (``FunctionDoc``) and writes it
back with an "Array API Standard Support" note. A query imports ``scipy.ndimage``, ``scipy.special``,
``scipy.spatial`` and ``scipy.linalg`` (directly and through trimesh): the parsing was 0.10-0.17 s of every
CLI query's 0.72 s of imports on this project's 2-core machine (``-X importtime``: ``scipy.ndimage.
_support_alternative_backends`` 61 ms and ``scipy.special._support_alternative_backends`` 33 ms of their own
time alone), more than any stage of the query but two. The notes are for a reader of SciPy's docstrings;
a ``grasplib`` process never shows one.

:func:`skip_scipy_doc_notes` installs a one-shot import hook: when ``scipy._lib._array_api`` is first
imported, its ``xp_capabilities`` is replaced by one that records the same entries in the same table
(``xp_capabilities_table``, read by SciPy's own test suite only) and returns the function unchanged. It is
installed only where the command line is the process's entry point (``grasplib ...``, ``python -m
grasplib``; never for a program that imports grasplib or calls :func:`grasplib.cli.main`), only for the
SciPy versions it was checked against (:data:`SCIPY_CHECKED`: there the decorator returns its function
itself, no wrapper, so nothing but the docstring differs), and not with ``GRASPLIB_KEEP_SCIPY_DOCS=1``.
Results do not depend on it (tests/test_cli_startup.py).
"""
from __future__ import annotations

import importlib.abc
import importlib.machinery
import inspect
import os
import sys

__all__ = ["SCIPY_CHECKED", "skip_scipy_doc_notes"]

#: SciPy minor versions whose ``xp_capabilities`` only records a table entry and rewrites the docstring
#: (read in their source and measured; add a version here after checking it the same way)
SCIPY_CHECKED = ((1, 17),)

_TARGET = "scipy._lib._array_api"


def _version(text: str) -> tuple[int, int] | None:
    parts = text.split(".")
    try:
        return int(parts[0]), int(parts[1])
    except (IndexError, ValueError):
        return None


def _record_only(module) -> None:
    """Replace ``module.xp_capabilities`` (``scipy._lib._array_api``, just executed) by a recorder."""
    table = getattr(module, "xp_capabilities_table", None)
    if not callable(getattr(module, "xp_capabilities", None)) or not isinstance(table, dict):
        return  # not the module this was written for: leave it alone
    scipy = sys.modules.get("scipy")
    if _version(str(getattr(scipy, "__version__", ""))) not in SCIPY_CHECKED:
        return

    # the table entry SciPy's decorator writes: every keyword of its signature but the table and the note,
    # defaults filled in, np_only forced by out_of_scope (as its body does)
    try:
        params = inspect.signature(module.xp_capabilities).parameters
    except (TypeError, ValueError):
        return
    defaults = {k: p.default for k, p in params.items()
                if k not in ("capabilities_table", "extra_note") and p.default is not inspect.Parameter.empty}

    def xp_capabilities(*, capabilities_table=None, extra_note=None, **given):
        dest = table if capabilities_table is None else capabilities_table
        capabilities = {**defaults, **given}
        if capabilities.get("out_of_scope"):
            capabilities["np_only"] = True

        def decorator(f):
            dest[f] = capabilities
            return f

        return decorator

    module.xp_capabilities = xp_capabilities


class _Hook(importlib.abc.MetaPathFinder):
    """Finds nothing itself: wraps the regular loader of ``scipy._lib._array_api`` once, then steps aside."""

    def find_spec(self, name, path=None, target=None):
        if name != _TARGET:
            return None
        self.remove()
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module):
            run(module)
            _record_only(module)

        loader.exec_module = exec_module  # this spec's own loader instance
        return spec

    def remove(self) -> None:
        try:
            sys.meta_path.remove(self)
        except ValueError:
            pass


def skip_scipy_doc_notes() -> bool:
    """Have this process import SciPy without rewriting its docstrings (the module docstring says why).

    Returns
    -------
    bool
        True when the hook was installed: SciPy's array-API layer not imported yet and
        ``GRASPLIB_KEEP_SCIPY_DOCS`` not ``1``.
    """
    if os.environ.get("GRASPLIB_KEEP_SCIPY_DOCS") == "1" or _TARGET in sys.modules:
        return False
    if any(isinstance(f, _Hook) for f in sys.meta_path):
        return True
    sys.meta_path.insert(0, _Hook())
    return True
