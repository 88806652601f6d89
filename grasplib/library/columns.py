"""Records <-> column tables, and row operations on column tables (concatenate, filter).

A *table* here is a ``dict`` column name -> numpy array laid out as :data:`grasplib.library.schema.TABLES`
says: record columns (one row per record), int64 offsets columns (``n + 1``) and ragged columns split by
them. Ids and ``"str"`` columns are numpy unicode / object arrays in memory; :mod:`.segment` converts them
to HDF5 byte strings.
"""
from __future__ import annotations

import json

import numpy as np

from ..records import WHOLE, GraspRecord, HandRecord, ObjectRecord, Provenance
from .schema import TABLES

_NUMERIC_EMPTY = {"<f8": np.float64, "<i8": np.int64, "<i4": np.int32, "|u1": np.uint8}


def _empty(col) -> np.ndarray:
    if col.dtype in ("id", "str"):
        return np.zeros((0,) + col.shape, dtype="U1" if col.dtype == "id" else object)
    return np.zeros((0,) + col.shape, dtype=_NUMERIC_EMPTY[col.dtype])


def empty_table(kind: str) -> dict:
    """A table of ``kind`` with no rows (offsets columns hold the single 0)."""
    out = {}
    for col in TABLES[kind]:
        out[col.name] = np.zeros(1, np.int64) if col.rows == "offsets" else _empty(col)
    return out


def n_rows(kind: str, table: dict) -> int:
    """Number of rows of a table (length of its first record column)."""
    return len(table[TABLES[kind][0].name])


def _offsets(counts) -> np.ndarray:
    out = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=out[1:])
    return out


def _strs(values) -> np.ndarray:
    values = list(values)
    a = np.empty(len(values), dtype=object)
    a[:] = values
    return a


def _ragged(parts, trailing, dtype) -> np.ndarray:
    if not parts:
        return np.zeros((0,) + trailing, dtype)
    return np.concatenate([np.asarray(p, dtype).reshape((-1,) + trailing) for p in parts])


# --- records -> tables ---------------------------------------------------------------------------------

def hands_table(hands: list[HandRecord]) -> dict:
    """Table of hand records (definitions serialised as JSON text)."""
    return {
        "ids": np.array([h.id for h in hands], dtype="U") if hands else np.zeros(0, "U1"),
        "names": _strs(h.name for h in hands),
        "definitions": _strs(json.dumps(h.definition, sort_keys=True) for h in hands),
    }


def objects_table(objects: list[ObjectRecord]) -> dict:
    """Table of object meshes (regions go to :func:`regions_table`)."""
    return {
        "ids": np.array([o.id for o in objects], dtype="U") if objects else np.zeros(0, "U1"),
        "names": _strs(o.name for o in objects),
        "sources": _strs(o.source for o in objects),
        "units": _strs(o.units for o in objects),
        "masses": np.array([float(o.mass) for o in objects], np.float64),
        "vertex_offsets": _offsets([len(o.vertices) for o in objects]),
        "vertices": _ragged([o.vertices for o in objects], (3,), np.float64),
        "face_offsets": _offsets([len(o.faces) for o in objects]),
        "faces": _ragged([o.faces for o in objects], (3,), np.int64),
        "warning_offsets": _offsets([len(o.warnings) for o in objects]),
        "warnings": _strs(w for o in objects for w in o.warnings),
    }


def regions_table(rows: list[tuple[str, str, np.ndarray]]) -> dict:
    """Table of regions from ``(object_id, name, (f,) bool mask)`` rows."""
    return {
        "object_ids": np.array([r[0] for r in rows], dtype="U") if rows else np.zeros(0, "U1"),
        "names": _strs(r[1] for r in rows),
        "mask_offsets": _offsets([len(r[2]) for r in rows]),
        "masks": _ragged([r[2] for r in rows], (), np.uint8),
    }


def grasps_table(grasps: list[GraspRecord]) -> dict:
    """Table of grasp records, provenance included."""
    prov = [g.provenance for g in grasps]
    return {
        "ids": np.array([g.id for g in grasps], dtype="U") if grasps else np.zeros(0, "U1"),
        "hand_ids": np.array([g.hand_id for g in grasps], dtype="U") if grasps else np.zeros(0, "U1"),
        "object_ids": np.array([g.object_id for g in grasps], dtype="U") if grasps else np.zeros(0, "U1"),
        "regions": _strs(g.region for g in grasps),
        "joint_offsets": _offsets([len(g.joint_angles) for g in grasps]),
        "joint_angles": _ragged([g.joint_angles for g in grasps], (), np.float64),
        "wrist_poses": _ragged([g.wrist_pose for g in grasps], (4, 4), np.float64),
        "contact_offsets": _offsets([len(g.contact_sites) for g in grasps]),
        "contact_sites": _ragged([g.contact_sites for g in grasps], (), np.int32),
        "contact_points": _ragged([g.contact_points for g in grasps], (3,), np.float64),
        "contact_normals": _ragged([g.contact_normals for g in grasps], (3,), np.float64),
        "triangles": _ragged([g.triangle for g in grasps], (3,), np.int32),
        "source_files": _strs(p.source_file for p in prov),
        "capture_systems": _strs(p.capture_system for p in prov),
        "subjects": _strs(p.subject for p in prov),
        "dates": _strs(p.date for p in prov),
        "frames": np.array([int(p.frame) for p in prov], np.int64),
        "label_offsets": _offsets([len(p.labels) for p in prov]),
        "labels": _strs(lab for p in prov for lab in p.labels),
    }


