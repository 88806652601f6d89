"""manifest.json: the one mutable file of a library, replaced atomically at every commit.

See docs/schema.md for its keys. :func:`read_manifest` checks every key and type, so a reader never acts on
a malformed manifest; :func:`write_manifest` writes a temporary file, fsyncs it, renames it over the old
one and fsyncs the directory, so a crash leaves either the old or the new manifest, never a mix.
"""
from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import LibraryError, SchemaError
from ..records import content_id
from .checksum import DIGEST_RE
from .schema import MANIFEST_FORMAT, MANIFEST_NAME, SCHEMA_VERSION

SEGMENT_FILE_RE = re.compile(r"^segments/seg-\d{6,}\.h5$")
INDEX_FILE_RE = re.compile(r"^index/[A-Za-z0-9_.-]+\.h5$")
INDEX_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
INDEX_COMMIT_RE = re.compile(r"-c(\d{6,})\.h5$")
RECORDS_ID_RE = re.compile(r"^[0-9a-f]{16}$")

#: records_id of a library with no records.
EMPTY_RECORDS_ID = content_id("records")


@dataclass
class Manifest:
    """The parsed manifest of one commit.

    Attributes
    ----------
    schema_version : version of the layout (see :data:`~grasplib.library.schema.SCHEMA_VERSION`)
    commit : commit counter, +1 at every commit (0 = freshly created)
    records_id : content id of the record history; changes whenever records change (not for index-only
        commits or compaction). This is ``Snapshot.id``.
    next_segment : number of the next segment file to write
    segments : live segment entries ``{"file": "segments/seg-000001.h5", "hands": n, "objects": n,
        "regions": n, "grasps": n}`` in commit order
    tombstones : ids of deleted grasps whose rows still sit in some segment
    indices : ``name -> {"file": "index/<name>-c<commit>.h5", "meta": {...}}``
    updated : ISO 8601 UTC time of the commit
    """

    schema_version: int = SCHEMA_VERSION
    commit: int = 0
    records_id: str = EMPTY_RECORDS_ID
    next_segment: int = 1
    segments: list = field(default_factory=list)
    tombstones: list = field(default_factory=list)
    indices: dict = field(default_factory=dict)
    updated: str = ""

    def to_dict(self) -> dict:
        return {"format": MANIFEST_FORMAT, "schema_version": self.schema_version, "commit": self.commit,
                "records_id": self.records_id, "next_segment": self.next_segment,
                "segments": self.segments, "tombstones": self.tombstones, "indices": self.indices,
                "updated": self.updated}

    def files(self) -> list[str]:
        """Paths (relative to the library) of every file this manifest references."""
        return [s["file"] for s in self.segments] + [e["file"] for e in self.indices.values()]


def _bad(path, what):
    return LibraryError(f"malformed manifest: {what}", path=str(path))


def parse_manifest(text: str | bytes, path, allow_older: bool = True) -> Manifest:
    """Parse and check manifest JSON.

    Raises
    ------
    LibraryError
        malformed JSON, wrong format, missing keys or wrong types (names ``path``)
    SchemaError
        written by a newer schema (or an older one when ``allow_older`` is false)
    """
    try:
        d = json.loads(text)
    except (ValueError, UnicodeDecodeError) as e:
        raise _bad(path, f"not JSON ({e})") from None
    if not isinstance(d, dict):
        raise _bad(path, "top level is not an object")
    if d.get("format") != MANIFEST_FORMAT:
        raise _bad(path, f"format is {d.get('format')!r}, expected {MANIFEST_FORMAT!r}")
    version = d.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 0:
        raise _bad(path, f"schema_version is {version!r}")
    if version > SCHEMA_VERSION:
        raise SchemaError(f"library written by schema version {version}; this grasplib reads up to "
                          f"{SCHEMA_VERSION}: upgrade grasplib to open it", path=str(path))
    if version < SCHEMA_VERSION and not allow_older:
        raise SchemaError(f"library has schema version {version}, this grasplib writes {SCHEMA_VERSION}: "
                          f"migrate it first (`grasplib migrate --library {Path(path).parent}` or "
                          f"Library.migrate(path))",
                          path=str(path))
    m = Manifest(schema_version=version)
    for key, typ in (("commit", int), ("records_id", str), ("next_segment", int), ("segments", list),
                     ("tombstones", list), ("indices", dict)):
        if key not in d:
            raise _bad(path, f"missing key {key!r}")
        if not isinstance(d[key], typ) or isinstance(d[key], bool):
            raise _bad(path, f"{key!r} is a {type(d[key]).__name__}, expected {typ.__name__}")
        setattr(m, key, d[key])
    m.updated = str(d.get("updated", ""))
    _check_invariants(m, path)
    return m


def _check_entry_digest(e: dict, what: str, version: int, path) -> None:
    if version < 2 and "sha256" not in e:
        return
    if not isinstance(e.get("sha256"), str) or not DIGEST_RE.match(e["sha256"]):
        raise _bad(path, f"{what} has no valid sha256 (64 lowercase hex digits)")
    n = e.get("bytes")
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise _bad(path, f"{what} has no valid size ('bytes' must be an int >= 0)")


