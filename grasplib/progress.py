"""Progress bars: shown only when asked for and stderr is a terminal (no ``\\r`` noise in redirected logs)."""
from __future__ import annotations

import sys

__all__ = ["bar_disabled"]


def bar_disabled(progress: bool) -> bool:
    """tqdm's ``disable`` for a bar the caller asked for (``progress``): also off when stderr is no terminal.

    Parameters
    ----------
    progress : bool
        Whether the caller wants a bar.

    Returns
    -------
    bool
        True when the bar must not be drawn.
    """
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stderr
        tty = False
    return not (progress and tty)
