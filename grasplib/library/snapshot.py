"""Snapshots: immutable, lazily read views of one commit of a library, and its index artefacts.

A snapshot reads the manifest once and holds every file of that commit open, so it keeps reading
correctly while writers commit (or compact, or replace index artefacts) after it was taken. Records are
read on first use and cached: a grasp or object looked up by id reads only its rows (:class:`Records`), bulk
use reads whole columns; large index arrays are memory-mapped (:func:`_mapped`).
"""
from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from pathlib import Path

import h5py
import numpy as np

from ..errors import ChecksumError, LibraryError
from ..records import GraspRecord, HandRecord, ObjectRecord
from . import columns as C
from .checksum import verify_file
from .manifest import Manifest, read_manifest
from .schema import INDEX_DIR, TABLES
from .segment import SegmentFile, decode_text

log = logging.getLogger(__name__)


# --- index artefacts -----------------------------------------------------------------------------------

class LazyArrays(Mapping):
    """Read-on-access mapping ``array name -> ndarray`` over one index artefact file (values cached)."""

    def __init__(self, f: h5py.File, path: str):
        self._f = f
        self._path = path
        self._keys = None
        self._cache: dict[str, np.ndarray] = {}

    def _names(self) -> list[str]:
        if self._keys is None:
            names = []
            self._f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
            self._keys = names
        return self._keys

    def __getitem__(self, key: str) -> np.ndarray:
        if key in self._cache:
            return self._cache[key]
        try:
            ds = self._f[key]
        except KeyError:
            raise KeyError(key) from None
        if not isinstance(ds, h5py.Dataset):
            raise KeyError(key)
        try:
            info = h5py.check_string_dtype(ds.dtype)
            if info is not None and info.length is None:  # variable-length text: stored from a str array
                a = decode_text(ds[()]).reshape(ds.shape)
                a = a.astype(str) if a.size else np.zeros(a.shape, "U1")
            else:
                a = _mapped(ds, self._path)
                if a is None:
                    a = ds[()]
        except OSError as e:
            raise LibraryError(f"cannot read array {key!r}: {e}", path=self._path) from None
        a = np.asarray(a)
        a.flags.writeable = False
        self._cache[key] = a
        return a

    def __iter__(self):
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    def __contains__(self, key) -> bool:
        return key in self._names()


#: Index arrays at least this large (bytes) are memory-mapped instead of copied (below it a copy is cheaper
#: than a mapping); the same values either way
_MAP_MIN_BYTES = 1 << 20


def _mapped(ds: h5py.Dataset, path: str) -> np.ndarray | None:
    """A read-only memory map of a dataset's values in the file, or None when it must be read (copied).

    Index artefacts are immutable once published and verified against their SHA-256 and size when the
    snapshot opened them, so their large arrays (a 100k-pose index holds ~1 GB of per-feature counts, bins
    and cells) are mapped rather than copied: pages come from the page cache as they are used, the same
    bytes h5py would copy. Only plain storage is mapped (contiguous, no filters or external files, native
    numbers, inside the file's verified size), on POSIX systems (Windows cannot delete a mapped file, which
    a commit replacing the artefact does); ``GRASPLIB_MMAP=0`` turns it off. A file truncated in place by
    another program while it is mapped ends the reading process (SIGBUS) instead of raising: published
    files are never written again by grasplib (a commit writes new ones).
    """
    if os.name != "posix" or os.environ.get("GRASPLIB_MMAP", "1") == "0":
        return None
    dt = ds.dtype
    if dt.kind not in "biuf" or not dt.isnative or ds.size * dt.itemsize < _MAP_MIN_BYTES:
        return None
    plist = ds.id.get_create_plist()
    if (plist.get_layout() != h5py.h5d.CONTIGUOUS or plist.get_nfilters() or plist.get_external_count()
            or ds.file.driver != "sec2"):
        return None
    offset = ds.id.get_offset()
    if offset is None or offset + ds.size * dt.itemsize > os.path.getsize(path):
        return None
    return np.memmap(path, dtype=dt, mode="r", offset=offset, shape=ds.shape).view(np.ndarray)


class IndexArtifact:
    """A stored index artefact.

    Attributes
    ----------
    name : artefact name (e.g. ``"main"``)
    meta : dict, the JSON metadata stored with it in the manifest
    arrays : Mapping[str, ndarray], lazy: each array is read from disk on first access (then cached)
    path : the HDF5 file
    """

    def __init__(self, name: str, meta: dict, path: str, f: h5py.File):
        self.name = name
        self.meta = meta
        self.path = path
        self.arrays = LazyArrays(f, path)

    def __repr__(self) -> str:
        return f"IndexArtifact({self.name!r}, {len(self.arrays)} arrays, {self.path})"


