"""The writer lock: an exclusive ``fcntl.flock`` on ``<library>/lock``.

The holder writes its pid into the lock file (so a blocked writer can name it) and empties the file again
on release, so taking and releasing the lock leaves the file's bytes as they were. The kernel drops a
flock when its holder dies, so a crashed writer never leaves the library locked.
"""
from __future__ import annotations

import fcntl
import os
import time

from ..errors import LibraryLockedError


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
        self._f = None

    @property
    def held(self) -> bool:
        return self._f is not None

    def holder(self) -> str:
        """The pid recorded by the current holder, or "unknown"."""
        try:
            with open(self.path) as f:
                text = f.read().strip()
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
        if self._f is not None:
            raise LibraryLockedError("this writer already holds the lock", path=self.library)
        f = open(self.path, "a+")
        deadline = time.monotonic() + max(0.0, float(timeout))
        delay = 0.005
        while True:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = self.holder()
                    f.close()
                    raise LibraryLockedError(
                        f"library is locked by another writer (pid {holder}); waited {timeout:g} s",
                        path=self.library) from None
                time.sleep(min(delay, max(0.0, deadline - time.monotonic())))
                delay = min(delay * 2, 0.1)
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._f = f

    def release(self) -> None:
        """Empty the lock file and drop the lock (idempotent)."""
        f, self._f = self._f, None
        if f is None:
            return
        try:
            f.seek(0)
            f.truncate()
            f.flush()
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
            f.close()
