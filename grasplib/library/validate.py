"""Check a library against its schema and every reference between its records.

:func:`validate_library` never raises on a damaged library: it returns one :class:`Problem` per fault
found (file, record id, message), so ``grasplib validate`` can print them all.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..errors import GrasplibError, LibraryError
from ..records import WHOLE
from . import columns as C
from .manifest import read_manifest
from .schema import INDEX_FORMAT, TABLES
from .segment import SegmentFile

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Problem:
    """One fault: where (file), which record (id or None) and what."""

    path: str
    record: str | None
    message: str

    def __str__(self) -> str:
        rec = f" record {self.record}" if self.record else ""
        return f"{self.path}:{rec} {self.message}"


def _read_segment(seg: SegmentFile) -> dict[str, dict]:
    tables = {}
    for kind, cols in TABLES.items():
        t = {}
        for col in cols:
            t[col.name] = seg.read_column(kind, col.name, None if col.rows in ("record", "offsets")
                                          else t[col.rows])
        tables[kind] = t
    return tables


def validate_library(path) -> list[Problem]:
    """Every problem of the library at ``path``; an empty list means it is sound.

    Checks: the manifest (format, keys, schema version); every listed segment and index file exists and
    is a readable grasplib file whose datasets have the schema's names, dtypes, shapes and consistent
    offsets; each record's stored id matches its content and the record validates; ids are unique;
    region masks are 0/1 and as long as the object's faces; every grasp's hand, object and region exist,
    its sites are in the hand's range and its triangle is valid; tombstones name stored grasps.
    """
    root = Path(path)
    problems: list[Problem] = []

    def add(where, record, message):
        problems.append(Problem(str(where), record, message))

    try:
        m = read_manifest(root, allow_older=False)
    except GrasplibError as e:
        return [Problem(e.path or str(root), e.record, e.message)]
    manifest_path = root / "manifest.json"

    hands, objects, regions, grasps = {}, {}, {}, []  # id -> (record, file); grasps: (id, rec, file)
    face_counts: dict[str, int] = {}
    for entry in m.segments:
        p = root / entry["file"]
        try:
            seg = SegmentFile(p)
        except FileNotFoundError:
            add(manifest_path, None, f"manifest names a missing segment {entry['file']}")
            continue
        except LibraryError as e:
            add(e.path or p, None, e.message)
            continue
        try:
            tables = _read_segment(seg)
        except LibraryError as e:
            add(e.path or p, None, e.message)
            continue
        finally:
            seg.close()
        for kind in TABLES:
            n = C.n_rows(kind, tables[kind])
            if kind in entry and entry[kind] != n:
                add(p, None, f"manifest says {entry[kind]} {kind}, the segment holds {n}")
        try:
            seg_hands = C.hands_from_table(tables["hands"])
        except ValueError as e:
            add(p, None, f"a hand definition is not valid JSON: {e}")
            seg_hands = {}
        for hid, rec in seg_hands.items():
            if hid in hands:
                add(p, hid, f"hand stored twice (also in {hands[hid][1]})")
                continue
            hands[hid] = (rec, p)
        t = tables["regions"]
        for oid, name, mask in zip(t["object_ids"].tolist(), t["names"].tolist(),
                                   np.split(t["masks"], t["mask_offsets"][1:-1])):
            if mask.size and mask.max() > 1:
                add(p, oid, f"region {name!r} mask holds values other than 0 and 1")
            if name == WHOLE:
                add(p, oid, f"region name {WHOLE!r} is reserved")
            prev = regions.get((oid, name))
            if prev is not None and not np.array_equal(prev[0], mask):
                add(p, oid, f"region {name!r} stored twice with different masks (also in {prev[1]})")
            regions.setdefault((oid, name), (mask.astype(bool), p))
        for oid, rec in C.objects_from_table(tables["objects"], {}).items():
            if oid in objects:
                add(p, oid, f"object stored twice (also in {objects[oid][1]})")
                continue
            objects[oid] = (rec, p)
            face_counts[oid] = len(rec.faces)
        for gid, rec in C.grasps_from_table(tables["grasps"]).items():
            grasps.append((gid, rec, p))

    for p_idx_name, e in m.indices.items():
        p = root / e["file"]
        if not p.is_file():
            add(manifest_path, None, f"manifest names a missing index file {e['file']} ({p_idx_name!r})")
            continue
        try:
            with h5py.File(p, "r", locking=False) as f:
                fmt = f.attrs.get("format")
                if fmt != INDEX_FORMAT:
                    add(p, None, f"index {p_idx_name!r}: not a grasplib index file (format {fmt!r})")
        except OSError as err:
            add(p, None, f"index {p_idx_name!r}: not a readable HDF5 file: {err}")

    for hid, (rec, p) in hands.items():
        if rec.id != hid:
            add(p, hid, f"stored id does not match the hand's content (content id {rec.id})")
        try:
            rec.validate()
        except GrasplibError as e:
            add(p, hid, e.message)
    for (oid, name), (mask, p) in regions.items():
        if oid not in objects:
            add(p, oid, f"region {name!r} belongs to an object that is not stored")
        elif len(mask) != face_counts[oid]:
            add(p, oid, f"region {name!r} mask has {len(mask)} entries, the object {face_counts[oid]} faces")
    for oid, (rec, p) in objects.items():
        if rec.id != oid:
            add(p, oid, f"stored id does not match the object's geometry (content id {rec.id})")
        try:
            rec.validate()
        except GrasplibError as e:
            add(p, oid, e.message)

    from .writer import _hand_counts

    tomb = set(m.tombstones)
    seen = {}
    for gid, rec, p in grasps:
        if gid in seen:
            add(p, gid, f"grasp stored twice (also in {seen[gid]})")
            continue
        seen[gid] = p
        if gid in tomb:
            continue
        if rec.id != gid:
            add(p, gid, f"stored id does not match the grasp's content (content id {rec.id})")
        hand = hands.get(rec.hand_id)
        if hand is None:
            add(p, gid, f"grasp refers to hand {rec.hand_id}, which is not stored")
        if rec.object_id not in objects:
            add(p, gid, f"grasp refers to object {rec.object_id}, which is not stored")
        elif rec.region != WHOLE and (rec.object_id, rec.region) not in regions:
            add(p, gid, f"grasp uses region {rec.region!r}, which object {rec.object_id} does not have")
        n_dof, n_sites = _hand_counts(hand[0].definition) if hand is not None else (None, None)
        try:
            rec.validate(n_dof, n_sites)
        except GrasplibError as e:
            add(p, gid, e.message)
    for t in sorted(tomb - set(seen)):
        add(manifest_path, t, "tombstone names a grasp no segment holds")
    if len(tomb) != len(m.tombstones):
        add(manifest_path, None, "a tombstone is listed twice")
    log.info("validated %s: %d hands, %d objects, %d grasps, %d problems", root, len(hands), len(objects),
             len(seen) - len(tomb & set(seen)), len(problems))
    return problems
