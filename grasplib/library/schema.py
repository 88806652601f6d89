"""The on-disk schema of a library: version, segment column specs and migrations.

Everything a reader in another language needs is here and in ``docs/schema.md``. A segment holds four
*tables* (HDF5 groups): ``hands``, ``objects``, ``regions`` and ``grasps``. Each table is a set of columns
(HDF5 datasets). A column is one of

- a *record* column: first dimension = number of rows of the table;
- an *offsets* column: int64, ``n_rows + 1`` entries, ``offsets[0] == 0``, non-decreasing: row ``i`` owns
  elements ``offsets[i]:offsets[i+1]`` of every ragged column that names it;
- a *ragged* column: the rows' elements concatenated, first dimension = ``offsets[-1]``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

#: Version of the library format this grasplib writes. Bump it when a file's meaning changes and register
#: a migration from the previous version in :data:`MIGRATIONS`.
SCHEMA_VERSION = 2

#: ``format`` key of manifest.json and root attribute ``format`` of every segment / index file.
MANIFEST_FORMAT = "grasplib-library"
SEGMENT_FORMAT = "grasplib-segment"
INDEX_FORMAT = "grasplib-index"

MANIFEST_NAME = "manifest.json"
LOCK_NAME = "lock"
SEGMENT_DIR = "segments"
INDEX_DIR = "index"


@dataclass(frozen=True)
class Column:
    """One dataset of a segment table.

    Attributes
    ----------
    name : dataset name inside the table's group
    dtype : ``"id"`` (fixed-length ASCII bytes), ``"str"`` (variable-length UTF-8), or a numpy dtype string
        (``"<f8"``, ``"<i8"``, ``"<i4"``, ``"|u1"``)
    shape : trailing dimensions after the first
    rows : ``"record"`` (one row per table row), ``"offsets"`` (n_rows + 1), or the name of the offsets
        column this ragged column is split by
    doc : meaning and units
    """

    name: str
    dtype: str
    shape: tuple
    rows: str
    doc: str


TABLES: dict[str, tuple[Column, ...]] = {
    "hands": (
        Column("ids", "id", (), "record", "hand content id (16 hex digits)"),
        Column("names", "str", (), "record", "hand name, e.g. 'default'"),
        Column("definitions", "str", (), "record", "the hand definition as a JSON document"),
    ),
    "objects": (
        Column("ids", "id", (), "record", "object content id (hash of vertices and faces)"),
        Column("names", "str", (), "record", "object name"),
        Column("sources", "str", (), "record", "mesh file the object was loaded from"),
        Column("units", "str", (), "record", "units of the source file: m, cm or mm (arrays are metres)"),
        Column("masses", "<f8", (), "record", "mass in kg; NaN when unknown"),
        Column("vertex_offsets", "<i8", (), "offsets", "row i owns vertices[vertex_offsets[i]:...[i+1]]"),
        Column("vertices", "<f8", (3,), "vertex_offsets", "vertex positions, metres, object frame"),
        Column("face_offsets", "<i8", (), "offsets", "row i owns faces[face_offsets[i]:...[i+1]]"),
        Column("faces", "<i8", (3,), "face_offsets", "triangles: indices into the object's own vertices"),
        Column("warning_offsets", "<i8", (), "offsets", "row i owns warnings[warning_offsets[i]:...]"),
        Column("warnings", "str", (), "warning_offsets", "problems accepted at ingest"),
    ),
    "regions": (
        Column("object_ids", "id", (), "record", "the object the region belongs to"),
        Column("names", "str", (), "record", "region name (never 'whole', which is implicit)"),
        Column("mask_offsets", "<i8", (), "offsets", "row i owns masks[mask_offsets[i]:...[i+1]]"),
        Column("masks", "|u1", (), "mask_offsets", "face mask, 1 = face in region; length = object's faces"),
    ),
    "grasps": (
        Column("ids", "id", (), "record", "grasp content id"),
        Column("hand_ids", "id", (), "record", "id of the hand (a hands row in this or another segment)"),
        Column("object_ids", "id", (), "record", "id of the object"),
        Column("regions", "str", (), "record", "name of the object's region the grasp uses ('whole' = all)"),
        Column("joint_offsets", "<i8", (), "offsets", "row i owns joint_angles[joint_offsets[i]:...]"),
        Column("joint_angles", "<f8", (), "joint_offsets", "joint angles, rad, in the hand's DOF order"),
        Column("wrist_poses", "<f8", (4, 4), "record", "hand base frame in the object frame (rigid)"),
        Column("contact_offsets", "<i8", (), "offsets", "row i owns contacts contact_offsets[i]:...[i+1]"),
        Column("contact_sites", "<i4", (), "contact_offsets", "indices into the hand's contact sites"),
        Column("contact_points", "<f8", (3,), "contact_offsets", "contact positions, metres, object frame"),
        Column("contact_normals", "<f8", (3,), "contact_offsets", "object's outward unit normals there"),
        Column("triangles", "<i4", (3,), "record", "alignment triangle: indices into the grasp's contacts"),
        Column("source_files", "str", (), "record", "provenance: capture file"),
        Column("capture_systems", "str", (), "record", "provenance: e.g. vicon, bvh, grasplib-author"),
        Column("subjects", "str", (), "record", "provenance: subject"),
        Column("dates", "str", (), "record", "provenance: ISO 8601 date"),
        Column("frames", "<i8", (), "record", "provenance: capture frame (-1 = unknown)"),
        Column("label_offsets", "<i8", (), "offsets", "row i owns labels[label_offsets[i]:...[i+1]]"),
        Column("labels", "str", (), "label_offsets", "provenance: free-form labels"),
    ),
}


def _migrate_0_to_1(manifest: dict, root) -> dict:
    """Version 0 had the same files and keys; only the version number changes. ``root`` is unused."""
    out = dict(manifest)
    out["schema_version"] = 1
    return out


def _migrate_1_to_2(manifest: dict, root) -> dict:
    """Version 2 lists a SHA-256 and the size of every segment and index file: hash the files as they are
    now (run ``grasplib validate`` before migrating to check their content)."""
    from pathlib import Path

    from ..errors import LibraryError
    from .checksum import file_digest

    out = json.loads(json.dumps(manifest))
    entries = list(out.get("segments", [])) + list(out.get("indices", {}).values())
    for e in entries:
        p = Path(root) / e["file"]
        try:
            e["sha256"], e["bytes"] = file_digest(p)
        except OSError as err:
            raise LibraryError(f"cannot migrate: listed file unreadable ({err.strerror or err})",
                               path=str(p)) from None
    out["schema_version"] = 2
    return out


#: Migrations: ``MIGRATIONS[v](manifest_dict, library_path)`` returns the version ``v + 1`` manifest dict.
#: It runs under the writer lock; a migration that rewrites segments writes new files (never edits old
#: ones) and lists them in the manifest it returns.
MIGRATIONS = {0: _migrate_0_to_1, 1: _migrate_1_to_2}
