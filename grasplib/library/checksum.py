"""File checksums: every file a writer publishes is listed in the manifest with its SHA-256 and size.

The manifest (schema 2) stores, for each segment and index artefact, ``"sha256"`` (64 hex digits of the
whole file's bytes) and ``"bytes"`` (its size). :func:`verify_file` checks a file against its entry:

- ``grasplib validate`` recomputes every digest (no cache);
- a snapshot (``info``, ``query``, a writer's base) verifies each file it opens once per *file version*:
  digests are cached in-process by ``(device, inode, size, mtime_ns)``, so a second snapshot of an
  unchanged library costs one ``stat`` per file, and any rewrite of a file (which changes its mtime or
  inode) is hashed again;
- across processes, a file that matched its manifest digest leaves a *verified stamp* (a small file under
  ``$GRASPLIB_CACHE/verified``, else ``$XDG_CACHE_HOME/grasplib/verified``, else
  ``~/.cache/grasplib/verified``; never inside the library), one per real path, recording its device,
  inode, size, ``mtime_ns``, ``ctime_ns`` and the manifest's digest. A later process that finds a stamp for exactly this
  file version and digest skips the hash (each ``grasplib query`` otherwise re-reads a ~100 MB index, ~0.2 s).
  Any write to the file changes its ctime (which no user call can set back), so a changed or corrupted file
  has no stamp and is hashed (and refused) again. ``GRASPLIB_VERIFY_STAMPS=0`` disables the stamps;
  ``grasplib validate`` and ``repair`` never use them (``use_cache=False``). The folder stays bounded: a
  rewritten file's stamp replaces the old one, and now and then a write prunes the stamps of files that are
  gone (:func:`prune_stamps`).

A whole-file digest covers every byte HDF5 stores (data, metadata, attributes, free space), so it needs no
knowledge of what the file holds: new artefact kinds are covered as soon as a writer publishes them.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import threading
from pathlib import Path

from ..errors import ChecksumError

ALGORITHM = "sha256"
DIGEST_RE = re.compile(r"^[0-9a-f]{64}$")
_CHUNK = 1 << 20
#: one verified-stamp write in this many also prunes the stamp folder (bounded cache, rare cost)
PRUNE_EVERY = 256

_cache: dict[tuple, str] = {}
_cache_lock = threading.Lock()


def _key(st: os.stat_result) -> tuple:
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def file_digest(path) -> tuple[str, int]:
    """``(sha256 hex, size in bytes)`` of a file, read in 1 MiB chunks (no cache)."""
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as f:
        while True:
            b = f.read(_CHUNK)
            if not b:
                break
            h.update(b)
            n += len(b)
    return h.hexdigest(), n


def remember(path, digest: str) -> None:
    """Record the digest of a file just written (so the writer's next snapshot need not re-hash it)."""
    st = os.stat(path)
    with _cache_lock:
        _cache[_key(st)] = digest


def cached_digest(path) -> tuple[str, int]:
    """Digest of ``path``, from the in-process cache when this file version was hashed before."""
    st = os.stat(path)
    key = _key(st)
    with _cache_lock:
        d = _cache.get(key)
    if d is not None:
        return d, st.st_size
    d, n = file_digest(path)
    st2 = os.stat(path)
    if _key(st2) == key:  # the file did not change while we read it
        with _cache_lock:
            if len(_cache) > 100_000:
                _cache.clear()
            _cache[key] = d
    return d, n


def _stamp_dir() -> Path | None:
    """The folder of verified stamps, or None when they are disabled (``GRASPLIB_VERIFY_STAMPS=0``)."""
    if os.environ.get("GRASPLIB_VERIFY_STAMPS", "1").strip().lower() in ("0", "no", "false", "off"):
        return None
    from ..cache import cache_root

    return cache_root() / "verified"


def _stamp_fields(path, st: os.stat_result, digest: str) -> dict:
    return {"path": os.path.realpath(path), "dev": st.st_dev, "ino": st.st_ino, "size": st.st_size,
            "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns, "sha256": digest}


def _stamp_path(folder: Path, real_path: str) -> Path:
    # one stamp per file path (its latest verified version): rewriting a file replaces its stamp, so the
    # folder holds at most one stamp per path ever verified (and :func:`prune_stamps` drops gone paths)
    return folder / (hashlib.sha256(real_path.encode()).hexdigest()[:40] + ".json")


def stamped(path, digest: str) -> bool:
    """Whether a verified stamp says that this version of ``path`` (same device, inode, size, mtime and
    ctime) was hashed by some process and matched ``digest``."""
    folder = _stamp_dir()
    if folder is None:
        return False
    try:
        fields = _stamp_fields(path, os.stat(path), digest)
        with open(_stamp_path(folder, fields["path"])) as f:
            return json.load(f) == fields
    except (OSError, ValueError):
        return False


def write_stamp(path, digest: str, st: os.stat_result) -> None:
    """Leave a verified stamp for ``path`` as it was at ``st`` (best effort: a read-only cache is ignored).

    Replaces the path's previous stamp. One write in :data:`PRUNE_EVERY` (chosen by the stamp's name, so
    deterministic) also runs :func:`prune_stamps`, which keeps the folder bounded by the paths that exist.
    """
    folder = _stamp_dir()
    if folder is None:
        return
    fields = _stamp_fields(path, st, digest)
    target = _stamp_path(folder, fields["path"])
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(fields, f, sort_keys=True)
            os.replace(tmp, target)
        except OSError:
            os.unlink(tmp)
            raise
    except OSError:
        return
    if int(hashlib.sha256(f"{fields['path']}:{fields['ctime_ns']}".encode()).hexdigest()[:8], 16) % PRUNE_EVERY == 0:
        prune_stamps(folder)


def prune_stamps(folder=None) -> int:
    """Delete the verified stamps that can no longer vouch for anything.

    A stamp goes when its file no longer exists, when it is not the stamp of its own path (a stamp of an
    older grasplib, named by the file version), or when it cannot be read. Best effort: errors (another
    process pruning at the same time, a read-only cache) are ignored.

    Parameters
    ----------
    folder : path-like, optional
        The stamp folder (default: the user's, ``$GRASPLIB_CACHE/verified``).

    Returns
    -------
    int
        Stamps deleted.
    """
    folder = _stamp_dir() if folder is None else Path(folder)
    if folder is None or not folder.is_dir():
        return 0
    n = 0
    for stamp in folder.iterdir():
        if stamp.suffix != ".json":
            continue
        try:
            with open(stamp) as f:
                path = json.load(f).get("path", "")
            keep = isinstance(path, str) and os.path.exists(path) and _stamp_path(folder, path) == stamp
        except (OSError, ValueError, AttributeError):
            keep = False
        if not keep:
            try:
                stamp.unlink()
                n += 1
            except OSError:
                pass
    return n


def _verified_digest(path, want: str) -> str:
    """Digest of ``path`` for :func:`verify_file`: ``want`` when a verified stamp vouches for this file
    version, else hashed (in-process cache first); a match leaves a stamp for the next process."""
    if stamped(path, want):
        return want
    st = os.stat(path)
    got, _ = cached_digest(path)
    if got == want and _key(os.stat(path)) == _key(st):
        write_stamp(path, got, st)
    return got


def clear_cache() -> None:
    """Forget every cached digest (tests; or after editing files in place)."""
    with _cache_lock:
        _cache.clear()


def verify_file(path, entry: dict, use_cache: bool = True) -> None:
    """Check ``path`` against its manifest ``entry`` (``sha256`` and ``bytes``).

    Entries without a ``sha256`` (a schema-1 manifest read before migration) are not checked.

    Raises
    ------
    ChecksumError
        the file's size or digest differs from the manifest: it changed after it was written.
    FileNotFoundError
        the file is missing (the caller decides: a writer may have deleted it after a newer commit).
    """
    want = entry.get("sha256")
    if want is None:
        return
    try:
        actual = os.stat(path).st_size
    except FileNotFoundError:
        raise FileNotFoundError(str(path)) from None
    size = entry.get("bytes")
    if size is not None:
        if actual != size:
            raise ChecksumError(f"file has {actual} bytes, the manifest says {size}: damaged or truncated "
                                f"since it was written (run `grasplib validate`)", path=str(path))
    got = _verified_digest(path, want) if use_cache else file_digest(path)[0]
    if got != want:
        raise ChecksumError(f"checksum mismatch (sha256 {got[:12]}..., manifest {want[:12]}...): the file is "
                            f"damaged (changed since it was written); run `grasplib validate`", path=str(path))
