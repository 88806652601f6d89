"""Library: the on-disk grasp database (create, open, migrate, snapshot, writer, compact).

A library is a directory::

    manifest.json            the last commit (replaced atomically)
    lock                     flock target of the single writer
    segments/seg-000001.h5   immutable record segments (column tables)
    index/<name>-c<k>.h5     index artefacts (named arrays)

A commit writes new files under temporary names, fsyncs them, publishes them by ``os.replace``, then
replaces the manifest the same way. Files the manifest does not name are invisible to readers; the next
writer deletes them. See docs/schema.md for every file's layout.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import uuid
from pathlib import Path

from ..errors import LibraryError, SchemaError
from .lock import WriterLock
from .manifest import Manifest, fsync_path, parse_manifest, read_manifest, write_manifest
from .schema import INDEX_DIR, LOCK_NAME, MANIFEST_NAME, MIGRATIONS, SCHEMA_VERSION, SEGMENT_DIR
from .snapshot import IndexArtifact, Snapshot, _open_snapshot
from .writer import Writer

log = logging.getLogger(__name__)

__all__ = ["Library", "Snapshot", "Writer", "IndexArtifact"]

#: Hidden sibling a library is built in before it is renamed into place: ``.<name>.tmp-init-<pid>-<rand>``.
INIT_PREFIX = ".{name}.tmp-init-"


def _init_checkpoint(name: str) -> None:
    from . import writer

    writer._checkpoint(name)


def is_init_leftover(root: Path) -> bool:
    """True when ``root`` holds only what an interrupted ``init`` can leave (empty ``segments/`` and
    ``index/`` folders and the lock file, no manifest): nothing of value, safe to build a library in."""
    if (root / MANIFEST_NAME).exists():
        return False
    for p in root.iterdir():
        if p.name in (SEGMENT_DIR, INDEX_DIR) and p.is_dir() and not p.is_symlink() and not any(p.iterdir()):
            continue
        if p.name == LOCK_NAME and p.is_file() and not p.is_symlink() and p.stat().st_size <= 32:
            continue
        if p.name.startswith(f".tmp-{MANIFEST_NAME}-") and p.is_file():
            continue
        return False
    return True


def _clear_leftover(root: Path) -> None:
    for p in root.iterdir():
        if p.is_dir():
            p.rmdir()
        else:
            p.unlink()


def _pid_alive(pid: int) -> bool:
    if os.name == "nt":  # os.kill(pid, 0) would terminate the process there: keep the folder
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_dead_init_dirs(root: Path) -> list[Path]:
    """Delete hidden ``init`` build folders for ``root`` whose creating process is gone; returns them."""
    parent = root.absolute().parent
    prefix = INIT_PREFIX.format(name=root.name)
    removed = []
    if not parent.is_dir():
        return removed
    for p in [parent / n for n in os.listdir(parent) if n.startswith(prefix)]:
        try:
            pid = int(p.name[len(prefix):].split("-", 1)[0])
        except ValueError:
            continue
        if p.is_dir() and not p.is_symlink() and not _pid_alive(pid):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


# --- the library ---------------------------------------------------------------------------------------

class Library:
    """A grasp library directory. Cheap to construct; every snapshot or writer re-reads the manifest.

    Use :meth:`create` or :meth:`open`, not the constructor.

    Parameters
    ----------
    path : str or Path
        The library directory.
    _checked : bool
        Internal: the manifest was already read (skip reading it again).
    """

    def __init__(self, path, _checked: bool = False):
        self.path = Path(path)
        if not _checked:
            read_manifest(self.path, allow_older=False)

    @classmethod
    def create(cls, path, exist_ok: bool = False) -> "Library":
        """Create an empty library at ``path`` (a new or empty directory), crash-safely.

        Parameters
        ----------
        path : str or Path
            The directory to create (its parents are created too).
        exist_ok : bool
            When ``path`` already holds a library, open it instead of raising.

        Returns
        -------
        Library
            The new (or, with ``exist_ok``, the existing) library.

        Raises
        ------
        LibraryError
            ``path`` holds a library (and not ``exist_ok``), or is a non-empty directory that is not one.
        """
        root = Path(path)
        if root.is_symlink():  # build where the link points (the rename below would replace the link)
            root = root.resolve()
        if (root / MANIFEST_NAME).exists():
            if exist_ok:
                return cls.open(root)
            raise LibraryError("a library already exists here", path=str(root))
        if root.exists() and not root.is_dir():
            raise LibraryError("exists and is not a directory", path=str(root))
        leftover = root.is_dir() and is_init_leftover(root)
        if root.is_dir() and not leftover and any(root.iterdir()):
            raise LibraryError("directory is not empty and is not a library; choose a new directory",
                               path=str(root))
        parent = root.absolute().parent
        parent.mkdir(parents=True, exist_ok=True)
        remove_dead_init_dirs(root)
        # build the whole library in a hidden sibling and rename it into place: a crash leaves either no
        # library or a complete one (the sibling is removed by the next init or `grasplib repair`)
        tmp = parent / f"{INIT_PREFIX.format(name=root.name)}{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            tmp.mkdir()
            (tmp / SEGMENT_DIR).mkdir()
            (tmp / INDEX_DIR).mkdir()
            (tmp / LOCK_NAME).touch()
            write_manifest(tmp, Manifest(), checkpoint=_init_checkpoint)
            fsync_path(tmp)
            _init_checkpoint("init:built")
            if leftover:  # an interrupted init of an older grasplib: only empty folders and the lock file
                _clear_leftover(root)
            try:
                os.rename(tmp, root)  # onto a missing or empty directory
            except OSError:
                if (root / MANIFEST_NAME).exists():  # lost a race with another create
                    if exist_ok:
                        return cls.open(root)
                    raise LibraryError("a library already exists here", path=str(root)) from None
                raise
            _init_checkpoint("init:renamed")
            fsync_path(parent)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        log.info("created library %s", root)
        return cls(root, _checked=True)

    @classmethod
    def open(cls, path, create: bool = False, migrate: bool = False) -> "Library":
        """Open an existing library.

        Parameters
        ----------
        path : str or Path
            The library directory.
        create : bool
            Create an empty library when ``path`` holds none.
        migrate : bool
            Upgrade a library of an older schema in place (else SchemaError).

        Returns
        -------
        Library
            The opened library.

        Raises
        ------
        LibraryError
            not a library, or a malformed manifest.
        SchemaError
            written by a newer grasplib, or by an older one and ``migrate`` is false.
        """
        root = Path(path)
        if create and not (root / MANIFEST_NAME).exists():
            return cls.create(root, exist_ok=True)
        m = read_manifest(root, allow_older=True)
        if m.schema_version < SCHEMA_VERSION:
            if not migrate:
                raise SchemaError(f"library has schema version {m.schema_version}, this grasplib writes "
                                  f"{SCHEMA_VERSION}: migrate it first (`grasplib migrate --library {root}` or "
                                  f"Library.open(path, migrate=True))", path=str(root / MANIFEST_NAME))
            return cls.migrate(root)
        return cls(root, _checked=True)

    @classmethod
    def migrate(cls, path, timeout: float = 0.0) -> "Library":
        """Upgrade the library at ``path`` to :data:`SCHEMA_VERSION` through :data:`MIGRATIONS`, under the
        writer lock; a no-op on a current library.

        Parameters
        ----------
        path : str or Path
            The library directory.
        timeout : float
            Seconds to wait for another writer's lock (0: fail at once).

        Returns
        -------
        Library
            The opened, current library.
        """
        root = Path(path)
        lock = WriterLock(root / LOCK_NAME, root)
        lock.acquire(timeout)
        try:
            m = read_manifest(root, allow_older=True)
            d = m.to_dict()
            v = m.schema_version
            while v < SCHEMA_VERSION:
                if v not in MIGRATIONS:
                    raise SchemaError(f"no migration from schema version {v}", path=str(root / MANIFEST_NAME))
                d = MIGRATIONS[v](d, root)
                if d.get("schema_version") != v + 1:
                    raise SchemaError(f"migration from version {v} did not produce version {v + 1}",
                                      path=str(root / MANIFEST_NAME))
                log.info("migrated %s from schema %d to %d", root, v, v + 1)
                v += 1
            if v != m.schema_version:
                new = parse_manifest(json.dumps(d), root / MANIFEST_NAME, allow_older=False)
                new.commit = m.commit + 1
                write_manifest(root, new, checkpoint=_init_checkpoint)
        finally:
            lock.release()
        return cls(root, _checked=True)

    def snapshot(self) -> Snapshot:
        """An immutable view of the last commit.

        Returns
        -------
        Snapshot
            Records, tables and index artefacts as of the last commit (see :class:`Snapshot`).
        """
        return _open_snapshot(self.path)

    def writer(self, timeout: float = 0.0) -> Writer:
        """The library's writer (a context manager that commits on a clean exit).

        Parameters
        ----------
        timeout : float
            Seconds to wait for another writer's lock, then :class:`~grasplib.errors.LibraryLockedError` naming
            its pid (0: fail at once).

        Returns
        -------
        Writer
            Use as ``with lib.writer() as w: w.add_grasp(...)``.
        """
        return Writer(self, timeout)

    def compact(self, timeout: float = 0.0, drop_stale_indices: bool = True) -> dict:
        """Rewrite the live records into one segment and delete the old segments, so deleted grasps leave
        no bytes in the library. ``Snapshot.id`` is unchanged.

        Parameters
        ----------
        timeout : float
            Seconds to wait for another writer's lock (0: fail at once).
        drop_stale_indices : bool
            Also delete index artefacts whose ``meta["snapshot_id"]`` differs from the current ``Snapshot.id``
            (they may hold data of deleted grasps, and are stale anyway).

        Returns
        -------
        dict
            ``segments_before/after``, ``grasps_dropped``, ``indices_dropped``, ``bytes_before/after``.
        """
        with self.writer(timeout) as w:
            return w._compact(drop_stale_indices)

    def validate(self) -> list:
        """Every problem found by :func:`grasplib.library.validate.validate_library`.

        Returns
        -------
        list of Problem
            Empty when the library is sound.
        """
        from .validate import validate_library

        return validate_library(self.path)

    def disk_size(self) -> int:
        """Bytes of every file under the library directory.

        Returns
        -------
        int
            Size, bytes.
        """
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())

    def __repr__(self) -> str:
        return f"Library({str(self.path)!r})"

