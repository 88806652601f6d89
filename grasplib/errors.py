"""Exceptions raised by grasplib.

Every error a user can cause names *where* (a file, a record id) and *what* is wrong. The CLI turns a
:class:`GrasplibError` into one line on stderr and a non-zero exit code; anything else is a bug and keeps
its traceback.

Exit codes of the ``grasplib`` command (docs/architecture.md, "Exit codes"):

==  ======================================================================================
0   success
1   a check answered "no": ``validate`` found problems, ``index status`` is not fresh, an
    ``ingest --keep-going`` refused some entries
2   usage: a bad option or argument value (argparse, :class:`UsageError`)
3   the library is locked by another writer (:class:`LibraryLockedError`)
4   the index is stale for the records or parameters (:class:`StaleIndexError`)
5   data: an input file or the library was refused (every other :class:`GrasplibError`)
6   system: the machine refused (disk full, permission denied, ...): an ``OSError``
70  internal error: a bug in grasplib (one line; ``-vv`` shows the traceback)
==  ======================================================================================
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USAGE = 2
EXIT_LOCKED = 3
EXIT_STALE = 4
EXIT_DATA = 5
EXIT_SYSTEM = 6
EXIT_INTERNAL = 70


class GrasplibError(Exception):
    """Base class. ``path`` and ``record`` say where the problem is, when known."""

    exit_code = EXIT_DATA

    def __init__(self, message: str, *, path: str | None = None, record: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.record = record
        super().__init__(str(self))

    def __str__(self) -> str:
        where = []
        if self.path:
            where.append(self.path)
        if self.record:
            where.append(f"record {self.record}")
        prefix = ": ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


class LibraryError(GrasplibError):
    """The library on disk is missing, damaged, or cannot be written."""


class LibraryLockedError(LibraryError):
    """Another writer holds the library's lock."""

    exit_code = EXIT_LOCKED


class ChecksumError(LibraryError):
    """A stored file's bytes differ from the digest the manifest recorded for it (bit rot, a bad copy)."""


class UsageError(GrasplibError):
    """A command-line option or argument has a bad value (exit code 2, like argparse's own errors)."""

    exit_code = EXIT_USAGE


class InputError(GrasplibError):
    """An input file cannot be read safely: not a regular file, too big, nested too deep, bad text..."""


class SchemaError(LibraryError):
    """The library was written by a schema this version cannot read."""


class RecordError(GrasplibError):
    """A record has a wrong shape, dtype, value or reference."""


class MeshError(GrasplibError):
    """A mesh file cannot be used (missing, empty, non-finite, ambiguous units...)."""


class CaptureError(GrasplibError):
    """A capture file (BVH, CSV, JSON) cannot be read or mapped onto the hand."""


class ManifestError(GrasplibError):
    """A dataset manifest is malformed."""


class StaleIndexError(GrasplibError):
    """The library's index does not match its records or parameters."""

    exit_code = EXIT_STALE


class QueryError(GrasplibError):
    """A query cannot be run as asked."""


class HandError(GrasplibError):
    """A hand definition is malformed (names the hand and the problem)."""


class TaskError(GrasplibError):
    """A task (or task file) is malformed: wrong shape, non-finite, zero wrench, unknown units..."""


class QualityLPError(GrasplibError):
    """The quality LP failed: the solver reported unbounded/infeasible/error, or inputs are malformed."""


class AuthorError(GrasplibError):
    """An authoring request cannot be carried out (bad approach, unknown posture, the hand misses the object)."""


def suggest(name: str, valid) -> str:
    """'; did you mean X?' for the closest of ``valid`` names to ``name``, or '' (for one-line errors).

    Parameters
    ----------
    name : str
        The name the user gave.
    valid : iterable of str
        The names that would have been accepted.

    Returns
    -------
    str
        The hint to append to the error message, or ''.
    """
    import difflib

    close = difflib.get_close_matches(str(name), list(valid), n=1, cutoff=0.5)
    return f"; did you mean {close[0]!r}?" if close else ""
