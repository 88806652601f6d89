"""The writer: validates records as they are added, buffers them, and commits them atomically.

A commit writes new files under temporary names, fsyncs them, publishes them by ``os.replace``, then
replaces the manifest the same way (docs/schema.md, "How a commit is written").
"""
from __future__ import annotations

import json
import logging
import os
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from ..errors import LibraryError, RecordError, StaleIndexError
from ..params import DEFAULT
from ..records import WHOLE, GraspRecord, HandRecord, ObjectRecord, Provenance, content_id
from . import columns as C
from .checksum import file_digest, remember
from .lock import WriterLock
from .manifest import INDEX_NAME_RE, Manifest, fsync_path, write_manifest
from .schema import INDEX_DIR, INDEX_FORMAT, LOCK_NAME, MANIFEST_NAME, SCHEMA_VERSION, SEGMENT_DIR, TABLES
from .segment import write_tables
from .snapshot import Snapshot, _open_snapshot

if TYPE_CHECKING:  # pragma: no cover
    from .store import Library

log = logging.getLogger(__name__)

#: A commit that leaves more segments than this compacts the library (``Params.library_max_segments``).
AUTO_COMPACT_SEGMENTS = DEFAULT.library_max_segments

#: Test hook: called with the name of each step of a commit (see tests/test_library_crash.py). Never set
#: in production code.
_fault_hook = None


def _checkpoint(name: str) -> None:
    hook = _fault_hook
    if hook is not None:
        hook(name)


def _check_index_inputs(name, arrays, meta) -> tuple[dict, str]:
    where = f"index {name!r}"
    if not isinstance(name, str) or not INDEX_NAME_RE.match(name):
        raise RecordError("index name must be 1-64 characters of letters, digits, _ . - "
                          "(not starting with . or -)", record=where)
    if not isinstance(arrays, Mapping):
        raise RecordError(f"arrays must be a mapping name -> ndarray, got {type(arrays).__name__}",
                          record=where)
    out = {}
    for key, a in arrays.items():
        parts = key.split("/") if isinstance(key, str) else [""]
        if not all(parts) or any(p in (".", "..") for p in parts):
            raise RecordError(f"bad array name {key!r} (use names like 'a' or 'group/a')", record=where)
        if not isinstance(a, np.ndarray):
            raise RecordError(f"array {key!r} is a {type(a).__name__}, not a numpy array", record=where)
        if a.dtype.kind not in "biufSU" or a.dtype.fields is not None:
            raise RecordError(f"array {key!r} has unsupported dtype {a.dtype} (numbers, bool, bytes or str)",
                              record=where)
        out[key] = a
    keys = sorted(out)
    for k1, k2 in zip(keys, keys[1:]):
        if k2.startswith(k1 + "/"):
            raise RecordError(f"array {k1!r} is also used as a group by {k2!r}", record=where)
    if not isinstance(meta, Mapping):
        raise RecordError(f"meta must be a dict, got {type(meta).__name__}", record=where)
    try:
        meta_json = json.dumps(dict(meta), sort_keys=True)
    except (TypeError, ValueError) as e:
        raise RecordError(f"meta is not JSON-serialisable: {e}", record=where) from None
    return out, meta_json


def _write_index_file(path, arrays: dict[str, np.ndarray]) -> None:
    with h5py.File(path, "w") as f:
        f.attrs["format"] = INDEX_FORMAT
        f.attrs["schema_version"] = SCHEMA_VERSION
        for key, a in arrays.items():
            if a.dtype.kind == "U":
                f.create_dataset(key, data=a.astype(object), dtype=h5py.string_dtype("utf-8"))
            else:
                f.create_dataset(key, data=a)
    fsync_path(path)


