"""The user's cache folder for grasplib's derived files (never inside a library): convex decompositions,
verified-checksum stamps."""
from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """The cache folder: ``$GRASPLIB_CACHE``, else ``$XDG_CACHE_HOME/grasplib``, else ``~/.cache/grasplib``.

    Returns
    -------
    pathlib.Path
        The folder (not created here).
    """
    root = os.environ.get("GRASPLIB_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg) / "grasplib" if xdg else Path(os.path.expanduser("~")) / ".cache" / "grasplib"