# --- records ------------------------------------------------------------------------------------------

#: A records mapping builds this many records one by one (a few file reads each, ~1 ms) before it reads the
#: whole table instead (bulk readers go through the mapping too: ``[snap.grasps[g] for g in snap.grasp_ids]``)
_BULK_AFTER = 64


class Records(Mapping):
    """``id -> record`` of one table of a snapshot, in insertion order, each record read on first access.

    A query uses a few grasps and objects of a library of many: looking one up reads only its rows (a
    record's slices of the stored columns), so it costs the same at 100k grasps as at 100. Iterating over
    the values (``values()``, ``items()``), or looking up more than :data:`_BULK_AFTER` records, reads the
    whole table once instead. Records are the same whichever way they were read.
    """

    def __init__(self, ids: list[str], one, every):
        self._ids = ids
        self._one, self._every = one, every
        self._pos: dict[str, int] | None = None
        self._got: dict = {}
        self._all: dict | None = None

    def _position(self, key) -> int:
        if self._pos is None:
            self._pos = dict(zip(self._ids, range(len(self._ids))))
        return self._pos[key]  # KeyError for an unknown id

    def _complete(self) -> dict:
        if self._all is None:
            every = self._every()
            every.update(self._got)  # the records already handed out stay the ones returned
            self._all, self._got = every, {}
        return self._all

    def __getitem__(self, key):
        if self._all is not None:
            return self._all[key]
        rec = self._got.get(key)
        if rec is None:
            k = self._position(key)
            if len(self._got) >= _BULK_AFTER:
                return self._complete()[key]
            rec = self._got[key] = self._one(k)
        return rec

    def __contains__(self, key) -> bool:
        try:
            self._position(key)
        except (KeyError, TypeError):
            return False
        return True

    def __iter__(self):
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    def values(self):
        return self._complete().values()

    def items(self):
        return self._complete().items()

    def __repr__(self) -> str:
        return f"Records({len(self._ids)} records, {len(self._all or self._got)} read)"


class _RecordRows:
    """``column name -> value`` of one record of a snapshot's table, read on access (its rows only); the id
    columns come from the table's whole id columns (16 bytes a row, one read, cached by the snapshot)."""

    _WHOLE_COLUMNS = ("hand_ids", "object_ids")

    def __init__(self, snap: "Snapshot", kind: str, seg: int, row: int, k: int):
        self._snap, self._kind, self._seg, self._row, self._k = snap, kind, seg, row, k

    def __getitem__(self, name):
        if name in self._WHOLE_COLUMNS:
            return self._snap._live(self._kind, name)[self._k]
        return self._snap._rows(self._kind, name, self._seg, self._row)


# --- snapshots -----------------------------------------------------------------------------------------