def _write_new_file(write, tmp: Path, final: Path) -> tuple[str, int]:
    """Run ``write(tmp)``; return ``(sha256, bytes)`` of what it wrote. On failure ``tmp`` is removed, and a
    full disk or another I/O error (h5py raises OSError or RuntimeError) becomes one LibraryError naming
    the file that could not be written."""
    try:
        write(tmp)
        return file_digest(tmp)
    except (OSError, RuntimeError) as e:
        tmp.unlink(missing_ok=True)
        why = getattr(e, "strerror", None) or str(e) or type(e).__name__
        raise LibraryError(f"cannot write {final.name}: {why} (disk full?); nothing was committed",
                           path=str(final)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _refuse_live_name(root: Path, rel: str, live: set) -> None:
    """Never publish over a file the manifest lists (or any file: debris was removed when the writer
    opened, so an existing name means the manifest's counters are wrong)."""
    if rel in live or (root / rel).exists():
        raise LibraryError(f"refusing to write {rel}: a file of that name is live (the manifest's counters "
                           f"are inconsistent; run `grasplib validate`)", path=str(root / rel))


def _moved_on(name: str, expected: str, current: str, root) -> StaleIndexError:
    return StaleIndexError(f"index {name!r} was built from records {expected}, but the library now holds "
                           f"records {current} (another writer committed during the build): nothing was "
                           f"stored; build the index again", path=str(root))


# --- the writer ----------------------------------------------------------------------------------------

def _hand_counts(definition: dict) -> tuple[int | None, int | None]:
    """(n_dof, n_sites) of a hand definition; None where the definition does not say."""
    def count(v):
        return len(v) if isinstance(v, (list, tuple, dict)) else None
    n_dof = count(definition.get("dofs"))
    sites = definition.get("sites", definition.get("contact_sites"))
    return n_dof, count(sites)


def _check_str(rid, what, v):
    if not isinstance(v, str):
        raise RecordError(f"{what} must be a str, got {type(v).__name__}", record=rid)


def _record_id(rec, cls, problem: str) -> str:
    """``rec.id`` of a record of type ``cls``; RecordError (``problem``: why the id cannot be computed)."""
    if not isinstance(rec, cls):
        article = "an" if cls.__name__[0] in "AEIOU" else "a"
        raise RecordError(f"expected {article} {cls.__name__}, got {type(rec).__name__}")
    try:
        return rec.id
    except (TypeError, ValueError) as e:
        raise RecordError(f"{problem}: {e}") from None


def _check_hand(rec) -> str:
    rid = _record_id(rec, HandRecord, "hand definition is not JSON-serialisable")
    _check_str(rid, "hand name", rec.name)
    rec.validate()
    try:
        json.dumps(rec.definition)
    except (TypeError, ValueError) as e:
        raise RecordError(f"hand definition is not JSON-serialisable: {e}", record=rid) from None
    return rid


def _check_object(rec) -> str:
    rid = _record_id(rec, ObjectRecord, "object arrays are not numeric")
    for what in ("name", "source", "units"):
        _check_str(rid, f"object {what}", getattr(rec, what))
    if not isinstance(rec.mass, (int, float, np.floating, np.integer)) or isinstance(rec.mass, bool):
        raise RecordError(f"mass must be a number, got {type(rec.mass).__name__}", record=rid)
    if not isinstance(rec.regions, Mapping) or not all(isinstance(k, str) and k for k in rec.regions):
        raise RecordError("regions must be a dict of non-empty str names -> face masks", record=rid)
    if not isinstance(rec.warnings, (tuple, list)) or not all(isinstance(w, str) for w in rec.warnings):
        raise RecordError("warnings must be a tuple of str", record=rid)
    rec.validate()
    return rid


def _check_grasp_types(rec) -> str:
    rid = _record_id(rec, GraspRecord, "grasp arrays are not numeric")
    _check_str(rid, "hand_id", rec.hand_id)
    _check_str(rid, "object_id", rec.object_id)
    _check_str(rid, "region", rec.region)
    p = rec.provenance
    if not isinstance(p, Provenance):
        raise RecordError(f"provenance must be a Provenance, got {type(p).__name__}", record=rid)
    for what in ("source_file", "capture_system", "subject", "date"):
        _check_str(rid, f"provenance.{what}", getattr(p, what))
    if not isinstance(p.frame, (int, np.integer)) or isinstance(p.frame, bool):
        raise RecordError(f"provenance.frame must be an int, got {type(p.frame).__name__}", record=rid)
    if not isinstance(p.labels, (tuple, list)) or not all(isinstance(x, str) for x in p.labels):
        raise RecordError("provenance.labels must be a tuple of str", record=rid)
    return rid


class Writer:
    """The single writer of a library: buffers changes, commits them atomically on a clean exit.

    Use as a context manager (``with lib.writer() as w:``). Every ``add_*`` validates its record at once
    and raises :class:`~grasplib.errors.RecordError` without changing anything; an exception leaving the
    ``with`` block discards every change of the writer. Nothing is written to the library's visible state
    before the commit.
    """

    def __init__(self, lib: "Library", timeout: float = 0.0):
        self._lib = lib
        self._timeout = timeout
        self._lock = WriterLock(lib.path / LOCK_NAME, lib.path)
        self._base: Snapshot | None = None
        self._m: Manifest | None = None
        self._reset()
        self._done = False

    def _reset(self):
        self._hands: dict[str, HandRecord] = {}
        self._objects: dict[str, ObjectRecord] = {}
        self._new_regions: list[tuple[str, str, np.ndarray]] = []
        self._grasps: dict[str, GraspRecord] = {}
        self._deleted: list[str] = []
        self._undeleted: set[str] = set()
        self._indices: dict[str, tuple[Path, dict] | None] = {}
        self._changes: list[str] = []

    # -- lifecycle
    def __enter__(self) -> "Writer":
        self._lock.acquire(self._timeout)
        try:
            self._base = _open_snapshot(self._lib.path)
            self._m = self._base._m
            self._cleanup()
            # the id columns are all a writer needs; reading them also refuses a damaged library early
            self._raw_grasp_ids = set(self._base._raw("grasps", "ids").tolist())
            self._base.hand_ids, self._base.object_faces()
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None and not self._done:
                self.commit()
        finally:
            self._release()

    def _release(self):
        for pending in self._indices.values():
            if pending is not None and pending[0].exists():
                pending[0].unlink()
        self._indices.clear()
        if self._base is not None:
            self._base.close()
        self._done = True
        self._lock.release()

    def _require_open(self):
        if not self._lock.held or self._done:
            raise LibraryError("writer is not open: use `with lib.writer() as w:`", path=str(self._lib.path))

    @property
    def snapshot(self) -> Snapshot:
        """The commit this writer started from (does not show pending changes)."""
        self._require_open()
        return self._base

    def _cleanup(self) -> None:
        """Delete files no manifest references: leftovers of a crashed writer."""
        root = self._lib.path
        live = set(self._m.files())
        for sub, pattern in ((SEGMENT_DIR, "seg-*.h5"), (INDEX_DIR, "*.h5")):
            d = root / sub
            if not d.is_dir():
                d.mkdir()
                continue
            for p in list(d.glob(pattern)) + list(d.glob(".tmp-*")):
                if f"{sub}/{p.name}" not in live:
                    log.info("removing unreferenced file %s (left by an interrupted commit)", p)
                    p.unlink(missing_ok=True)
        for p in root.glob(f".tmp-{MANIFEST_NAME}-*"):
            log.info("removing unreferenced file %s (left by an interrupted commit)", p)
            p.unlink(missing_ok=True)

    # -- lookups across the base commit and pending changes
    def _hand_definition(self, hid: str) -> dict | None:
        if hid in self._hands:
            return self._hands[hid].definition
        h = self._base.hands.get(hid)
        return None if h is None else h.definition

    def _object_regions(self, oid: str) -> dict[str, np.ndarray] | None:
        """Regions of an object (base + pending), or None when the object is unknown."""
        if oid in self._objects:
            return self._objects[oid].regions
        if oid not in self._base.object_faces():
            return None
        regs = dict(self._base.regions.get(oid, {}))
        for o, name, mask in self._new_regions:
            if o == oid:
                regs[name] = mask
        return regs

    # -- changes
    def add_hand(self, rec: HandRecord) -> tuple[str, bool]:
        """Add a hand model.

        Parameters
        ----------
        rec : HandRecord
            The hand's definition.

        Returns
        -------
        id : str
            The hand's content id.
        added : bool
            False when the hand is already stored.
        """
        self._require_open()
        hid = _check_hand(rec)
        if hid in self._hands or hid in self._base.hands:
            return hid, False
        self._hands[hid] = rec
        self._changes.append(f"h+{hid}")
        return hid, True

    def add_object(self, rec: ObjectRecord) -> tuple[str, bool]:
        """Add an object mesh with its regions.

        The id is a hash of the geometry: adding the same geometry again merges in regions it did not
        have and returns ``added=False`` (``added`` is True only for a new object).

        Parameters
        ----------
        rec : ObjectRecord
            The mesh (metres), its regions' face masks, mass (kg) and provenance.

        Returns
        -------
        id : str
            The object's content id.
        added : bool
            True only for a new object.

        Raises
        ------
        RecordError
            invalid record, or a region of the same name with a different face mask already exists.
        """
        self._require_open()
        oid = _check_object(rec)
        regions = {k: np.asarray(v, bool).copy() for k, v in rec.regions.items()}
        existing = self._object_regions(oid)
        if existing is None:
            self._objects[oid] = ObjectRecord(
                name=rec.name, vertices=np.array(rec.vertices, np.float64), faces=np.array(rec.faces, np.int64),
                mass=float(rec.mass), source=rec.source, units=rec.units, regions=regions,
                warnings=tuple(rec.warnings))
            self._changes.append(f"o+{oid}")
            return oid, True
        new = {}
        for name, mask in regions.items():
            if name in existing:
                if not np.array_equal(np.asarray(existing[name], bool), mask):
                    raise RecordError(f"object {rec.name!r} already has a region {name!r} with a different "
                                      f"face mask", record=oid)
            else:
                new[name] = mask
        for name, mask in new.items():
            if oid in self._objects:
                self._objects[oid].regions[name] = mask
            else:
                self._new_regions.append((oid, name, mask))
            self._changes.append(f"r+{oid}:{name}:{content_id(mask)}")
        if new:
            log.info("object %s: merged new regions %s", oid, ", ".join(sorted(new)))
        return oid, False

    def add_grasp(self, rec: GraspRecord) -> tuple[str, bool]:
        """Add a grasp. Its hand and object must be stored (or added earlier by this writer) and its region
        must exist on the object; the record is validated against the hand's DOF and site counts.

        Parameters
        ----------
        rec : GraspRecord
            The grasp.

        Returns
        -------
        id : str
            The grasp's content id.
        added : bool
            False when the grasp is already stored; re-adding a grasp deleted earlier restores it (True).
        """
        self._require_open()
        gid = _check_grasp_types(rec)
        definition = self._hand_definition(rec.hand_id)
        if definition is None:
            raise RecordError(f"grasp refers to hand {rec.hand_id!r}, which is not in the library", record=gid)
        regions = self._object_regions(rec.object_id)
        if regions is None:
            raise RecordError(f"grasp refers to object {rec.object_id!r}, which is not in the library",
                              record=gid)
        if rec.region != WHOLE and rec.region not in regions:
            raise RecordError(f"grasp uses region {rec.region!r}, which object {rec.object_id} does not have "
                              f"(has: {', '.join(sorted(regions)) or 'none'})", record=gid)
        n_dof, n_sites = _hand_counts(definition)
        rec.validate(n_dof, n_sites)
        if n_sites is None and (rec.contact_sites.min() < 0 or rec.contact_sites.max() >= 2**31):
            raise RecordError("contact_sites out of range", record=gid)
        if gid in self._grasps:
            return gid, False
        if gid in self._deleted:  # deleted then re-added by this writer: cancel the deletion
            self._deleted.remove(gid)
            self._changes.append(f"g*{gid}")
            return gid, True
        if gid in self._raw_grasp_ids:
            if gid in self._base.tombstones and gid not in self._undeleted:
                self._undeleted.add(gid)
                self._changes.append(f"g*{gid}")
                return gid, True
            return gid, False
        self._grasps[gid] = GraspRecord(
            hand_id=rec.hand_id, object_id=rec.object_id,
            joint_angles=np.array(rec.joint_angles, np.float64), wrist_pose=np.array(rec.wrist_pose, np.float64),
            contact_sites=np.array(rec.contact_sites, np.int32),
            contact_points=np.array(rec.contact_points, np.float64),
            contact_normals=np.array(rec.contact_normals, np.float64),
            triangle=np.array(rec.triangle, np.int32), region=rec.region, provenance=rec.provenance)
        self._changes.append(f"g+{gid}")
        return gid, True

    def delete_grasp(self, grasp_id: str) -> None:
        """Delete a grasp: it is absent from every later snapshot (its bytes go at the next compact()).

        Parameters
        ----------
        grasp_id : str
            A live grasp's id.

        Raises
        ------
        RecordError
            no live grasp has this id.
        """
        self._require_open()
        if grasp_id in self._grasps:
            del self._grasps[grasp_id]
            self._changes.append(f"g-{grasp_id}")
            return
        live = (grasp_id in self._raw_grasp_ids and
                (grasp_id not in self._base.tombstones or grasp_id in self._undeleted))
        if not live or grasp_id in self._deleted:
            raise RecordError("no such grasp to delete", record=str(grasp_id), path=str(self._lib.path))
        if grasp_id in self._undeleted:
            self._undeleted.discard(grasp_id)
        else:
            self._deleted.append(grasp_id)
        self._changes.append(f"g-{grasp_id}")

    def put_index(self, name: str, arrays: Mapping[str, np.ndarray], meta: dict,
                  expect_snapshot: str | None = None) -> None:
        """Store (or replace) index artefact ``name``: named arrays in an HDF5 file, ``meta`` in the manifest.

        The arrays are written now to a temporary file and published at commit; the artefact it replaces
        is deleted after the commit. Array names may contain ``/`` (HDF5 groups).

        Parameters
        ----------
        name : 1-64 characters of ``[A-Za-z0-9_.-]``
        arrays : name -> ndarray of numbers, bool, bytes (``S``) or str (``U``); uint8 for serialised FAISS
        meta : small JSON-serialisable dict (kept in manifest.json)
        expect_snapshot : the ``Snapshot.id`` of the records the index was computed from. The commit is
            refused (:class:`~grasplib.errors.StaleIndexError`, nothing stored) when the records it
            publishes are not those: another writer committed records while the index was being built.

        Raises
        ------
        StaleIndexError
            ``expect_snapshot`` is not the current records id (raised here, or at commit when this writer
            itself changed the records after the call).
        """
        self._require_open()
        arrays, meta_json = _check_index_inputs(name, arrays, meta)
        if expect_snapshot is not None and not self._changes and expect_snapshot != self._base.id:
            raise _moved_on(name, expect_snapshot, self._base.id, self._lib.path)
        old = self._indices.get(name)
        if old is not None and old[0].exists():
            old[0].unlink()
        tmp = self._lib.path / INDEX_DIR / f".tmp-{name}-{os.getpid()}-{uuid.uuid4().hex[:8]}.h5"
        digest, size = _write_new_file(lambda p: _write_index_file(p, arrays), tmp,
                                       self._lib.path / INDEX_DIR / f"{name}.h5")
        self._indices[name] = (tmp, json.loads(meta_json), digest, size, expect_snapshot)

    def delete_index(self, name: str) -> None:
        """Remove index artefact ``name`` at commit (no error when there is none).

        Parameters
        ----------
        name : str
            The artefact's name.
        """
        self._require_open()
        old = self._indices.get(name)
        if old is not None and old[0].exists():
            old[0].unlink()
        self._indices[name] = None

    @property
    def pending(self) -> dict[str, int]:
        """Counts of buffered changes."""
        return {"hands": len(self._hands), "objects": len(self._objects), "regions": len(self._new_regions),
                "grasps": len(self._grasps), "deleted": len(self._deleted), "restored": len(self._undeleted),
                "indices": len(self._indices)}

    # -- commit
    def commit(self) -> None:
        """Publish the buffered changes as one commit (done automatically on a clean ``with`` exit).

        Raises
        ------
        LibraryError
            a file could not be written (disk full...): every file this commit wrote is removed again,
            the library is unchanged, and the message names the file.
        StaleIndexError
            an index given with ``expect_snapshot`` does not match the records this commit publishes.
        """
        self._require_open()
        root = self._lib.path
        m = Manifest(**{k: getattr(self._m, k) for k in ("schema_version", "commit", "records_id",
                                                          "next_segment", "updated")})
        m.segments = list(self._m.segments)
        m.tombstones = list(self._m.tombstones)
        m.indices = dict(self._m.indices)
        has_rows = bool(self._hands or self._objects or self._new_regions or self._grasps)
        index_changes = {k: v for k, v in self._indices.items() if v is not None or k in m.indices}
        if not (has_rows or self._deleted or self._undeleted or index_changes):
            self._done = True
            return
        if self._changes:
            m.records_id = content_id("records", m.records_id, self._changes)
        for name, pending in index_changes.items():
            if pending is not None and pending[4] is not None and pending[4] != m.records_id:
                raise _moved_on(name, pending[4], m.records_id, root)
        _checkpoint("commit:start")
        obsolete, published = [], []
        live = set(self._m.files())
        try:
            if has_rows:
                region_rows = [(oid, n, mask) for oid, o in self._objects.items() for n, mask in o.regions.items()]
                region_rows += self._new_regions
                tables = {"hands": C.hands_table(list(self._hands.values())),
                          "objects": C.objects_table(list(self._objects.values())),
                          "regions": C.regions_table(region_rows),
                          "grasps": C.grasps_table(list(self._grasps.values()))}
                seq = m.next_segment
                rel = f"{SEGMENT_DIR}/seg-{seq:06d}.h5"
                digest, size = self._publish(lambda p: write_tables(p, tables), rel, "segment", live)
                published.append(rel)
                m.segments.append({"file": rel, **{k: C.n_rows(k, t) for k, t in tables.items()},
                                   "sha256": digest, "bytes": size})
                m.next_segment = seq + 1
            for name, pending in index_changes.items():
                if name in m.indices:
                    obsolete.append(m.indices.pop(name)["file"])
                if pending is not None:
                    tmp, meta, digest, size, _ = pending
                    rel = f"{INDEX_DIR}/{name}-c{m.commit + 1:06d}.h5"
                    _refuse_live_name(root, rel, live)
                    os.replace(tmp, root / rel)
                    published.append(rel)
                    remember(root / rel, digest)
                    _checkpoint("index:published")
                    m.indices[name] = {"file": rel, "meta": meta, "sha256": digest, "bytes": size}
            self._indices.clear()
            if index_changes:
                fsync_path(root / INDEX_DIR)
            if self._deleted or self._undeleted:
                tomb = [t for t in m.tombstones if t not in self._undeleted]
                m.tombstones = tomb + [d for d in self._deleted if d not in set(tomb)]
            m.commit += 1
            write_manifest(root, m, checkpoint=_checkpoint)
        except BaseException:
            # nothing references what this commit published: remove it so a refusal leaves no debris
            self._delete_obsolete(published, checkpoint=False)
            raise
        _checkpoint("manifest:published")
        self._delete_obsolete(obsolete)
        _checkpoint("commit:done")
        log.info("commit %d: %s", m.commit, self.pending)
        self._done = True
        if len(m.segments) > AUTO_COMPACT_SEGMENTS:
            self._base.close()
            self._m, self._base = m, _open_snapshot(root)
            self._reset()
            self._done = False
            self._compact(drop_stale_indices=False)

    def _publish(self, write, rel: str, what: str, live: set) -> tuple[str, int]:
        """Write a new file under a temporary name, then rename it to ``rel``; ``(sha256, bytes)``."""
        root = self._lib.path
        final = root / rel
        _refuse_live_name(root, rel, live)
        tmp = final.with_name(f".tmp-{final.name}-{os.getpid()}")
        digest, size = _write_new_file(write, tmp, final)
        _checkpoint(f"{what}:written")
        os.replace(tmp, final)
        remember(final, digest)
        _checkpoint(f"{what}:published")
        fsync_path(final.parent)
        return digest, size

    def _delete_obsolete(self, rels: list[str], checkpoint: bool = True) -> None:
        for rel in rels:
            try:
                (self._lib.path / rel).unlink()
            except FileNotFoundError:
                pass
            if checkpoint:
                _checkpoint("cleanup:deleted")

    def _compact(self, drop_stale_indices: bool) -> dict:
        self._require_open()
        if self._changes or self._indices:
            raise LibraryError("compact() cannot run with pending changes", path=str(self._lib.path))
        snap, m_old = self._base, self._m
        dropped_idx = [n for n, e in m_old.indices.items()
                       if drop_stale_indices and "snapshot_id" in e["meta"] and e["meta"]["snapshot_id"] != snap.id]
        stats = {"segments_before": len(m_old.segments), "grasps_dropped": len(m_old.tombstones),
                 "indices_dropped": dropped_idx, "bytes_before": self._lib.disk_size()}
        if len(m_old.segments) <= 1 and not m_old.tombstones and not dropped_idx:
            self._done = True
            stats.update(segments_after=len(m_old.segments), bytes_after=stats["bytes_before"])
            return stats
        _checkpoint("commit:start")
        m = Manifest(schema_version=m_old.schema_version, commit=m_old.commit + 1, records_id=m_old.records_id,
                     next_segment=m_old.next_segment, segments=[], tombstones=[],
                     indices={n: e for n, e in m_old.indices.items() if n not in dropped_idx})
        tables = {kind: snap.table(kind) for kind in TABLES}
        published = []
        try:
            if any(C.n_rows(k, t) for k, t in tables.items()):
                rel = f"{SEGMENT_DIR}/seg-{m.next_segment:06d}.h5"
                digest, size = self._publish(lambda p: write_tables(p, tables), rel, "segment", set(m_old.files()))
                published.append(rel)
                m.segments = [{"file": rel, **{k: C.n_rows(k, t) for k, t in tables.items()},
                               "sha256": digest, "bytes": size}]
                m.next_segment += 1
            write_manifest(self._lib.path, m, checkpoint=_checkpoint)
        except BaseException:
            self._delete_obsolete(published, checkpoint=False)
            raise
        _checkpoint("manifest:published")
        self._delete_obsolete([s["file"] for s in m_old.segments] +
                              [m_old.indices[n]["file"] for n in dropped_idx])
        self._done = True
        _checkpoint("commit:done")
        stats.update(segments_after=len(m.segments), bytes_after=self._lib.disk_size())
        log.info("compacted %s", stats)
        return stats