# --- tables -> records ---------------------------------------------------------------------------------

def _split(a: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    # plain slicing: np.split costs ~10 us a piece
    o = offsets.tolist()
    return [a[i:j] for i, j in zip(o[:-1], o[1:])]


def hands_from_table(t: dict) -> dict[str, HandRecord]:
    """``id -> HandRecord``."""
    return {str(i): HandRecord(name=str(n), definition=json.loads(d))
            for i, n, d in zip(t["ids"].tolist(), t["names"].tolist(), t["definitions"].tolist())}


def object_record(v, regions: dict[str, np.ndarray]) -> ObjectRecord:
    """One ObjectRecord from ``v``, a mapping column name -> this record's value (a row of a record column,
    the slice of a ragged one); ``regions`` its {name: (f,) bool mask}. The one builder of both
    :func:`objects_from_table` and a snapshot's by-id reads."""
    return ObjectRecord(name=str(v["names"]), vertices=v["vertices"], faces=v["faces"], mass=float(v["masses"]),
                        source=str(v["sources"]), units=str(v["units"]), regions=dict(regions),
                        warnings=tuple(str(w) for w in v["warnings"]))


def objects_from_table(t: dict, regions: dict[str, dict[str, np.ndarray]]) -> dict[str, ObjectRecord]:
    """``id -> ObjectRecord``; ``regions`` maps object id -> {name: (f,) bool mask}."""
    cols = {"vertices": _split(t["vertices"], t["vertex_offsets"]), "faces": _split(t["faces"], t["face_offsets"]),
            "warnings": _split(t["warnings"], t["warning_offsets"]),
            **{name: t[name] for name in ("names", "masses", "sources", "units")}}
    return {oid: object_record(_Row(cols, k), regions.get(oid, {})) for k, oid in enumerate(t["ids"].tolist())}


def regions_by_object(t: dict) -> dict[str, dict[str, np.ndarray]]:
    """``object id -> {region name -> (f,) bool mask}`` from a regions table (first row of a name wins)."""
    masks = _split(t["masks"].view(bool), t["mask_offsets"])
    out: dict[str, dict[str, np.ndarray]] = {}
    for oid, name, mask in zip(t["object_ids"].tolist(), t["names"].tolist(), masks):
        out.setdefault(oid, {}).setdefault(name, mask)
    return out


def grasp_record(v) -> GraspRecord:
    """One GraspRecord from ``v``, a mapping column name -> this record's value (a row of a record column,
    the slice of a ragged one). The one builder of both :func:`grasps_from_table` and a snapshot's by-id
    reads."""
    prov = Provenance(source_file=str(v["source_files"]), capture_system=str(v["capture_systems"]),
                      subject=str(v["subjects"]), date=str(v["dates"]), frame=int(v["frames"]),
                      labels=tuple(str(x) for x in v["labels"]))
    return GraspRecord(hand_id=str(v["hand_ids"]), object_id=str(v["object_ids"]), joint_angles=v["joint_angles"],
                       wrist_pose=v["wrist_poses"], contact_sites=v["contact_sites"],
                       contact_points=v["contact_points"], contact_normals=v["contact_normals"],
                       triangle=v["triangles"], region=str(v["regions"]) or WHOLE, provenance=prov)


class _Row:
    """Record ``k`` of per-record column sequences: ``row[name]`` is ``cols[name][k]``."""

    __slots__ = ("_cols", "_k")

    def __init__(self, cols: dict, k: int):
        self._cols, self._k = cols, k

    def __getitem__(self, name):
        return self._cols[name][self._k]


def grasps_from_table(t: dict) -> dict[str, GraspRecord]:
    """``id -> GraspRecord`` (arrays are read-only views into the table's columns)."""
    co = t["contact_offsets"]
    lab, lo = t["labels"].tolist(), t["label_offsets"].tolist()
    cols = {"contact_sites": _split(t["contact_sites"], co), "contact_points": _split(t["contact_points"], co),
            "contact_normals": _split(t["contact_normals"], co),
            "joint_angles": _split(t["joint_angles"], t["joint_offsets"]),
            "labels": [lab[lo[k]:lo[k + 1]] for k in range(len(lo) - 1)],
            "wrist_poses": t["wrist_poses"], "triangles": t["triangles"],
            # text and ids as Python lists: one conversion of the column, not one per record
            **{name: t[name].tolist() for name in ("hand_ids", "object_ids", "regions", "source_files",
                                                    "capture_systems", "subjects", "dates", "frames")}}
    return {gid: grasp_record(_Row(cols, k)) for k, gid in enumerate(t["ids"].tolist())}


# --- row operations ------------------------------------------------------------------------------------

def first_occurrence(keys: np.ndarray) -> np.ndarray:
    """(n,) bool: True at the first occurrence of each key."""
    keep = np.zeros(len(keys), bool)
    if len(keys):
        _, idx = np.unique(keys, return_index=True)
        keep[idx] = True
    return keep