class Snapshot:
    """An immutable view of one commit. Records are read lazily, column by column, and cached.

    Do not construct directly: use :meth:`Library.snapshot`. Files of the commit are held open, so a
    snapshot keeps reading correctly while writers commit (and even compact) after it was taken.

    Attributes
    ----------
    id : str, content id of the record history: changes whenever records change; the same after an
        index-only commit or a compaction (so an index built from ``snap.id`` stays fresh)
    commit : int, commit counter (changes with every commit)
    path : the library directory
    """

    def __init__(self, root: Path, manifest: Manifest, segments: list[SegmentFile],
                 index_files: dict[str, h5py.File]):
        self.path = root
        self._m = manifest
        self._segments = segments
        self._index_files = index_files
        self._seg_cols: dict = {}
        self._raw_cols: dict = {}
        self._keep_masks: dict = {}
        self._live_cols: dict = {}
        self._cache: dict = {}
        self.id: str = manifest.records_id
        self.commit: int = manifest.commit
        self.schema_version: int = manifest.schema_version
        self.tombstones = frozenset(manifest.tombstones)

    # -- raw column access
    def _seg_column(self, i: int, kind: str, name: str) -> np.ndarray:
        key = (i, kind, name)
        if key not in self._seg_cols:
            col = next(c for c in TABLES[kind] if c.name == name)
            offsets = None if col.rows in ("record", "offsets") else self._seg_column(i, kind, col.rows)
            self._seg_cols[key] = self._segments[i].read_column(kind, name, offsets)
        return self._seg_cols[key]

    def _raw(self, kind: str, name: str) -> np.ndarray:
        """A column of every row of every segment (before dedupe and tombstones)."""
        key = (kind, name)
        if key not in self._raw_cols:
            parts = [self._seg_column(i, kind, name) for i in range(len(self._segments))]
            col = next(c for c in TABLES[kind] if c.name == name)
            if not parts:
                a = C.empty_table(kind)[name]
            elif col.rows == "offsets":
                a = _concat_offsets(parts)
            else:
                a = np.concatenate(parts) if len(parts) > 1 else parts[0]
            a.flags.writeable = False
            self._raw_cols[key] = a
        return self._raw_cols[key]

    def _keep(self, kind: str) -> np.ndarray:
        """(rows,) bool over raw rows: the live ones."""
        if kind not in self._keep_masks:
            if kind == "regions":
                names = self._raw(kind, "names")
                keys = np.char.add(np.char.add(self._raw(kind, "object_ids"), "\x00"),
                                   names.astype(str) if len(names) else np.zeros(0, "U1"))
            else:
                keys = self._raw(kind, "ids")
            keep = C.first_occurrence(keys)
            if kind == "grasps" and self.tombstones:
                keep &= ~np.isin(keys, np.array(sorted(self.tombstones)))
            self._keep_masks[kind] = keep
        return self._keep_masks[kind]

    def _live(self, kind: str, name: str) -> np.ndarray:
        key = (kind, name)
        if key not in self._live_cols:
            col = next(c for c in TABLES[kind] if c.name == name)
            keep = self._keep(kind)
            raw = self._raw(kind, name)
            if keep.all():
                a = raw
            elif col.rows == "record":
                a = raw[keep]
            elif col.rows == "offsets":
                a = C._offsets(np.diff(raw)[keep])
            else:
                a = raw[np.repeat(keep, np.diff(self._raw(kind, col.rows)))]
            a.flags.writeable = False
            self._live_cols[key] = a
        return self._live_cols[key]

    def table(self, kind: str, names=None) -> dict[str, np.ndarray]:
        """Live rows of a table as columns (read-only arrays), laid out as docs/schema.md says.

        Parameters
        ----------
        kind : "hands", "objects", "regions" or "grasps"
        names : columns to read (default all)

        Returns
        -------
        dict column -> ndarray; ids are unicode arrays, text columns object arrays of str.
        """
        if kind not in TABLES:
            raise KeyError(f"no table {kind!r} (have {', '.join(TABLES)})")
        names = [c.name for c in TABLES[kind]] if names is None else list(names)
        return {n: self._live(kind, n) for n in names}

    def grasp_columns(self) -> dict[str, np.ndarray]:
        """Every live grasp as columns, for bulk use (``self.table("grasps")``).

        Returns
        -------
        dict of str to ndarray
            ids, hand_ids, object_ids, regions (n,); joint_offsets (n+1,) and joint_angles (sum d,) rad;
            wrist_poses (n, 4, 4); contact_offsets (n+1,), contact_sites (sum m,) int32, contact_points and
            contact_normals (sum m, 3); triangles (n, 3) int32; provenance columns source_files,
            capture_systems, subjects, dates, frames (n,), label_offsets (n+1,), labels.
        """
        return self.table("grasps")

    # -- ids and records
    @property
    def hand_ids(self) -> list[str]:
        """list[str], in insertion order."""
        return self._cached("hand_ids", lambda: self._live("hands", "ids").tolist())

    @property
    def object_ids(self) -> list[str]:
        """list[str], in insertion order."""
        return self._cached("object_ids", lambda: self._live("objects", "ids").tolist())

    @property
    def grasp_ids(self) -> list[str]:
        """list[str], live grasps in insertion order."""
        return self._cached("grasp_ids", lambda: self._live("grasps", "ids").tolist())

    def _cached(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    @property
    def hands(self) -> dict[str, HandRecord]:
        """dict id -> HandRecord (built once per snapshot)."""
        return self._cached("hands", lambda: C.hands_from_table(self.table("hands")))

    @property
    def regions(self) -> dict[str, dict[str, np.ndarray]]:
        """dict object id -> {region name -> (f,) bool face mask} (read-only masks)."""
        return self._cached("regions", lambda: C.regions_by_object(self.table("regions")))

    @property
    def objects(self) -> Mapping[str, ObjectRecord]:
        """Mapping id -> ObjectRecord in insertion order, regions merged from every segment (a :class:`Records`:
        one object's lookup reads only its rows; each record is built once per snapshot)."""
        return self._cached("objects", lambda: Records(
            self.object_ids, self._object_at, lambda: C.objects_from_table(self.table("objects"), self.regions)))

    @property
    def grasps(self) -> Mapping[str, GraspRecord]:
        """Mapping id -> GraspRecord of the live grasps in insertion order (a :class:`Records`: one grasp's
        lookup reads only its rows; each record is built once per snapshot)."""
        return self._cached("grasps", lambda: Records(
            self.grasp_ids, self._grasp_at, lambda: C.grasps_from_table(self.table("grasps"))))

    def object_names(self) -> dict[str, str]:
        """Name of every live object, without reading the meshes.

        Returns
        -------
        dict of str to str
            Object id -> name, in insertion order.
        """
        return self._cached("object_names", lambda: dict(zip(
            self.object_ids, (str(n) for n in self._live("objects", "names").tolist()))))

    # -- one record's rows
    def _locate(self, kind: str, k: int) -> tuple[int, int]:
        """(segment, row in it) of live row ``k`` of a table."""
        key = ("rows", kind)
        if key not in self._cache:
            bounds = np.cumsum([0] + [seg.counts[kind] for seg in self._segments])
            self._cache[key] = (np.flatnonzero(self._keep(kind)), bounds)
        live, bounds = self._cache[key]
        raw = int(live[k])
        i = int(np.searchsorted(bounds, raw, side="right")) - 1
        return i, raw - int(bounds[i])

    def _rows(self, kind: str, name: str, seg: int, row: int) -> np.ndarray:
        """A record's value of one column (a record column's row, or a ragged column's slice), read-only."""
        col = next(c for c in TABLES[kind] if c.name == name)
        if col.rows == "record":
            a = self._segments[seg].read_rows(kind, name, row, row + 1)[0]
        else:
            o = self._seg_column(seg, kind, col.rows)
            a = self._segments[seg].read_rows(kind, name, int(o[row]), int(o[row + 1]), o)
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
        return a

    def _grasp_at(self, k: int) -> GraspRecord:
        """Live grasp ``k`` from its rows (:func:`~grasplib.library.columns.grasp_record`, as the bulk read)."""
        i, r = self._locate("grasps", k)
        return C.grasp_record(_RecordRows(self, "grasps", i, r, k))

    def _object_at(self, k: int) -> ObjectRecord:
        """Live object ``k`` from its rows (:func:`~grasplib.library.columns.object_record`, as the bulk read)."""
        i, r = self._locate("objects", k)
        return C.object_record(_RecordRows(self, "objects", i, r, k), self.regions.get(self.object_ids[k], {}))

    def object_faces(self) -> dict[str, int]:
        """Face count per object id, without reading the meshes.

        Returns
        -------
        dict of str to int
            Object id -> number of faces.
        """
        return self._cached("object_faces", lambda: dict(zip(
            self.object_ids, np.diff(self._live("objects", "face_offsets")).tolist())))

    def grasp_table(self):
        """pandas DataFrame, one row per live grasp, in insertion order.

        Columns: id, hand_id, object_id, region, n_contacts, n_dof, source_file, capture_system, subject,
        date, frame, labels (tuple of str).
        """
        import pandas as pd

        t = self.table("grasps", ["ids", "hand_ids", "object_ids", "regions", "contact_offsets",
                                  "joint_offsets", "source_files", "capture_systems", "subjects", "dates",
                                  "frames", "label_offsets", "labels"])
        lab = t["labels"]
        lo = t["label_offsets"]
        labels = [tuple(lab[a:b]) for a, b in zip(lo[:-1], lo[1:])]
        return pd.DataFrame({
            "id": t["ids"].astype(object), "hand_id": t["hand_ids"].astype(object),
            "object_id": t["object_ids"].astype(object), "region": t["regions"],
            "n_contacts": np.diff(t["contact_offsets"]), "n_dof": np.diff(t["joint_offsets"]),
            "source_file": t["source_files"], "capture_system": t["capture_systems"],
            "subject": t["subjects"], "date": t["dates"], "frame": t["frames"], "labels": labels})

    def object_table(self):
        """pandas DataFrame, one row per object: id, name, n_vertices, n_faces, mass, units, source,
        regions (tuple of names)."""
        import pandas as pd

        t = self.table("objects", ["ids", "names", "vertex_offsets", "face_offsets", "masses", "units",
                                   "sources"])
        regs = self.regions
        return pd.DataFrame({
            "id": t["ids"].astype(object), "name": t["names"], "n_vertices": np.diff(t["vertex_offsets"]),
            "n_faces": np.diff(t["face_offsets"]), "mass": t["masses"], "units": t["units"],
            "source": t["sources"], "regions": [tuple(regs.get(i, {})) for i in t["ids"].tolist()]})

    @property
    def counts(self) -> dict[str, int]:
        """Live record counts: hands, objects, regions, grasps; plus deleted (tombstoned grasps)."""
        return {"hands": len(self.hand_ids), "objects": len(self.object_ids),
                "regions": int(self._keep("regions").sum()), "grasps": len(self.grasp_ids),
                "deleted": len(self.tombstones)}

    # -- index artefacts
    @property
    def index_names(self) -> list[str]:
        return sorted(self._m.indices)

    def index(self, name: str) -> IndexArtifact | None:
        """The index artefact ``name`` of this commit, or None when there is none.

        Parameters
        ----------
        name : str
            The artefact's name (the query index is ``grasplib.indexdata.INDEX_NAME``).

        Returns
        -------
        IndexArtifact or None
            Its metadata and arrays (read lazily, checksum verified).
        """
        entry = self._m.indices.get(name)
        if entry is None:
            return None
        key = ("index", name)
        f = self._index_files[name]
        if isinstance(f, LibraryError):
            raise f
        if key not in self._cache:  # one artefact object per snapshot, so its arrays are read once
            self._cache[key] = IndexArtifact(name, json.loads(json.dumps(entry["meta"])),
                                             str(self.path / entry["file"]), f)
        return self._cache[key]

    @property
    def segment_files(self) -> list[str]:
        return [str(self.path / s["file"]) for s in self._m.segments]

    @property
    def manifest(self) -> dict:
        """The commit's manifest as a dict (a copy)."""
        return json.loads(json.dumps(self._m.to_dict()))

    def close(self) -> None:
        """Close the snapshot's files (records already read stay usable)."""
        for s in self._segments:
            s.close()
        for f in self._index_files.values():
            if not isinstance(f, h5py.File):
                continue
            try:
                f.close()
            except Exception:  # noqa: BLE001 - already closed
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        return f"Snapshot({self.path}, commit {self.commit}, id {self.id})"


def _concat_offsets(parts: list[np.ndarray]) -> np.ndarray:
    if len(parts) == 1:
        return parts[0]
    bases = np.cumsum([0] + [int(p[-1]) for p in parts[:-1]])
    return np.concatenate([p[:-1] + b for p, b in zip(parts, bases)] + [np.array([parts[-1][-1] + bases[-1]])])


def _open_files(root: Path, m: Manifest, lenient_index: bool = False):
    """Open every file of a commit: segments must open; a damaged index artefact only fails its own
    ``Snapshot.index`` call (so a writer can still replace it). A missing file raises FileNotFoundError
    (a writer may have deleted it after a newer commit) unless ``lenient_index`` and it is an artefact."""
    segments, index_files = [], {}
    try:
        for s in m.segments:
            # the digest is checked before HDF5 parses the file: damaged bytes never reach the parser
            verify_file(root / s["file"], s)
            segments.append(SegmentFile(root / s["file"]))
        for name, e in m.indices.items():
            p = root / e["file"]
            if not p.is_file():
                if not lenient_index:
                    raise FileNotFoundError(str(p))
                index_files[name] = LibraryError(f"index {name!r}: manifest names a missing file", path=str(p))
                continue
            try:
                verify_file(p, e)
            except ChecksumError as err:
                index_files[name] = ChecksumError(f"index {name!r}: {err.message}", path=err.path)
                continue
            try:
                index_files[name] = h5py.File(p, "r", locking=False)
            except OSError as err:
                index_files[name] = LibraryError(f"index {name!r}: not a readable HDF5 file: {err}",
                                                 path=str(p))
    except BaseException:
        for s in segments:
            s.close()
        for f in index_files.values():
            if isinstance(f, h5py.File):
                f.close()
        raise
    return segments, index_files


def _open_snapshot(root: Path) -> Snapshot:
    m = read_manifest(root, allow_older=False)
    lenient = False
    for _ in range(10):
        try:
            segments, index_files = _open_files(root, m, lenient)
            return Snapshot(root, m, segments, index_files)
        except FileNotFoundError as e:
            # a writer may have committed and deleted old files between our manifest read and the opens
            m2 = read_manifest(root, allow_older=False)
            if m2.commit == m.commit and m2.records_id == m.records_id and m2.files() == m.files():
                if str(e.args[0]).startswith(str(root / INDEX_DIR)) and not lenient:
                    lenient = True
                    continue
                raise LibraryError("manifest names a missing file", path=str(e.args[0])) from None
            m = m2
    raise LibraryError("library changes too fast to take a snapshot", path=str(root))


