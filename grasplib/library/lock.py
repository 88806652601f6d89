"""The writer lock: an exclusive OS file lock on ``<library>/lock``, through :mod:`filelock` (``flock(2)``
on POSIX, ``LockFileEx`` on Windows), so :mod:`grasplib.library` imports on every platform.

The holder writes its pid into the lock file (so a blocked writer can name it) and empties the file again
on release, so taking and releasing the lock leaves the file's bytes as they were. The OS drops the lock
when its holder dies, so a crashed writer never leaves the library locked.
"""
from __future__ import annotations

import functools
import inspect
import os

from ..errors import LibraryLockedError

# thread_local=False: one writer may be used from several threads. preserve_lock_file (filelock >= 4): the
# file is part of the library layout. fallback_to_soft=False (filelock >= 4): a library on a file system
# without locks must fail loudly rather than be guarded by marker files. Older filelock versions lack the
# last two and already behave so on POSIX.
_WANTED = {"thread_local": False, "preserve_lock_file": True, "fallback_to_soft": False}


@functools.cache
def _filelock():
    """(the filelock module, the FileLock options it supports): imported by the first writer, not by every
    reader (a query never locks; the import was ~12 ms of each query process)."""
    import filelock

    params = inspect.signature(filelock.FileLock.__init__).parameters
    return filelock, {k: v for k, v in _WANTED.items() if k in params}


class WriterLock:
    """Exclusive lock on one file.

    Parameters
    ----------
    path : lock file (created if absent)
    library : library path, for error messages
    """

    def __init__(self, path, library=None):
        self.path = str(path)
        self.library = str(library or path)
        filelock, options = _filelock()
        self._lock = filelock.FileLock(self.path, **options)
        self._held = False

    @property
    def held(self) -> bool:
        return self._held

    def holder(self) -> str:
        """The pid recorded by the current holder, or "unknown"."""
        try:
            with open(self.path) as f:
                text = f.read(64).strip()
        except OSError:
            text = ""
        return text or "unknown"

    def acquire(self, timeout: float = 0.0) -> None:
        """Take the lock, waiting up to ``timeout`` seconds (0 = fail at once).

        Raises
        ------
        LibraryLockedError
            another writer still holds the lock after ``timeout`` seconds.
        """
        if self._held:
            raise LibraryLockedError("this writer already holds the lock", path=self.library)
        timeout = max(0.0, float(timeout))
        try:
            self._lock.acquire(timeout=timeout, poll_interval=min(0.05, max(0.005, timeout / 20)))
        except _filelock()[0].Timeout:
            raise LibraryLockedError(
                f"library is locked by another writer (pid {self.holder()}); waited {timeout:g} s",
                path=self.library) from None
        self._held = True
        try:
            self._write(str(os.getpid()))
        except BaseException:
            self.release()
            raise

    def _write(self, text: str) -> None:
        with open(self.path, "r+") as f:
            f.truncate()
            f.write(text)

    def release(self) -> None:
        """Empty the lock file and drop the lock (idempotent)."""
        if not self._held:
            return
        self._held = False
        try:
            self._write("")
        except OSError:
            pass
        finally:
            self._lock.release(force=True)