def _check_invariants(m: Manifest, path) -> None:
    """Everything a writer relies on: a manifest passing this cannot make a writer overwrite live data."""
    if m.commit < 0:
        raise _bad(path, f"commit is {m.commit}, expected >= 0")
    if not RECORDS_ID_RE.match(m.records_id):
        raise _bad(path, f"records_id {m.records_id!r} is not 16 hex digits")
    for s in m.segments:
        if not isinstance(s, dict) or not isinstance(s.get("file"), str) or not SEGMENT_FILE_RE.match(s["file"]):
            raise _bad(path, f"bad segment entry {s!r}")
        for k in ("hands", "objects", "regions", "grasps"):
            if k in s and (not isinstance(s[k], int) or isinstance(s[k], bool) or s[k] < 0):
                raise _bad(path, f"segment {s['file']}: {k!r} is {s[k]!r}, expected an int >= 0")
        _check_entry_digest(s, f"segment {s['file']}", m.schema_version, path)
    if len({s["file"] for s in m.segments}) != len(m.segments):
        raise _bad(path, "a segment is listed twice")
    highest = max((segment_number(s["file"]) for s in m.segments), default=0)
    if m.next_segment < 1 or m.next_segment <= highest:
        raise _bad(path, f"next_segment is {m.next_segment} but segment {highest} is listed: the next commit "
                         f"would overwrite live data (`grasplib repair` fixes the counter)")
    if not all(isinstance(t, str) for t in m.tombstones):
        raise _bad(path, "tombstones must be grasp id strings")
    files = {s["file"] for s in m.segments}
    for name, e in m.indices.items():
        if (not INDEX_NAME_RE.match(name) or not isinstance(e, dict) or not isinstance(e.get("file"), str)
                or not INDEX_FILE_RE.match(e["file"]) or not isinstance(e.get("meta"), dict)):
            raise _bad(path, f"bad index entry {name!r}")
        if e["file"] in files:
            raise _bad(path, f"index {name!r}: file {e['file']} is listed twice")
        files.add(e["file"])
        c = INDEX_COMMIT_RE.search(e["file"])
        if c is not None and int(c.group(1)) > m.commit:
            raise _bad(path, f"index {name!r}: file {e['file']} is from a commit after {m.commit}: the next "
                             f"commit could overwrite it (`grasplib repair` fixes the counter)")
        _check_entry_digest(e, f"index {name!r}", m.schema_version, path)


def segment_number(rel: str) -> int:
    """``NNNNNN`` of ``segments/seg-NNNNNN.h5``."""
    return int(rel.rsplit("-", 1)[1].split(".", 1)[0])


def read_manifest(root, allow_older: bool = True) -> Manifest:
    """Read ``root/manifest.json`` (see :func:`parse_manifest`); LibraryError when the library is absent."""
    path = Path(root) / MANIFEST_NAME
    if Path(root).exists() and not Path(root).is_dir():
        raise LibraryError("not a library directory (it is a file)", path=str(root))
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise LibraryError("not a grasplib library (no manifest.json); create one with `grasplib init`",
                           path=str(root)) from None
    except OSError as e:
        raise LibraryError(f"cannot read manifest: {e.strerror or e}", path=str(path)) from None
    return parse_manifest(text, path, allow_older=allow_older)


def fsync_path(path) -> None:
    """fsync a closed file (its data) or a directory (so a rename inside it is durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path, data: bytes, checkpoint=None, error=None) -> None:
    """Replace ``path`` by ``data``: temp file in the same directory, fsync, rename, fsync the directory.

    A reader (or a crash at any point) sees the old file or the new one, never a part. The one atomic-write
    helper of the package: the manifest and the capture writers (``grasplib.capture_json``,
    ``ingest.capture``) use it. ``error``: the GrasplibError subclass raised when the write fails with an
    OSError (default LibraryError, "nothing was committed"); the old file is then unchanged and the temporary
    file removed.
    """
    path = Path(path)
    tmp = path.with_name(f".tmp-{path.name}-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if checkpoint:
                checkpoint("manifest:tmp-written")
            os.fsync(f.fileno())
        if checkpoint:
            checkpoint("manifest:tmp-fsynced")
    except OSError as e:
        # disk full, quota, I/O error: leave nothing behind and say which file could not be written
        tmp.unlink(missing_ok=True)
        if error is not None:
            raise error(f"cannot write {path.name}: {e.strerror or e}; the previous file is unchanged",
                        path=str(path)) from None
        raise LibraryError(f"cannot write {path.name}: {e.strerror or e}; nothing was committed",
                           path=str(path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    if checkpoint:
        checkpoint("manifest:replaced")
    fsync_path(path.parent)


def write_manifest(root, m: Manifest, checkpoint=None) -> None:
    """Atomically publish ``m`` as ``root/manifest.json``."""
    m.updated = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    data = json.dumps(m.to_dict(), indent=1, sort_keys=True).encode()
    atomic_write(Path(root) / MANIFEST_NAME, data, checkpoint=checkpoint)
